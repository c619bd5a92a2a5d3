"""Centre-of-rotation skinning (Le & Hodgins 2016): the centres and the per-frame blend against
plain per-vertex loops of the issue's formulas, its limits (one influence, the bind pose), the
compiled kernel against the numpy reference, and invariants (hypothesis, derandomised)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from skinning.cor import SIGMA, centres_of_rotation
from skinning.deform import skin
from skinning.errors import MocapskinError

BACKENDS = ["numpy", "compiled"]


def tube(rings=24, around=12, length=2.0, radius=0.25):
    """A closed-ish tube along x (rings of ``around`` vertices) and its (T, 3) triangles."""
    x = np.linspace(0.0, length, rings)
    a = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    vertices = np.stack([np.repeat(x, around), radius * np.tile(np.cos(a), rings),
                         radius * np.tile(np.sin(a), rings)], axis=1)
    triangles = []
    for r in range(rings - 1):
        for k in range(around):
            i, j = r * around + k, r * around + (k + 1) % around
            triangles += [(i, j, j + around), (i, j + around, i + around)]
    return vertices, np.asarray(triangles)


def tube_weights(vertices, joints=(0, 1, 2), bends=(0.7, 1.4), width=0.15):
    """Three bones along the tube, weights fading smoothly across each bend (some vertices keep
    one influence: the ends)."""
    x = vertices[:, 0]
    s1 = 1 / (1 + np.exp(-(x - bends[0]) / width * 6))
    s2 = 1 / (1 + np.exp(-(x - bends[1]) / width * 6))
    dense = np.stack([1 - s1, s1 * (1 - s2), s2], axis=1)
    dense[dense < 1e-3] = 0.0
    dense /= dense.sum(1, keepdims=True)
    order = np.argsort(-dense, axis=1)
    return np.asarray(joints)[order], np.take_along_axis(dense, order, axis=1)


def reference_centres(vertices, triangles, joints, weights, sigma=SIGMA):
    """The issue's formula, per vertex, over every triangle and every joint pair (V x T)."""
    J = int(joints.max()) + 1
    dense = np.zeros((len(vertices), J))
    np.add.at(dense, (np.arange(len(vertices))[:, None], joints), weights)
    corners = vertices[triangles]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    centroid = corners.mean(axis=1)
    w_t = dense[triangles].mean(axis=1)
    out = np.full((len(vertices), 3), np.nan)
    for i in range(len(vertices)):
        s = np.zeros(len(triangles))
        for j in range(J):
            for k in range(j + 1, J):
                s += (dense[i, j] * dense[i, k] * w_t[:, j] * w_t[:, k]
                      * np.exp(-(dense[i, j] * w_t[:, k] - dense[i, k] * w_t[:, j]) ** 2 / sigma ** 2))
        if (s * area).sum() > 0:
            out[i] = (s * area) @ centroid / (s * area).sum()
    return out


def random_rigid(rng, shape):
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = Rotation.random(int(np.prod(shape)), random_state=rng).as_matrix().reshape(shape + (3, 3))
    T[..., :3, 3] = rng.normal(size=shape + (3,))
    T[..., 3, 3] = 1.0
    return T


def reference_cor(rest, normals, joints, weights, transforms, centres):
    """Per vertex and frame, the issue's formulas with scipy's quaternions (x, y, z, w):
    q = normalised sum of w_k s_k q_k (s_k: the running sum's hemisphere, heaviest first),
    R = R(q); [R~ | t~] = sum w_k [R_k | t_k]; t = R~ p* + t~ - R p*; v' = R v + t; n' = R n."""
    F, V = len(transforms), len(rest)
    points, turned = np.zeros((F, V, 3)), np.zeros((F, V, 3))
    for f in range(F):
        for v in range(V):
            q = np.zeros(4)
            blend = np.zeros((3, 4))
            for k in range(joints.shape[1]):
                T = transforms[f, joints[v, k]]
                qk = Rotation.from_matrix(T[:3, :3]).as_quat()
                if k and q @ qk < 0:
                    qk = -qk
                q += weights[v, k] * qk
                blend += weights[v, k] * T[:3]
            R = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
            c = rest[v] if np.isnan(centres[v]).any() else centres[v]
            t = blend[:, :3] @ c + blend[:, 3] - R @ c
            points[f, v] = R @ rest[v] + t
            turned[f, v] = R @ normals[v]
    return points, turned


# ------------------------------------------------------------------------------- the centres


def test_centres_equal_a_plain_loop_of_the_formula_on_a_tube():
    vertices, triangles = tube()
    joints, weights = tube_weights(vertices)
    expected = reference_centres(vertices, triangles, joints, weights)
    got = centres_of_rotation(vertices, triangles, joints, weights)
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    assert np.isnan(got[:, 0]).sum() == (weights[:, 1] == 0).sum() > 0         # one influence: no centre
    np.testing.assert_allclose(got, expected, atol=1e-5, equal_nan=True)
    # the centres of a tube's bend lie on its axis, between the bones
    inside = ~np.isnan(got[:, 0])
    assert np.abs(got[inside, 1:]).max() < 0.05


def test_centres_equal_a_plain_loop_on_random_weights_and_triangles():
    rng = np.random.default_rng(7)
    V, T, J, K = 80, 150, 6, 4
    vertices = rng.normal(size=(V, 3))
    triangles = rng.integers(0, V, (T, 3))
    joints = np.stack([rng.choice(J, K, replace=False) for _ in range(V)])
    weights = rng.random((V, K)) ** 2
    weights[:8, 1:] = 0.0                                   # rigid vertices
    weights[8:20, 2:] = 0.0
    weights /= weights.sum(1, keepdims=True)
    expected = reference_centres(vertices, triangles, joints, weights)
    got = centres_of_rotation(vertices, triangles, joints, weights)
    np.testing.assert_allclose(got, expected, atol=1e-5, equal_nan=True)
    assert np.isnan(got[:8]).all()


def test_centres_refuse_bad_input():
    vertices, triangles = tube(rings=4)
    joints, weights = tube_weights(vertices)
    with pytest.raises(MocapskinError, match="sigma"):
        centres_of_rotation(vertices, triangles, joints, weights, sigma=0.0)
    with pytest.raises(MocapskinError, match="triangles"):
        centres_of_rotation(vertices, triangles + len(vertices), joints, weights)
    with pytest.raises(MocapskinError, match="must both be"):
        centres_of_rotation(vertices, triangles, joints[:-1], weights)


# ------------------------------------------------------------------------------ the skinning


@pytest.mark.parametrize("backend", BACKENDS)
def test_cor_equals_a_plain_per_vertex_loop_of_the_formulas(backend):
    rng = np.random.default_rng(11)
    vertices, triangles = tube(rings=10, around=8)
    joints, weights = tube_weights(vertices)
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    normals = rng.normal(size=vertices.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    T = random_rigid(rng, (3, 3))
    points, turned = skin("cor", vertices, joints, weights, T, normals=normals, backend=backend, centres=centres)
    expected, expected_n = reference_cor(vertices, normals, joints, weights, T, centres)
    np.testing.assert_allclose(points, expected, atol=1e-5)
    np.testing.assert_allclose(turned, expected_n, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_influence_vertices_move_rigidly_with_their_bone(backend):
    rng = np.random.default_rng(2)
    vertices, triangles = tube()
    joints, weights = tube_weights(vertices)
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    T = random_rigid(rng, (4, 3))
    points, _ = skin("cor", vertices, joints, weights, T, backend=backend, centres=centres)
    rigid = weights[:, 1] == 0
    M = T[:, joints[rigid, 0]]
    expected = np.einsum("fvij,vj->fvi", M[..., :3, :3], vertices[rigid]) + M[..., :3, 3]
    np.testing.assert_allclose(points[:, rigid], expected, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bind_pose_gives_the_rest_mesh(backend):
    vertices, triangles = tube()
    joints, weights = tube_weights(vertices)
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    T = np.broadcast_to(np.eye(4), (2, 3, 4, 4))
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    points, turned = skin("cor", vertices, joints, weights, T, normals=normals, backend=backend, centres=centres)
    np.testing.assert_allclose(points, np.broadcast_to(vertices, points.shape), atol=1e-6)
    np.testing.assert_allclose(turned, np.broadcast_to(normals, turned.shape), atol=1e-6)


@pytest.mark.parametrize("signs", ["blender", "hierarchy"])
def test_compiled_cor_agrees_with_numpy_reference(signs):
    rng = np.random.default_rng(5)
    V, J, K = 600, 8, 4
    rest = rng.normal(size=(V, 3))
    joints = np.stack([rng.choice(J, K, replace=False) for _ in range(V)])
    weights = -np.sort(-rng.random((V, K)) ** 2, axis=1)
    weights[:50, 2:] = 0.0                                  # unused slots are skipped by the kernel
    weights /= weights.sum(1, keepdims=True)
    centres = rest + rng.normal(scale=0.2, size=rest.shape)
    centres[:30] = np.nan
    normals = rng.normal(size=(V, 3))
    T = random_rigid(rng, (7, J))
    parents = np.array([-1, 0, 1, 2, 0, 4, 5, 1])
    a = skin("cor", rest, joints, weights, T, normals=normals, backend="numpy", centres=centres, dq_signs=signs,
             parents=parents)
    b = skin("cor", rest, joints, weights, T, normals=normals, backend="compiled", centres=centres, dq_signs=signs,
             parents=parents)
    np.testing.assert_allclose(a[0], b[0], atol=1e-5)
    np.testing.assert_allclose(a[1], b[1], atol=1e-5)
    # scaled transforms: the two-phase path (scale by LBS, moving the vertex and its centre)
    S = T.copy()
    S[..., :3, :3] *= rng.uniform(0.5, 1.5, size=(7, J, 1, 1))
    a = skin("cor", rest, joints, weights, S, normals=normals, backend="numpy", centres=centres)
    b = skin("cor", rest, joints, weights, S, normals=normals, backend="compiled", centres=centres)
    np.testing.assert_allclose(a[0], b[0], atol=1e-5)
    np.testing.assert_allclose(a[1], b[1], atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_uniform_scale_scales_cor_about_the_origin(backend):
    """Every bone scaled by s (no rotation): the two-phase path gives s v exactly."""
    vertices, triangles = tube()
    joints, weights = tube_weights(vertices)
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    T = np.broadcast_to(np.diag([1.5, 1.5, 1.5, 1.0]), (1, 3, 4, 4))
    points, _ = skin("cor", vertices, joints, weights, T, backend=backend, centres=centres)
    np.testing.assert_allclose(points[0], 1.5 * vertices, atol=1e-5)


def test_cor_needs_centres():
    vertices, _ = tube(rings=3)
    joints, weights = tube_weights(vertices)
    with pytest.raises(MocapskinError, match="centres"):
        skin("cor", vertices, joints, weights, np.eye(4)[None, None].repeat(3, axis=1))
    with pytest.raises(MocapskinError, match="do not match"):
        skin("cor", vertices, joints, weights, np.eye(4)[None, None].repeat(3, axis=1), centres=vertices[:-1])


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.sampled_from(BACKENDS), st.sampled_from(["blender", "hierarchy"]))
def test_a_global_rigid_motion_commutes_with_cor(seed, backend, signs):
    rng = np.random.default_rng(seed)
    V, J = 40, 5
    rest = rng.normal(size=(V, 3))
    joints = np.stack([rng.choice(J, 3, replace=False) for _ in range(V)])
    weights = rng.random((V, 3))
    weights /= weights.sum(1, keepdims=True)
    centres = rest + rng.normal(scale=0.3, size=rest.shape)
    normals = rng.normal(size=(V, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    T = random_rigid(rng, (2, J))
    G = random_rigid(rng, (1,))[0]
    options = dict(normals=normals, backend=backend, centres=centres, dq_signs=signs, parents=np.arange(-1, J - 1))
    p, n = skin("cor", rest, joints, weights, T, **options)
    pg, ng = skin("cor", rest, joints, weights, G @ T, **options)
    np.testing.assert_allclose(pg, p @ G[:3, :3].T + G[:3, 3], atol=5e-5)
    np.testing.assert_allclose(ng, n @ G[:3, :3].T, atol=5e-5)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)     # normals turn by a rotation


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 10_000))
def test_centres_lie_in_the_convex_hull_of_the_centroids(seed):
    """Weights of the mean are non-negative: every centre is a convex combination of centroids."""
    rng = np.random.default_rng(seed)
    V, T, J = 30, 60, 4
    vertices = rng.normal(size=(V, 3))
    triangles = rng.integers(0, V, (T, 3))
    joints = np.stack([rng.choice(J, 2, replace=False) for _ in range(V)])
    weights = rng.random((V, 2))
    weights /= weights.sum(1, keepdims=True)
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    centroids = vertices[triangles].mean(axis=1)
    found = ~np.isnan(centres[:, 0])
    assert (centres[found] >= centroids.min(axis=0) - 1e-9).all()
    assert (centres[found] <= centroids.max(axis=0) + 1e-9).all()


def test_cor_keeps_a_bent_tube_s_volume_better_than_lbs():
    """A 120-degree bend of a capped two-bone tube: LBS loses volume (2.5 %), CoR less than half
    of that (0.9 %)."""
    from skinning.geometry import signed_volume

    vertices, triangles = tube(rings=40, around=16)
    x = vertices[:, 0]
    s = 1 / (1 + np.exp(-(x - 1.0) / 0.15 * 6))
    dense = np.stack([1 - s, s], axis=1)
    dense[dense < 1e-3] = 0.0
    dense /= dense.sum(1, keepdims=True)
    order = np.argsort(-dense, axis=1)
    joints, weights = order, np.take_along_axis(dense, order, axis=1)
    # cap the ends so the volume is closed
    end0, end1 = len(vertices), len(vertices) + 1
    vertices = np.vstack([vertices, [[0, 0, 0], [2.0, 0, 0]]])
    joints = np.vstack([joints, [[0, 1], [1, 0]]])
    weights = np.vstack([weights, [[1, 0], [1, 0]]])
    around = 16
    caps = [(end0, (k + 1) % around, k) for k in range(around)]
    caps += [(end1, 39 * around + k, 39 * around + (k + 1) % around) for k in range(around)]
    triangles = np.vstack([triangles, caps])
    centres = centres_of_rotation(vertices, triangles, joints, weights)
    T = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    angle = np.radians(120)
    R = Rotation.from_rotvec([0, 0, angle]).as_matrix()
    T[0, 1, :3, :3] = R
    T[0, 1, :3, 3] = np.array([1.0, 0, 0]) - R @ [1.0, 0, 0]            # about the joint at x = 1
    rest_volume = signed_volume(vertices, triangles)
    lbs = signed_volume(skin("lbs", vertices, joints, weights, T)[0][0].astype(np.float64), triangles) / rest_volume
    cor = signed_volume(skin("cor", vertices, joints, weights, T, centres=centres)[0][0].astype(np.float64),
                        triangles) / rest_volume
    assert lbs < 0.98
    assert abs(cor - 1) < abs(lbs - 1) / 2
