"""Skinning artefacts measured: the sample's stress clip (LBS collapses at 150 deg bends and 170 deg
twists, DQBS does not), neutrality of the rest pose, the report files, and the collapse ratio on
the two-joint cylinder of test_deform, whose answers are known on paper."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from test_deform import child_rotation, cylinder, two_joint_binding

from skinning.asfamc import load_amc, load_asf
from skinning.bind import bind
from skinning.deform import skinning_transforms
from skinning.errors import MocapskinError
from skinning.exchange.obj import read_obj
from skinning.kinematics import bind_pose, forward_kinematics
from skinning.metrics import (
    ALL,
    COLUMNS,
    JOINT_COLUMNS,
    MESH_COLUMNS,
    PAIR_COLUMNS,
    capped_triangles,
    capped_volumes,
    is_closed,
    measure,
)
from skinning.report import FILES, summarize, summary_table, write_report
from skinning.types import Binding, Mesh, Motion, Skeleton, SkinWeights

from conftest import SAMPLES

ELBOWS, FOREARMS = ("lradius", "rradius"), ("lwrist", "rwrist")


@pytest.fixture(scope="module")
def sample():
    skeleton = load_asf(SAMPLES / "sample.asf")
    return skeleton, read_obj(SAMPLES / "body.obj")


@pytest.fixture(scope="module")
def stress(sample):
    skeleton, mesh = sample
    motion = load_amc(SAMPLES / "stress.amc", skeleton).frames_between(step=8)
    return motion, measure(skeleton, motion, bind(skeleton, mesh))


def rest_motion(skeleton) -> Motion:
    J = skeleton.n_joints
    return Motion(frame_numbers=np.array([1]), root_translation=np.zeros((1, 3)), angles=np.zeros((1, J, 3)))


def at(metrics, method, joints, frames, column) -> np.ndarray:
    rows = metrics.rows
    keep = (rows["method"] == method) & np.isin(rows["joint"], joints) & np.isin(rows["frame"], frames)
    return rows[column][keep]


def channel_deg(skeleton, motion, joint, dof) -> np.ndarray:
    j = skeleton.index(joint)
    return np.degrees(motion.angles[:, j, skeleton.dofs[j].index(dof)])


# ------------------------------------------------------------------------ the sample stress clip


def test_lbs_loses_more_elbow_volume_than_dqbs_at_150_degrees(sample, stress):
    skeleton, _ = sample
    motion, metrics = stress
    frames = motion.frame_numbers[channel_deg(skeleton, motion, "lradius", "rx") > 149.9]
    assert len(frames) >= 5
    bend = at(metrics, "lbs", ELBOWS, frames, "bend_deg")
    np.testing.assert_allclose(bend, 150, atol=2.0)           # the bind pose re-aims the arms by under a degree
    lbs = at(metrics, "lbs", ELBOWS, frames, "local_volume_ratio")
    dqbs = at(metrics, "dqbs", ELBOWS, frames, "local_volume_ratio")
    print(f"elbow local volume / rest at 150 deg ({len(frames)} frames, both elbows): "
          f"LBS {lbs.min():.3f}-{lbs.max():.3f}, DQBS {dqbs.min():.3f}-{dqbs.max():.3f}")
    assert np.all(lbs < dqbs - 0.05)
    assert lbs.max() < 0.95
    assert np.all(np.abs(dqbs - 1) < 0.05)


def test_lbs_forearm_collapses_at_170_degree_twist_dqbs_does_not(sample, stress):
    skeleton, _ = sample
    motion, metrics = stress
    frames = motion.frame_numbers[np.abs(channel_deg(skeleton, motion, "lwrist", "ry")) > 169.9]
    assert len(frames) >= 5
    twist = at(metrics, "lbs", FOREARMS, frames, "twist_deg")
    np.testing.assert_allclose(np.abs(twist), 170, atol=0.5)
    lbs = at(metrics, "lbs", FOREARMS, frames, "collapse_ratio")
    dqbs = at(metrics, "dqbs", FOREARMS, frames, "collapse_ratio")
    print(f"forearm collapse ratio at 170 deg twist ({len(frames)} frames, both wrists): "
          f"LBS {lbs.min():.3f}-{lbs.max():.3f}, DQBS {dqbs.min():.3f}-{dqbs.max():.3f}")
    assert lbs.max() < 0.3                                    # |cos 85 deg| = 0.09 at an even blend
    assert dqbs.min() > 0.9
    assert np.all(lbs < 0.3 * dqbs)


def test_rest_pose_is_neutral(sample):
    skeleton, mesh = sample
    # align="none": the bind pose is the skeleton's rest pose, which the sample body was built in
    # (automatic alignment re-aims the limbs by a few centimetres, so all-zero angles are not its bind pose).
    metrics = measure(skeleton, rest_motion(skeleton), bind(skeleton, mesh, align="none"))
    assert metrics.closed
    rows = metrics.rows
    for column, neutral, tolerance in (("bend_deg", 0, 1e-6), ("twist_deg", 0, 1e-6),
                                       ("local_volume_ratio", 1, 1e-6), ("collapse_ratio", 1, 1e-6),
                                       ("volume_ratio", 1, 1e-6), ("max_distance", 0, 1e-6),
                                       ("mean_distance", 0, 1e-6),
                                       # float32 positions: a few ulps on a millimetre edge
                                       ("edge_mean", 0, 1e-5), ("edge_p99", 0, 3e-5)):
        values = rows[column][np.isfinite(rows[column])]
        assert len(values) > 0, column
        deviation = np.abs(values - neutral).max()
        print(f"rest pose {column}: largest deviation {deviation:.2g}")
        assert deviation <= tolerance, column


def test_report_files_and_csv(stress, tmp_path):
    _, metrics = stress
    result = write_report(metrics, tmp_path / "report")
    for name in FILES:
        assert (tmp_path / "report" / name).stat().st_size > 0, name
    assert not [p for p in (tmp_path / "report").iterdir() if p.name.startswith(".")]      # no temporaries left
    with open(tmp_path / "report" / "metrics.csv", newline="") as handle:
        table = list(csv.reader(handle))
    assert tuple(table[0]) == COLUMNS
    assert len(table) - 1 == len(metrics.rows)
    index = {name: k for k, name in enumerate(COLUMNS)}
    methods = set(metrics.methods)
    for row in table[1:]:
        assert "nan" not in (cell.lower() for cell in row)
        if row[index["joint"]] != ALL:
            filled = JOINT_COLUMNS
        elif row[index["method"]] in methods:
            filled = MESH_COLUMNS
        else:
            filled = PAIR_COLUMNS
        for name in COLUMNS[3:]:
            assert (row[index[name]] != "") == (name in filled), (row, name)
            if name in filled:
                assert math.isfinite(float(row[index[name]]))
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary == result["summary"] == summarize(metrics)
    assert summary["closed"] is True
    assert summary["methods"]["lbs"]["collapse"]["joint"] in FOREARMS
    assert summary["methods"]["lbs"]["collapse"]["ratio"] < summary["methods"]["dqbs"]["collapse"]["ratio"]
    html = (tmp_path / "report" / "index.html").read_text()
    for name in ("volume.png", "collapse_bend.png", "collapse_twist.png", "worst_frames.png", "metrics.csv"):
        assert name in html
    text = summary_table(summary)
    print(text)
    assert text.splitlines()[1].startswith("lbs") and "wrist" in text.splitlines()[1]


def test_unknown_joint_is_an_error(sample):
    skeleton, mesh = sample
    with pytest.raises(MocapskinError, match="unknown joint"):
        measure(skeleton, rest_motion(skeleton), bind(skeleton, mesh, align="none"), joints=("lelbow",))


# --------------------------------------------------------------------- the two-joint cylinder


def cylinder_setup():
    """Skeleton root -> upper (0..1 along X) -> lower (1..2), the cylinder mesh and test_deform's weights."""
    vertices, faces = cylinder()
    names = ("root", "upper", "lower")
    skeleton = Skeleton(
        names=names, parents=np.array([-1, 0, 1]),
        directions=np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0]]), lengths=np.array([0.0, 1.0, 1.0]),
        axis_angles=np.zeros((3, 3)), axis_orders=("XYZ",) * 3,
        dofs=(("rx", "ry", "rz"), ("rx", "ry", "rz"), ("rx", "ry", "rz")),
        limits=tuple(np.zeros((3, 2)) for _ in names), root_order=("tx", "ty", "tz", "rx", "ry", "rz"),
        root_position=np.zeros(3), length_scale=1.0)
    joints, weights = two_joint_binding(vertices)
    mesh = Mesh(vertices=vertices, face_offsets=np.arange(0, 3 * len(faces) + 1, 3), face_vertices=faces.ravel())
    binding = Binding(mesh=mesh, bind_world=bind_pose(skeleton)[0], mesh_from_skeleton=np.eye(4),
                      weights=SkinWeights(joints=joints + 1, weights=weights, joint_names=names))
    return skeleton, binding


def lower_motion(rotvecs_deg) -> Motion:
    """Frames rotating bone 'lower' by Euler rx, ry, rz (degrees; small enough to read as a rotation vector
    when only one is non-zero)."""
    angles = np.zeros((len(rotvecs_deg), 3, 3))
    angles[:, 2] = np.radians(rotvecs_deg)
    return Motion(frame_numbers=np.arange(1, len(rotvecs_deg) + 1), root_translation=np.zeros((len(angles), 3)),
                  angles=angles)


def test_cylinder_rig_reproduces_test_deform_transforms():
    skeleton, binding = cylinder_setup()
    for rotvec in ([180, 0, 0], [0, 0, 150]):
        motion = lower_motion([rotvec])
        world, _ = forward_kinematics(skeleton, motion.root_translation, motion.angles)
        T = skinning_transforms(world, binding.bind_world)[:, 1:]
        np.testing.assert_allclose(T, child_rotation(np.radians(rotvec)), atol=1e-12)


def test_cylinder_collapse_ratio_at_180_degree_twist():
    skeleton, binding = cylinder_setup()
    metrics = measure(skeleton, lower_motion([[180, 0, 0], [90, 0, 0], [0, 0, 150]]), binding, joints=("lower",))
    lbs, dqbs = metrics.select("lbs", "lower"), metrics.select("dqbs", "lower")
    print(f"cylinder collapse ratio at 180 deg twist: LBS {lbs['collapse_ratio'][0]:.3f}, "
          f"DQBS {dqbs['collapse_ratio'][0]:.3f}; at 90: LBS {lbs['collapse_ratio'][1]:.3f}")
    assert lbs["collapse_ratio"][0] < 0.1
    assert dqbs["collapse_ratio"][0] > 0.9
    # On paper: an even blend of identity and a twist by theta has radius |cos(theta / 2)|.
    np.testing.assert_allclose(lbs["collapse_ratio"][1], math.cos(math.radians(45)), atol=1e-3)
    np.testing.assert_allclose(np.abs(lbs["twist_deg"][:2]), [180, 90], atol=1e-6)
    np.testing.assert_allclose(lbs["bend_deg"], [0, 0, 150], atol=1e-6)
    np.testing.assert_allclose(lbs["twist_deg"][2], 0, atol=1e-6)
    # The bend: LBS loses local volume, DQBS keeps it within a few percent.
    assert lbs["local_volume_ratio"][2] < dqbs["local_volume_ratio"][2] - 0.05
    assert abs(dqbs["local_volume_ratio"][2] - 1) < 0.05
    assert metrics.closed


def test_streaming_in_small_chunks_gives_the_same_table():
    skeleton, binding = cylinder_setup()
    motion = lower_motion(np.linspace([0, 0, 0], [170, 0, 120], 23))
    whole = measure(skeleton, motion, binding, joints=("lower",))
    chunked = measure(skeleton, motion, binding, joints=("lower",), chunk_frames=4)
    assert whole.rows.dtype == chunked.rows.dtype
    for name in COLUMNS:
        np.testing.assert_array_equal(whole.rows[name], chunked.rows[name])


# --------------------------------------------------------------------------- geometry pieces


def test_capped_volume_of_an_open_tube_is_exact_and_rigid():
    vertices, faces = cylinder(radius=0.1, length=2.0, rings=5, segments=64)
    tube = faces[(faces < len(vertices) - 2).all(axis=1)]     # drop the end caps: two open rings
    assert is_closed(faces) and not is_closed(tube)
    closed, loop_means = capped_triangles(tube, len(vertices) - 2)
    assert loop_means.shape[0] == 2
    points = vertices[:-2]
    polygon = 0.5 * 64 * 0.1 ** 2 * math.sin(2 * math.pi / 64)  # the inscribed 64-gon's area
    np.testing.assert_allclose(capped_volumes(points, closed, loop_means), polygon * 2.0, rtol=1e-12)
    rng = np.random.default_rng(11)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    moved = points @ q.T + rng.normal(size=3)
    np.testing.assert_allclose(capped_volumes(moved, closed, loop_means), polygon * 2.0, rtol=1e-12)


def test_global_rigid_motion_leaves_the_figures_unchanged():
    skeleton, binding = cylinder_setup()
    local = np.array([[120.0, 0, 0], [0, 30, 140], [170, 0, 20]])
    motion = lower_motion(local)
    still = measure(skeleton, motion, binding, joints=("lower",))
    rng = np.random.default_rng(12)
    root = np.radians(rng.uniform(-180, 180, size=(3, 3)))
    moved = Motion(frame_numbers=motion.frame_numbers, root_translation=rng.normal(size=(3, 3)),
                   angles=motion.angles.copy())
    moved.angles[:, 0] = root
    moved = measure(skeleton, moved, binding, joints=("lower",))
    for name in COLUMNS[3:]:
        np.testing.assert_allclose(moved.rows[name], still.rows[name], atol=2e-5, err_msg=name)


def test_methods_are_checked():
    skeleton, binding = cylinder_setup()
    for methods in ((), ("lbs", "lbs"), ("lbs", "cors")):
        with pytest.raises(MocapskinError, match="skinning methods"):
            measure(skeleton, lower_motion([[0, 0, 0]]), binding, methods=methods)


def test_an_unwelded_copy_of_the_body_measures_like_the_body(sample):
    """The body as a triangle soup (every triangle with its own three corners, as an STL stores
    it): smoothing and the metrics see one surface through coincident corners, so it is closed
    and the whole-mesh volume equals the welded body's to float32 rounding (bound with the same
    pose, --align none); joint regions, chosen by vertex, count the copied corners several times
    and move by < 0.005 (of the rest value 1)."""
    from skinning.geometry import triangulate

    skeleton, mesh = sample
    triangles = triangulate(mesh.face_offsets, mesh.face_vertices)
    soup = Mesh(vertices=mesh.vertices[triangles].reshape(-1, 3),
                face_offsets=np.arange(0, 3 * len(triangles) + 1, 3, dtype=np.int64),
                face_vertices=np.arange(3 * len(triangles), dtype=np.int64))
    motion = load_amc(SAMPLES / "stress.amc", skeleton).frames_between(121, 481, 120)
    welded = measure(skeleton, motion, bind(skeleton, mesh, align="none"), ("lbs",))
    unwelded = measure(skeleton, motion, bind(skeleton, soup, align="none"), ("lbs",))
    assert welded.closed and unwelded.closed
    assert len(welded.rows) == len(unwelded.rows)
    for column, rtol, atol in (("volume_ratio", 1e-4, 0), ("local_volume_ratio", 0, 5e-3), ("collapse_ratio", 0, 5e-3)):
        a, b = welded.rows[column], unwelded.rows[column]
        both = np.isfinite(a)
        np.testing.assert_array_equal(both, np.isfinite(b))
        np.testing.assert_allclose(b[both], a[both], rtol=rtol, atol=atol, err_msg=column)
