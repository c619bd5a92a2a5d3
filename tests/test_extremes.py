"""Joints past the limits (skinning.extremes): a synthetic motion with known runs, the shared CMU
clips against SOURCES.md's per-clip table, the bundled stress clip, and the CLI's lines."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skinning.asfamc import load_amc, load_asf
from skinning.extremes import find_extremes, relative_angles, runs_of
from skinning.types import Motion, Skeleton

from conftest import ROOT, SAMPLES, cmu_path

INF = np.inf


def chain() -> Skeleton:
    """root -> a (rx ry rz, no limits, its frame turned 30 deg about Z) -> b (rx, limits -10..20 deg)
    -> c (no dof)."""
    names = ("root", "a", "b", "c")
    return Skeleton(
        names=names, parents=np.array([-1, 0, 1, 2]),
        directions=np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]]), lengths=np.array([0.0, 1, 1, 1]),
        axis_angles=np.array([[0, 0, 0], [0, 0, np.radians(30)], [0, 0, 0], [0, 0, 0]]),
        axis_orders=("XYZ",) * 4, dofs=(("rx", "ry", "rz"), ("rx", "ry", "rz"), ("rx",), ()),
        limits=(np.zeros((0, 2)), np.array([[-INF, INF]] * 3), np.radians([[-10.0, 20.0]]), np.zeros((0, 2))),
        root_order=("tx", "ty", "tz", "rx", "ry", "rz"), root_position=np.zeros(3))


def chain_motion(a_deg, b_deg) -> Motion:
    F = len(b_deg)
    angles = np.zeros((F, 4, 3))
    angles[:, 1] = np.radians(a_deg)
    angles[:, 2, 0] = np.radians(b_deg)
    return Motion(frame_numbers=np.arange(10, 10 + F), root_translation=np.zeros((F, 3)), angles=angles)


def test_runs_of_a_mask():
    numbers = np.arange(5, 14)
    assert runs_of(np.array([0, 1, 1, 0, 1, 0, 0, 1, 1], bool), numbers) == ((6, 7), (9, 9), (12, 13))
    assert runs_of(np.zeros(9, bool), numbers) == ()
    assert runs_of(np.ones(9, bool), numbers) == ((5, 13),)


def test_synthetic_motion_with_known_runs():
    rng = np.random.default_rng(7)
    a = rng.uniform(-60, 60, size=(8, 3))
    a[3] = (170, 0, 0)                       # the parent turned far: its child, not turned, stays quiet
    b = np.array([0, 160, 170, 100, 155, 151, 0, -200])
    skeleton, motion = chain(), chain_motion(a, b)
    angles = np.degrees(relative_angles(skeleton, motion))
    np.testing.assert_array_equal(np.degrees(relative_angles(skeleton, motion, block=3)), angles)
    # Independent: the rotation angle of the Euler composition R = Rz Ry Rx (scipy's extrinsic xyz),
    # and of a plain rx for b (|b| wrapped into [0, 180]).
    np.testing.assert_allclose(angles[:, 1], Rotation.from_euler("xyz", a, degrees=True).magnitude() * 180 / np.pi,
                               atol=1e-9)
    np.testing.assert_allclose(angles[:, 2], [0, 160, 170, 100, 155, 151, 0, 160], atol=1e-9)
    assert (angles[:, [0, 3]] == 0).all()
    found = find_extremes(skeleton, motion, 150.0)
    by = {(e.joint, e.cause): e for e in found.found}
    assert set(by) == {("a", "rotation"), ("b", "rotation"), ("b", "rx")}
    assert by["a", "rotation"].runs == ((13, 13),) and by["a", "rotation"].peak_deg == pytest.approx(170)
    rotation = by["b", "rotation"]
    assert rotation.runs == ((11, 12), (14, 15), (17, 17)) and rotation.frames == 5
    assert rotation.peak_deg == pytest.approx(170) and rotation.peak_frame == 12
    limit = by["b", "rx"]
    assert limit.limit_deg == pytest.approx((-10, 20))
    assert limit.runs == ((11, 15), (17, 17)) and limit.frames == 6
    assert limit.peak_deg == pytest.approx(-200) and limit.peak_frame == 17       # 190 deg below -10
    np.testing.assert_array_equal(found.flagged, [0, 1, 1, 1, 1, 1, 0, 1])
    assert found.n_flagged == 6 and found.joints == ("a", "b")
    # A higher threshold: only the limits (and the 170s) remain.
    high = find_extremes(skeleton, motion, 165.0)
    assert [(e.joint, e.cause, e.runs) for e in high.found] == [("a", "rotation", ((13, 13),)),
                                                                  ("b", "rotation", ((12, 12),)),
                                                                  ("b", "rx", ((11, 15), (17, 17)))]


def test_a_skeleton_without_limits_reports_rotations_only():
    skeleton = chain()
    from dataclasses import replace

    free = replace(skeleton, limits=tuple(np.zeros((0, 2)) for _ in skeleton.names))
    found = find_extremes(free, chain_motion(np.zeros((3, 3)), [0, 30, 179]))
    assert [(e.joint, e.cause, e.runs) for e in found.found] == [("b", "rotation", ((12, 12),))]


@pytest.mark.parametrize(("subject", "clip", "joint", "cause", "peak"), [
    ("09", "09_12", "lthumb", "rz", -315),          # SOURCES.md: 09_12 largest |angle| lthumb 315
    ("131", "131_04", "rthumb", "rz", -987),        # 131_04: rthumb 987
])
def test_shared_clips_channels_outside_their_limits(subject, clip, joint, cause, peak):
    skeleton = load_asf(cmu_path(f"{subject}.asf"))
    motion = load_amc(cmu_path(f"{clip}.amc"), skeleton)
    found = find_extremes(skeleton, motion)
    entry = next(e for e in found.found if (e.joint, e.cause) == (joint, cause))
    assert entry.peak_deg == pytest.approx(peak, abs=0.5) and entry.limit_deg == (-45.0, 45.0)
    assert not any(e.cause == "rotation" for e in found.found)          # no shared clip reaches 150 deg
    assert sum(b - a + 1 for a, b in entry.runs) == entry.frames


def test_shared_clip_hinges_past_a_lower_threshold():
    """131_04 bends the right elbow to 139 deg and the knees to 131 / 136 (SOURCES.md's per-clip
    table): with a 130 deg threshold exactly those three hinges are found, their peaks the table's."""
    skeleton = load_asf(cmu_path("131.asf"))
    motion = load_amc(cmu_path("131_04.amc"), skeleton)
    found = find_extremes(skeleton, motion, 130.0)
    peaks = {e.joint: e.peak_deg for e in found.found if e.cause == "rotation"}
    assert set(peaks) == {"rradius", "ltibia", "rtibia"}
    for joint, expected in (("rradius", 139), ("ltibia", 131), ("rtibia", 136)):
        assert peaks[joint] == pytest.approx(expected, abs=0.5)
        j = skeleton.index(joint)                 # one-dof hinges: the angle is |rx|
        over = np.abs(np.degrees(motion.angles[:, j, 0])) > 130.0
        entry = next(e for e in found.found if (e.joint, e.cause) == (joint, "rotation"))
        assert entry.frames == int(over.sum())


def stress():
    skeleton = load_asf(SAMPLES / "sample.asf")
    return skeleton, load_amc(SAMPLES / "stress.amc", skeleton)


def test_stress_clip_forearm_twists():
    skeleton, motion = stress()
    found = find_extremes(skeleton, motion)
    assert [(e.joint, e.cause) for e in found.found] == [("lwrist", "rotation"), ("rwrist", "rotation")]
    for e in found.found:
        twist = np.abs(np.degrees(motion.angles[:, skeleton.index(e.joint), 0]))      # dof ry only
        over = twist > 150
        assert e.frames == int(over.sum()) and e.peak_deg == pytest.approx(twist.max(), abs=1e-6)
        first, last = motion.frame_numbers[over][[0, -1]]
        assert e.runs == ((first, last),) and last - first + 1 == over.sum()


def cli(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, capture_output=True, text=True)


def test_info_lists_the_joints_past_the_limits():
    skeleton, motion = stress()
    e = find_extremes(skeleton, motion).found[0]
    result = cli("info", "samples/sample.asf", "samples/stress.amc")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    head = next(k for k, line in enumerate(lines) if line.startswith("past the limits"))
    assert lines[head].endswith(f"{e.frames} of {motion.n_frames} frames")
    run = f"{e.runs[0][0]}-{e.runs[0][1]}"
    assert lines[head + 1].split() == ["lwrist", "rotation", f"{e.peak_deg:.1f}", "deg", f"@{e.peak_frame};",
                                       str(e.frames), "frames:", run]
    assert lines[head + 2].split()[0] == "rwrist"
    quiet = cli("info", "samples/sample.asf", "samples/stress.amc", "--extreme-deg", "175")
    assert quiet.returncode == 0 and "past the limits (rotation from the parent over 175 deg" in quiet.stdout
    assert quiet.stdout.rstrip().endswith(": none")
    assert cli("info", "samples/sample.asf", "samples/stress.amc", "--extreme-deg", "200").returncode == 2


def test_the_chain_summary_says_it_in_one_line(tmp_path):
    skeleton, motion = stress()
    found = find_extremes(skeleton, motion.frames_between(300, 400, 5), 160.0)
    result = cli("parse", "samples/sample.asf", "samples/stress.amc", "--frames", "300:400:5", "--extreme-deg", "160",
                 "export", "npz", str(tmp_path / "x.npz"))
    assert result.returncode == 0, result.stderr
    (line,) = [x for x in result.stderr.splitlines() if x.startswith("past the limits")]
    frames = found.found[0].frames
    assert line.startswith(f"past the limits in {found.n_flagged} of 20 frames: rotated over 160 deg from the "
                           f"parent: lwrist ({frames} frames), rwrist ({frames} frames); outside the skeleton's "
                           "limits: none")
    quiet = cli("-q", "parse", "samples/sample.asf", "samples/stress.amc", "--frames", "300:400:5",
                "export", "npz", str(tmp_path / "y.npz"))
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_a_bvh_skeleton_has_no_limits_and_its_rotations_are_the_channels():
    """A BVH skeleton (no limits): only rotations are reported, each joint's angle that of its own
    Euler channels composed in the skeleton's application order (scipy, extrinsic), not of the
    kinematics."""
    from skinning.bvh import load_bvh

    from conftest import SHARED

    path = SHARED / "data" / "bvh" / "131_01.bvh"
    if not path.exists():
        pytest.skip(f"{path} not available (../shared is absent)")
    skeleton, motion = load_bvh(path)
    angles = np.degrees(relative_angles(skeleton, motion))
    for name in ("RightElbow", "LeftKnee", "LeftShoulder"):
        j = skeleton.index(name)
        order = "".join(d[1] for d in skeleton.dofs[j])
        expected = np.degrees(Rotation.from_euler(order, motion.angles[:, j, :len(order)]).magnitude())
        np.testing.assert_allclose(angles[:, j], expected, atol=1e-7)
    found = find_extremes(skeleton, motion, 120.0)
    assert found.found and all(e.cause == "rotation" for e in found.found)
    elbow = next(e for e in found.found if e.joint == "RightElbow")
    assert elbow.frames == int((angles[:, skeleton.index("RightElbow")] > 120).sum())


def test_the_chain_summary_of_a_clip_within_the_limits(tmp_path):
    result = cli("parse", "samples/sample.asf", "samples/walk.amc", "--frames", "1:5", "export", "npz",
                 str(tmp_path / "w.npz"))
    assert result.returncode == 0, result.stderr
    assert ("past the limits: no frame of 4 (no joint rotated over 150 deg from its parent, none outside the "
            "skeleton's limits)") in result.stderr.splitlines()
