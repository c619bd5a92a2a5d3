"""ASF/AMC parsing: spec features, a table of malformed inputs, and a skeleton worked out on paper."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from skinning.asfamc import parse_amc, parse_asf
from skinning.errors import ParseError
from skinning.kinematics import bind_pose, forward_kinematics, motion_world

# A small but complete ASF: 3 bones, every section, commas/parentheses, a comment, CRLF-safe.
ASF = """\
# a test skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
  free text: (parentheses), commas, # and :colons are fine here
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name A
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
    dof rz
    limits (-180.0 180.0)
  end
  begin
     id 2
     name B
     direction 1 0 0
     length 1
     axis 0 0 90 XYZ
    dof rx
    limits (-inf inf)
  end
  begin
     id 3
     name C
     direction 0 0 1
     length 3
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root A
    A B
    B C
  end
"""

AMC = """\
#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
A 90
B 90
2
B 0
root 1 2 3 0 90 0
A 0
"""


def _replace(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _line_of(text: str, fragment: str) -> int:
    """1-based number of the first line containing ``fragment`` ('last:X': the last one)."""
    lines = text.splitlines()
    if fragment.startswith("last:"):
        return max(n for n, line in enumerate(lines, start=1) if fragment[5:] in line)
    for number, line in enumerate(lines, start=1):
        if fragment in line:
            return number
    raise AssertionError(fragment)


# --------------------------------------------------------------------- the skeleton on paper


def test_three_bone_skeleton_worked_on_paper():
    sk = parse_asf(ASF, length_unit="asf")
    assert sk.names == ("root", "A", "B", "C")
    assert list(sk.parents) == [-1, 0, 1, 2]
    assert sk.dofs == (("rx", "ry", "rz"), ("rz",), ("rx",), ())
    motion = parse_amc(AMC, sk)
    world, ends = motion_world(sk, motion)
    # Frame 1: root at (1,2,3); A rz=90 turns +Y into -X: A ends at (-1,2,3).
    # B's frame is Rz(90), so its rx turns about world +Y: +X -> -Z, then A's Rz(90) keeps -Z.
    # C (+Z, length 3) under Rz(90)Ry(90): +Z -> +X -> +Y.
    expected_1 = {"root": (1, 2, 3), "A": (-1, 2, 3), "B": (-1, 2, 2), "C": (-1, 5, 2)}
    # Frame 2 (bone lines in another order): root ry=90 turns +X -> -Z and +Z -> +X.
    expected_2 = {"root": (1, 2, 3), "A": (1, 4, 3), "B": (1, 4, 2), "C": (4, 4, 2)}
    for f, expected in ((0, expected_1), (1, expected_2)):
        for name, end in expected.items():
            np.testing.assert_allclose(ends[f, sk.index(name)], end, atol=1e-12)
    # joint_world translation is the bone's start (its parent's end).
    np.testing.assert_allclose(world[0, sk.index("C"), :3, 3], (-1, 2, 2), atol=1e-12)
    # joint_world rotation of B at frame 1: Rz(90) Ry(90) Rz(90) (R_B @ C_B).
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)
    Ry = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
    np.testing.assert_allclose(world[0, sk.index("B"), :3, :3], Rz @ Ry @ Rz, atol=1e-12)
    # Bind pose: angles zero, rotation C, bones laid out along their directions.
    bind, rest_ends = bind_pose(sk)
    np.testing.assert_allclose(rest_ends[sk.index("C")], (1, 2, 3), atol=1e-12)
    np.testing.assert_allclose(bind[sk.index("B"), :3, :3], Rz, atol=1e-12)
    assert motion.frame_numbers.tolist() == [1, 2]


def test_metres_by_default_and_units():
    sk = parse_asf(ASF)
    assert sk.length_unit == "m"
    np.testing.assert_allclose(sk.lengths[1:], np.array([2, 1, 3]) * 0.0254)
    cmu_units = _replace(ASF, "length 1.0", "length 0.45")
    sk = parse_asf(cmu_units)
    np.testing.assert_allclose(sk.lengths[1], 2 * 0.0254 / 0.45)
    motion = parse_amc(AMC, sk)
    np.testing.assert_allclose(motion.root_translation[0], np.array([1, 2, 3]) * 0.0254 / 0.45)


def test_radians_in_asf_and_amc():
    asf = _replace(ASF, "angle deg", "angle rad")
    asf = _replace(asf, "axis 0 0 90 XYZ", f"axis 0 0 {math.pi / 2!r} XYZ")
    sk = parse_asf(asf, length_unit="asf")
    ref = parse_asf(ASF, length_unit="asf")
    np.testing.assert_allclose(sk.axis_matrices, ref.axis_matrices, atol=1e-12)
    # No :DEGREES in the AMC: the ASF's angle unit (rad) applies; :RADIANS says so explicitly.
    amc_rad = AMC.replace(":DEGREES\n", "").replace("A 90", f"A {math.pi / 2!r}").replace("B 90", f"B {math.pi / 2!r}")
    amc_rad = amc_rad.replace("0 90 0", f"0 {math.pi / 2!r} 0")
    for text, skeleton in ((amc_rad, sk), (amc_rad.replace(":FULLY", ":RADIANS\n:FULLY"), ref)):
        a = motion_world(skeleton, parse_amc(text, skeleton))[1]
        b = motion_world(ref, parse_amc(AMC, ref))[1]
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_spec_syntax_variants_parse_the_same():
    ref = parse_asf(ASF)
    # CRLF, sections in another order, C-runtime exponents, commas as white space, odd case.
    sections = ASF.split("\n:")
    shuffled = sections[0] + "\n:" + "\n:".join(reversed(sections[1:]))
    variants = [
        ASF.replace("\n", "\r\n"),
        shuffled,
        _replace(ASF, "direction 0 1 0", "direction 0, 1.0e+000, 6.33626e-015"),
        _replace(ASF, "axis 0 0 90 XYZ", "axis 0 0 90 xyz"),
        _replace(ASF, "order TX TY TZ RX RY RZ", "order tx ty tz rx ry rz   # trailing comment"),
        _replace(ASF, "    limits (-180.0 180.0)", "    bodymass 3.0\n    cofmass 1.0\n    limits (-180.0, 180.0)"),
        # free text of :documentation that opens with a colon, indented or not: not a section
        _replace(ASF, "  free text:", "   :see also the notes\n:notes written by hand\n  free text:"),
    ]
    for text in variants:
        sk = parse_asf(text)
        assert sk.names == ref.names
        np.testing.assert_allclose(sk.directions, ref.directions, atol=1e-14)
        np.testing.assert_allclose(sk.axis_matrices, ref.axis_matrices, atol=1e-14)
        assert sk.dofs == ref.dofs


def test_limits_span_lines_and_allow_infinity():
    asf = _replace(ASF, "    dof rz\n    limits (-180.0 180.0)", "    dof rx ry rz\n    limits (-160.0 20.0)\n"
                   "           (-70.0 70.0)\n           (-inf inf)")
    amc = AMC.replace("A 90", "A 0 0 90").replace("A 0\n", "A 0 0 0\n")
    sk = parse_asf(asf)
    np.testing.assert_allclose(np.degrees(sk.limits[1][:2]), [[-160, 20], [-70, 70]])
    assert np.isinf(sk.limits[1][2]).all()
    parse_amc(amc, sk)


def test_unwrapped_angles_just_work():
    sk = parse_asf(ASF)
    big = parse_amc(AMC.replace("A 90", "A 1170"), sk)  # 1170 = 3 * 360 + 90
    small = parse_amc(AMC, sk)
    assert np.degrees(big.angles[0, 1, 0]) == pytest.approx(1170)
    np.testing.assert_allclose(motion_world(sk, big)[0], motion_world(sk, small)[0], atol=1e-12)


def test_root_order_is_honoured():
    asf = _replace(ASF, "order TX TY TZ RX RY RZ", "order RY TZ TX RZ TY RX")
    sk = parse_asf(asf, length_unit="asf")
    amc = AMC.replace("root 1 2 3 0 0 0", "root 0 3 1 0 2 0").replace("root 1 2 3 0 90 0", "root 90 3 1 0 2 0")
    a = motion_world(sk, parse_amc(amc, sk))
    ref = parse_asf(ASF, length_unit="asf")
    b = motion_world(ref, parse_amc(AMC, ref))
    # Same translation; root rotation order YZX instead of XYZ: equal only when one angle is nonzero.
    np.testing.assert_allclose(a[1], b[1], atol=1e-12)


def test_frames_selection_by_number():
    sk = parse_asf(ASF)
    text = ":DEGREES\n" + "".join(f"{n}\nroot 0 0 0 0 0 0\nA {n}\nB 0\n" for n in range(1, 11))
    motion = parse_amc(text, sk)
    assert motion.frames_between(2, 9, 3).frame_numbers.tolist() == [2, 5, 8]
    assert motion.frames_between(None, 3).frame_numbers.tolist() == [1, 2]
    np.testing.assert_allclose(np.degrees(motion.frames_between(4, 5).angles[:, 1, 0]), [4])
    # Negative numbers count from the end, as Python slices of the frame list do.
    frames = list(range(1, 11))
    for start, stop, step in ((-3, None, 1), (None, -8, 1), (-6, -1, 2), (-1, None, 1), (-20, None, 3)):
        assert motion.frames_between(start, stop, step).frame_numbers.tolist() == frames[start:stop:step]


def test_fk_batches_equal_single_frames():
    rng = np.random.default_rng(0)
    sk = parse_asf(ASF)
    angles = rng.uniform(-np.pi, np.pi, (5, sk.n_joints, 3))
    trans = rng.normal(size=(5, 3))
    world, ends = forward_kinematics(sk, trans, angles)
    for f in range(5):
        w1, e1 = forward_kinematics(sk, trans[f:f + 1], angles[f:f + 1])
        np.testing.assert_allclose(w1[0], world[f], atol=1e-14)
        np.testing.assert_allclose(e1[0], ends[f], atol=1e-14)
    # Rotations are orthonormal with det +1.
    R = world[..., :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


# ------------------------------------------------------------------------ malformed inputs

ASF_ERRORS = [
    # (case, mutate ASF text, fragment of the offending line or None, message fragment)
    ("empty file", lambda t: "", None, "empty file"),
    ("only comments", lambda t: "# nothing\n", None, "empty file"),
    ("truncated in a bone", lambda t: t[: t.index("     length 3")], "last:begin", "no 'end'"),
    ("truncated hierarchy", lambda t: t[: t.index("  end\n", t.index(":hierarchy"))], ":hierarchy", "no 'end'"),
    ("missing :root", lambda t: t.replace(":root", ":skin").replace("   order TX TY TZ RX RY RZ\n", "")
     .replace("   axis XYZ\n   position 0 0 0\n   orientation 0 0 0\n", ""), None, "no root"),
    ("missing :bonedata", lambda t: t[: t.index(":bonedata")] + t[t.index(":hierarchy"):], None, ":bonedata"),
    ("missing :hierarchy", lambda t: t[: t.index(":hierarchy")], None, ":hierarchy"),
    ("root without order", lambda t: t.replace("   order TX TY TZ RX RY RZ\n", ""), ":root", "order"),
    ("unknown section", lambda t: t.replace(":name test", ":nmae test"), ":nmae", "unknown section"),
    ("duplicate section", lambda t: t + ":name again\n", ":name again", "appears twice"),
    ("text before any section", lambda t: "hello\n" + t, "hello", "section keyword"),
    ("non-number length", lambda t: t.replace("length 2", "length two"), "length two", "expected a number"),
    ("NaN direction", lambda t: t.replace("direction 1 0 0", "direction nan 0 0"), "direction nan", "finite"),
    ("inf length", lambda t: t.replace("length 2", "length inf"), "length inf", "finite"),
    ("direction with 2 values", lambda t: t.replace("direction 1 0 0", "direction 1 0"), "direction 1 0",
     "expected 3 numbers"),
    ("zero direction", lambda t: t.replace("direction 1 0 0", "direction 0 0 0"), "direction 0 0 0", "non-zero"),
    ("negative length", lambda t: t.replace("length 2", "length -2"), "length -2", "non-negative"),
    ("bad axis order", lambda t: t.replace("axis 0 0 90 XYZ", "axis 0 0 90 XXY"), "axis 0 0 90", "axis order"),
    ("axis without order", lambda t: t.replace("axis 0 0 90 XYZ", "axis 0 0 90"), "axis 0 0 90", "axis AX AY AZ"),
    ("unknown dof", lambda t: t.replace("dof rx", "dof rw"), "dof rw", "rx ry rz"),
    ("translation dof", lambda t: t.replace("dof rx", "dof rx tx"), "dof rx tx", "not supported"),
    ("length dof", lambda t: t.replace("dof rx", "dof l"), "dof l", "not supported"),
    ("repeated dof", lambda t: t.replace("dof rx", "dof rx rx"), "dof rx rx", "repeats"),
    ("too many limits", lambda t: t.replace("limits (-inf inf)", "limits (-inf inf) (0 1)"), "limits (-inf",
     "limit pairs"),
    ("limits without dof", lambda t: t.replace("     axis 0 0 0 XYZ\n  end",
                                               "     axis 0 0 0 XYZ\n    limits (0 1)\n  end"),
     "limits (0 1)", "before 'limits'"),
    ("odd limits", lambda t: t.replace("limits (-inf inf)", "limits (-inf)"), "limits (-inf)", "pairs"),
    ("NaN limit", lambda t: t.replace("limits (-inf inf)", "limits (nan 1)"), "limits (nan", "finite"),
    ("missing name", lambda t: t.replace("     name C\n", ""), None, "no 'name'"),
    ("missing direction", lambda t: t.replace("     direction 0 0 1\n", ""), None, "no 'direction'"),
    ("unknown bone entry", lambda t: t.replace("     id 2", "     idd 2"), "idd 2", "unknown bone entry"),
    ("nested begin", lambda t: t.replace("  end\n  begin\n     id 2", "  begin\n     id 2", 1), None, "got 'begin'"),
    ("duplicate bone", lambda t: t.replace("name C", "name B"), "last:name B", "duplicate bone"),
    ("bone named root", lambda t: t.replace("name C", "name root"), "name root", "may not be named"),
    ("hierarchy cycle", lambda t: t.replace("    root A\n    A B\n    B C\n", "    root A\n    B C\n    C B\n"),
     "C B", "cycle"),
    ("pure cycle", lambda t: t.replace("    root A\n    A B\n    B C\n", "    root A\n    C B\n    B C\n"),
     "C B", "cycle"),
    ("unknown child", lambda t: t.replace("    B C\n", "    B D\n"), "B D", "unknown bone 'D'"),
    ("unknown parent", lambda t: t.replace("    B C\n", "    X C\n"), "X C", "unknown bone 'X'"),
    ("bone not in hierarchy", lambda t: t.replace("    B C\n", ""), "name C", "not attached"),
    ("root as a child", lambda t: t.replace("    B C\n", "    B C root\n"), "B C root", "root cannot be a child"),
    ("two parents", lambda t: t.replace("    B C\n", "    B C\n    A C\n"), "A C", "two parents"),
    ("child listed twice", lambda t: t.replace("    B C\n", "    B C\n    B C\n"), None,
     "bone 'C' is listed twice as a child of 'B'"),
    ("bad angle unit", lambda t: t.replace("angle deg", "angle grad"), "angle grad", "angle deg"),
    ("bad units entry", lambda t: t.replace("mass 1.0", "weight 1.0"), "weight", "unknown :units"),
    ("bad root channel", lambda t: t.replace("order TX", "order QX"), "order QX", "root channels"),
    ("bad id", lambda t: t.replace("id 2", "id two"), "id two", "id INTEGER"),
]


@pytest.mark.parametrize("case,mutate,fragment,message", ASF_ERRORS, ids=[c[0] for c in ASF_ERRORS])
def test_asf_errors_name_file_line_and_expectation(case, mutate, fragment, message):
    text = mutate(ASF)
    with pytest.raises(ParseError) as info:
        parse_asf(text, source="bad.asf")
    error = info.value
    assert error.source == "bad.asf"
    assert message in error.message, str(error)
    if fragment is not None:
        assert error.line == _line_of(text, fragment), str(error)
    assert str(error).startswith("bad.asf")
    assert "\n" not in str(error)


AMC_ERRORS = [
    ("empty", lambda t: "", None, "no frames"),
    ("header only", lambda t: ":FULLY-SPECIFIED\n:DEGREES\n", None, "no frames"),
    ("truncated last frame", lambda t: t[: t.index("A 0\n", t.index("\n2\n"))], "2", "no line for bone 'A'"),
    ("frame number only", lambda t: t + "3\n", "3", "no line for bone"),
    ("unknown bone", lambda t: t.replace("B 0", "Z 0"), "Z 0", "not in the skeleton"),
    ("bone missing from a frame", lambda t: t.replace("B 90\n", ""), "1", "no line for bone 'B'"),
    ("bone twice in a frame", lambda t: t.replace("B 90\n", "B 90\nB 80\n"), "B 80", "appears twice"),
    ("too many values", lambda t: t.replace("A 90", "A 90 1"), "A 90 1", "expects 1 values, got 2"),
    ("too few root values", lambda t: t.replace("root 1 2 3 0 0 0", "root 1 2 3 0 0"), "root 1 2 3 0 0",
     "expects 6 values, got 5"),
    ("non-number", lambda t: t.replace("B 90", "B ninety"), "B ninety", "expected a number"),
    ("NaN", lambda t: t.replace("B 90", "B nan"), "B nan", "finite"),
    ("inf", lambda t: t.replace("A 0\n", "A -inf\n"), "A -inf", "finite"),
    ("bone with no dof", lambda t: t.replace("B 90\n", "B 90\nC 1\n"), "C 1", "has no dof"),
    ("bone before a frame number", lambda t: t.replace(":DEGREES\n1\n", ":DEGREES\n"), "root 1 2 3 0 0 0",
     "frame number before"),
    ("frame numbers not increasing", lambda t: t.replace("\n2\n", "\n1\n"), "B 0", "above 1"),
    ("unknown keyword", lambda t: t.replace(":DEGREES", ":DEGREEZ"), ":DEGREEZ", "unknown AMC keyword"),
    ("negative frame number", lambda t: t.replace("\n2\n", "\n-2\n"), "-2", "not in the skeleton"),
]


@pytest.mark.parametrize("case,mutate,fragment,message", AMC_ERRORS, ids=[c[0] for c in AMC_ERRORS])
def test_amc_errors_name_file_line_and_expectation(case, mutate, fragment, message):
    sk = parse_asf(ASF)
    text = mutate(AMC)
    with pytest.raises(ParseError) as info:
        parse_amc(text, sk, source="bad.amc")
    error = info.value
    assert error.source == "bad.amc"
    assert message in error.message, str(error)
    if fragment is not None:
        lines = text.splitlines()
        if case == "frame numbers not increasing":
            expected = lines.index("1", lines.index("1") + 1) + 1
        elif fragment.isdigit():
            expected = len(lines) - lines[::-1].index(fragment)
        else:
            expected = _line_of(text, fragment)
        assert error.line == expected, str(error)
    assert "\n" not in str(error)


# ------------------------------------------------------- bad input found by fuzzing: clean errors


ASF_REFUSED = [
    # (case, mutate ASF text, fragment of the offending line, message fragment)
    ("5000-digit id", lambda t: t.replace("id 2", "id " + "9" * 5000), "id 99", "id INTEGER"),
    ("id in other digits", lambda t: t.replace("id 2", "id \u00b2"), "id \u00b2", "id INTEGER"),
    ("id beyond int64", lambda t: t.replace("id 2", "id " + "9" * 19), "id 99", "at most 18 digits"),
    ("denormal length unit", lambda t: t.replace("length 1.0", "length 1e-320"), "length 1e-320", "length unit"),
    ("zero length unit", lambda t: t.replace("length 1.0", "length 0"), "length 0", "length unit"),
    ("absurd length unit", lambda t: t.replace("length 1.0", "length 1e300"), "length 1e300", "length unit"),
    ("overflowing length", lambda t: t.replace("length 2\n", "length 1e309\n"), "length 1e309", "finite"),
    ("absurd bone length", lambda t: t.replace("length 2\n", "length 1e200\n"), "begin", "bone 'A': expected a length"),
    ("underscore number", lambda t: t.replace("length 2\n", "length 1_000\n"), "length 1_000", "expected a number"),
    ("Python's infinity", lambda t: t.replace("length 2\n", "length Infinity\n"), "length Infinity", "finite"),
    ("other digits", lambda t: t.replace("length 2\n", "length \uff12\n"), "length \uff12", "expected a number"),
    ("vertical tab joins lines", lambda t: t.replace("     name B\n", "     name B\x0b"), "name B", "one word"),
    ("form feed joins lines", lambda t: t.replace("     name C\n", "     name C\x0c"), "name C", "one word"),
    ("line over 1 MB", lambda t: t.replace("  mass 1.0", "  mass " + "1 " * 600_000), "mass 1 1", "line longer"),
]


@pytest.mark.parametrize("case,mutate,fragment,message", ASF_REFUSED, ids=[c[0] for c in ASF_REFUSED])
def test_asf_refuses_what_fuzzing_found(case, mutate, fragment, message):
    text = mutate(ASF)
    with pytest.raises(ParseError) as info:
        parse_asf(text, source="bad.asf")
    error = info.value
    assert message in error.message, str(error)
    lines = text.split("\n")                  # only LF ends a line: not the vertical tab or form feed
    assert error.line == next(n for n, line in enumerate(lines, 1) if fragment in line), str(error)
    assert "\n" not in str(error) and len(str(error)) < 300


def test_asf_lines_end_only_at_lf_crlf_and_cr():
    """A vertical tab, form feed, U+2028 or U+0085 inside a line is white space, not a line end: the
    line numbers after them stay those of an editor (str.splitlines would shift them)."""
    for separator in ("\x0b", "\x0c", "\u2028", "\x85", "\x1c"):
        text = ASF.replace("# a test skeleton", f"# a test{separator}skeleton").replace("name C", "name C C")
        with pytest.raises(ParseError) as info:
            parse_asf(text, source="bad.asf")
        assert info.value.line == _line_of(ASF, "name C"), (repr(separator), str(info.value))
    for eol in ("\r\n", "\r"):
        sk = parse_asf(ASF.replace("\n", eol))
        assert sk.names == ("root", "A", "B", "C")


def test_asf_white_space_inside_lines():
    """Tabs, vertical tabs and form feeds separate words; other Unicode white space does not."""
    sk = parse_asf(ASF.replace("     name C", "\t\x0bname\x0cC"))
    assert sk.names[-1] == "C"
    with pytest.raises(ParseError, match="unknown bone entry"):
        parse_asf(ASF.replace("     name C", "     name\u00a0C"))


def test_asf_rest_pose_is_finite_or_refused():
    """Bone lengths that are finite one by one but whose sums overflow are refused, not NaN joints."""
    many = ASF.replace("length 2\n", "length 9e11\n").replace("length 1\n", "length 9e11\n")
    sk = parse_asf(many, length_unit="asf")
    world, ends = bind_pose(sk)
    assert np.isfinite(world).all() and np.isfinite(ends).all()
    for unit in ("1e-7", "2e6", "-1", "nan"):
        with pytest.raises(ParseError):
            parse_asf(ASF.replace("length 1.0", f"length {unit}"))


AMC_REFUSED = [
    ("underscore number", lambda t: t.replace("B 90", "B 1_000"), "B 1_000", "expected a number"),
    ("underscore number, Python scanner", lambda t: "# \u00e9\n" + t.replace("B 90", "B 1_000"), "B 1_000",
     "expected a number"),
    ("other digits", lambda t: t.replace("B 90", "B \uff19\uff10"), "B \uff19", "expected a number"),
    ("hexadecimal", lambda t: t.replace("B 90", "B 0x10"), "B 0x10", "expected a number"),
    ("Python's infinity", lambda t: t.replace("B 90", "B infinity"), "B infinity", "finite"),
    ("overflowing number", lambda t: t.replace("B 90", "B 1e309"), "B 1e309", "finite"),
    ("degrees and radians", lambda t: t.replace(":DEGREES\n", ":DEGREES\n:RADIANS\n"), ":RADIANS", "one angle unit"),
    ("radians and degrees", lambda t: t.replace(":DEGREES\n", ":RADIANS\n:DEGREES\n"), "last::DEGREES",
     "one angle unit"),
    ("superscript frame number", lambda t: t.replace("\n2\n", "\n\u00b2\n"), "\u00b2", "not in the skeleton"),
    ("superscript first frame", lambda t: t.replace(":DEGREES\n1\n", ":DEGREES\n\u00b2\n"), "\u00b2",
     "frame number before"),
    ("5000-digit frame number", lambda t: t.replace("\n2\n", "\n" + "9" * 5000 + "\n"), "9999",
     "at most 18 digits"),
    ("absurd root translation", lambda t: t.replace("root 1 2 3 0 90 0", "root 1 2 3e300 0 90 0"), "3e300",
     "expected a root TZ below"),
    ("vertical tab joins lines", lambda t: t.replace("A 90\n", "A 90\x0b"), "A 90", "expects 1 values, got 3"),
    ("line over 1 MB", lambda t: t.replace("A 90", "A " + "9 " * 600_000), "A 9 9", "line longer"),
]


@pytest.mark.parametrize("case,mutate,fragment,message", AMC_REFUSED, ids=[c[0] for c in AMC_REFUSED])
def test_amc_refuses_what_fuzzing_found(case, mutate, fragment, message):
    sk = parse_asf(ASF)
    text = mutate(AMC)
    with pytest.raises(ParseError) as info:
        parse_amc(text, sk, source="bad.amc")
    error = info.value
    assert message in error.message, str(error)
    lines = text.split("\n")
    if fragment.startswith("last:"):
        expected = max(n for n, line in enumerate(lines, 1) if fragment[5:] in line)
    else:
        expected = next(n for n, line in enumerate(lines, 1) if fragment in line)
    assert error.line == expected, str(error)
    assert "\n" not in str(error) and len(str(error)) < 300


@pytest.mark.parametrize("token,value", [("90", 90.0), ("+.5", 0.5), ("5.", 5.0), ("-0", -0.0), ("1e1", 10.0),
                                         ("1E+01", 10.0), ("0.000001e7", 10.0), ("00090", 90.0)])
def test_amc_numbers_in_both_scanners(token, value):
    """The compiled scanner (ASCII files) and the Python one (here forced by a non-ASCII comment)
    accept the same plain decimal syntax and read the same values."""
    sk = parse_asf(ASF, length_unit="asf")
    fast = parse_amc(AMC.replace("B 90", f"B {token}"), sk)
    slow = parse_amc("# caf\u00e9\n" + AMC.replace("B 90", f"B {token}"), sk)
    assert np.degrees(fast.angles[0, 2, 0]) == pytest.approx(value)
    np.testing.assert_array_equal(fast.angles, slow.angles)


def test_a_huge_line_is_refused_without_building_tokens():
    """A 20 MB one-line file is refused by its length, before it is split into words (a 200 MB
    line used to take 4-5 GB)."""
    import tracemalloc

    text = ASF.replace("  mass 1.0", "  mass " + "1 " * 10_000_000)
    tracemalloc.start()
    try:
        with pytest.raises(ParseError, match="line longer than 1,000,000 characters"):
            parse_asf(text, source="huge.asf")
        with pytest.raises(ParseError, match="huge.amc:4: line longer"):
            parse_amc(AMC.replace("1\nroot", "1 " * 10_000_000 + "\nroot"), parse_asf(ASF), source="huge.amc")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 3 * len(text), f"peak {peak / 1e6:.0f} MB for a {len(text) / 1e6:.0f} MB text"


def test_a_byte_order_mark_at_the_start_of_a_file_is_not_content(tmp_path):
    """Windows editors start UTF-8 files with EF BB BF: ASF, AMC, BVH and OBJ files read the
    same with it as without."""
    from skinning.asfamc import load_amc, load_asf
    from skinning.bvh import load_bvh
    from skinning.exchange.obj import read_obj

    from conftest import SAMPLES

    def marked(name):
        path = tmp_path / name
        path.write_bytes(b"\xef\xbb\xbf" + (SAMPLES / name).read_bytes())
        return path

    asf = load_asf(SAMPLES / "sample.asf")
    asf_marked = load_asf(marked("sample.asf"))
    assert asf_marked.names == asf.names
    np.testing.assert_array_equal(asf_marked.directions, asf.directions)
    amc = load_amc(SAMPLES / "walk.amc", asf)
    amc_marked = load_amc(marked("walk.amc"), asf)
    np.testing.assert_array_equal(amc_marked.angles, amc.angles)
    np.testing.assert_array_equal(amc_marked.root_translation, amc.root_translation)
    obj, obj_marked = read_obj(SAMPLES / "body.obj"), read_obj(marked("body.obj"))
    np.testing.assert_array_equal(obj_marked.vertices, obj.vertices)
    np.testing.assert_array_equal(obj_marked.face_vertices, obj.face_vertices)
    assert obj_marked.obj_segments == obj.obj_segments
    bvh = tmp_path / "walk.bvh"
    from click.testing import CliRunner

    from cli.main import cli

    assert CliRunner().invoke(cli, ["-q", "parse", str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"),
                                    "--frames", "1:20", "export", "bvh", str(bvh)]).exit_code == 0
    marked_bvh = tmp_path / "marked.bvh"
    marked_bvh.write_bytes(b"\xef\xbb\xbf" + bvh.read_bytes())
    (sk, motion), (sk_marked, motion_marked) = load_bvh(bvh), load_bvh(marked_bvh)
    assert sk_marked.names == sk.names
    np.testing.assert_array_equal(motion_marked.angles, motion.angles)
    assert motion.angles.shape[0] == 19


def test_a_hash_inside_a_number_is_no_comment():
    """Microsoft's C library writes NaN and infinity as -1.#IND, 1.#INF, 1.#QNAN: cutting the line
    at their '#' read them as -1 and 1 without a word. A '#' after white space still starts a
    comment (the compiled and the Python scanner alike)."""
    sk = parse_asf(ASF)
    reference = parse_amc(AMC, sk)
    commented = "\n".join(line + ("   # note" if line and line[0].isalpha() else "") for line in AMC.splitlines())
    np.testing.assert_array_equal(parse_amc(commented + "\n", sk).angles, reference.angles)
    bone = next(line for line in AMC.splitlines() if line and line[0].isalpha() and line.split()[0] != "root")
    for value in ("-1.#IND", "1.#INF", "1.#QNAN0"):
        words = bone.split()
        with pytest.raises(ParseError, match=re.escape(f"got '{value}'")):
            parse_amc(AMC.replace(bone, " ".join([*words[:-1], value]), 1), sk)
        with pytest.raises(ParseError, match=re.escape(f"got '{value}'")):
            parse_amc(AMC.replace(bone, " ".join([words[0], value, *words[2:]]), 1), sk)
    with pytest.raises(ParseError, match=re.escape("expected a number for length, got '1.#INF'")):
        parse_asf(ASF.replace("length 1.0", "length 1.#INF", 1))


def test_a_frame_that_leaves_a_bone_out_says_why_it_is_refused():
    """Not the last frame: no "file truncated?", but what the reader needs."""
    sk = parse_asf(ASF)
    lines = AMC.splitlines()
    first_bone = next(k for k, line in enumerate(lines) if line and line[0].isalpha())
    with pytest.raises(ParseError, match="every frame lists every bone that has dofs"):
        parse_amc("\n".join(lines[:first_bone] + lines[first_bone + 1:]) + "\n", sk)


def test_axis_numbers_are_about_x_y_z_whatever_the_order():
    """``axis 90 0 0 ZYX``: 90 degrees about X (the numbers are X, Y, Z; the order is how they are
    applied), as the root's ``orientation`` is x y z. Worked on paper: C = Rx(90), so a dof rx of
    30 turns the bone about world X, R = C Rx(30) C^-1 = Rx(30), and the bone's end (0, 1, 0) goes
    to (0, cos 30, sin 30). Read by position (Z = 90) it turned the bone about its own length."""
    asf = (":version 1.10\n:name paper\n:units\n  mass 1.0\n  length 1.0\n  angle deg\n:root\n"
           "  order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n:bonedata\n"
           "  begin\n    id 1\n    name up\n"
           "    direction 0 1 0\n    length 1\n    axis 90 0 0 ZYX\n    dof rx\n  end\n"
           ":hierarchy\n  begin\n    root up\n  end\n")
    sk = parse_asf(asf, length_unit="asf")
    motion = parse_amc(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nup 30\n", sk)
    world, ends = motion_world(sk, motion)
    np.testing.assert_allclose(sk.axis_matrices[1], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(ends[0, 1], [0, math.cos(math.radians(30)), math.sin(math.radians(30))], atol=1e-12)
    from skinning.asfamc import format_asf  # written back as it was read

    assert "axis 90.0 0.0 0.0 ZYX" in format_asf(sk)
