"""The tear measure (torn edges, largest stretch) and the report's rendered worst frames."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image
from test_metrics import cylinder_setup, hand_metrics, lower_motion, sink_context

from skinning import render
from skinning.metrics import ALL, measure, mesh_figures, mesh_reference
from skinning.report import MetricsSink, summarize, summary_table, write_report
from skinning.sinks import run
from skinning.stream import frames
from skinning.thumbnails import CRITERIA, thumbnail_names
from skinning.types import SkinWeights

from conftest import needs_gl


def test_tear_measure_of_a_hand_stretched_square():
    """A unit square of two triangles, its corner (1, 1) pulled to (3, 1): edges 0-1 and 0-3 keep
    their length 1, 1-2 becomes sqrt 5 (x2.24), 2-3 becomes 3 (x3), the diagonal 0-2 sqrt 10 over
    sqrt 2 (x2.24): 3 of 5 edges torn, the largest stretch 3."""
    rest = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    pulled = rest.copy()
    pulled[2] = (3, 1, 0)
    reference = mesh_reference(rest, triangles)
    _, _, _, tear, stretch = mesh_figures(np.stack([rest, pulled]), reference)
    np.testing.assert_allclose(tear, [0.0, 3 / 5])
    np.testing.assert_allclose(stretch, [1.0, 3.0])
    # Exactly twice the rest length is not torn; a bit more is: the top side lifted to y = 2 doubles
    # 1-2 and 0-3 (the diagonal 0-2 becomes sqrt 5 over sqrt 2, x1.58).
    for top, torn in ((2.0, 0.0), (2.001, 2 / 5)):
        lifted = rest.copy()
        lifted[2:, 1] = top
        _, _, _, tear, stretch = mesh_figures(lifted[None], reference)
        assert tear[0] == pytest.approx(torn) and stretch[0] == pytest.approx(top)


def rigid_cylinder():
    """The metrics tests' cylinder, each vertex wholly its nearest bone's: bending tears the ring
    at the joint."""
    skeleton, binding = cylinder_setup()
    x = binding.mesh.vertices[:, 0]
    joints = np.where(x > 1.0, 2, 1)[:, None]
    weights = SkinWeights(joints=joints, weights=np.ones((len(x), 1)), joint_names=binding.weights.joint_names)
    return skeleton, replace(binding, weights=weights)


def test_tear_columns_of_the_table_match_a_loop_over_the_edges():
    skeleton, binding = rigid_cylinder()
    motion = lower_motion(np.linspace([0, 0, 0], [0, 0, 150], 6))
    metrics = measure(skeleton, motion, binding, joints=("lower",))
    rest = binding.mesh.vertices
    faces = binding.mesh.face_vertices.reshape(-1, 3)
    edges = sorted({tuple(sorted((int(f[k]), int(f[(k + 1) % 3])))) for f in faces for k in range(3)})
    for chunk in frames(skeleton, motion, binding, metrics.methods):
        for method in metrics.methods:
            rows = metrics.select(method, ALL)
            for f, p in enumerate(np.asarray(chunk.points[method], dtype=np.float64)):
                ratios = [np.linalg.norm(p[a] - p[b]) / np.linalg.norm(rest[a] - rest[b]) for a, b in edges]
                assert rows["tear_fraction"][f] == pytest.approx(np.mean(np.array(ratios) > 2.0), abs=1e-12)
                assert rows["max_stretch"][f] == pytest.approx(max(ratios), rel=1e-5)
    lbs = metrics.select("lbs", ALL)
    assert lbs["tear_fraction"][0] == 0 and lbs["max_stretch"][0] == pytest.approx(1.0, abs=1e-5)
    assert lbs["tear_fraction"][-1] > 0                     # the rigid joint opens at 150 deg
    assert np.isnan(metrics.select("lbs", "lower")["tear_fraction"]).all()     # joint rows: not theirs


def test_summary_and_page_carry_the_tear_measure(tmp_path):
    metrics = hand_metrics()
    rows = metrics.rows.copy()
    mesh = rows["joint"] == ALL
    lbs = mesh & (rows["method"] == "lbs")
    rows["tear_fraction"][lbs] = (0.0, 0.002, 0.0123, 0.002)
    rows["max_stretch"][lbs] = (1.1, 2.5, 2.4, 3.25)
    dqbs = mesh & (rows["method"] == "dqbs")
    rows["tear_fraction"][dqbs] = 0.0
    rows["max_stretch"][dqbs] = (1.0, 1.2, 1.9, 1.5)
    folded = (rows["method"] == "dqbs") & (rows["joint"] == "lradius")
    rows["folded_fraction"][folded] = (0.0, 0.01, 0.03, 0.02)
    metrics = replace(metrics, rows=rows)
    summary = summarize(metrics)
    assert summary["methods"]["dqbs"]["fold"] == {"fraction": 0.03, "joint": "lradius", "frame": 3}
    assert summary["methods"]["lbs"]["fold"] is None                    # never measured
    assert summary["methods"]["lbs"]["tear"] == {"fraction": 0.0123, "frame": 3, "torn_frames": 3,
                                                 "stretch": 3.25, "stretch_frame": 4}
    assert summary["methods"]["dqbs"]["tear"] == {"fraction": 0.0, "frame": 1, "torn_frames": 0,
                                                  "stretch": 1.9, "stretch_frame": 3}
    text = summary_table(summary)
    lbs_line = next(line for line in text.splitlines() if line.startswith("lbs"))
    assert "1.23% @3 (3 fr)" in lbs_line and "x3.25 @4" in lbs_line
    assert "most torn edges" in text.splitlines()[0]
    write_report(metrics, tmp_path)
    page = (tmp_path / "index.html").read_text()
    assert "most torn edges" in page and "x3.25 @4" in page and "3.00% lradius @3" in page
    assert "Worst frames, rendered" not in page                      # no thumbnails asked for


def cylinder_clip():
    skeleton, binding = cylinder_setup(scale=10.0)
    return skeleton, lower_motion(np.linspace([0, 0, 0], [170, 0, 120], 11)), binding


@needs_gl()
def test_metrics_sink_renders_the_worst_frames(tmp_path):
    skeleton, motion, binding = cylinder_clip()
    directory = tmp_path / "r"
    sink = MetricsSink(directory, joints=("lower",))
    context = sink_context(skeleton, motion, binding)
    names = thumbnail_names(("lbs", "dqbs"))
    assert sink.plan(context.job)[-len(names):] == [str(directory / n) for n in names]
    (summary,) = run([sink], context, chunk_frames=4)        # several chunks: the worst kept across them
    written = json.loads((directory / "summary.json").read_text())
    page = (directory / "index.html").read_text()
    assert "Worst frames, rendered" in page and "not rendered" not in page
    for name in names:
        with Image.open(directory / name) as image:
            assert image.size == (320, 240) and image.mode == "RGB"
            pixels = np.asarray(image)
        assert pixels.std() > 5                                # something was drawn
        assert f'src="{name}"' in page
    for method in ("lbs", "dqbs"):
        tear, collapse = written["methods"][method]["tear"], written["methods"][method]["collapse"]
        assert f"{method}: largest edge stretch x{tear['stretch']:.2f} @{tear['stretch_frame']}" in page
        assert f"{method}: lowest collapse ratio {collapse['ratio']:.3f} lower @{collapse['frame']}" in page
    assert summary.files == 7 + len(names)
    assert len(CRITERIA) == 3
    # A later report into the folder without them (or with other methods) leaves none of these
    # close-ups behind; a file of the user's with a near name stays.
    (directory / "worst_frames_notes.png").write_bytes(b"mine")
    run([MetricsSink(directory, joints=("lower",), thumbnails=False)], context)
    assert not [n for n in names if (directory / n).exists()]
    assert (directory / "worst_frames_notes.png").read_bytes() == b"mine" and (directory / "worst_frames.png").exists()


def test_without_gl_the_page_says_why_and_nothing_else_changes(tmp_path, monkeypatch):
    def broken(pyrender, width, height):
        raise RuntimeError("OSMesaCreateContextAttribs returned NULL")

    monkeypatch.setattr(render.platform, "_new_offscreen", broken)
    skeleton, motion, binding = cylinder_clip()
    directory = tmp_path / "r"
    try:
        run([MetricsSink(directory, joints=("lower",))], sink_context(skeleton, motion, binding))
    finally:
        monkeypatch.undo()
    page = (directory / "index.html").read_text()
    assert "thumbnails not rendered: " in page and "libosmesa6" in page
    assert not list(directory.glob("worst_*_*.png"))
    plain = tmp_path / "plain"
    run([MetricsSink(plain, joints=("lower",), thumbnails=False)], sink_context(skeleton, motion, binding))
    assert (plain / "summary.json").read_text() == (directory / "summary.json").read_text()
    assert "Worst frames, rendered" not in (plain / "index.html").read_text()


def test_fold_measure_against_a_loop_over_the_triangles():
    """With a sharp cross-fade (0.1 of a bone) DQBS's bulge folds the inside of a 170 deg bend and the
    LBS candy wrapper turns triangles over at a 180 deg twist; counted here triangle by triangle with
    the bones' rotations from the motion's angles (scipy), not from the kinematics."""
    from scipy.spatial.transform import Rotation
    from test_deform import two_joint_binding

    from skinning.metrics import prepare

    skeleton, binding = cylinder_setup()
    joints, weights = two_joint_binding(binding.mesh.vertices, blend=0.1)
    binding = replace(binding, weights=SkinWeights(joints=joints + 1, weights=weights,
                                                   joint_names=binding.weights.joint_names))
    bends = [[0, 0, 0], [0, 0, 90], [0, 0, 170], [180, 0, 0]]
    motion = lower_motion(bends)
    metrics = measure(skeleton, motion, binding, joints=("lower",))
    (region,) = prepare(skeleton, binding, joints=("lower",)).regions
    for chunk in frames(skeleton, motion, binding, metrics.methods):
        for method in metrics.methods:
            measured = metrics.select(method, "lower")["folded_fraction"]
            for f, p in enumerate(np.asarray(chunk.points[method], dtype=np.float64)):
                child = Rotation.from_euler("xyz", bends[f], degrees=True).as_matrix()
                flipped = 0
                for tri, n0, on_child in zip(region.own_triangles, region.rest_normals, region.child_side):
                    a, b, c = p[region.vertices[tri]]
                    expected = child @ n0 if on_child else n0
                    flipped += float(np.dot(np.cross(b - a, c - a), expected) <= 0)
                assert measured[f] == pytest.approx(flipped / len(region.own_triangles), abs=1e-12)
    lbs, dqbs = (metrics.select(m, "lower")["folded_fraction"] for m in ("lbs", "dqbs"))
    print(f"folded triangles of the cylinder's joint: LBS {np.round(100 * lbs, 2)} %, DQBS {np.round(100 * dqbs, 2)} %")
    assert lbs[0] == dqbs[0] == 0 and dqbs[2] > lbs[2] and lbs[3] > 0


def test_fold_measure_is_zero_under_a_rigid_motion():
    skeleton, binding = cylinder_setup()
    F = 4
    angles = np.zeros((F, 3, 3))
    angles[:, 0] = np.radians([[0, 0, 0], [90, 0, 0], [30, 120, -60], [170, -40, 10]])      # the root only
    from skinning.types import Motion

    motion = Motion(frame_numbers=np.arange(1, F + 1), root_translation=np.ones((F, 3)), angles=angles)
    metrics = measure(skeleton, motion, binding, joints=("lower",))
    for method in metrics.methods:
        assert (metrics.select(method, "lower")["folded_fraction"] == 0).all()
