"""BVH in (the whole grammar, units, rest pose, joint roles) and out (export bvh), checked against
a plain per-frame reader (tests/reference_bvh.py), a BVH worked out on paper, the shared CMU BVH
release and its subject's ASF, and AMC round trips."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
import reference_bvh
from click.testing import CliRunner

from cli.main import cli
from skinning.asfamc import load_amc, load_asf
from skinning.bvh import UNITS, fps_of, load_bvh, parse_bvh
from skinning.errors import MocapskinError, ParseError
from skinning.kinematics import bind_pose, bone_ends, motion_world
from skinning.roles import find_roles

from conftest import CMU_CLIPS, MESHES, ROOT, SAMPLES, SHARED, cmu_path, needs_gl

BVH = SHARED / "data" / "bvh"
ASF_UNIT = 0.0254 / 0.45


def bvh_path(name):
    path = BVH / name
    if not path.exists():
        pytest.skip(f"{path} not available (../shared is absent)")
    return path


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


# A BVH worked out on paper: the root turned 90 deg about Y, a chest with channels in X Z Y order
# (90, 90, 0), a joint with a position channel (Xposition 2 replaces its OFFSET x of 1).
PAPER = """HIERARCHY
ROOT Hips
{
  OFFSET 0 1 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Chest
  {
    OFFSET 0 1 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT Slider
    {
      OFFSET 1 0 0
      CHANNELS 4 Xposition Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 1 0 0 0 0 0 0 0 1 0 0 0
10 2 3 90 0 0 90 90 0 2 0 0 0
"""


def test_a_bvh_worked_out_on_paper():
    sk, motion = parse_bvh(PAPER, units="m")
    world, ends = motion_world(sk, motion)
    assert sk.names == ("Hips", "Chest", "Slider") and motion.fps == 25.0
    # frame 1: the rest pose (the Xposition equals the OFFSET)
    np.testing.assert_allclose(world[0, :, :3, 3], [[0, 1, 0], [0, 2, 0], [1, 2, 0]], atol=1e-12)
    np.testing.assert_allclose(ends[0, 2], [1, 2, 1], atol=1e-12)
    # frame 2: root at (10, 2, 3) turned Ry(90); the chest 1 up; the slider at chest +
    # Ry(90) Rx(90) Rz(90) (2, 0, 0) = (2, 0, 0); its end site (0, 0, 1) turns to (0, -1, 0).
    np.testing.assert_allclose(world[1, :, :3, 3], [[10, 2, 3], [10, 3, 3], [12, 3, 3]], atol=1e-12)
    np.testing.assert_allclose(ends[1, 2], [12, 2, 3], atol=1e-12)


def test_line_endings_tabs_and_number_syntax_do_not_matter():
    odd = PAPER.replace("0 1 0 0 0 0 0 0 0 1 0 0 0", "+0 1. .0 -0 0e0 0 0.0 0 0 1E0 0 0 0")
    mixed = "".join(line + ("\r\n" if k % 3 == 0 else "\r" if k % 3 == 1 else "\n")
                    for k, line in enumerate(odd.replace("  ", "\t").split("\n")))
    a, b = parse_bvh(PAPER, units="m"), parse_bvh(mixed, units="m")
    np.testing.assert_array_equal(motion_world(*a)[0], motion_world(*b)[0])


@pytest.mark.parametrize("name", ["131_01.bvh", "131_02.bvh", "scaled_131_01.bvh"])
def test_shared_files_equal_the_plain_reader(name):
    path = bvh_path(name)
    sk, motion = load_bvh(path)
    joints, frame_time, frames = reference_bvh.read(path)
    assert [j["name"] for j in joints] == list(sk.names) and motion.n_frames == len(frames)
    assert motion.frame_time == frame_time and motion.fps == 120.0
    world, ends = motion_world(sk, motion)
    for f in range(0, len(frames), 97):
        expected, sites = reference_bvh.positions(joints, frames[f])
        np.testing.assert_allclose(world[f, :, :3, 3], expected * sk.length_scale, atol=1e-9)
        leaves = [j for j in range(sk.n_joints) if j not in sk.parents]
        np.testing.assert_allclose(ends[f, leaves], sites * sk.length_scale, atol=1e-9)


def test_bone_lengths_equal_the_subjects_asf():
    """The CMU BVH release keeps 131.asf's lengths (in ASF units), except two bones it drops: the
    thorax (Chest2's children start where it starts) and the wrist (lhand starts at LeftWrist)."""
    sk, _ = load_bvh(bvh_path("131_01.bvh"), units="asf")
    asf = load_asf(cmu_path("131.asf"), length_unit="asf")
    assert sk.unit_note == "asf" and sk.length_scale == ASF_UNIT
    compared = 0
    for role, joints in asf.roles.items():
        for a, b in zip(joints, sk.roles[role]):
            length = sk.lengths[b] / ASF_UNIT
            if sk.names[b] in ("Chest2", "LeftWrist", "RightWrist"):
                assert length == 0
                continue
            assert length == pytest.approx(asf.lengths[a], abs=2e-5), (role, sk.names[b])
            compared += 1
    assert compared == 28                      # 31 joints, three dropped


def test_the_metre_file_is_the_asf_unit_file_scaled():
    sk, motion = load_bvh(bvh_path("131_01.bvh"))
    metres, scaled = load_bvh(bvh_path("scaled_131_01.bvh"))
    assert sk.unit_note.startswith("asf (guessed") and metres.unit_note.startswith("m (guessed")
    a, b = motion_world(sk, motion)[0], motion_world(metres, scaled)[0]
    assert scaled.n_frames == motion.n_frames + 1              # its last frame repeated once (SOURCES.md)
    np.testing.assert_allclose(b[:994, :, :3, 3], a[:, :, :3, 3], atol=2e-5)


def test_units_given_guessed_and_refused():
    text = bvh_path("131_01.bvh").read_text()
    assert parse_bvh(text, units="cm")[0].length_scale == 0.01
    assert parse_bvh(text, units="0.5")[0].length_scale == 0.5
    tiny = PAPER.replace("OFFSET 0 1 0", "OFFSET 0 0.001 0")
    with pytest.raises(MocapskinError, match="--units"):
        parse_bvh(tiny)
    with pytest.raises(MocapskinError, match="--units"):
        parse_bvh(PAPER, units="furlong")
    height = {name: parse_bvh(PAPER.replace("OFFSET 0 1 0", f"OFFSET 0 {1.7 / k} 0"))[0] for name, k in UNITS.items()}
    for name, sk in height.items():
        assert sk.unit_note.startswith(f"{name} (guessed"), (name, sk.unit_note)


def _humanoid_cm(folded: bool | str) -> str:
    """A 1.7 m figure in centimetres, standing, or folded: each bone's OFFSET along +X or -X by
    its depth, the same lengths; or ``"x"``: every bone along +X but the hips, apart along Z (as
    LaFAN1's bones lie along their joints' own X axes)."""
    spine = [("Spine", (0, 15, 0)), ("Spine1", (0, 15, 0)), ("Spine2", (0, 15, 0))]
    limbs = {"Spine2": [("Neck", (0, 10, 0)), ("Head", (0, 10, 0), (0, 15, 0))]}
    for side, x in (("Left", 1), ("Right", -1)):
        limbs.setdefault("Hips", []).append(
            [(f"{side}UpLeg", (9 * x, -6, 0)), (f"{side}Leg", (0, -44, 0)), (f"{side}Foot", (0, -42, 0)),
             (f"{side}Toe", (0, -4, 12), (0, 0, 6))])
        limbs["Spine2"].append([(f"{side}Shoulder", (12 * x, 5, 0)), (f"{side}Arm", (15 * x, 0, 0)),
                                (f"{side}ForeArm", (27 * x, 0, 0)), (f"{side}Hand", (25 * x, 0, 0), (18 * x, 0, 0))])
    limbs["Spine2"] = [limbs["Spine2"][:2]] + limbs["Spine2"][2:]
    lines, count = [], [0]

    def offset(vector, depth, name=""):
        if not folded:
            return vector
        if folded == "x":
            side = 1.0 if name.startswith("Left") else -1.0
            length = float(np.linalg.norm(vector))
            return (0.0, 0.0, side * length) if name.endswith("UpLeg") else (length, 0.0, 0.0)
        return ((-1) ** depth * float(np.linalg.norm(vector)), 0.0, 0.0)

    def joint(chain, depth, indent):
        name, vector, *end = chain[0]
        pad = "  " * indent
        placed = " ".join(map(str, offset(vector, depth, name)))
        lines.extend([f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET {placed}",
                      f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation"])
        count[0] += 3
        for branch in limbs.get(name, []):
            joint(branch, depth + 1, indent + 1)
        if len(chain) > 1:
            joint(chain[1:], depth + 1, indent + 1)
        elif end:
            tip = " ".join(map(str, offset(end[0], depth + 1)))
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {tip}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    lines += ["HIERARCHY", "ROOT Hips", "{", "  OFFSET 0 95 0", "  CHANNELS 6 Xposition Yposition Zposition "
              "Zrotation Xrotation Yrotation"]
    count[0] += 6
    for branch in limbs["Hips"]:
        joint(branch, 1, 1)
    joint(spine, 1, 1)
    lines.append("}")
    return "\n".join(lines) + f"\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n{' '.join(['0'] * count[0])}\n"


def test_a_rest_pose_that_does_not_stand_still_reads_centimetres():
    """LaFAN1-style rest poses (bones along their joints' own axes) fold the figure into a heap
    about a third of its height: the unit guess took its centimetres for inches. The longest chain
    of bones (toe tip to fingertip) gives the height instead where the rest pose is that folded."""
    standing, _ = parse_bvh(_humanoid_cm(folded=False))
    folded, _ = parse_bvh(_humanoid_cm(folded=True))
    assert standing.unit_note == "cm (guessed: 1.94 m tall)", standing.unit_note      # (its arm span)
    assert folded.length_scale == 0.01, folded.unit_note
    assert "longest chain of bones: the rest pose does not stand" in folded.unit_note
    # bind says so too (it bound such a rest pose to a standing mesh without a word)
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    mesh = load_mesh(SAMPLES / "body.obj")
    for rest in (folded, parse_bvh(_humanoid_cm(folded="x"), units="cm")[0]):
        said = [w for w in bind(rest, mesh).warnings if "rest pose (all angles zero) does not stand" in w]
        assert len(said) == 1 and "deg off its legs' line" in said[0], bind(rest, mesh).warnings
    assert not [w for w in bind(standing, mesh).warnings if "does not stand" in w]


def test_a_leaf_joint_without_end_site_gets_a_nub_in_line_with_it():
    """Head, hands and toes written as joints with neither child nor End Site were points: no
    skin of their own, and the figure a head short (the mesh bound 13 % too large). Each gets a
    segment along its own offset, half as long."""
    from skinning.align import estimate_alignment
    from skinning.bvh import NUB
    from skinning.exchange.meshes import load_mesh

    whole = _humanoid_cm(folded=False)
    bare = re.sub(r"\n *End Site\n *\{\n *OFFSET [^\n]*\n *\}", "", whole)
    assert "End Site" not in bare
    sk, _ = parse_bvh(bare, units="cm")
    offsets = {"Head": (0, 10, 0), "LeftHand": (25, 0, 0), "RightToe": (0, -4, 12)}
    for name, offset in offsets.items():
        j = sk.index(name)
        np.testing.assert_allclose(sk.directions[j] * sk.lengths[j], NUB * 0.01 * np.array(offset), atol=1e-12)
    mesh = load_mesh(SAMPLES / "body.obj")
    full = estimate_alignment(parse_bvh(whole, units="cm")[0], mesh.vertices).scale
    assert abs(estimate_alignment(sk, mesh.vertices).scale / full - 1) < 0.08


def test_a_prop_of_its_own_root_does_not_size_the_figure():
    """A BVH of two ROOTs, a figure and a prop (a point joint 'world' above them): the prop's
    joints counted in the skeleton's height (scale 0.84x of the figure's alone) and in its centre."""
    from skinning.align import estimate_alignment
    from skinning.exchange.meshes import load_mesh

    figure = _humanoid_cm(folded=False)
    hierarchy, motion = figure.split("MOTION\n")
    prop = "ROOT Prop\n{\n  OFFSET 50 100 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation " \
           "Yrotation\n  JOINT Stick\n  {\n    OFFSET 0 60 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n" \
           "    End Site\n    {\n      OFFSET 0 40 0\n    }\n  }\n}\n"
    count, time, values = motion.strip().split("\n")
    both = f"{hierarchy}{prop}MOTION\n{count}\n{time}\n{values} 50 100 0 0 0 0 0 0 0\n"
    mesh = load_mesh(SAMPLES / "body.obj")
    alone = estimate_alignment(parse_bvh(figure, units="cm")[0], mesh.vertices)
    two = parse_bvh(both, units="cm")[0]
    assert two.names[0] == "world" and "Stick" in two.names
    with_prop = estimate_alignment(two, mesh.vertices)
    assert with_prop.scale == pytest.approx(alone.scale, rel=1e-9)
    np.testing.assert_allclose(with_prop.offset, alone.offset, atol=1e-9)


def _turned_bvh(text: str, turn: np.ndarray) -> str:
    """``text`` (a BVH whose motion has zero rotations) with every OFFSET and root position turned
    by ``turn``: the same figure and motion written in other axes (Z up, facing -Z ...)."""
    def offset(match):
        vector = turn @ np.array([float(v) for v in match.group(2).split()])
        return match.group(1) + " ".join(f"{v:.10g}" for v in vector)

    hierarchy, motion = text.split("MOTION\n")
    hierarchy = re.sub(r"(OFFSET )([-0-9. e]+)", offset, hierarchy)
    head, time, *rows = motion.strip().split("\n")
    moved = []
    for row in rows:
        values = row.split()
        values[:3] = [f"{v:.10g}" for v in turn @ np.array([float(v) for v in values[:3]])]
        moved.append(" ".join(values))
    return hierarchy + "MOTION\n" + "\n".join([head, time, *moved]) + "\n"


@pytest.mark.parametrize("label,turn", [
    ("Z up", np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])),           # +90 deg about X: Y -> Z
    ("Z up, no head", np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])),  # up then between the shoulders
    ("facing -Z", np.diag([-1.0, 1, -1])),                                # 180 deg about Y
    ("facing +X", np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])),        # 90 deg about Y
])
def test_a_skeleton_in_other_axes_binds_and_skins_as_the_canonical_one(label, turn):
    """A BVH written Z-up, or with its figure facing -Z or +X, bound with "legs 180 deg from
    vertical" or crossed legs, without a word. Its rest pose's roles say which way is up and left:
    the bind pose, the skinned frames (in the mesh's space) and the alignment equal those of the
    same figure and motion written in the canonical axes (Y up, facing +Z)."""
    from skinning.bind import bind
    from skinning.deform import skin, skinning_transforms
    from skinning.exchange.meshes import load_mesh

    standing = _humanoid_cm(folded=False)
    standing = standing.rstrip("\n").replace("Frames: 1", "Frames: 2") + "\n"
    rows = standing.strip().split("\n")
    lifted = rows[-1].split()
    lifted[1] = "95"
    standing = "\n".join(rows + [" ".join(lifted)]) + "\n"
    mesh = load_mesh(SAMPLES / "body.obj")
    results = []
    turned = _turned_bvh(standing, turn)
    if "no head" in label:
        turned = turned.replace("JOINT Neck", "JOINT Nk").replace("JOINT Head", "JOINT Hd")
        standing = standing.replace("JOINT Neck", "JOINT Nk").replace("JOINT Head", "JOINT Hd")
    for text in (standing, turned):
        sk, motion = parse_bvh(text, units="cm")
        assert ("head" in sk.roles) == ("no head" not in label)
        b = bind(sk, mesh)
        world = b.mesh_from_skeleton @ motion_world(b.rig(sk), motion)[0]
        points, _ = skin("lbs", mesh.vertices, b.weights.joints, b.weights.weights,
                         skinning_transforms(world, b.bind_world))
        results.append((b, points))
    (ref, ref_points), (other, points) = results
    np.testing.assert_allclose(other.bind_world[:, :3, 3], ref.bind_world[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(points, ref_points, atol=1e-6)
    np.testing.assert_allclose(other.weights.weights, ref.weights.weights, atol=1e-9)


def test_a_skeleton_turned_by_other_than_a_quarter_or_named_mirror_wise_is_said_to_be(tmp_path):
    """A rest pose turned 30 deg about its up axis, or tilted 20 deg, was bound unturned without a
    word (the hinges 30 deg off the mesh's); one whose Left and Right names are swapped against its
    shape bound walking backwards. bind and info say so; the standing figure is quiet."""
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    mesh = load_mesh(SAMPLES / "body.obj")
    standing = _humanoid_cm(folded=False)
    a = np.radians(30.0)
    yaw = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    b = np.radians(20.0)
    tilt = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    swapped = standing.replace("Left", "@").replace("Right", "Left").replace("@", "Right")
    cases = {"yaw": (_turned_bvh(standing, yaw), "stands 30 deg off its axes"),
             "tilt": (_turned_bvh(standing, tilt), "deg off its axes (turned or tilted"),
             "mirrored": (swapped, "named mirror-wise"), "standing": (standing, None)}
    for name, (text, said) in cases.items():
        sk = parse_bvh(text, units="cm")[0]
        heard = [w for w in bind(sk, mesh).warnings if "off its axes" in w or "mirror-wise" in w]
        assert (len(heard) == 1 and said in heard[0]) if said else not heard, (name, heard)
        (tmp_path / f"{name}.bvh").write_text(text)
        shown = run("info", tmp_path / f"{name}.bvh", "--units", "cm").output
        assert ("  rest    its " in shown and said in shown) if said else "  rest  " not in shown, (name, shown)


def test_a_motion_whose_feet_are_off_its_floor_is_said_to_be(tmp_path):
    """bind stands the motion's floor (height 0) on the mesh's; a motion with its root height
    taken out (feet 0.95 m below 0) or captured on a stage put every frame that far off the mesh's
    floor without a word. parse and batch warn; info shows the floor; a capture standing on 0 is
    quiet."""
    from skinning.extremes import floor_height

    standing = _humanoid_cm(folded=False)
    head, values = standing.rsplit("\n", 2)[0], standing.rsplit("\n", 2)[1].split()
    on_floor = values.copy()
    on_floor[1] = "96"                               # the root 96 cm up: the toes at 0
    texts = {"sunk.bvh": (standing, "0.96 m below its floor"),
             "floor.bvh": (head + "\n" + " ".join(on_floor) + "\n", None)}
    for name, (text, said) in texts.items():
        (tmp_path / name).write_text(text)
        sk, motion = parse_bvh(text, units="cm")
        assert floor_height(sk, motion) == pytest.approx(-0.96 if said else 0.0, abs=0.02)
        result = run("parse", tmp_path / name, "--units", "cm", "export", "npz", tmp_path / f"{name}.npz")
        assert result.exit_code == 0, result.output
        warned = [line for line in result.output.splitlines() if "its floor (height 0 along +Y)" in line]
        assert (len(warned) == 1 and said in warned[0]) if said else not warned, result.output
        shown = run("info", tmp_path / name, "--units", "cm").output
        assert "  floor   the lowest joint " in shown
    result = run("batch", tmp_path / "sunk.bvh", tmp_path / "floor.bvh", "--units", "cm", "--workers", "1",
                 "export", "npz", tmp_path / "b_{stem}.npz")
    assert result.exit_code == 0 and result.output.count("0.96 m below its floor") == 1, result.output


def test_info_says_which_way_a_skeleton_stands(tmp_path):
    """info measured the height along Y whatever the skeleton's axes ("1.76 m tall" beside
    "height 0.180 m ... along Y" for a Z-up file) and said nothing of a rest pose that does not
    stand."""
    standing = _humanoid_cm(folded=False)
    cases = {"zup.bvh": (_turned_bvh(standing, np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])),
                         "axes    up +Z, facing -Y (bind turns it to Y up, facing +Z)", "along Z"),
             "folded.bvh": (_humanoid_cm(folded=True), "rest    its rest pose (all angles zero) does not stand",
                            "along Y"),
             "standing.bvh": (standing, None, "along Y")}
    for name, (text, line, axis) in cases.items():
        (tmp_path / name).write_text(text)
        result = run("info", tmp_path / name)
        assert result.exit_code == 0, result.output
        said = [marker for marker in ("  axes  ", "  rest  ") if marker in result.output]
        assert (line in result.output) if line else not said
        assert f"in the rest pose (joint extent {axis})" in result.output, result.output
    assert "  height  1.760 m" in run("info", tmp_path / "zup.bvh").output


def test_frame_time_rounds_to_a_usual_rate_and_keeps_the_exact_value():
    assert fps_of(0.0083333) == 120.0 and fps_of(1 / 30.0) == 30.0 and fps_of(0.0333667) == pytest.approx(29.97, 1e-3)
    assert fps_of(0.0123) == pytest.approx(81.30081, 1e-5)
    _, motion = parse_bvh(PAPER.replace("Frame Time: 0.04", "Frame Time: 0.0083333"), units="m")
    assert motion.fps == 120.0 and motion.frame_time == 0.0083333


def test_several_roots_hang_from_one_world_joint():
    two = PAPER.replace("MOTION", "ROOT Prop\n{\n OFFSET 5 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                                  " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION")
    two = two.replace("0 1 0 0 0 0 0 0 0 1 0 0 0", "0 1 0 0 0 0 0 0 0 1 0 0 0 5 0 0")
    two = two.replace("10 2 3 90 0 0 90 90 0 2 0 0 0", "10 2 3 90 0 0 90 90 0 2 0 0 0 7 8 9")
    sk, motion = parse_bvh(two, units="m")
    assert sk.names[0] == "world" and sk.parents.tolist() == [-1, 0, 1, 2, 0]
    world = motion_world(sk, motion)[0]
    np.testing.assert_allclose(world[1, 1:, :3, 3], [[10, 2, 3], [10, 3, 3], [12, 3, 3], [7, 8, 9]], atol=1e-12)
    np.testing.assert_allclose(world[0, 4, :3, 3], [5, 0, 0], atol=1e-12)


def test_the_world_joint_takes_a_name_no_root_has():
    """Roots named world and world_: the added joint is world__ (names stay unique, so an
    export bvh of it reads back)."""
    two = PAPER.replace("ROOT Hips", "ROOT world").replace(
        "MOTION", "ROOT world_\n{\n OFFSET 5 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                  " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION")
    two = two.replace("0 1 0 0 0 0 0 0 0 1 0 0 0", "0 1 0 0 0 0 0 0 0 1 0 0 0 5 0 0")
    two = two.replace("10 2 3 90 0 0 90 90 0 2 0 0 0", "10 2 3 90 0 0 90 90 0 2 0 0 0 7 8 9")
    sk, _ = parse_bvh(two, units="m")
    assert sk.names[0] == "world__" and len(set(sk.names)) == len(sk.names)


def _broken(old, new, count=1):
    assert old in PAPER
    return PAPER.replace(old, new, count)


@pytest.mark.parametrize("text,line,message", [
    ("", None, "empty file"),
    (PAPER.split("MOTION")[0], 20, "expected a MOTION section"),
    (_broken("10 2 3 90 0 0 90 90 0 2 0 0 0", "10 2 3 90 0 0 90 90 0 2 0 0"), 25, "expected 13 values"),
    (_broken("Frames: 2", "Frames: 3"), 25, "expected 3 motion lines"),
    (_broken("Frames: 2", "Frames: 1"), 25, "expected 1 motion lines"),
    (_broken("      }\n    }\n  }\n}", "      }\n    }\n  }"), 20, "unbalanced braces"),
    (_broken("}\nMOTION", "}\n}\nMOTION"), 21, "'}' closes nothing"),
    (_broken("Xrotation Zrotation Yrotation", "Xrotation Zrotation Wrotation"), 9, "unknown channel 'Wrotation'"),
    (_broken("JOINT Slider", "JOINT Chest"), 10, "joint name 'Chest' repeated"),
    (_broken("10 2 3 90", "10 2 x 90"), 25, "expected a finite number on a motion line, got 'x'"),
    (_broken("10 2 3 90", "10 2 nan 90"), 25, "got 'nan'"),
    (_broken("10 2 3 90", "10 2 inf 90"), 25, "got 'inf'"),
    (_broken("10 2 3 90", "10 2 \uff13 90"), 25, "got '\uff13'"),          # a full-width digit (review)
    (_broken("10 2 3 90", "10 2 1_0 90"), 25, "got '1_0'"),
    (_broken("10 2 3 90", "10 2\u00a03 90"), 25, "expected 13 values on a motion line, got 12"),
    (_broken("Frames: 2", "Frames: 100000000"), 25, "expected 100000000 motion lines"),  # counted, not allocated
    (_broken("OFFSET 1 0 0", "OFFSET 1 zero 0"), 12, "expected a number for the OFFSET"),
    (_broken("Frame Time: 0.04", "Frame Time: 0"), 23, "positive Frame Time"),
    (_broken("Frame Time: 0.04", "Frame Time: 1e-300"), 23, "expected a Frame Time of 1e-05 to 1000 seconds"),
    (_broken("Frame Time: 0.04", "Frame Time: 5000"), 23, "expected a Frame Time of 1e-05 to 1000 seconds"),
    (_broken("HIERARCHY", "HIERARCHIE"), 1, "expected HIERARCHY"),
    (_broken("Frames: 2", "Frames: \u00b2"), 22, "expected a whole number of frames, got '\u00b2'"),  # isdigit()
    (_broken("Frames: 2", "Frames: \uff12"), 22, "expected a whole number of frames"),         # but int() fails
    (_broken("CHANNELS 3 Xrotation", "CHANNELS \u00b3 Xrotation"), 9, "expected a channel count 0-6"),
])
def test_bad_input_is_one_line_naming_the_line(text, line, message):
    with pytest.raises(ParseError) as caught:
        parse_bvh(text, source="bad.bvh", units="m")
    assert caught.value.line == line and message in str(caught.value), str(caught.value)
    assert "\n" not in str(caught.value)


def _many_frames(n, bad=None):
    """PAPER with n motion lines (line 24 + k holds frame k); ``bad``: {frame: line text}."""
    head = PAPER.split("Frames: 2")[0]
    rows = [" ".join(str(v) for v in (k, 1, 0, k % 90, 0, 0, 0, 0, 0, 1, 0, 0, 0)) for k in range(n)]
    for k, text in (bad or {}).items():
        rows[k] = text
    return head + f"Frames: {n}\nFrame Time: 0.04\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize("bad,line,message", [
    (None, None, None),
    ({8: "1 2 3"}, 32, "expected 13 values on a motion line, got 3"),
    ({2: "0 1 0 x 0 0 0 0 0 1 0 0 0", 9: "1 2"}, 33, "expected 13 values"),       # a count first, wherever
    ({2: "0 1 0 x 0 0 0 0 0 1 0 0 0", 7: "0 1 0 nan 0 0 0 0 0 1 0 0 0"}, 26, "got 'x'"),  # the first bad value
    ({9: "0 1 0 0 0 0 0 0 0 1 0 0 0 \n0 1 0 x 0 0 0 0 0 1 0 0 0"}, 34, "expected 10 motion lines"),
])
def test_motion_lines_read_in_blocks_report_the_first_problem_as_one_block_would(monkeypatch, bad, line, message):
    import skinning.bvh as bvh

    text = _many_frames(10, bad)
    results = []
    for block in (3, 10 ** 6):                         # blocks of 3 lines, and one block for all
        monkeypatch.setattr(bvh, "BLOCK_LINES", block)
        try:
            results.append(parse_bvh(text, source="b.bvh", units="m")[1])
        except ParseError as error:
            results.append(error)
    if message is None:
        small, whole = results
        np.testing.assert_array_equal(small.angles, whole.angles)
        np.testing.assert_array_equal(small.root_translation, whole.root_translation)
        assert small.n_frames == 10 and small.root_translation[7, 0] == 7.0
    else:
        for error in results:
            assert isinstance(error, ParseError) and error.line == line and message in str(error), str(error)


def test_bad_input_through_the_command_line(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text(_broken("10 2 3 90", "10 2 x 90"))
    result = run("info", bad)
    assert result.exit_code == 1 and result.output.strip() == (
        f"Error: {bad}:25: expected a finite number on a motion line, got 'x'")


# ------------------------------------------------------------------------------------ roles


def test_roles_of_the_naming_families():
    sk, _ = load_bvh(bvh_path("131_01.bvh"))
    names = {r: [sk.names[j] for j in js] for r, js in sk.roles.items()}
    assert names["left_upper_arm"] == ["LeftShoulder"] and names["left_clavicle"] == ["LeftCollar"]
    assert names["left_thigh"] == ["LeftHip"] and names["right_shin"] == ["RightKnee"]
    assert names["spine"] == ["lowerback", "Chest", "Chest2"] and names["head"] == ["Head"]
    # the same skeleton with Mixamo's names: LeftShoulder is then the clavicle, LeftArm the upper arm
    mixamo = {"Hips": "Hips", "LeftHip": "LeftUpLeg", "LeftKnee": "LeftLeg", "LeftAnkle": "LeftFoot",
              "LeftToe": "LeftToeBase", "RightHip": "RightUpLeg", "RightKnee": "RightLeg", "RightAnkle": "RightFoot",
              "RightToe": "RightToeBase", "LeftCollar": "LeftShoulder", "LeftShoulder": "LeftArm",
              "LeftElbow": "LeftForeArm", "lhand": "LeftHand", "RightCollar": "RightShoulder",
              "RightShoulder": "RightArm", "RightElbow": "RightForeArm", "rhand": "RightHand", "Chest": "Spine1"}
    renamed = tuple("mixamorig:" + mixamo.get(n, n) for n in sk.names)
    rest = _rest(sk)
    roles = find_roles(renamed, sk.parents, rest)
    by_name = {r: [renamed[j] for j in js] for r, js in roles.items()}
    assert by_name["left_clavicle"] == ["mixamorig:LeftShoulder"] and by_name["left_upper_arm"] == ["mixamorig:LeftArm"]
    assert by_name["left_forearm"] == ["mixamorig:LeftForeArm"] and by_name["right_thigh"] == ["mixamorig:RightUpLeg"]
    # game-rig names
    game = ("pelvis", "thigh_l", "calf_l", "foot_l", "ball_l", "upperarm_r", "lowerarm_r", "hand_r", "clavicle_r")
    roles = find_roles(game, np.array([-1, 0, 1, 2, 3, 0, 5, 6, 0]), np.zeros((9, 2, 3)))
    assert roles["left_shin"] == (2,) and roles["right_forearm"] == (6,) and roles["left_toes"] == (4,)


def test_xsens_names_and_an_arm_that_ends_at_its_wrist():
    """Xsens MVN's segment names (Pelvis, L5 ... T8, LeftUpperLeg, LeftForeArm, LeftHand) had no
    family; an arm that ends at LeftWrist (an End Site below it, no hand joint) had its wrist taken
    for a twist bone and no hand, so bind fell back to the ASF's arm lengths."""
    names = ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head", "LeftShoulder", "LeftUpperArm", "LeftForeArm",
             "LeftHand", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand", "LeftUpperLeg",
             "LeftLowerLeg", "LeftFoot", "LeftToe", "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe")
    parents = np.array([-1, 0, 1, 2, 3, 4, 5, 4, 7, 8, 9, 4, 11, 12, 13, 0, 15, 16, 17, 0, 19, 20, 21])
    roles = find_roles(names, parents, np.zeros((len(names), 2, 3)))
    assert roles["spine"] == (1, 2, 3, 4) and roles["left_upper_arm"] == (8,) and roles["right_hand"] == (14,)
    assert roles["left_thigh"] == (15,) and roles["right_shin"] == (20,) and roles["left_toes"] == (18,)
    # CMU-BVH-style names whose arms end at the wrist: the wrist is the hand
    names = ("Hips", "Chest", "Chest2", "Chest3", "Neck", "Head", "LeftCollar", "LeftShoulder", "LeftElbow",
             "LeftWrist", "RightCollar", "RightShoulder", "RightElbow", "RightWrist", "LeftHip", "LeftKnee",
             "LeftAnkle", "RightHip", "RightKnee", "RightAnkle")
    parents = np.array([-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 0, 17, 18])
    roles = find_roles(names, parents, np.zeros((len(names), 2, 3)))
    assert roles["left_hand"] == (9,) and roles["right_hand"] == (13,) and "left_forearm_twist" not in roles
    assert roles["spine"] == (1, 2, 3)
    # a wrist with a hand below it stays the twist bone
    with_hand = names + ("LHand",)
    roles = find_roles(with_hand, np.append(parents, 9), np.zeros((len(with_hand), 2, 3)))
    assert roles["left_forearm_twist"] == (9,) and roles["left_hand"] == (20,) and roles["right_hand"] == (13,)


def _rest(sk):
    world, ends = bind_pose(sk)
    return np.stack([world[:, :3, 3], ends], axis=1)


@pytest.mark.parametrize("name", ["131.asf", "131_01.bvh"])
def test_roles_by_structure_alone(name):
    """With meaningless names (j0, j1 ...) the shape finds the limbs the names found."""
    sk = load_asf(cmu_path(name)) if name.endswith(".asf") else load_bvh(bvh_path(name))[0]
    plain = tuple(f"j{k}" for k in range(sk.n_joints))
    found = find_roles(plain, sk.parents, _rest(sk))
    for role in ("left_thigh", "left_shin", "left_foot", "right_thigh", "right_shin", "left_upper_arm",
                 "left_forearm", "right_upper_arm", "right_forearm", "left_clavicle"):
        assert found.get(role) == sk.roles[role], role


def test_joint_map_file_and_bind_error_without_roles(tmp_path):
    plain = PAPER  # a three-joint stick: no legs, no arms
    path = tmp_path / "stick.bvh"
    path.write_text(plain)
    mesh = SAMPLES / "body.obj"
    result = run("parse", path, "--units", "m", "bind", mesh)
    errors = [line for line in result.output.splitlines() if line.startswith("Error")]
    assert result.exit_code == 1 and len(errors) == 1 and "--joint-map" in errors[0]
    joint_map = tmp_path / "map.toml"
    joint_map.write_text('Slider = "left_forearm"\n')
    result = run("info", path, "--units", "m", "--joint-map", joint_map)
    assert result.exit_code == 0 and "Slider" in result.output and "[left_forearm]" in result.output
    (tmp_path / "bad.json").write_text('{"Slider": "elbow"}')
    result = run("info", path, "--units", "m", "--joint-map", tmp_path / "bad.json")
    assert result.exit_code == 1 and "unknown role 'elbow'" in result.output


def test_info_lists_every_channel_in_file_order(tmp_path):
    """Position channels on a joint other than the root are listed (LAFAN1 and Bandai-Namco put
    six on every joint), and counted: PAPER's 6 + 3 + 4 channels."""
    path = tmp_path / "paper.bvh"
    path.write_text(PAPER)
    result = run("info", path, "--units", "m")
    assert result.exit_code == 0, result.output
    rows = {line.split()[0]: line.split()[2:] for line in result.output.splitlines() if line.startswith("    ")}
    assert rows["Hips"] == ["tx", "ty", "tz", "ry", "rx", "rz", "[pelvis]"]
    assert rows["Chest"] == ["rx", "rz", "ry", "[spine]"] and rows["Slider"] == ["tx", "rz", "ry", "rx"]
    assert "(13 dof, root channels TX TY TZ RY RX RZ)" in result.output


def test_a_rig_without_motion_is_described_by_info_and_refused_by_parse(tmp_path):
    """``Frames: 0`` (a rig exported without motion): info shows its skeleton, as it does for an ASF
    alone, and says it has no frames; parse, which has nothing to play, refuses it in one line
    naming the line (info refused it too)."""
    path = tmp_path / "rig.bvh"
    path.write_text(PAPER.split("Frames: 2")[0] + "Frames: 0\nFrame Time: 0.04\n")
    result = run("info", path, "--units", "m")
    assert result.exit_code == 0, result.output
    assert "(13 dof, root channels TX TY TZ RY RX RZ)" in result.output
    assert "frames  0 (Frames: 0: a rig without motion)" in result.output
    assert result.output.index("motion    ") < result.output.index("  parent")      # where a motion's lines go
    skeleton, motion = load_bvh(path, units="m", frames_required=False)
    assert skeleton.names == ("Hips", "Chest", "Slider") and motion.n_frames == 0
    result = run("parse", path, "export", "bvh", tmp_path / "out.bvh")
    assert result.exit_code == 1 and "rig.bvh:22: expected at least one frame (Frames: 0)" in result.output
    assert not (tmp_path / "out.bvh").exists()
    # A rig's Frame Time is not a rate (exporters write 0): described; a line after Frames: 0 is
    # named as what it is (it was "expected 13 values on a motion line").
    path.write_text(PAPER.split("Frames: 2")[0] + "Frames: 0\nFrame Time: 0\n")
    result = run("info", path, "--units", "m")
    assert result.exit_code == 0 and "frames  0 (Frames: 0: a rig without motion)" in result.output, result.output
    path.write_text(PAPER.split("Frames: 2")[0] + "Frames: 0\nFrame Time: 0.04\n\n# exported by X\n")
    result = run("info", path, "--units", "m")
    assert result.exit_code == 1, result.output
    assert "rig.bvh:25: expected no motion lines after 'Frames: 0', got '# exported by X'" in result.output


# ------------------------------------------------------------------------------------ export


def _export(skeleton, motion, unit=1.0):
    from skinning.bvh import format_frames, format_header, moved_joints

    world, moved = motion_world(skeleton, motion)[0], moved_joints(skeleton, motion)
    header = format_header(skeleton, motion.n_frames, 1 / motion.fps, unit, moved)
    return header + format_frames(skeleton, world, unit, moved).decode()


@pytest.mark.parametrize("subject,clip,frames", CMU_CLIPS)
def test_every_shared_amc_round_trips_through_bvh(subject, clip, frames):
    sk = load_asf(cmu_path(f"{subject}.asf"))
    motion = load_amc(cmu_path(f"{clip}.amc"), sk)
    back, again = parse_bvh(_export(sk, motion))
    assert back.names == sk.names and again.n_frames == frames and back.unit_note.startswith("m (guessed")
    a, b = motion_world(sk, motion), motion_world(back, again)
    np.testing.assert_allclose(b[0][..., :3, 3], a[0][..., :3, 3], atol=1e-5)
    np.testing.assert_allclose(b[1], a[1], atol=1e-5)          # bone ends (end sites) too


def test_the_plain_reader_reads_what_export_writes(tmp_path):
    """Another reader (the per-frame one, channel order as Blender reads it) gets the same joints."""
    sk = load_asf(SAMPLES / "sample.asf")
    motion = load_amc(SAMPLES / "walk.amc", sk).frames_between(1, 200, 7)
    path = tmp_path / "walk.bvh"
    result = run("parse", SAMPLES / "sample.asf", SAMPLES / "walk.amc", "--frames", "1:200:7", "export", "bvh", path,
                 "--units", "cm")
    assert result.exit_code == 0, result.output
    text = path.read_text()
    assert re.search(r"Frames: 29\nFrame Time: 0\.058333", text)
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" in text
    assert text.count("CHANNELS 3 Zrotation Yrotation Xrotation") == sk.n_joints - 1
    joints, _, frames = reference_bvh.read(path)
    world = motion_world(sk, motion)[0]
    for f in (0, 13, 28):
        expected, _ = reference_bvh.positions(joints, frames[f])
        np.testing.assert_allclose(expected * 0.01, world[f, :, :3, 3], atol=2e-7)
    assert [p.name for p in tmp_path.iterdir()] == ["walk.bvh"]


def test_export_bvh_of_a_bvh_keeps_attached_joints(tmp_path):
    """A skeleton with branches off a bone's side (attach offsets) writes them where they were."""
    sk, motion = load_bvh(bvh_path("131_01.bvh"))
    back, again = parse_bvh(_export(sk, motion.frames_between(1, 300, 10)))
    a = motion_world(sk, motion.frames_between(1, 300, 10))[0]
    np.testing.assert_allclose(motion_world(back, again)[0][..., :3, 3], a[..., :3, 3], atol=1e-5)


def test_export_bvh_carries_position_channels_of_joints_the_motion_translates(tmp_path):
    """The paper file's Slider has an Xposition channel: the written file gives it six channels
    (the others three), and the plain reader finds every joint and end site of every frame where
    it finds them in the source (worked out on paper in test_a_bvh_worked_out_on_paper)."""
    path = tmp_path / "paper.bvh"
    path.write_text(PAPER)
    result = run("parse", path, "--units", "m", "export", "bvh", tmp_path / "out.bvh")
    assert result.exit_code == 0, result.output
    joints, _, frames = reference_bvh.read(tmp_path / "out.bvh")
    assert [(j["name"], len(j["channels"])) for j in joints] == [("Hips", 6), ("Chest", 3), ("Slider", 6)]
    source, _, source_frames = reference_bvh.read(path)
    for frame, expected in zip(frames, source_frames):
        got, got_ends = reference_bvh.positions(joints, frame)
        want, want_ends = reference_bvh.positions(source, expected)
        np.testing.assert_allclose(got, want, atol=1e-6)
        np.testing.assert_allclose(got_ends, want_ends, atol=1e-6)
    np.testing.assert_allclose(reference_bvh.positions(joints, frames[1])[0], [[10, 2, 3], [10, 3, 3], [12, 3, 3]],
                               atol=1e-6)
    # a joint whose position channels only repeat its OFFSET keeps three channels
    still = PAPER.replace("10 2 3 90 0 0 90 90 0 2 0 0 0", "10 2 3 90 0 0 90 90 0 1 0 0 0")
    path.write_text(still)
    result = run("parse", path, "--units", "m", "export", "bvh", tmp_path / "still.bvh")
    assert result.exit_code == 0, result.output
    assert [len(j["channels"]) for j in reference_bvh.read(tmp_path / "still.bvh")[0]] == [6, 3, 3]


def test_rest_holds_joints_at_their_rest_rotation():
    path = bvh_path("131_01.bvh")
    from skinning.clips import ClipOptions, load_clip

    sk, held = load_clip(str(path), None, ClipOptions(rest=("hands",)))
    _, free = load_clip(str(path), None, ClipOptions())
    hands = [sk.index(n) for n in ("lhand", "LFingers", "LThumb", "rhand", "RFingers", "RThumb")]
    assert np.all(held.angles[:, hands] == 0) and np.any(free.angles[:, hands] != 0)
    others = [j for j in range(sk.n_joints) if j not in hands]
    np.testing.assert_array_equal(held.angles[:, others], free.angles[:, others])
    asf, amc = cmu_path("09.asf"), cmu_path("09_06.amc")
    result = run("parse", asf, amc, "--rest", "lwrist,right_thumb", "export", "npz", "/dev/null")
    assert result.exit_code in (0, 1)          # /dev/null is not a regular file; the option itself parses
    sk, motion = load_clip(str(amc), str(asf), ClipOptions(rest=("lwrist", "right_thumb")))
    assert np.all(motion.angles[:, [sk.index("lwrist"), sk.index("rthumb")]] == 0)
    with pytest.raises(MocapskinError, match="unknown joint 'lwirst'"):
        load_clip(str(amc), str(asf), ClipOptions(rest=("lwirst",)))


# ------------------------------------------------------------------------------------ binding


def outside_bones(skeleton, binding, roles, samples=7):
    from skinning.geometry import points_inside, triangulate

    rig = binding.rig(skeleton)
    ends = bone_ends(rig, binding.bind_world)
    tri = triangulate(binding.mesh.face_offsets, binding.mesh.face_vertices)
    bad = []
    for role in roles:
        for j in rig.roles.get(role, ()):
            start = binding.bind_world[j, :3, 3]
            if np.linalg.norm(ends[j] - start) == 0:
                continue
            pts = start + np.linspace(0.05, 0.95, samples)[:, None] * (ends[j] - start)
            if not points_inside(binding.mesh.vertices, tri, pts).all():
                bad.append(rig.names[j])
    return bad


@pytest.mark.parametrize("mesh", ["makehuman_body.obj", "quaternius_superhero_male_body.obj"])
@pytest.mark.parametrize("name", ["131_01.bvh", "scaled_131_01.bvh"])
def test_shared_bvh_binds_onto_both_meshes_with_bones_inside(mesh, name):
    """Its rest pose hangs the arms down (the ASF holds them out): the alignment measures the
    mesh's arms and turns the skeleton's to them whatever the rest pose was."""
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    if not (MESHES / mesh).exists():
        pytest.skip("../shared is absent")
    sk, _ = load_bvh(bvh_path(name))
    binding = bind(sk, load_mesh(MESHES / mesh))
    roles = ["left_thigh", "left_shin", "right_thigh", "right_shin", "left_foot", "right_foot", "spine", "neck",
             "left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm"]
    assert outside_bones(sk, binding, roles) == [], binding.summary


def test_full_chain_on_a_bvh_clip(tmp_path):
    """bind, skin, every export, metrics with its joints found by role; render in the GL test below."""
    path = bvh_path("131_01.bvh")
    body = SAMPLES / "body.obj"
    result = run("parse", path, "--frames", "100:130:3", "bind", body, "skin",
                 "export", "obj", tmp_path / "obj", "export", "ply", tmp_path / "ply", "export", "pc2",
                 tmp_path / "c.pc2", "export", "npz", tmp_path / "a.npz", "export", "bvh", tmp_path / "b.bvh",
                 "metrics", tmp_path / "report")
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "obj").iterdir())) == 20 and len(list((tmp_path / "ply").iterdir())) == 20
    data = np.load(tmp_path / "a.npz")
    assert data["vertices_lbs"].shape[0] == 10 and list(data["joint_names"][:3]) == ["Hips", "LHipJoint", "LeftHip"]
    csv = (tmp_path / "report" / "metrics.csv").read_text()
    for joint in ("LeftElbow", "RightElbow", "LeftKnee", "LeftShoulder", "RightHip"):
        assert f",{joint}," in csv, joint
    # this release drops the wrist bone (LeftWrist has no length, lhand starts on it): no twist rows
    assert ",LeftWrist," not in csv and ",lhand," not in csv
    html = (tmp_path / "report" / "index.html").read_text()
    assert "elbows" in html


@needs_gl()
def test_render_focus_by_role_on_a_bvh_clip(tmp_path):
    path = bvh_path("131_01.bvh")
    out = tmp_path / "still"
    result = run("parse", path, "--frames", "200", "bind", SAMPLES / "body.obj", "skin", "render", out,
                 "--focus", "left_forearm", "--size", "64x64")
    assert result.exit_code == 0, result.output
    assert [p.name for p in out.iterdir()] == ["frame_00200.png"]
    result = run("parse", path, "--frames", "200", "bind", SAMPLES / "body.obj", "skin", "render", tmp_path / "x",
                 "--focus", "left_elbowz", "--size", "64x64")
    assert result.exit_code == 1 and "unknown joint 'left_elbowz'" in result.output


def test_parse_help_and_usage():
    result = run("parse", "--help")
    assert result.exit_code == 0 and "BVH" in result.output and "--units" in result.output and "--rest" in result.output
    result = run("parse", "a.asf", "b.amc", "c.amc")
    assert result.exit_code == 2
    proc = subprocess.run([sys.executable, "-m", "cli.main", "info", str(SAMPLES / "walk.amc")], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "is an AMC motion" in proc.stderr


@pytest.mark.parametrize("encoding,names", [
    ("utf-8", ("H\u00fcfte", "Br\u00fcst")),
    ("latin-1", ("H\u00fcfte", "Br\u00fcst")),            # older Windows exporters
    ("cp1252", ("H\u00fcfte\u2013L", "Br\u00fcst")),      # an en dash: 0x96, no Latin-1 letter
])
def test_joint_names_in_other_encodings_come_through(tmp_path, encoding, names):
    path = tmp_path / "names.bvh"
    path.write_bytes(PAPER.replace("Hips", names[0]).replace("Chest", names[1]).encode(encoding))
    skeleton, _ = load_bvh(path, units="m")
    assert skeleton.names[:2] == names


def test_one_stray_byte_does_not_garble_the_file_s_utf_8(tmp_path):
    """A UTF-8 file with one Latin-1 name (a hand edit): the UTF-8 name stays as it is (reading
    the whole file as Windows-1252 turned it into 'BrÃ¼st', so an AMC no longer matched its ASF)."""
    path = tmp_path / "mixed.bvh"
    path.write_bytes(PAPER.replace("Hips", "H\u00fcfte").encode("latin-1").replace(b"Chest", "Br\u00fcst".encode()))
    skeleton, _ = load_bvh(path, units="m")
    assert skeleton.names[:2] == ("H\u00fcfte", "Br\u00fcst")


def test_names_in_an_encoding_not_guessed_stay_distinct(tmp_path):
    """Shift-JIS is not guessed, but two of its names are two names (not both U+FFFD)."""
    path = tmp_path / "sjis.bvh"
    path.write_bytes(PAPER.replace("Hips", "\u8170").replace("Chest", "\u80f8").encode("shift-jis"))
    skeleton, _ = load_bvh(path, units="m")
    assert len(set(skeleton.names)) == len(skeleton.names) and "\ufffd" not in "".join(skeleton.names)


# ------------------------------------------------------- real-world variants (an outside campaign)


def test_fps_sets_the_frame_time_export_bvh_writes(tmp_path):
    """``--fps`` on a BVH sets its Frame Time too: export bvh wrote the file's own (0.04 here) with
    the new rate in the npz, and info printed both."""
    path = tmp_path / "paper.bvh"
    path.write_text(PAPER)
    result = run("parse", path, "--units", "m", "--fps", "60", "export", "bvh", tmp_path / "out.bvh")
    assert result.exit_code == 0, result.output
    assert "Frame Time: 0.01666666667\n" in (tmp_path / "out.bvh").read_text()
    assert load_bvh(tmp_path / "out.bvh", units="m")[1].fps == 60.0
    result = run("info", path, "--units", "m", "--fps", "50")
    assert "at 50 fps" in result.output and "Frame Time 0.02 s" in result.output, result.output


def test_fps_stands_in_for_a_frame_time_of_zero(tmp_path):
    """An exporter's 'Frame Time: 0' (or one out of range) was refused even with --fps, which
    replaces it; without --fps the message says that --fps would do."""
    path = tmp_path / "zero.bvh"
    path.write_text(PAPER.replace("Frame Time: 0.04", "Frame Time: 0"))
    result = run("parse", path, "--units", "m", "--fps", "30", "export", "npz", tmp_path / "out.npz")
    assert result.exit_code == 0, result.output
    with np.load(tmp_path / "out.npz") as archive:
        assert float(archive["fps"]) == 30.0
    result = run("info", path, "--units", "m")
    assert result.exit_code == 1 and "expected a positive Frame Time, got '0' (or give --fps)" in result.output
    _, motion = parse_bvh(PAPER.replace("Frame Time: 0.04", "Frame Time: 5000"), units="m", fps=24.0)
    assert motion.fps == 24.0 and motion.frame_time == pytest.approx(1 / 24.0)


def test_a_bvh_given_with_a_second_file_is_a_usage_error(tmp_path):
    """Two files are an ASF and its AMC; a BVH among them was read as one ("expected a section
    keyword such as :version", exit 1)."""
    path = tmp_path / "paper.bvh"
    path.write_text(PAPER)
    for args in (("parse", path, path, "export", "npz", tmp_path / "x.npz"), ("info", SAMPLES / "sample.asf", path)):
        result = run(*args)
        assert result.exit_code == 2 and "is a BVH file, which holds its skeleton and its motion" in result.output
    assert not (tmp_path / "x.npz").exists()


def test_frames_of_a_hierarchy_without_channels_are_refused_at_their_line(tmp_path):
    """No joint has CHANNELS, so nothing counts the frames: a 400-byte file of 'Frames: 99999999'
    built 10^8 poses (out of memory)."""
    text = re.sub(r"CHANNELS \d [A-Za-z ]+\n", "CHANNELS 0\n", PAPER.split("MOTION")[0])
    with pytest.raises(ParseError, match=r":22: Frames: 99999999, but no joint of the HIERARCHY has CHANNELS"):
        parse_bvh(text + "MOTION\nFrames: 99999999\nFrame Time: 0.04\n", units="m")
    skeleton, motion = parse_bvh(text + "MOTION\nFrames: 0\nFrame Time: 0.04\n", units="m", frames_required=False)
    assert skeleton.n_joints == 3 and motion.n_frames == 0


def test_utf16_and_nul_bytes_are_named(tmp_path):
    """A UTF-16 file (some Windows tools) or NUL bytes: said so at their line, where it was
    "expected a MOTION section" at the last line."""
    path = tmp_path / "wide.bvh"
    path.write_bytes(PAPER.encode("utf-16"))
    result = run("info", path, "--units", "m")
    assert result.exit_code == 1 and "wide.bvh:1: UTF-16 text: expected UTF-8 or ASCII" in result.output
    path.write_bytes(PAPER.encode("utf-16-le"))                       # no byte-order mark
    with pytest.raises(ParseError, match=r"wide.bvh:1: UTF-16 text"):
        load_bvh(path, units="m")
    path.write_text(PAPER.replace("MOTION", "MOTION\0\0"))
    with pytest.raises(ParseError, match=r"wide.bvh:21: NUL bytes"):
        load_bvh(path, units="m")


def test_one_white_space_rule_and_ascii_numbers(tmp_path):
    """A no-break space separates nothing, in the hierarchy as on the motion lines (it split an
    OFFSET and a name there, and the motion line's count said nothing of it); digits of other
    scripts are no BVH numbers (float() reads '１０')."""
    with pytest.raises(ParseError, match=r":25: expected 13 values on a motion line, got 12 \(it holds U\+00A0"):
        parse_bvh(PAPER.replace("10 2 3 90", "10 2\u00a03 90"), units="m")
    with pytest.raises(ParseError, match=r":8: expected a number for the OFFSET of 'Chest', got '1\\xa00'"):
        parse_bvh(PAPER.replace("OFFSET 0 1 0\n    CHANNELS 3", "OFFSET 0 1\u00a00 0\n    CHANNELS 3"), units="m")
    with pytest.raises(ParseError, match=r":12: expected a number for the OFFSET of 'Slider', got '１'"):
        parse_bvh(PAPER.replace("OFFSET 1 0 0", "OFFSET １ 0 0"), units="m")
    with pytest.raises(ParseError, match=r":23: expected a number for Frame Time"):
        parse_bvh(PAPER.replace("Frame Time: 0.04", "Frame Time: ０.04"), units="m")


def test_joint_names_are_kept_as_written(tmp_path):
    """Spaces and tabs inside a name are the name's (they were squeezed to one space, so
    'Bip01  L' and 'Bip01 L' clashed as one name repeated); export bvh writes them back."""
    text = PAPER.replace("JOINT Chest", "JOINT Bip01  L\tChest").replace("JOINT Slider", "JOINT Bip01 L Chest")
    skeleton, _ = parse_bvh(text, units="m")
    assert skeleton.names == ("Hips", "Bip01  L\tChest", "Bip01 L Chest")
    from skinning.roles import plain_name  # the naming tables see one spacing

    assert plain_name("Bip01  L\tThigh") == plain_name("Bip01 L Thigh") == "l thigh"
    path = tmp_path / "names.bvh"
    path.write_text(text.replace("ROOT Hips\n{", "ROOT  mixamorig:Hips {"))              # a name before its '{'
    assert load_bvh(path, units="m")[0].names[0] == "mixamorig:Hips"
    result = run("parse", path, "--units", "m", "export", "bvh", tmp_path / "out.bvh")
    assert result.exit_code == 0, result.output
    assert load_bvh(tmp_path / "out.bvh", units="m")[0].names == ("mixamorig:Hips", "Bip01  L\tChest", "Bip01 L Chest")
    # Joints on one line: each name is its own words (a name was once cut from the line's first JOINT).
    one_line = ("HIERARCHY\nROOT Hips { OFFSET 0 0 0 CHANNELS 3 Xrotation Yrotation Zrotation JOINT Bip01 Spine { "
                "OFFSET 0 1 0 CHANNELS 3 Xrotation Yrotation Zrotation JOINT Bip01 L { OFFSET 0 1 0 End Site { OFFSET "
                "0 1 0 } } } }\nMOTION\nFrames: 1\nFrame Time: 0.0083333\n0 0 0 0 0 0\n")
    assert parse_bvh(one_line, units="m")[0].names == ("Hips", "Bip01 Spine", "Bip01 L")
    assert parse_bvh(one_line.replace("Hips", "\u00dfHips\u00df"), units="m")[0].names[0] == "\u00dfHips\u00df"


def test_a_position_too_large_for_export_bvh_says_what_to_do(tmp_path):
    path = tmp_path / "far.bvh"
    path.write_text(PAPER.replace("10 2 3 90", "900000000000 2 3 90"))
    result = run("parse", path, "--units", "cm", "export", "bvh", tmp_path / "out.bvh", "--units", "mm")
    assert result.exit_code == 1 and "a joint position of 9e+12 in the output's units (0.001 m each)" in result.output
    assert "export bvh with a larger --units" in result.output and not (tmp_path / "out.bvh").exists()


def test_export_bvh_of_a_skeleton_nested_deeper_than_bvh_reads_is_one_line(tmp_path):
    """An ASF chain of 250 bones (the BVH reader reads 200 levels): export bvh says so, where a
    chain of 1,000 was a RecursionError (an internal error)."""
    bones = "".join(f"  begin\n    id {k}\n    name b{k}\n    direction 0 1 0\n    length 0.01\n    axis 0 0 0 XYZ\n"
                    f"    dof rx\n  end\n" for k in range(1, 251))
    chain = "".join(f"  {'root' if k == 1 else f'b{k - 1}'} b{k}\n" for k in range(1, 251))
    asf = tmp_path / "deep.asf"
    asf.write_text(":version 1.10\n:name deep\n:units\n  mass 1.0\n  length 1.0\n  angle deg\n:root\n  order TX TY TZ "
                   "RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n:bonedata\n" + bones +
                   ":hierarchy\n  begin\n" + chain + "  end\n")
    amc = tmp_path / "deep.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n" + "".join(f"b{k} 1\n" for k in range(1, 251)))
    result = run("parse", asf, amc, "export", "bvh", tmp_path / "out.bvh")
    assert result.exit_code == 1 and "joints nest 250 deep: export bvh writes at most 200 levels" in result.output
    assert "internal error" not in result.output and not (tmp_path / "out.bvh").exists()


def test_export_bvh_after_bind_writes_the_motion_as_parsed(tmp_path):
    """export bvh writes the motion as parsed 'whatever a binding fitted', but after bind it wrote
    the binding's fitted arm lengths (elbows 3.6-4.7 cm, wrists 7.5-8 cm off the file's): the same
    bytes with and without bind, in a single command and in a batch."""
    line = ("parse", SAMPLES / "sample.asf", SAMPLES / "walk.amc", "--frames", "1:20")
    bound = ("bind", SAMPLES / "body.obj", "skin", "--method", "lbs")
    assert run(*line, "export", "bvh", tmp_path / "plain.bvh").exit_code == 0
    result = run(*line, *bound, "export", "bvh", tmp_path / "bound.bvh")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "bound.bvh").read_bytes() == (tmp_path / "plain.bvh").read_bytes()
    result = run("batch", SAMPLES / "walk.amc", "--asf", SAMPLES / "sample.asf", "--frames", "1:20", "--workers", "1",
                 *bound, "export", "bvh", tmp_path / "batch_{stem}.bvh")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "batch_walk.bvh").read_bytes() == (tmp_path / "plain.bvh").read_bytes()
