"""The real CMU files in ../shared/data/cmu: every pair parses; FK equals an independent loop."""

from __future__ import annotations

import numpy as np
import pytest

from skinning.asfamc import load_amc, load_asf
from skinning.kinematics import motion_world, rest_height

from conftest import CMU_CLIPS, cmu_path
from reference_fk import fk_frame, read_amc_frames

ONE_DOF = {"ltibia": ("rx",), "lradius": ("rx",), "lwrist": ("ry",), "ltoes": ("rx",), "lfingers": ("rx",)}
TWO_DOF = {"lclavicle": ("ry", "rz"), "lfoot": ("rx", "rz"), "lhand": ("rx", "rz"), "lthumb": ("rx", "rz")}


@pytest.mark.parametrize("subject,clip,frames", CMU_CLIPS, ids=[c[1] for c in CMU_CLIPS])
def test_every_cmu_pair_parses(subject, clip, frames):
    skeleton = load_asf(cmu_path(f"{subject}.asf"))
    motion = load_amc(cmu_path(f"{clip}.amc"), skeleton)
    assert skeleton.n_joints == 31
    assert len(skeleton.root_order) + sum(len(d) for d in skeleton.dofs[1:]) == 62
    assert motion.n_frames == frames
    assert motion.frame_numbers.tolist() == list(range(1, frames + 1))
    for side in "lr":
        for table in (ONE_DOF, TWO_DOF):
            for bone, dofs in table.items():
                assert skeleton.dofs[skeleton.index(side + bone[1:])] == dofs
        assert skeleton.dofs[skeleton.index(side + "hipjoint")] == ()
    assert np.isfinite(motion.angles).all()
    # A CMU subject stands about 1.5-1.8 m in the rest pose (legs spread 20 deg).
    assert 1.4 < rest_height(skeleton) < 1.9


def test_bone_lengths_per_subject():
    # SOURCES.md: lfemur 6.92 / 7.54 / 7.03 / 7.29 ASF units for subjects 07 / 09 / 16 / 131.
    for subject, length in (("07", 6.92), ("09", 7.54), ("16", 7.03), ("131", 7.29)):
        skeleton = load_asf(cmu_path(f"{subject}.asf"), length_unit="asf")
        assert skeleton.lengths[skeleton.index("lfemur")] == pytest.approx(length, abs=0.01)
        metres = load_asf(cmu_path(f"{subject}.asf"))
        assert metres.lengths[metres.index("lfemur")] == pytest.approx(length * 0.0254 / 0.45, abs=1e-3)


def test_crlf_file_equals_lf_copy(tmp_path):
    path = cmu_path("09.asf")
    raw = path.read_bytes()
    assert b"\r\n" in raw
    lf = tmp_path / "09_lf.asf"
    lf.write_bytes(raw.replace(b"\r\n", b"\n"))
    a, b = load_asf(path), load_asf(lf)
    assert a.names == b.names
    np.testing.assert_array_equal(a.lengths, b.lengths)


def test_unwrapped_thumb_angles_are_kept():
    skeleton = load_asf(cmu_path("131.asf"))
    motion = load_amc(cmu_path("131_04.amc"), skeleton)
    j = skeleton.index("rthumb")
    rz = np.degrees(motion.angles[:, j, skeleton.dofs[j].index("rz")])
    assert np.abs(rz).max() > 900  # SOURCES.md: |rz| reaches 987 deg


@pytest.mark.parametrize("subject,clip,step", [("07", "07_01", 1), ("09", "09_12", 7), ("131", "131_04", 5),
                                              ("16", "16_25", 3)])
def test_vectorised_fk_equals_per_frame_loop(subject, clip, step):
    skeleton = load_asf(cmu_path(f"{subject}.asf"))
    amc = cmu_path(f"{clip}.amc")
    motion = load_amc(amc, skeleton)
    world, ends = motion_world(skeleton, motion)
    frames = read_amc_frames(amc, skeleton)
    assert len(frames) == motion.n_frames
    for f in range(0, len(frames), step):
        number, root, bones = frames[f]
        assert number == motion.frame_numbers[f]
        ref_world, ref_ends = fk_frame(skeleton, root, bones)
        np.testing.assert_allclose(world[f], ref_world, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ends[f], ref_ends, atol=1e-9, rtol=0)


def test_reordered_frame_takes_the_general_path_and_parses_the_same(tmp_path):
    path = cmu_path("07_01.amc")
    skeleton = load_asf(cmu_path("07.asf"))
    lines = path.read_text().splitlines()
    start = lines.index("5")
    block = lines[start + 1:start + 30]
    lines[start + 1:start + 30] = block[::-1]          # frame 5's bone lines in reverse order
    lines.insert(start, "# a comment between frames")
    shuffled = tmp_path / "shuffled.amc"
    shuffled.write_text("\n".join(lines) + "\n")
    a, b = load_amc(path, skeleton), load_amc(shuffled, skeleton)
    np.testing.assert_array_equal(a.angles, b.angles)
    np.testing.assert_array_equal(a.root_translation, b.root_translation)
    np.testing.assert_array_equal(a.frame_numbers, b.frame_numbers)


@pytest.mark.parametrize("subject,clip,frames", CMU_CLIPS, ids=[c[1] for c in CMU_CLIPS])
def test_compiled_scanner_equals_the_python_scanner(subject, clip, frames):
    from skinning.asfamc import _amc_header, _scan_compiled, _scan_lines
    from skinning.exchange.text import read_text

    skeleton = load_asf(cmu_path(f"{subject}.asf"))
    text = read_text(cmu_path(f"{clip}.amc"))
    lines = text.splitlines()
    _, body = _amc_header(lines, clip)
    fast, slow = _scan_compiled(text, lines, body, skeleton), _scan_lines(lines, body, skeleton, clip)
    assert fast is not None
    for a, b in zip(fast[:6], slow[:6]):
        assert list(a) == list(b)
    np.testing.assert_array_equal(fast[6], np.array(slow[6], dtype=np.float64))   # bit for bit: float()
