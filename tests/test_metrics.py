"""Skinning artefacts measured: the sample's stress clip (LBS collapses at 150 deg bends and 170 deg
twists, DQBS does not), neutrality of the rest pose, the report files, the collapse ratio and the
distances between methods (in metres) on the two-joint cylinder of test_deform, whose answers are
known on paper, the summary's extremes against hand-built tables, and the metrics sink."""

from __future__ import annotations

import csv
import json
import math
import os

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
    ROW_DTYPE,
    Metrics,
    capped_triangles,
    capped_volumes,
    is_closed,
    measure,
)
from skinning.report import (
    FILES,
    MetricsSink,
    collapse_figure,
    collapse_panels,
    summarize,
    summary_table,
    write_report,
)
from skinning.sinks import Context, Job, Sink, run
from skinning.stream import Chunk, frames
from skinning.types import Binding, Mesh, Motion, Skeleton, SkinWeights

from conftest import SAMPLES

ELBOWS, FOREARMS = ("lradius", "rradius"), ("lwrist", "rwrist")


@pytest.fixture(scope="module")
def sample():
    skeleton = load_asf(SAMPLES / "sample.asf")
    return skeleton, read_obj(SAMPLES / "body.obj")


@pytest.fixture(scope="module")
def stress_binding(sample):
    skeleton, mesh = sample
    return load_amc(SAMPLES / "stress.amc", skeleton).frames_between(step=8), bind(skeleton, mesh)


@pytest.fixture(scope="module")
def stress(sample, stress_binding):
    skeleton, _ = sample
    motion, binding = stress_binding
    return motion, measure(skeleton, motion, binding)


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
                                       ("volume_ratio", 1, 1e-6), ("max_distance_m", 0, 1e-6),
                                       ("mean_distance_m", 0, 1e-6),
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


def cylinder_setup(scale: float = 1.0, metres_per_unit: float = 1.0):
    """Skeleton root -> upper (0..1 along X) -> lower (1..2), the cylinder mesh and test_deform's weights.

    ``scale``: mesh units per skeleton unit (the mesh and the bind pose scaled by it, as an
    aligned binding is); ``metres_per_unit``: the skeleton's metres per unit."""
    vertices, faces = cylinder()
    names = ("root", "upper", "lower")
    skeleton = Skeleton(
        names=names, parents=np.array([-1, 0, 1]),
        directions=np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0]]), lengths=np.array([0.0, 1.0, 1.0]),
        axis_angles=np.zeros((3, 3)), axis_orders=("XYZ",) * 3,
        dofs=(("rx", "ry", "rz"), ("rx", "ry", "rz"), ("rx", "ry", "rz")),
        limits=tuple(np.zeros((3, 2)) for _ in names), root_order=("tx", "ty", "tz", "rx", "ry", "rz"),
        root_position=np.zeros(3), length_scale=1.0, metres_per_unit=metres_per_unit)
    joints, weights = two_joint_binding(vertices)
    mesh = Mesh(vertices=scale * vertices, face_offsets=np.arange(0, 3 * len(faces) + 1, 3),
                face_vertices=faces.ravel())
    mesh_from_skeleton = np.diag([scale, scale, scale, 1.0])
    binding = Binding(mesh=mesh, bind_world=mesh_from_skeleton @ bind_pose(skeleton)[0],
                      mesh_from_skeleton=mesh_from_skeleton, scale=scale,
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


# ------------------------------------------------------------------ distances between methods


@pytest.mark.parametrize("scale, metres_per_unit", [(1.0, 1.0), (10.0, 1.0), (10.0, 0.0254 / 0.45)])
@pytest.mark.parametrize("theta_deg", [120.0, 170.0])
def test_distances_between_methods_are_metres(scale, metres_per_unit, theta_deg):
    """A twist by theta about the cylinder's axis at the joint, on paper, per vertex of child share
    w: LBS moves its radial offset r to r ((1 - w) + w e^{i theta}) (complex plane across the
    axis), DQBS turns it by phi = 2 atan2(w sin(theta / 2), (1 - w) + w cos(theta / 2)); neither
    moves it along the axis. In metres r is 0.1 skeleton units, whatever the mesh's unit."""
    skeleton, binding = cylinder_setup(scale, metres_per_unit)
    metrics = measure(skeleton, lower_motion([[theta_deg, 0, 0]]), binding, joints=("lower",))
    vertices, _ = cylinder()
    w = np.clip((vertices[:, 0] - 0.8) / 0.4, 0, 1)                   # test_deform's cross-fade
    w[-2:] = 0                                                      # the caps' centres lie on the axis
    radius = np.where(np.arange(len(vertices)) < len(vertices) - 2, 0.1, 0.0)
    theta = math.radians(theta_deg)
    phi = 2 * np.arctan2(w * math.sin(theta / 2), (1 - w) + w * math.cos(theta / 2))
    distance = radius * np.abs((1 - w) + w * np.exp(1j * theta) - np.exp(1j * phi)) * metres_per_unit
    pair = metrics.select("lbs-dqbs", ALL)
    print(f"twist {theta_deg:.0f} deg, mesh scale {scale}: largest distance {pair['max_distance_m'][0]:.6f} m "
          f"(on paper {distance.max():.6f}), mean {pair['mean_distance_m'][0]:.6f} m ({distance.mean():.6f})")
    assert metrics.metres_per_mesh_unit == pytest.approx(metres_per_unit / scale)
    np.testing.assert_allclose(pair["max_distance_m"], distance.max(), rtol=1e-5)
    np.testing.assert_allclose(pair["mean_distance_m"], distance.mean(), rtol=1e-5)
    summary = summarize(metrics)
    assert summary["distance_unit"] == "m"
    assert summary["pairs"]["lbs-dqbs"]["max_distance_m"]["value"] == pytest.approx(distance.max(), rel=1e-5)
    assert f"{distance.max():.4g} m" in summary_table(summary)


# --------------------------------------------------------- the summary: the largest loss and gain


def hand_table(rows) -> np.ndarray:
    """ROW_DTYPE rows from (frame, method, joint, {column: value}) tuples; other columns NaN."""
    out = np.zeros(len(rows), dtype=ROW_DTYPE)
    for name in COLUMNS[3:]:
        out[name] = np.nan
    for k, (frame, method, joint, values) in enumerate(rows):
        out["frame"][k], out["method"][k], out["joint"][k] = frame, method, joint
        for name, value in values.items():
            out[name][k] = value
    return out


def hand_metrics() -> Metrics:
    """Four frames: LBS loses volume, DQBS bulges (+9.7 % whole mesh at frame 3, +9 % at the right
    elbow at frame 2) and its smallest ratio is a gain; the forearms never bend."""
    volume = {"lbs": (0.98, 0.95, 1.01, 0.99), "dqbs": (1.00, 1.074, 1.097, 1.02)}
    local = {("lbs", "lradius"): (1.0, 0.81, 0.90, 1.02), ("lbs", "rradius"): (1.0, 0.85, 1.0, 1.0),
             ("lbs", "lwrist"): (1.0, 1.0, 0.7, 1.0),
             ("dqbs", "lradius"): (1.0, 1.05, 0.97, 1.0), ("dqbs", "rradius"): (1.0, 1.09, 1.0, 1.0),
             ("dqbs", "lwrist"): (1.0, 1.0, 0.99, 1.0)}
    bend = {"lradius": (0, 60, 150, 10), "rradius": (0, 90, 20, 0), "lwrist": (0, 1e-12, 0, 2e-12)}
    twist = {"lradius": (0, 0.1, 0.2, 0), "rradius": (0, 0, 0.1, 0), "lwrist": (0, 90, 170, -170)}
    rows = []
    for f in range(4):
        for method in ("lbs", "dqbs"):
            rows.append((f + 1, method, ALL, {"volume_ratio": volume[method][f], "edge_mean": 0.01, "edge_p99": 0.1}))
            for joint in ("lradius", "rradius", "lwrist"):
                rows.append((f + 1, method, joint, {"bend_deg": bend[joint][f], "twist_deg": twist[joint][f],
                                                    "local_volume_ratio": local[method, joint][f],
                                                    "collapse_ratio": local[method, joint][f]}))
        rows.append((f + 1, "lbs-dqbs", ALL, {"max_distance_m": 0.01 * (f + 1), "mean_distance_m": 0.001}))
    return Metrics(rows=hand_table(rows), closed=True, methods=("lbs", "dqbs"),
                   joints=("lradius", "rradius", "lwrist"), pairs=("lbs-dqbs",), metres_per_mesh_unit=0.1)


def test_summary_reports_the_largest_loss_and_the_largest_gain(tmp_path):
    metrics = hand_metrics()
    summary = summarize(metrics)
    dqbs, lbs = summary["methods"]["dqbs"], summary["methods"]["lbs"]
    assert dqbs["volume"]["highest"] == {"ratio": 1.097, "change": pytest.approx(0.097), "frame": 3}
    assert dqbs["volume"]["lowest"] == {"ratio": 1.0, "change": 0.0, "frame": 1}
    assert lbs["volume"]["lowest"] == {"ratio": 0.95, "change": pytest.approx(-0.05), "frame": 2}
    assert lbs["volume"]["highest"]["frame"] == 3
    assert dqbs["local_volume"]["highest"] == {"ratio": 1.09, "change": pytest.approx(0.09), "joint": "rradius",
                                               "frame": 2}
    assert dqbs["local_volume"]["lowest"] == {"ratio": 0.97, "change": pytest.approx(-0.03), "joint": "lradius",
                                              "frame": 3}
    assert lbs["local_volume"]["lowest"]["joint"] == "lwrist" and lbs["local_volume"]["lowest"]["frame"] == 3
    assert lbs["local_volume"]["highest"] == {"ratio": 1.02, "change": pytest.approx(0.02), "joint": "lradius",
                                              "frame": 4}
    assert summary["pairs"]["lbs-dqbs"] == {"max_distance_m": {"value": 0.04, "frame": 4},
                                            "mean_distance_m": pytest.approx(0.001)}
    text = summary_table(summary)
    print(text)
    dqbs_line = next(line for line in text.splitlines() if line.startswith("dqbs"))
    for cell in ("+0.0% @1", "+9.7% @3", "-3.0% lradius @3", "+9.0% rradius @2"):
        assert cell in dqbs_line
    assert "largest vertex distance 0.04 m @4" in text
    result = write_report(metrics, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == result["summary"]
    page = (tmp_path / "index.html").read_text()
    assert "volume highest" in page and "+9.7% @3" in page and "+9.0% rradius @2" in page
    assert "0.04 m" in page


def test_whole_mesh_volume_extremes_match_an_independent_volume(sample, stress_binding, stress):
    """The lowest and the highest whole-mesh ratio per method, against volumes summed here over
    the body's fan triangles (a . (b x c) / 6) of the skinned positions."""
    skeleton, mesh = sample
    motion, binding = stress_binding
    _, metrics = stress
    summary = summarize(metrics)
    offsets, corners = mesh.face_offsets, mesh.face_vertices
    triangles = np.array([(corners[a], corners[k], corners[k + 1])
                          for a, b in zip(offsets[:-1], offsets[1:]) for k in range(a + 1, b - 1)])

    def volume(p):
        a, b, c = p[..., triangles[:, 0], :], p[..., triangles[:, 1], :], p[..., triangles[:, 2], :]
        return np.einsum("...ti,...ti->...", a, np.cross(b, c)) / 6.0

    rest = volume(np.asarray(mesh.vertices, dtype=np.float64))
    ratios = {m: [] for m in metrics.methods}
    for chunk in frames(skeleton, motion, binding, metrics.methods):
        for m in metrics.methods:
            ratios[m].append(volume(chunk.points[m].astype(np.float64)) / rest)
    for m in metrics.methods:
        r = np.concatenate(ratios[m])
        entry = summary["methods"][m]["volume"]
        print(f"{m}: whole-mesh volume {100 * (r.min() - 1):+.2f}% @{motion.frame_numbers[r.argmin()]} "
              f"to {100 * (r.max() - 1):+.2f}% @{motion.frame_numbers[r.argmax()]}")
        assert entry["lowest"]["frame"] == motion.frame_numbers[r.argmin()]
        assert entry["highest"]["frame"] == motion.frame_numbers[r.argmax()]
        assert entry["lowest"]["ratio"] == pytest.approx(r.min(), rel=1e-9)
        assert entry["highest"]["ratio"] == pytest.approx(r.max(), rel=1e-9)
        assert entry["highest"]["change"] == pytest.approx(r.max() - 1, rel=1e-6)
    assert summary["methods"]["dqbs"]["volume"]["highest"]["change"] > 0     # DQBS bulges: the summary says so


# ---------------------------------------------------------------- plots of an angle that never moves


def test_an_angle_that_does_not_vary_is_not_plotted(tmp_path):
    metrics = hand_metrics()
    bend = {p.group: p for p in collapse_panels(metrics, "bend_deg")}
    twist = {p.group: p for p in collapse_panels(metrics, "twist_deg")}
    assert set(bend) == {"elbows", "forearms"}                        # no knee measured: no panel
    assert bend["elbows"].varies and (bend["elbows"].low, bend["elbows"].high) == (0, 150)
    assert not bend["forearms"].varies and "no variation" in bend["forearms"].note("bend_deg")
    assert twist["forearms"].varies and not twist["elbows"].varies    # elbows twist by 0.2 deg at most
    figure = collapse_figure(metrics, "bend_deg")
    elbows, forearms = figure.axes
    assert len(elbows.collections) == len(metrics.methods)            # one scatter per method
    assert not forearms.collections and any("no variation" in t.get_text() for t in forearms.texts)
    write_report(metrics, tmp_path)
    page = (tmp_path / "index.html").read_text()
    assert "forearms: no variation: bend 0.0 deg in every frame" in page
    bend_part, twist_part = page.split("Collapse against twist")
    assert "elbows: no variation" not in bend_part and "elbows: no variation: twist 0.1 deg" in twist_part


def test_the_stress_clips_wrist_does_not_bend(stress):
    """The sample's wrists turn about their own bone only (``dof ry`` along the bone's axis): on
    paper no swing, so the forearms' bend panel is not plotted; their twist and the elbows' bend are."""
    _, metrics = stress
    bend = {p.group: p for p in collapse_panels(metrics, "bend_deg")}
    twist = {p.group: p for p in collapse_panels(metrics, "twist_deg")}
    assert not bend["forearms"].varies and abs(bend["forearms"].high) < 1e-6
    assert bend["elbows"].varies and bend["knees"].varies and twist["forearms"].varies


# ---------------------------------------------------------------------------- the metrics sink


def sink_context(skeleton, motion, binding, methods=("lbs", "dqbs")) -> Context:
    job = Job(stem="clip", methods=methods, frame_numbers=motion.frame_numbers, fps=motion.fps)
    return Context(job=job, skeleton=skeleton, motion=motion, binding=binding)


def cylinder_clip():
    skeleton, binding = cylinder_setup(scale=10.0)
    return skeleton, lower_motion(np.linspace([0, 0, 0], [170, 0, 120], 11)), binding


def test_metrics_sink_writes_the_report_of_one_pass(tmp_path):
    skeleton, motion, binding = cylinder_clip()
    directory = tmp_path / "r"
    sink = MetricsSink(directory, joints=("lower",), thumbnails=False)
    assert sink.label == f"metrics {directory}" and sink.needs_skin
    context = sink_context(skeleton, motion, binding)
    assert sink.plan(context.job) == [os.path.join(directory, name) for name in FILES]
    assert not directory.exists()                                     # planning writes nothing
    (summary,) = run([sink], context, chunk_frames=4)
    written = json.loads((directory / "summary.json").read_text())
    assert written == summarize(measure(skeleton, motion, binding, joints=("lower",), chunk_frames=4))
    assert summary.label == sink.label and summary.frames == motion.n_frames and summary.files == len(FILES)
    assert summary.bytes == sum((directory / name).stat().st_size for name in FILES)
    assert summary.report == summary_table(written)
    assert written["metres_per_mesh_unit"] == pytest.approx(0.1)
    with open(directory / "metrics.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert tuple(header) == COLUMNS and "max_distance_m" in header


def test_metrics_sink_keeps_rows_not_the_chunks_arrays(tmp_path):
    """The stream reuses its arrays two chunks later: the sink must not keep them. (Compared with
    measure in the same chunks: BLAS may round a batch of another size differently in the last bit.)"""
    skeleton, motion, binding = cylinder_clip()
    sink = MetricsSink(tmp_path, joints=("lower",))
    sink.open(sink_context(skeleton, motion, binding))
    for chunk in frames(skeleton, motion, binding, ("lbs", "dqbs"), chunk_frames=3):
        own = Chunk(chunk.frame_numbers.copy(), chunk.joint_world.copy(),
                    {m: p.copy() for m, p in chunk.points.items()})
        sink.write(own)
        for array in (own.joint_world, *own.points.values()):
            array.fill(np.nan)                                        # what a reuse would do
    sink.close()
    assert json.loads((tmp_path / "summary.json").read_text()) == summarize(
        measure(skeleton, motion, binding, joints=("lower",), chunk_frames=3))


class Failing(Sink):
    label = "failing"
    needs_skin = False

    def write(self, chunk):
        raise MocapskinError("disk full")


def test_metrics_sink_abort_leaves_no_file(tmp_path, monkeypatch):
    skeleton, motion, binding = cylinder_clip()
    context = sink_context(skeleton, motion, binding)
    with pytest.raises(MocapskinError, match="disk full"):
        run([MetricsSink(tmp_path / "a", joints=("lower",)), Failing()], context)
    assert not (tmp_path / "a").exists() or not list((tmp_path / "a").iterdir())
    # A failure while the report is written (the last plot) leaves an earlier report as it was, and
    # no temporaries.
    run([MetricsSink(tmp_path / "b", joints=("lower",), thumbnails=False)], context)
    before = {name: (tmp_path / "b" / name).read_bytes() for name in FILES}
    import skinning.report

    def broken(metrics):
        raise MocapskinError("plot failed")

    monkeypatch.setattr(skinning.report, "worst_table_figure", broken)
    later = sink_context(skeleton, motion.select(np.arange(5)), binding)
    with pytest.raises(MocapskinError, match="plot failed"):
        run([MetricsSink(tmp_path / "b", joints=("lower",), thumbnails=False)], later)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted(FILES)
    assert {name: (tmp_path / "b" / name).read_bytes() for name in FILES} == before


def test_metrics_sink_refusals(tmp_path):
    skeleton, motion, binding = cylinder_clip()
    (tmp_path / "file").write_text("x")
    with pytest.raises(MocapskinError, match="not a directory"):
        MetricsSink(tmp_path / "file").check()
    with pytest.raises(MocapskinError, match="bind MESH skin"):
        MetricsSink(tmp_path / "r").open(sink_context(skeleton, motion, None, ()))
    with pytest.raises(MocapskinError, match="unknown joint"):
        MetricsSink(tmp_path / "r", joints=("elbow",)).open(sink_context(skeleton, motion, binding))
    assert not (tmp_path / "r").exists()


def test_distances_follow_the_binding_scale_not_the_mesh_numbers():
    """The same cylinder, its mesh in skeleton units or in tenths of them: one table in metres."""
    skeleton, motion, tenths = cylinder_clip()
    _, unit = cylinder_setup(1.0)
    a = measure(skeleton, motion, unit, joints=("lower",))
    b = measure(skeleton, motion, tenths, joints=("lower",))
    for name in PAIR_COLUMNS:
        np.testing.assert_allclose(b.rows[name], a.rows[name], rtol=1e-5, atol=1e-7, err_msg=name)


def test_the_table_is_as_wide_as_its_names():
    """The text columns fit the longest method and joint name exactly (the table is the metrics
    sink's memory), so a long BVH joint name is kept whole and CMU rows stay small."""
    from skinning.metrics import row_dtype

    cmu = row_dtype(["lbs", "dqbs", "lbs-dqbs"], ["all", "lhumerus", "rradius"])
    assert cmu["method"] == np.dtype("U8") and cmu["joint"] == np.dtype("U8") and cmu.itemsize < 200
    long_name = "mixamorig:LeftHandThumb1_twist_helper_joint"
    rows = np.zeros(1, dtype=row_dtype(["lbs"], ["all", long_name]))
    rows["joint"] = long_name
    assert rows["joint"][0] == long_name
