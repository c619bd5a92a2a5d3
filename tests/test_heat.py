"""Heat-diffusion weights (``bind --weights heat``): the solve against an independent dense one,
partition of unity, smoothness against the projection weights, pieces, degenerate input, files."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_deform import cylinder

from skinning import heat
from skinning import weights as W
from skinning.asfamc import load_asf
from skinning.bind import bind
from skinning.exchange.obj import read_obj
from skinning.exchange.weights import load_weights, save_weights
from skinning.geometry import triangulate, unique_edges
from skinning.kinematics import bone_ends

from conftest import ROOT, SAMPLES

#: Two bones along the cylinder's axis, short of its caps (no vertex lies on a bone).
STARTS = np.array([[0.1, 0.0, 0.0], [1.0, 0.0, 0.0]])
ENDS = np.array([[1.0, 0.0, 0.0], [1.9, 0.0, 0.0]])
NAMES = ("root", "upper", "lower")


def small_cylinder():
    return cylinder(radius=0.1, length=2.0, rings=21, segments=16)


def independent_heat(vertices, faces, starts, ends):
    """The issue's system, written out: a dense cotangent matrix from the triangles' angles
    (arccos of the corner vectors), barycentric areas, p = 1 on the nearest bone (halves on a tie),
    H = 1 / d^2, then one dense solve per bone of (-L + A H) w = A H p."""
    V, B = len(vertices), len(starts)
    L = np.zeros((V, V))
    area = np.zeros(V)
    for tri in faces:
        for k in range(3):
            o, i, j = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            u, v = vertices[i] - vertices[o], vertices[j] - vertices[o]
            angle = np.arccos(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
            L[i, j] += 0.5 / np.tan(angle)
            L[j, i] += 0.5 / np.tan(angle)
        a, b, c = vertices[tri]
        area[tri] += np.linalg.norm(np.cross(b - a, c - a)) / 6.0
    L -= np.diag(L.sum(axis=1))
    dist = np.zeros((V, B))
    for i in range(V):
        for b in range(B):
            d = ends[b] - starts[b]
            t = np.clip(np.dot(vertices[i] - starts[b], d) / np.dot(d, d), 0, 1)
            dist[i, b] = np.linalg.norm(vertices[i] - (starts[b] + t * d))
    nearest = dist.min(axis=1)
    p = (dist <= nearest[:, None] + 1e-12).astype(float)
    p /= p.sum(axis=1, keepdims=True)
    H = 1.0 / nearest ** 2
    return np.linalg.solve(-L + np.diag(area * H), (area * H)[:, None] * p)


def test_heat_weights_equal_an_independent_dense_solve():
    vertices, faces = small_cylinder()
    dense, nearest, stats = heat.heat_weights_dense(vertices, faces, STARTS, ENDS)
    expected = independent_heat(vertices, faces, STARTS, ENDS)
    assert stats == {"invisible": 0, "pieces": 1, "blind_pieces": 0}        # a convex tube sees both bones
    np.testing.assert_allclose(dense, expected, rtol=1e-8, atol=1e-10)
    # Partition of unity before any normalisation: the p_j sum to 1, so do the solutions.
    np.testing.assert_allclose(dense.sum(axis=1), 1.0, atol=1e-9)
    # The heat flows along the tube: the upper bone's weight falls monotonically along X.
    ring_x = vertices[:-2, 0].reshape(21, 16)[:, 0]
    upper = dense[:-2, 0].reshape(21, 16).mean(axis=1)
    assert (np.diff(upper[ring_x > 0.3]) < 0).all()
    assert upper[ring_x == 1.0] == pytest.approx(0.5, abs=1e-9)              # symmetric about the joint


def test_heat_weights_are_normalised_and_smoother_than_projection_weights():
    vertices, faces = small_cylinder()
    w = W.heat_weights(vertices, faces, np.r_[[[0, 0, 0]], STARTS], np.r_[[[0, 0, 0]], ENDS], NAMES, 2)
    assert w.joints.shape == (len(vertices), 2)
    assert (w.weights >= 0).all() and np.allclose(w.weights.sum(axis=1), 1.0, atol=1e-12)
    assert (np.diff(w.weights, axis=1) <= 0).all()
    assert set(np.unique(w.joints[w.weights > 0])) <= {1, 2}                 # the root has no bone
    projection = W.projection_weights(vertices, np.r_[[[0, 0, 0]], STARTS], np.r_[[[0, 0, 0]], ENDS], NAMES, 2)
    edges = unique_edges(faces)
    jump = {name: np.abs(np.diff(W.dense_weights(x)[edges], axis=1)).max()
            for name, x in (("heat", w), ("projection", projection))}
    print(f"largest weight jump across an edge of the tube: heat {jump['heat']:.3f}, "
          f"projection {jump['projection']:.3f}")
    # The 1D model of the tube, w'' = (w - p) / l^2 with l = radius / sqrt(c) and p stepping at the
    # joint, has w = 1 - exp(-|x - 1| / l) / 2 on each side: its steepest slope 1 / (2 l), so an
    # edge of length h along the tube changes by at most h / (2 l). (The heat fades over about a
    # limb radius; the paper's projection fades over 0.4 of a bone's length, wider on a thin tube.)
    h, radius = 0.1, 0.1
    assert jump["heat"] <= h / (2 * radius)


def test_a_disconnected_piece_a_lonely_vertex_and_a_degenerate_triangle_do_not_break_it():
    tube, faces = small_cylinder()
    # A closed box beside the tube near the lower bone: its segments to the bones leave the mesh,
    # so the piece sees no bone and falls back to the nearest one.
    box = np.array([[x, y, z] for x in (1.4, 1.6) for y in (0.4, 0.6) for z in (-0.1, 0.1)])
    box_faces = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
                          (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])
    n = len(tube)
    lonely = n + len(box)
    vertices = np.concatenate([tube, box, [[0.2, 0.3, 0.0]], [[1.0, 0.0, 0.1]] * 3])
    all_faces = np.concatenate([faces, box_faces + n, [[lonely + 1, lonely + 2, lonely + 3]]])
    dense, nearest, stats = heat.heat_weights_dense(vertices, all_faces, STARTS, ENDS)
    assert stats["pieces"] == 4 and stats["blind_pieces"] >= 1
    assert np.isfinite(dense).all() and (dense >= 0).all()
    alone, _, _ = heat.heat_weights_dense(tube, faces, STARTS, ENDS)
    np.testing.assert_allclose(dense[:n], alone, rtol=1e-7, atol=1e-9)    # pieces do not exchange heat
    assert (dense[n:n + 8].argmax(axis=1) == 1).all()                       # the box: the lower bone's
    np.testing.assert_allclose(dense[lonely], [1.0, 0.0], atol=1e-9)        # on no triangle: its nearest bone
    w = W.heat_weights(vertices, all_faces, np.r_[[[0, 0, 0]], STARTS], np.r_[[[0, 0, 0]], ENDS], NAMES, 2)
    assert np.allclose(w.weights.sum(axis=1), 1.0) and (w.weights >= 0).all()


def test_welded_copies_get_the_same_weights():
    vertices, faces = small_cylinder()
    # Split the tube along a seam: ring vertex 0 of every ring duplicated, the faces on one side
    # of the seam using the copies (as a glTF split at UV seams).
    seam = np.flatnonzero(np.isclose(vertices[:, 1], 0.1) & np.isclose(vertices[:, 2], 0.0))
    copies = np.arange(len(vertices), len(vertices) + len(seam))
    split = vertices.copy()
    split = np.concatenate([split, vertices[seam]])
    remap = np.arange(len(vertices))
    remap[seam] = copies
    side = (vertices[faces][:, :, 2] < 0).any(axis=1)
    faces = faces.copy()
    faces[side] = remap[faces[side]]
    dense, _, stats = heat.heat_weights_dense(split, faces, STARTS, ENDS)
    assert stats["pieces"] == 1
    np.testing.assert_array_equal(dense[seam], dense[copies])


def test_visibility_on_the_voxel_grid():
    vertices, faces = small_cylinder()
    grid = heat.inside_grid(vertices, faces, 64)
    inside, origin, step = grid
    cell = np.rint((np.array([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0], [3.0, 0, 0]]) - origin) / step).astype(int)
    cell = np.clip(cell, 0, np.array(inside.shape) - 1)
    assert inside[tuple(cell[0])] and not inside[tuple(cell[1])] and not inside[tuple(cell[2])]
    points = np.array([[1.5, 0.1, 0.0], [1.5, 0.6, 0.0]])
    closest = np.array([[[1.0, 0, 0], [1.5, 0, 0]], [[1.0, 0, 0], [1.5, 0, 0]]])
    visible = heat.visible_bones(points, closest, grid)
    assert visible[0].all() and not visible[1].any()          # the second point is outside the tube


def test_cotangent_laplacian_of_a_flat_grid_is_the_five_point_stencil():
    """On a unit grid of right triangles the cotangent weights are those of the 5-point Laplacian."""
    n = 5
    xy = np.array([(x, y, 0.0) for y in range(n) for x in range(n)], dtype=float)
    faces = []
    for y in range(n - 1):
        for x in range(n - 1):
            a, b, c, d = y * n + x, y * n + x + 1, (y + 1) * n + x, (y + 1) * n + x + 1
            faces += [(a, b, d), (a, d, c)]
    L, areas = heat.cotangent_laplacian(xy, np.array(faces))
    centre = 2 * n + 2
    row = L.toarray()[centre]
    assert row[centre] == pytest.approx(-4.0)
    for k in (centre - 1, centre + 1, centre - n, centre + n):
        assert row[k] == pytest.approx(1.0)
    assert np.abs(np.delete(row, [centre, centre - 1, centre + 1, centre - n, centre + n])).max() < 1e-12
    assert areas[centre] == pytest.approx(1.0) and areas.sum() == pytest.approx((n - 1) ** 2)
    # A degenerate (zero-area) triangle adds nothing.
    L2, _ = heat.cotangent_laplacian(np.r_[xy, [[9.0, 9, 0]] * 3], np.r_[faces, [[25, 26, 27]]])
    np.testing.assert_allclose(L2.toarray()[:25, :25], L.toarray())


def test_sample_body_heat_weights_are_smoother_than_projection_weights():
    skeleton = load_asf(SAMPLES / "sample.asf")
    mesh = read_obj(SAMPLES / "body.obj")
    jumps = {}
    for method in ("projection", "heat"):
        binding = bind(skeleton, mesh, weights=method, smooth=0)
        w = binding.weights
        assert (w.weights >= 0).all() and np.allclose(w.weights.sum(axis=1), 1.0)
        edges = unique_edges(triangulate(mesh.face_offsets, mesh.face_vertices))
        jumps[method] = np.abs(np.diff(W.dense_weights(w)[edges], axis=1)).max(axis=(1, 2))
    print({m: (float(np.percentile(j, 99)), float(j.max())) for m, j in jumps.items()})
    assert np.percentile(jumps["heat"], 99) < np.percentile(jumps["projection"], 99)
    assert jumps["heat"].max() < jumps["projection"].max()


def test_cli_bind_heat_saves_weights_that_load_back(tmp_path):
    out = tmp_path / "w.npz"
    result = subprocess.run([sys.executable, "-m", "cli.main", "parse", "samples/sample.asf", "samples/walk.amc",
                             "--frames", "1:3", "bind", "samples/body.obj", "--weights", "heat", "--save-weights",
                             str(out)], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    skeleton = load_asf(SAMPLES / "sample.asf")
    mesh = read_obj(SAMPLES / "body.obj")
    binding = bind(skeleton, mesh, weights="heat")
    loaded = load_weights(out, skeleton.names, mesh.n_vertices)
    np.testing.assert_array_equal(loaded.joints, binding.weights.joints)
    np.testing.assert_allclose(loaded.weights, binding.weights.weights, rtol=0, atol=1e-15)
    again = tmp_path / "again.npz"
    save_weights(again, loaded)
    assert load_weights(again, skeleton.names, mesh.n_vertices).weights.tobytes() == loaded.weights.tobytes()
    rig = binding.rig(skeleton)
    assert bone_ends(rig, binding.bind_world).shape == (skeleton.n_joints, 3)


@settings(deadline=None, max_examples=6, derandomize=True)
@given(rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3), scale=st.floats(0.01, 100.0),
       shift=st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3))
def test_heat_weights_do_not_depend_on_where_the_character_stands_or_its_units(rotvec, scale, shift):
    """A similarity applied to the mesh and the bones leaves the weights as they were: H = c / d^2 and
    the area-normalised Laplacian both scale by 1 / s^2 (the voxel grid turns with the mesh; the tube
    is convex, so every vertex sees both bones whatever the grid)."""
    from scipy.spatial.transform import Rotation

    vertices, faces = small_cylinder()
    R = Rotation.from_rotvec(rotvec).as_matrix()

    def move(p):
        return scale * p @ R.T + np.asarray(shift)

    reference, _, _ = heat.heat_weights_dense(vertices, faces, STARTS, ENDS)
    moved, _, stats = heat.heat_weights_dense(move(vertices), faces, move(STARTS), move(ENDS))
    assert stats["invisible"] == 0
    np.testing.assert_allclose(moved, reference, atol=1e-7)


def test_a_vertex_only_on_degenerate_triangles_that_sees_no_bone():
    """A sliver from a tube vertex out into the air: the two outer corners see no bone and lie on no
    triangle with an area (an empty Laplacian row, no heat: a singular system if they counted as
    part of the tube); each is weighted as a piece of its own (its nearest bone), and the tube's
    weights do not change."""
    tube, faces = small_cylinder()
    n = len(tube)
    k = int(np.flatnonzero(np.isclose(tube[:, 0], 1.6) & np.isclose(tube[:, 1], 0.1))[0])
    sliver = tube[k] + np.array([[0.0, 0.4, 0.0], [0.0, 0.8, 0.0]])                  # collinear with it
    vertices = np.concatenate([tube, sliver])
    all_faces = np.concatenate([faces, [[k, n, n + 1]]])
    dense, _, stats = heat.heat_weights_dense(vertices, all_faces, STARTS, ENDS)
    assert stats["invisible"] == 2
    np.testing.assert_allclose(dense[n:], [[0.0, 1.0]] * 2, atol=1e-9)
    alone, _, _ = heat.heat_weights_dense(tube, faces, STARTS, ENDS)
    np.testing.assert_allclose(dense[:n], alone, rtol=1e-7, atol=1e-9)
