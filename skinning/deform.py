"""Skinning: linear blend (LBS) and dual quaternion blend (DQBS), as pure functions.

Shapes: F frames, J joints, V vertices, K influences per vertex.

* The skinning transform of joint j at frame f is ``joint_world[f, j] @ inv(bind_world[j])``,
  so the bind pose deforms to itself exactly (:func:`skinning_transforms`).
* **LBS**: ``v' = sum_k w_k T_k v``; normals by the inverse transpose of the blended 3x3
  (computed as its cofactor matrix, then normalised).
* **DQBS** (Kavan et al. 2007): the dual quaternions of the influences are summed with their
  weights after flipping each into the hemisphere of the running sum (Blender's "Preserve
  Volume" rule), divided by the norm of the real part, and applied; normals take the blended
  rotation only. Transforms that carry scale or shear get the two-phase treatment: the
  symmetric factor S of ``A = R S`` (polar decomposition) is blended by LBS in the bind frame,
  then the rigid part ``[R | t]`` by DQBS.

Two implementations: the compiled kernels in :mod:`skinning._kernels` (numba; float32; the
default) and plain numpy (float64; ``backend="numpy"``), which is the reference the kernels are
tested against. Both return float32 positions.

Streaming: :func:`skin_stream` turns an iterator of transform chunks into an iterator of skinned
chunks, so memory does not grow with the number of frames. :data:`CHUNK_BYTES` sets how many
frames go in a chunk (:func:`frames_per_chunk`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from skinning.errors import MocapskinError
from skinning.rotations import (
    dual_quat_apply_normals,
    dual_quat_apply_points,
    dual_quats_from_transforms,
    polar_decompositions,
)

#: Output bytes per chunk of frames (positions of one method); the default chunk holds
#: ``CHUNK_BYTES // (12 V)`` frames, e.g. 111 frames of a 50,000-vertex mesh. Change it here, or
#: pass ``chunk_frames`` to the functions that take it.
CHUNK_BYTES = 64 * 2**20

#: Relative deviation of a transform's 3x3 from a rotation above which it counts as scaled.
SCALE_TOLERANCE = 1e-6

METHODS = ("lbs", "dqbs")


def frames_per_chunk(n_vertices: int, chunk_bytes: int = CHUNK_BYTES) -> int:
    """Frames per chunk so that one method's positions of a chunk take about ``chunk_bytes``."""
    return max(1, int(chunk_bytes // max(1, 12 * n_vertices)))


def skinning_transforms(joint_world: np.ndarray, bind_world: np.ndarray) -> np.ndarray:
    """Per-frame skinning transforms ``joint_world @ inv(bind_world)``.

    Parameters
    ----------
    joint_world : (F, J, 4, 4) float
    bind_world : (J, 4, 4) float

    Returns
    -------
    (F, J, 4, 4) float64
    """
    return np.asarray(joint_world, dtype=np.float64) @ np.linalg.inv(np.asarray(bind_world, dtype=np.float64))


def has_scale(transforms: np.ndarray, tolerance: float = SCALE_TOLERANCE) -> bool:
    """True when any (..., 4, 4) transform's 3x3 part is not a rotation (scale, shear, mirror)."""
    A = np.asarray(transforms)[..., :3, :3]
    gram = np.swapaxes(A, -1, -2) @ A
    return bool(np.abs(gram - np.eye(3)).max(initial=0.0) > tolerance or (np.linalg.det(A) < 0).any())


# ------------------------------------------------------------------------- numpy reference


def _lbs_numpy(rest, normals, joints, weights, transforms):
    # Blend the 3x4 matrices: F x V x 3 x 4.
    M = np.einsum("vk,fvkij->fvij", weights, transforms[:, joints, :3, :])
    points = np.einsum("fvij,vj->fvi", M[..., :3], rest) + M[..., 3]
    if normals is None:
        return points, None
    A = M[..., :3]
    c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    # cof(A) n = n0 (c1 x c2) + n1 (c2 x c0) + n2 (c0 x c1)  (= det(A) A^-T n)
    out = (normals[None, :, 0:1] * np.cross(c1, c2) + normals[None, :, 1:2] * np.cross(c2, c0)
           + normals[None, :, 2:3] * np.cross(c0, c1))
    return points, out / np.linalg.norm(out, axis=-1, keepdims=True)


def _blend_dual_quats(dqs, joints, weights):
    """F x V x 8 blend with the running-sum hemisphere rule."""
    gathered = dqs[:, joints]                                    # F x V x K x 8
    acc = weights[None, :, 0, None] * gathered[:, :, 0]
    for k in range(1, joints.shape[1]):
        q = gathered[:, :, k]
        sign = np.where(np.einsum("fvi,fvi->fv", acc[..., :4], q[..., :4]) < 0, -1.0, 1.0)
        acc = acc + (sign * weights[None, :, k])[..., None] * q
    return acc


def _dqbs_numpy(rest, normals, joints, weights, transforms):
    if has_scale(transforms):
        rigid, scale = _split_scale(transforms)
        rest, normals = _lbs_numpy(rest, normals, joints, weights, scale)
        return _dqbs_numpy_rigid(rest, normals, joints, weights, rigid, per_frame=True)
    return _dqbs_numpy_rigid(rest, normals, joints, weights, transforms, per_frame=False)


def _dqbs_numpy_rigid(rest, normals, joints, weights, transforms, per_frame):
    blended = _blend_dual_quats(dual_quats_from_transforms(transforms), joints, weights)
    points = dual_quat_apply_points(blended, rest if per_frame else rest[None])
    if normals is None:
        return points, None
    return points, dual_quat_apply_normals(blended, normals if per_frame else normals[None])


def _split_scale(transforms):
    """[R S | t] -> ([R | t], [S | 0]) per transform (polar decomposition of the 3x3)."""
    R, S = polar_decompositions(transforms[..., :3, :3])
    rigid = np.array(transforms, dtype=np.float64, copy=True)
    rigid[..., :3, :3] = R
    scale = np.zeros_like(rigid)
    scale[..., :3, :3] = S
    scale[..., 3, 3] = 1.0
    return rigid, scale


# ------------------------------------------------------------------------- compiled kernels


def _run_kernel(points_kernel, normals_kernel, table, rest, normals, joints, weights, out, out_n):
    """Call a compiled kernel pair on prepared inputs: (points, normals or None)."""
    F, V = table.shape[2], rest.shape[0]
    args = _kernel_inputs(rest, joints, weights)
    out = _buffer(out, F, V)
    if normals is None:
        points_kernel(*args, table, out)
        return out, None
    out_n = _buffer(out_n, F, V)
    normals_kernel(args[0], np.ascontiguousarray(normals, dtype=np.float32), args[1], args[2], table, out, out_n)
    return out, out_n


def _lbs_numba(rest, normals, joints, weights, transforms, out=None, out_n=None):
    from skinning import _kernels

    mats = _frames_last(transforms[..., :3, :].reshape(transforms.shape[0], -1, 12))
    return _run_kernel(_kernels.lbs_points, _kernels.lbs_points_normals, mats, rest, normals, joints, weights,
                       out, out_n)


def _dqbs_numba(rest, normals, joints, weights, transforms, out=None, out_n=None):
    from skinning import _kernels

    if has_scale(transforms):
        # Two-phase: the per-frame scaled rest positions differ per frame, so this path runs
        # frame by frame through the same kernels (rare: CMU transforms are rigid).
        rigid, scale = _split_scale(transforms)
        points, out_n = [], []
        for f in range(transforms.shape[0]):
            p, n = _lbs_numba(rest, normals, joints, weights, scale[f:f + 1])
            p, n = _dqbs_numba(p[0].astype(np.float64), None if n is None else n[0], joints, weights,
                               rigid[f:f + 1])
            points.append(p)
            out_n.append(n)
        return np.concatenate(points), None if normals is None else np.concatenate(out_n)
    dqs = _frames_last(dual_quats_from_transforms(transforms))
    return _run_kernel(_kernels.dqbs_points, _kernels.dqbs_points_normals, dqs, rest, normals, joints, weights,
                       out, out_n)


def _buffer(out, F, V):
    """A caller's (F, V, 3) float32 buffer (reused across chunks: no page faults), or a new one."""
    if out is None:
        return np.empty((F, V, 3), dtype=np.float32)
    if out.shape != (F, V, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise MocapskinError(f"out must be a C-contiguous float32 array of shape {(F, V, 3)}")
    return out


def _frames_last(table):
    """(F, J, C) per-frame joint table -> (J, C, F) float32, the kernels' layout."""
    return np.ascontiguousarray(np.transpose(table, (1, 2, 0)), dtype=np.float32)


def _kernel_inputs(rest, joints, weights):
    return (np.ascontiguousarray(rest, dtype=np.float32), np.ascontiguousarray(joints, dtype=np.int32),
            np.ascontiguousarray(weights, dtype=np.float32))


_IMPLEMENTATIONS = {
    ("lbs", "numpy"): _lbs_numpy,
    ("dqbs", "numpy"): _dqbs_numpy,
    ("lbs", "numba"): _lbs_numba,
    ("dqbs", "numba"): _dqbs_numba,
}


def available_backend() -> str:
    """``"numba"`` when the compiled kernels import, else ``"numpy"``."""
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return "numpy"
    return "numba"


def skin(method: str, rest: np.ndarray, joints: np.ndarray, weights: np.ndarray, transforms: np.ndarray,
         normals: np.ndarray | None = None, backend: str = "auto", out: tuple | None = None) -> tuple:
    """Skin a mesh for a batch of frames.

    Parameters
    ----------
    method : str
        ``"lbs"`` or ``"dqbs"``.
    rest : (V, 3) float
        Rest (bind-pose) positions.
    joints : (V, K) int
        Influencing joint per vertex and slot.
    weights : (V, K) float
        Weights, >= 0, rows summing to 1.
    transforms : (F, J, 4, 4) float
        Skinning transforms (:func:`skinning_transforms`).
    normals : (V, 3) float, optional
        Rest normals to deform as well.
    backend : str
        ``"numba"`` (compiled, float32), ``"numpy"`` (reference, float64) or ``"auto"``.
    out : (points, normals) of (F, V, 3) float32 buffers, optional
        Written in place by the compiled backend (``normals`` may be None); saves the page
        faults of a fresh allocation per chunk, which cost as much as the skinning itself.

    Returns
    -------
    points : (F, V, 3) float32
    normals : (F, V, 3) float32 unit vectors, or None
    """
    if method not in METHODS:
        raise MocapskinError(f"unknown skinning method {method!r} (expected one of {', '.join(METHODS)})")
    backend = available_backend() if backend == "auto" else backend
    transforms = np.asarray(transforms, dtype=np.float64)
    rest = np.asarray(rest, dtype=np.float64)
    args = (rest, None if normals is None else np.asarray(normals, dtype=np.float64),
            np.asarray(joints), np.asarray(weights, dtype=np.float64), transforms)
    if backend == "numba" and out is not None and not has_scale(transforms):
        points, out_normals = _IMPLEMENTATIONS[(method, backend)](*args, out=out[0], out_n=out[1])
    else:
        points, out_normals = _IMPLEMENTATIONS[(method, backend)](*args)
    return (points.astype(np.float32, copy=False),
            None if out_normals is None else out_normals.astype(np.float32, copy=False))


def skin_stream(methods: Iterable[str], rest: np.ndarray, joints: np.ndarray, weights: np.ndarray,
                transform_chunks: Iterable[np.ndarray], normals: np.ndarray | None = None,
                backend: str = "auto") -> Iterator[dict]:
    """Skin chunk after chunk: for each (F_c, J, 4, 4) chunk of skinning transforms, yield
    ``{method: (points (F_c, V, 3) float32, normals or None)}``.

    Memory holds two chunks per method: the arrays yielded are views of two buffers used in
    turn, so a chunk stays valid while the next one is computed (see :func:`skinning.threads.prefetch`) and is
    overwritten by the one after; a consumer that keeps them longer must copy.
    """
    methods = tuple(methods)
    V = len(rest)
    buffers: dict = {}
    for n, chunk in enumerate(transform_chunks):
        F = len(chunk)
        result = {}
        for m in methods:
            held = buffers.get((m, n % 2))
            if held is None or held[0].shape[0] < F:
                held = (np.empty((F, V, 3), np.float32), None if normals is None else np.empty((F, V, 3), np.float32))
                buffers[(m, n % 2)] = held
            views = (held[0][:F], None if held[1] is None else held[1][:F])
            result[m] = skin(m, rest, joints, weights, chunk, normals=normals, backend=backend, out=views)
        yield result
