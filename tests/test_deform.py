"""Skinning math: dual-quaternion invariants, LBS/DQBS properties, an independent per-vertex
implementation, and the paper's artefacts (candy wrapper, collapse) measured on a cylinder."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from skinning.deform import frames_per_chunk, has_scale, skin, skin_stream, skinning_transforms
from skinning.errors import MocapskinError
from skinning.rotations import (
    dual_quat_apply_points,
    dual_quat_multiply,
    dual_quats_from_transforms,
    matrices_from_quats,
    quat_multiply,
    quats_from_matrices,
    transforms_from_dual_quats,
)

BACKENDS = ["numpy", "compiled"]
METHODS = ["lbs", "dqbs"]

unit_quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.asarray(q) / np.linalg.norm(q))
translations = st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3).map(np.asarray)


def rigid(q, t):
    T = np.eye(4)
    T[:3, :3] = matrices_from_quats(q)
    T[:3, 3] = t
    return T


def random_rigid(rng, shape):
    q = rng.normal(size=shape + (4,))
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = matrices_from_quats(q)
    T[..., :3, 3] = rng.normal(size=shape + (3,))
    T[..., 3, 3] = 1.0
    return T


def random_weights(rng, V, J, K):
    joints = np.stack([rng.choice(J, K, replace=False) for _ in range(V)])
    w = rng.random((V, K)) ** 2
    w = -np.sort(-w / w.sum(1, keepdims=True), axis=1)
    return joints, w


# ------------------------------------------------------------------ rotations and DQ algebra


@settings(max_examples=200, deadline=None)
@given(unit_quats)
def test_quaternion_matrix_round_trip_up_to_sign(q):
    back = quats_from_matrices(matrices_from_quats(q))
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9
    # Independent: scipy (x, y, z, w order) gives the same rotation.
    np.testing.assert_allclose(matrices_from_quats(q), Rotation.from_quat(np.roll(q, -1)).as_matrix(), atol=1e-12)


@pytest.mark.parametrize("angle", [np.pi, np.pi - 1e-7, np.pi - 1e-3, 1e-9, 0.0])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (-1, 2, 0.5)])
def test_matrix_to_quaternion_is_stable_near_180_degrees(angle, axis):
    R = Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle).as_matrix()
    q = quats_from_matrices(R)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrices_from_quats(q), R, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(unit_quats, translations, unit_quats, translations)
def test_dual_quaternion_round_trip_and_product(q1, t1, q2, t2):
    A, B = rigid(q1, t1), rigid(q2, t2)
    dqa, dqb = dual_quats_from_transforms(A), dual_quats_from_transforms(B)
    np.testing.assert_allclose(np.linalg.norm(dqa[:4]), 1.0, atol=1e-12)
    assert abs(np.dot(dqa[:4], dqa[4:])) < 1e-9          # unit dual quaternion: real . dual = 0
    np.testing.assert_allclose(transforms_from_dual_quats(dqa), A, atol=1e-9)
    np.testing.assert_allclose(transforms_from_dual_quats(-dqa), A, atol=1e-9)   # q and -q
    np.testing.assert_allclose(transforms_from_dual_quats(dual_quat_multiply(dqa, dqb)), A @ B, atol=1e-9)
    p = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(dual_quat_apply_points(dqa, p), A[:3, :3] @ p + A[:3, 3], atol=1e-9)


def test_hamilton_product_matches_scipy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 50, 4))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    ours = quat_multiply(a, b)
    ref = (Rotation.from_quat(np.roll(a, -1, -1)) * Rotation.from_quat(np.roll(b, -1, -1))).as_matrix()
    np.testing.assert_allclose(matrices_from_quats(ours), ref, atol=1e-12)


# ------------------------------------------------------------------------- skinning invariants


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("method", METHODS)
def test_rest_pose_returns_rest_mesh(method, backend):
    rng = np.random.default_rng(0)
    bind = random_rigid(rng, (6,))
    rest = rng.normal(size=(300, 3))
    joints, weights = random_weights(rng, 300, 6, 4)
    T = skinning_transforms(bind[None], bind)
    points, _ = skin(method, rest, joints, weights, T, backend=backend)
    np.testing.assert_allclose(points[0], rest, atol=2e-6)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("method", METHODS)
def test_identity_transforms_leave_vertices_in_place(method, backend):
    rng = np.random.default_rng(1)
    rest = rng.normal(size=(200, 3)).astype(np.float32).astype(np.float64)
    joints, weights = random_weights(rng, 200, 5, 4)
    T = np.broadcast_to(np.eye(4), (2, 5, 4, 4))
    points, _ = skin(method, rest, joints, weights, T, backend=backend)
    tol = 0.0 if method == "dqbs" else 1e-6      # DQBS of identities is exact; LBS sums weights in float
    np.testing.assert_allclose(points, np.broadcast_to(rest, points.shape), atol=tol)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("method", METHODS)
def test_one_hot_weights_move_rigidly(method, backend):
    rng = np.random.default_rng(2)
    T = random_rigid(rng, (4, 7))
    rest = rng.normal(size=(100, 3))
    joints = np.zeros((100, 4), int)
    joints[:, 0] = rng.integers(0, 7, 100)
    joints[:, 1:] = (joints[:, :1] + np.arange(1, 4)) % 7
    weights = np.zeros((100, 4))
    weights[:, 0] = 1.0
    normals = rng.normal(size=(100, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points, out_n = skin(method, rest, joints, weights, T, normals=normals, backend=backend)
    M = T[:, joints[:, 0]]                                  # F x V x 4 x 4
    expected = np.einsum("fvij,vj->fvi", M[..., :3, :3], rest) + M[..., :3, 3]
    np.testing.assert_allclose(points, expected, atol=5e-6)
    np.testing.assert_allclose(out_n, np.einsum("fvij,vj->fvi", M[..., :3, :3], normals), atol=5e-6)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), unit_quats, translations, st.sampled_from(METHODS), st.sampled_from(BACKENDS))
def test_global_rigid_motion_commutes_with_skinning(seed, q, t, method, backend):
    rng = np.random.default_rng(seed)
    T = random_rigid(rng, (2, 5))
    G = rigid(q, t)
    rest = rng.normal(size=(50, 3))
    joints, weights = random_weights(rng, 50, 5, 3)
    normals = rng.normal(size=(50, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    p, n = skin(method, rest, joints, weights, T, normals=normals, backend=backend)
    pg, ng = skin(method, rest, joints, weights, G @ T, normals=normals, backend=backend)
    np.testing.assert_allclose(pg, p @ G[:3, :3].T + G[:3, 3], atol=2e-5)
    np.testing.assert_allclose(ng, n @ G[:3, :3].T, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)      # normals stay unit


@pytest.mark.parametrize("method", METHODS)
def test_compiled_kernels_agree_with_numpy_reference(method):
    rng = np.random.default_rng(4)
    T = random_rigid(rng, (9, 31))
    rest = rng.normal(size=(1000, 3))
    normals = rng.normal(size=(1000, 3))
    joints, weights = random_weights(rng, 1000, 31, 4)
    a, an = skin(method, rest, joints, weights, T, normals=normals, backend="numpy")
    b, bn = skin(method, rest, joints, weights, T, normals=normals, backend="compiled")
    np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_allclose(an, bn, atol=1e-5)


@pytest.mark.parametrize("method", ["dqbs", "cor"])
@pytest.mark.parametrize("dq_signs", ["blender", "hierarchy"])
def test_kernels_agree_with_numpy_whatever_the_order_of_the_weights(method, dq_signs):
    """DQBS and CoR's rotation blend with the weights divided by the largest (the first's
    multiply skipped where that is it); rows sorted, unsorted, one-hot, with a first weight of 0,
    one tied with another, or all far below 1 give the reference's result."""
    rng = np.random.default_rng(14)
    V, J = 1200, 8
    q = np.concatenate([np.ones((5, J, 1)), 0.5 * rng.normal(size=(5, J, 3))], axis=-1)
    T = np.zeros((5, J, 4, 4))
    T[..., :3, :3] = matrices_from_quats(q)
    T[..., :3, 3] = rng.normal(size=(5, J, 3))
    T[..., 3, 3] = 1.0
    rest, normals = rng.normal(size=(V, 3)), rng.normal(size=(V, 3))
    joints, weights = random_weights(rng, V, J, 4)
    kinds = np.arange(V) % 5
    weights[kinds == 1] = weights[kinds == 1][:, ::-1]                 # first the lightest
    weights[kinds == 2] = [1.0, 0.0, 0.0, 0.0]                          # one-hot
    weights[kinds == 3] = [0.0, 0.5, 0.3, 0.2]                          # first 0
    weights[kinds == 4] = [0.4, 0.4, 0.2, 0.0]                          # tied
    weights[5::50] = [0.0, 1e-20, 5e-21, 0.0]                           # far below 1 (2 / |r|^2 stays finite)
    options = {"dq_signs": dq_signs, "parents": np.r_[-1, np.arange(J - 1) // 2],
               "centres": rest + 0.1 * rng.normal(size=rest.shape)}
    a, an = skin(method, rest, joints, weights, T, normals=normals, backend="numpy", **options)
    b, bn = skin(method, rest, joints, weights, T, normals=normals, backend="compiled", **options)
    np.testing.assert_allclose(b, a, atol=1e-5)
    np.testing.assert_allclose(bn, an, atol=1e-5)


# ------------------------------------------------------------- independent per-vertex loops


def loop_lbs(rest, joints, weights, T):
    out = np.zeros((T.shape[0], len(rest), 3))
    for f in range(T.shape[0]):
        for v in range(len(rest)):
            M = sum(w * T[f, j] for j, w in zip(joints[v], weights[v]))
            out[f, v] = (M @ np.append(rest[v], 1.0))[:3]
    return out


def loop_dqbs(rest, joints, weights, T):
    """Per vertex, with scipy's quaternions (x, y, z, w): blend with the running-sum sign rule."""
    out = np.zeros((T.shape[0], len(rest), 3))
    for f in range(T.shape[0]):
        for v in range(len(rest)):
            real, dual = np.zeros(4), np.zeros(4)
            for j, w in zip(joints[v], weights[v]):
                r = Rotation.from_matrix(T[f, j, :3, :3]).as_quat()            # x y z w
                t = T[f, j, :3, 3]
                # dual = 1/2 (t, 0) * r  (Hamilton product, scalar last)
                rv, rw = r[:3], r[3]
                d = 0.5 * np.append(t * rw + np.cross(t, rv), -np.dot(t, rv))
                if np.dot(real, r) < 0:
                    w = -w
                real, dual = real + w * r, dual + w * d
            n = np.linalg.norm(real)
            real, dual = real / n, dual / n
            R = Rotation.from_quat(real).as_matrix()
            # t = 2 dual * conj(real), vector part
            rv, rw, dv, dw = real[:3], real[3], dual[:3], dual[3]
            t = 2 * (rw * dv - dw * rv + np.cross(rv, dv))
            out[f, v] = R @ rest[v] + t
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_fast_paths_agree_with_per_vertex_loops(backend):
    rng = np.random.default_rng(5)
    T = random_rigid(rng, (3, 8))
    rest = rng.normal(size=(120, 3))
    joints, weights = random_weights(rng, 120, 8, 4)
    for method, loop in (("lbs", loop_lbs), ("dqbs", loop_dqbs)):
        fast, _ = skin(method, rest, joints, weights, T, backend=backend)
        np.testing.assert_allclose(fast, loop(rest, joints, weights, T), atol=1e-5)


# ------------------------------------------------------------------------- scale, streaming


@pytest.mark.parametrize("backend", BACKENDS)
def test_influences_must_be_v_by_k_with_k_at_least_one(backend):
    T = np.tile(np.eye(4), (1, 2, 1, 1))
    with pytest.raises(MocapskinError, match="K >= 1"):
        skin("dqbs", np.zeros((3, 3)), np.zeros((3, 0), int), np.zeros((3, 0)), T, backend=backend)
    with pytest.raises(MocapskinError, match="must both be"):
        skin("lbs", np.zeros((3, 3)), np.zeros((3, 2), int), np.ones((3, 1)), T, backend=backend)
    points, _ = skin("cor", np.zeros((0, 3)), np.zeros((0, 1), int), np.zeros((0, 1)), T, backend=backend,
                     centres=np.zeros((0, 3)))
    assert points.shape == (1, 0, 3)


def test_has_scale_tells_rotations_from_scale_shear_and_mirrors():
    """Against scipy's rotations and the definition A^T A = I, det A = 1 (non-finite
    transforms do not count: their decomposition would fail)."""
    rng = np.random.default_rng(12)
    T = np.tile(np.eye(4), (6, 5, 1, 1))
    T[..., :3, :3] = Rotation.random(30, random_state=rng).as_matrix().reshape(6, 5, 3, 3)
    T[..., :3, 3] = rng.normal(size=(6, 5, 3))
    assert not has_scale(T) and not has_scale(T[0, 0]) and not has_scale(np.zeros((0, 5, 4, 4)))
    for change in (np.diag([1.0, 1.0, 1.0 + 1e-5]), np.array([[1, 1e-5, 0], [0, 1, 0], [0, 0, 1.0]]),
                   np.diag([1.0, -1.0, 1.0]), np.diag([2.0, 2.0, 2.0])):
        changed = T.copy()
        changed[4, 3, :3, :3] = changed[4, 3, :3, :3] @ change
        A = changed[..., :3, :3]
        expected = (np.abs(np.swapaxes(A, -1, -2) @ A - np.eye(3)).max() > 1e-6) or (np.linalg.det(A) < 0).any()
        assert expected and has_scale(changed)
    nudged = T.copy()
    nudged[1, 1, :3, :3] *= 1 + 1e-8                               # within the tolerance
    assert not has_scale(nudged)
    # Near the tolerance the columns decide (A^T A), as for A = R S: R S scaled, S R^T not.
    R = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    for A in (R @ np.diag([1 + 3e-6, 1, 1]), np.diag([1 + 3e-6, 1, 1]) @ R.T):
        M = np.eye(4)
        M[:3, :3] = A
        assert has_scale(M) == (np.abs(A.T @ A - np.eye(3)).max() > 1e-6)
    for bad in (np.nan, np.inf):
        for row in range(3):
            broken = T.copy()
            broken[2, 2, row, 1] = bad
            assert not has_scale(broken)


@pytest.mark.parametrize("backend", BACKENDS)
def test_scaled_transforms_take_the_two_phase_path(backend):
    rng = np.random.default_rng(6)
    T = random_rigid(rng, (2, 3))
    T[:, 1, :3, :3] *= 1.7                                   # joint 1 scales
    assert has_scale(T)
    rest = rng.normal(size=(40, 3))
    joints = np.tile([1, 0, 2], (40, 1))
    weights = np.tile([1.0, 0.0, 0.0], (40, 1))
    p, _ = skin("dqbs", rest, joints, weights, T, backend=backend)
    expected = np.einsum("fij,vj->fvi", T[:, 1, :3, :3], rest) + T[:, 1, None, :3, 3]
    np.testing.assert_allclose(p, expected, atol=1e-5)      # one influence: exactly the scaled transform
    # Two influences of equal scale s: positions scale about the blended rigid motion.
    weights = np.tile([0.5, 0.5, 0.0], (40, 1))
    T[:, 0, :3, :3] *= 1.7
    p, _ = skin("dqbs", rest, joints, weights, T, backend=backend)
    rigid_T = T.copy()
    rigid_T[:, :2, :3, :3] /= 1.7
    q, _ = skin("dqbs", rest * 1.7, joints, weights, rigid_T, backend=backend)
    np.testing.assert_allclose(p, q, atol=1e-5)


@pytest.mark.parametrize("dq_signs", ["blender", "hierarchy"])
def test_stream_in_chunks_equals_one_batch(dq_signs):
    """The stream converts its inputs once (and resolves CoR's missing centres once); its chunks
    equal one call on all frames, bit for bit, normals too."""
    rng = np.random.default_rng(7)
    T = random_rigid(rng, (10, 4))
    rest, normals = rng.normal(size=(64, 3)), rng.normal(size=(64, 3))
    joints, weights = random_weights(rng, 64, 4, 2)
    centres = rest + 0.1 * rng.normal(size=rest.shape)
    centres[::3] = np.nan                                    # vertices without a centre
    options = {"dq_signs": dq_signs, "parents": np.array([-1, 0, 1, 1]), "centres": centres}
    chunks = [T[i:i + 3] for i in range(0, 10, 3)]
    methods = ("lbs", "dqbs", "cor")
    parts = {m: [] for m in methods}
    for chunk in skin_stream(methods, rest, joints, weights, chunks, normals=normals, **options):
        for m in methods:
            parts[m].append((chunk[m][0].copy(), chunk[m][1].copy()))   # yielded arrays are reused buffers
    for method in methods:
        whole, whole_n = skin(method, rest, joints, weights, T, normals=normals, **options)
        np.testing.assert_array_equal(np.concatenate([p for p, _ in parts[method]]), whole)
        np.testing.assert_array_equal(np.concatenate([n for _, n in parts[method]]), whole_n)
    assert frames_per_chunk(13_380) == 16 * 2**20 // (12 * 13_380) == 104    # makehuman_body.obj: about 16 MB
    assert frames_per_chunk(50_000) == 64                                    # at least 64 frames (38 MB) ...
    assert frames_per_chunk(1_000_000) == 5                                  # ... unless they pass 64 MB
    assert frames_per_chunk(100) == 16 * 2**20 // 1200



@pytest.mark.parametrize("method, dq_signs", [("lbs", "blender"), ("dqbs", "blender"), ("dqbs", "hierarchy"),
                                              ("cor", "blender"), ("cor", "hierarchy")])
def test_a_frame_is_skinned_to_the_same_bits_wherever_it_sits_in_a_chunk(method, dq_signs):
    """A resumed export or a re-run clip skins only the missing frames, so a frame lands at
    another position of another chunk length: its points and normals must not change by a bit
    (the kernels' SIMD body and scalar remainder must round alike; with full fast-math they did
    not, and resumes differed from uninterrupted runs)."""
    rng = np.random.default_rng(11)
    V, J, F = 300, 9, 37
    T = random_rigid(rng, (F, J))
    rest = rng.normal(size=(V, 3))
    normals = rng.normal(size=(V, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    joints, weights = random_weights(rng, V, J, 4)
    options = {"dq_signs": dq_signs, "parents": np.array([-1, *range(J - 1)]), "centres": rest + 0.05,
               "normals": normals, "backend": "compiled"}
    whole = skin(method, rest, joints, weights, T, **options)
    windows = [(f, f + 1) for f in range(0, F, 5)] + [(3, 20), (1, 34), (17, 37), (0, 9), (5, 22), (30, 37)]
    for lo, hi in windows:
        part = skin(method, rest, joints, weights, T[lo:hi], **options)
        for a, b in zip(whole, part):
            assert np.array_equal(a[lo:hi], b), (lo, hi)


@pytest.mark.parametrize("method", ["lbs", "dqbs", "cor"])
def test_a_vertex_is_skinned_to_the_same_bits_whatever_the_thread_split(method):
    """The kernels split the vertices over threads in ranges of 128: the result must not depend
    on the thread count (plain IEEE arithmetic, every vertex computed alike)."""
    from skinning import _native

    rng = np.random.default_rng(12)
    V, J, F = 3000, 9, 11
    T = random_rigid(rng, (F, J))
    rest = rng.normal(size=(V, 3))
    normals = rng.normal(size=(V, 3))
    joints, weights = random_weights(rng, V, J, 4)
    options = {"dq_signs": "hierarchy", "parents": np.array([-1, *range(J - 1)]), "centres": rest + 0.05,
               "normals": normals, "backend": "compiled"}
    results = []
    try:
        for threads in (1, 2, 5):
            _native.set_threads(threads)
            results.append(skin(method, rest, joints, weights, T, **options))
    finally:
        _native.set_threads(None)
    for other in results[1:]:
        for a, b in zip(results[0], other):
            assert np.array_equal(a, b)


# ------------------------------------------------------------------ the paper's artefacts


def cylinder(radius=0.1, length=2.0, rings=41, segments=32):
    """Closed tube along +X from 0 to length: vertices, triangles, ring x of each vertex."""
    x = np.linspace(0, length, rings)
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack(np.broadcast_arrays(x[:, None], radius * np.cos(a)[None], radius * np.sin(a)[None]), -1)
    vertices = np.concatenate([ring.reshape(-1, 3), [[0, 0, 0], [length, 0, 0]]])
    faces = []
    for i in range(rings - 1):
        for j in range(segments):
            a0, a1 = i * segments + j, i * segments + (j + 1) % segments
            b0, b1 = a0 + segments, a1 + segments
            faces += [(a0, b1, b0), (a0, a1, b1)]
    c0, c1 = len(vertices) - 2, len(vertices) - 1
    last = (rings - 1) * segments
    for j in range(segments):
        faces += [(c0, (j + 1) % segments, j), (c1, last + j, last + (j + 1) % segments)]
    return vertices, np.asarray(faces)


def signed_volume(points, faces):
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def two_joint_binding(vertices, blend=0.4):
    """Joint 0 at the origin, joint 1 at x = 1; weights cross-fade linearly over +-blend/2."""
    w1 = np.clip((vertices[:, 0] - (1 - blend / 2)) / blend, 0, 1)
    joints = np.tile([0, 1], (len(vertices), 1))
    weights = np.stack([1 - w1, w1], 1)
    order = np.argsort(-weights, axis=1)
    return np.take_along_axis(joints, order, 1), np.take_along_axis(weights, order, 1)


def child_rotation(rotvec):
    """Skinning transforms: joint 0 fixed, joint 1 rotated about its position (1, 0, 0)."""
    T = np.tile(np.eye(4), (1, 2, 1, 1))
    R = Rotation.from_rotvec(rotvec).as_matrix()
    T[0, 1, :3, :3] = R
    T[0, 1, :3, 3] = np.array([1.0, 0, 0]) - R @ np.array([1.0, 0, 0])
    return T


@pytest.mark.parametrize("backend", BACKENDS)
def test_candy_wrapper_at_180_degree_twist(backend):
    vertices, _ = cylinder()
    joints, weights = two_joint_binding(vertices)
    T = child_rotation([np.radians(180), 0, 0])            # twist about the bone axis
    middle = np.isclose(vertices[:, 0], 1.0) & (np.linalg.norm(vertices[:, 1:], axis=1) > 0)
    radius = {}
    for method in METHODS:
        p, _ = skin(method, vertices, joints, weights, T, backend=backend)
        radius[method] = float(np.linalg.norm(p[0, middle, 1:], axis=1).mean() / 0.1)
    print(f"middle cross-section radius / rest at 180 deg twist: LBS {radius['lbs']:.3f}, "
          f"DQBS {radius['dqbs']:.3f}")
    assert radius["lbs"] < 0.05                            # collapses to the axis
    assert abs(radius["dqbs"] - 1.0) < 0.03                 # keeps its radius within a few percent


@pytest.mark.parametrize("backend", BACKENDS)
def test_bend_150_degrees_lbs_loses_more_volume(backend):
    vertices, faces = cylinder()
    joints, weights = two_joint_binding(vertices)
    T = child_rotation([0, 0, np.radians(150)])            # bend about Z
    rest_volume = signed_volume(vertices, faces)
    ratio = {}
    for method in METHODS:
        p, _ = skin(method, vertices, joints, weights, T, backend=backend)
        ratio[method] = signed_volume(p[0].astype(np.float64), faces) / rest_volume
    print(f"volume / rest at 150 deg bend: LBS {ratio['lbs']:.3f}, DQBS {ratio['dqbs']:.3f}")
    assert ratio["lbs"] < ratio["dqbs"] - 0.05
    assert ratio["lbs"] < 0.95
    assert abs(ratio["dqbs"] - 1.0) < 0.1


@settings(max_examples=50, deadline=None)
@given(unit_quats)
def test_conjugate_is_the_inverse_of_a_unit_quaternion(q):
    from skinning.rotations import quat_conjugate

    np.testing.assert_allclose(quat_multiply(q, quat_conjugate(q)), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(matrices_from_quats(quat_conjugate(q)), matrices_from_quats(q).T, atol=1e-12)


def test_behind_runs_calls_in_order_and_raises_their_errors():
    import threading
    import time

    from skinning.threads import Behind, prefetch

    done, threads = [], set()

    def work(i):
        time.sleep(0.002 * (i % 3))
        threads.add(threading.get_ident())
        done.append(i)

    with Behind(depth=2) as behind:
        for i in range(20):
            behind.submit(work, i)
    assert done == list(range(20)) and threading.get_ident() not in threads

    def fail(i):
        if i == 3:
            raise ValueError("frame 3")
        done.append(i)

    done.clear()
    with pytest.raises(ValueError, match="frame 3"):
        with Behind(depth=1) as behind:
            for i in range(10):
                behind.submit(fail, i)
    assert done[:3] == [0, 1, 2] and set(done) <= {0, 1, 2, 4}   # in order; at most depth=1 ran after it
    assert list(prefetch(iter(range(5)))) == [0, 1, 2, 3, 4]
