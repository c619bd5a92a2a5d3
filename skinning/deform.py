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
* **Signs** (``dq_signs``): ``"blender"`` flips per vertex, as above; ``"hierarchy"`` flips
  each bone's dual quaternion into the hemisphere of its parent's, once per frame
  (:func:`skinning.rotations.hemisphere_along_hierarchy`), and every vertex blends those signs
  as they are, so neighbouring vertices never choose differently (no tear where influences
  differ by more than 180 degrees). The chain's default is :data:`DEFAULT_DQ_SIGNS`.
* **CoR** (centre-of-rotation skinning, Le & Hodgins 2016): per vertex, ``q`` = the normalised
  weighted sum of the influences' rotation quaternions (signs as DQBS's), ``R = R(q)``;
  ``(R~, t~)`` = the LBS blend of ``[R_j | t_j]``; ``t = R~ p* + t~ - R p*``; ``v' = R v + t``;
  normals by ``R``. ``p*`` are the centres of :func:`skinning.cor.centres_of_rotation`; a
  vertex without one (NaN: one influence) is skinned by the LBS blend, its bone's rigid
  transform. Scaled transforms get DQBS's two-phase treatment: the scale factors blended by LBS
  move the vertex and its centre, then CoR of the rigid parts.

Two implementations: the compiled kernels in :mod:`skinning._kernels` (C; float32; the
default) and plain numpy (float64; ``backend="numpy"``), which is the reference the kernels are
tested against. Both return float32 positions.

Streaming: :func:`skin_stream` turns an iterator of transform chunks into an iterator of skinned
chunks, so memory does not grow with the number of frames. :data:`CHUNK_BYTES` sets how many
frames go in a chunk (:func:`frames_per_chunk`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator

import numpy as np

from skinning.errors import MocapskinError
from skinning.rotations import (
    dual_quat_apply_normals,
    dual_quat_apply_points,
    dual_quats_from_transforms,
    hemisphere_along_hierarchy,
    matrices_from_quats,
    polar_decompositions,
    quats_from_matrices,
)

#: Output bytes per chunk of frames (positions of one method): the default chunk holds
#: ``CHUNK_BYTES // (12 V)`` frames, but at least :data:`MIN_CHUNK_FRAMES` while those stay
#: within :data:`MAX_CHUNK_BYTES` (:func:`frames_per_chunk`). Change it here, or pass
#: ``chunk_frames`` to the functions that take it. Measured (2026-12-17, 2 cores, 8 MB L3): a
#: batch of the 11 shared clips with makehuman_body.obj (13,380 vertices) to npz took 4.76-5.35 s
#: with chunks of 128 frames (20 MB) and 5.08-5.31 s with 64 against 5.68-6.17 s with 417 (64 MB,
#: the default before) and 5.52-6.20 s with 32, three runs each, taking turns (``--workers 2``;
#: ``--workers 1`` 4-11 % faster at 64); skinning alone, with no writes, runs 3-4 % slower at 104
#: frames than at 417.
CHUNK_BYTES = 16 * 2**20
#: Frames a chunk has at least (while within :data:`MAX_CHUNK_BYTES`): below about 64 the
#: per-chunk work shows (50,000 vertices: LBS 220 M vertex-frames/s at 64 frames and 111, 188 M
#: at 27).
MIN_CHUNK_FRAMES = 64
#: The most bytes :data:`MIN_CHUNK_FRAMES` may take per method (a mesh of millions of vertices
#: gets fewer frames).
MAX_CHUNK_BYTES = 64 * 2**20

class BufferPool:
    """The chunk buffers of :func:`skin_stream`, kept for the passes that follow in one process.

    A fresh buffer's pages are zeroed by the kernel when first written: a batch worker that
    skinned clip after clip into new buffers spent 12 % of its CPU time there (perf: 1.85 GB of
    huge pages faulted in for the 11 shared clips with ``--workers 1``). A pass borrows its
    buffers in a :meth:`lease` and gives them all back when the lease ends (when every consumer
    of the pass is done with them); the next pass takes the same memory. Thread-safe: two
    leases open at once never share a buffer. Keeps at most ``keep_bytes`` of spare buffers
    (the largest).
    """

    def __init__(self, keep_bytes: int = 2**30):
        import threading

        self.keep_bytes = int(keep_bytes)
        self.fresh = 0                     # buffers allocated so far (not taken from the spares)
        self._spare: list = []             # flat float32 arrays
        self._lock = threading.Lock()

    def _take(self, size: int) -> np.ndarray:
        with self._lock:
            fits = [k for k, a in enumerate(self._spare) if a.size >= size]
            if fits:
                return self._spare.pop(min(fits, key=lambda k: self._spare[k].size))
            self.fresh += 1
        return np.empty(size, np.float32)

    def _give_back(self, buffers: list) -> None:
        with self._lock:
            spare = sorted(self._spare + buffers, key=lambda a: -a.size)
            kept, total = [], 0
            for array in spare:
                if total + array.nbytes <= self.keep_bytes:
                    kept.append(array)
                    total += array.nbytes
            self._spare = kept

    @contextlib.contextmanager
    def lease(self):
        """Yield ``take(shape) -> float32 array of that shape`` (C-contiguous, contents
        undefined) for one pass; every array taken comes back to the pool on leaving."""
        taken: list = []

        def take(shape) -> np.ndarray:
            size = int(np.prod(shape))
            flat = self._take(size)
            taken.append(flat)
            return flat[:size].reshape(shape)

        try:
            yield take
        finally:
            self._give_back(taken)


def _new_buffer(shape) -> np.ndarray:
    return np.empty(shape, np.float32)


#: Relative deviation of a transform's 3x3 from a rotation above which it counts as scaled.
SCALE_TOLERANCE = 1e-6

METHODS = ("lbs", "dqbs", "cor")
#: How DQBS (and CoR's quaternion blend) choose the sign of each influence: per bone along the
#: hierarchy, or per vertex against the running sum (Blender's "Preserve Volume").
DQ_SIGNS = ("hierarchy", "blender")
#: The chain's default (``skin --dq-signs``): it cannot tear where a vertex's influences are more
#: than 180 degrees apart (tests/test_dq_signs.py), gave the running sum's skin on every shared
#: clip (the README's measurements), and its kernel skips the per-vertex sign test.
DEFAULT_DQ_SIGNS = "hierarchy"


def frames_per_chunk(n_vertices: int, chunk_bytes: int = CHUNK_BYTES) -> int:
    """Frames per chunk: one method's positions of a chunk take about ``chunk_bytes``, but a
    chunk has at least :data:`MIN_CHUNK_FRAMES` frames where those take at most
    :data:`MAX_CHUNK_BYTES`."""
    frame = max(1, 12 * n_vertices)
    return max(1, int(chunk_bytes // frame), min(MIN_CHUNK_FRAMES, int(MAX_CHUNK_BYTES // frame)))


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
    """True when any (..., 4, 4) transform's 3x3 part A is not a rotation (scale, shear,
    mirror): ``A^T A`` off the identity by more than ``tolerance`` in an entry, or ``det A < 0``.
    Non-finite transforms do not count (they reach the kernels, which give NaN where they act;
    the two-phase path's decomposition would fail on them).

    Written out over the nine entries (each a contiguous row of all the transforms): 1 ms for a
    111-frame, 31-joint chunk where stacked 3x3 matmuls and ``det`` took 4 ms, paid per chunk."""
    a = np.asarray(transforms, dtype=np.float64)[..., :3, :3].reshape(-1, 9).T.copy()
    if a.shape[1] == 0 or not np.isfinite(a).all():
        return False
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a                         # row-major: columns (a0, a3, a6) ...
    off = max(float(np.abs(x).max()) for x in (
        a0 * a0 + a3 * a3 + a6 * a6 - 1.0, a1 * a1 + a4 * a4 + a7 * a7 - 1.0, a2 * a2 + a5 * a5 + a8 * a8 - 1.0,
        a0 * a1 + a3 * a4 + a6 * a7, a0 * a2 + a3 * a5 + a6 * a8, a1 * a2 + a4 * a5 + a7 * a8))
    det = a0 * (a4 * a8 - a5 * a7) - a1 * (a3 * a8 - a5 * a6) + a2 * (a3 * a7 - a4 * a6)
    return bool(off > tolerance or (det < 0).any())


# ------------------------------------------------------------------------- numpy reference


def _lbs_numpy(rest, normals, joints, weights, transforms, parents=None, centres=None, scaled=None):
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


def _blend_dual_quats(dqs, joints, weights, running_sum=True):
    """F x V x C blend of (F, J, C) (dual) quaternions: with the running-sum hemisphere rule on
    the first four components, or (``running_sum`` False) with the signs as they are."""
    gathered = dqs[:, joints]                                    # F x V x K x C
    acc = weights[None, :, 0, None] * gathered[:, :, 0]
    for k in range(1, joints.shape[1]):
        q = gathered[:, :, k]
        sign = np.where(np.einsum("fvi,fvi->fv", acc[..., :4], q[..., :4]) < 0, -1.0, 1.0) if running_sum else 1.0
        acc = acc + (sign * weights[None, :, k])[..., None] * q
    return acc


def _signed(table, parents):
    """(F, J, C) per-joint (dual) quaternions with the signs of the rule: ``parents`` None keeps
    them (Blender's rule flips per vertex later), else along the hierarchy."""
    return table if parents is None else hemisphere_along_hierarchy(table, parents)


def _dqbs_numpy(rest, normals, joints, weights, transforms, parents=None, centres=None, scaled=None):
    if _scaled(transforms, scaled):
        rigid, scale = _split_scale(transforms)
        rest, normals = _lbs_numpy(rest, normals, joints, weights, scale)
        return _dqbs_numpy_rigid(rest, normals, joints, weights, rigid, True, parents)
    return _dqbs_numpy_rigid(rest, normals, joints, weights, transforms, False, parents)


def _dqbs_numpy_rigid(rest, normals, joints, weights, transforms, per_frame, parents):
    blended = _blend_dual_quats(_signed(dual_quats_from_transforms(transforms), parents), joints, weights,
                                running_sum=parents is None)
    points = dual_quat_apply_points(blended, rest if per_frame else rest[None])
    if normals is None:
        return points, None
    return points, dual_quat_apply_normals(blended, normals if per_frame else normals[None])


def _cor_numpy(rest, normals, joints, weights, transforms, parents=None, centres=None, scaled=None):
    centres = _centres_or_rest(None if centres is None else np.asarray(centres, dtype=np.float64), rest)
    if _scaled(transforms, scaled):
        rigid, scale = _split_scale(transforms)
        rest, normals = _lbs_numpy(rest, normals, joints, weights, scale)
        centres, _ = _lbs_numpy(centres, None, joints, weights, scale)
        return _cor_numpy_rigid(rest, normals, centres, joints, weights, rigid, parents)
    return _cor_numpy_rigid(rest[None], None if normals is None else normals[None], centres[None], joints, weights,
                            transforms, parents)


def _cor_numpy_rigid(rest, normals, centres, joints, weights, transforms, parents):
    """rest, normals, centres: (F or 1, V, 3)."""
    M = np.einsum("vk,fvkij->fvij", weights, transforms[:, joints, :3, :])        # F x V x 3 x 4
    q = _blend_dual_quats(_signed(quats_from_matrices(transforms[..., :3, :3]), parents), joints, weights,
                          running_sum=parents is None)                           # F x V x 4
    R = matrices_from_quats(q)                                                   # F x V x 3 x 3
    points = (np.einsum("fvij,fvj->fvi", R, rest - centres) + np.einsum("fvij,fvj->fvi", M[..., :3], centres)
              + M[..., 3])
    if normals is None:
        return points, None
    return points, np.einsum("fvij,fvj->fvi", R, np.broadcast_to(normals, points.shape))


def _centres_or_rest(centres, rest):
    """(V, 3) centres with a vertex's own rest position where it has none (NaN): the blend of
    its bones then moves it, i.e. its bone's rigid transform for one influence. Floats keep their
    type, and centres without NaN are returned as they are (:func:`skin_stream` resolves them
    once, not per chunk)."""
    if centres is None:
        raise MocapskinError("cor skinning needs the centres of rotation (skinning.cor.centres_of_rotation)")
    centres = np.asarray(centres)
    if centres.shape != np.shape(rest):
        raise MocapskinError(f"centres of rotation {centres.shape} do not match the {np.shape(rest)} rest positions")
    if not np.issubdtype(centres.dtype, np.floating):
        centres = centres.astype(np.float64)
    if not np.isnan(centres).any():                 # (one flat pass: the chain's are resolved)
        return centres
    return np.where(np.isnan(centres).any(axis=1, keepdims=True), rest, centres).astype(centres.dtype, copy=False)


def _scaled(transforms, scaled):
    """``scaled`` as the caller found it (:func:`skin` tests once per call), else tested here."""
    return has_scale(transforms) if scaled is None else scaled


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


def _run_kernel(points_kernel, normals_kernel, table, rest, normals, joints, weights, out, out_n, **flags):
    """Call a compiled kernel pair on prepared inputs: (points, normals or None)."""
    F, V = table.shape[0], rest.shape[0]
    table = _frames_last(table)
    args = _kernel_inputs(rest, joints, weights)
    extra = tuple(flags.values())
    out = _buffer(out, F, V)
    if normals is None:
        points_kernel(*args, table, out, *extra)
        return out, None
    out_n = _buffer(out_n, F, V)
    normals_kernel(args[0], np.ascontiguousarray(normals, dtype=np.float32), args[1], args[2], table, out, out_n,
                   *extra)
    return out, out_n


def _lbs_compiled(rest, normals, joints, weights, transforms, out=None, out_n=None, parents=None, centres=None,
                  scaled=None):
    from skinning import _kernels

    mats = transforms[..., :3, :].reshape(transforms.shape[0], -1, 12)
    return _run_kernel(_kernels.lbs_points, _kernels.lbs_points_normals, mats, rest, normals, joints, weights,
                       out, out_n)


def _dqbs_compiled(rest, normals, joints, weights, transforms, out=None, out_n=None, parents=None, centres=None,
                   scaled=None):
    from skinning import _kernels

    if _scaled(transforms, scaled):
        # Two-phase: the per-frame scaled rest positions differ per frame, so this path runs
        # frame by frame through the same kernels (rare: CMU transforms are rigid).
        rigid, scale = _split_scale(transforms)
        points, out_n = [], []
        for f in range(transforms.shape[0]):
            p, n = _lbs_compiled(rest, normals, joints, weights, scale[f:f + 1])
            p, n = _dqbs_compiled(p[0].astype(np.float64), None if n is None else n[0], joints, weights,
                                  rigid[f:f + 1], parents=parents, scaled=False)
            points.append(p)
            out_n.append(n)
        return np.concatenate(points), None if normals is None else np.concatenate(out_n)
    dqs = _signed(dual_quats_from_transforms(transforms), parents)
    return _run_kernel(_kernels.dqbs_points, _kernels.dqbs_points_normals, dqs, rest, normals, joints, weights,
                       out, out_n, running_sum=parents is None)


def _cor_compiled(rest, normals, joints, weights, transforms, out=None, out_n=None, parents=None, centres=None,
                  scaled=None):
    from skinning import _kernels

    centres = _centres_or_rest(centres, rest)
    if _scaled(transforms, scaled):
        # Two-phase, frame by frame as DQBS's: the scale factors move the vertex and its centre.
        rigid, scale = _split_scale(transforms)
        points, out_n = [], []
        for f in range(transforms.shape[0]):
            p, n = _lbs_compiled(rest, normals, joints, weights, scale[f:f + 1])
            c, _ = _lbs_compiled(centres, None, joints, weights, scale[f:f + 1])
            p, n = _cor_compiled(p[0].astype(np.float64), None if n is None else n[0], joints, weights,
                                 rigid[f:f + 1], parents=parents, centres=c[0].astype(np.float64), scaled=False)
            points.append(p)
            out_n.append(n)
        return np.concatenate(points), None if normals is None else np.concatenate(out_n)
    table = np.concatenate([transforms[..., :3, :].reshape(transforms.shape[0], -1, 12),
                            _signed(quats_from_matrices(transforms[..., :3, :3]), parents)], axis=-1)
    F, V = transforms.shape[0], rest.shape[0]
    table, centres = _frames_last(table), np.ascontiguousarray(centres, dtype=np.float32)
    rest32, joints32, weights32 = _kernel_inputs(rest, joints, weights)
    running_sum = parents is None
    out = _buffer(out, F, V)
    if normals is None:
        _kernels.cor_points(rest32, centres, joints32, weights32, table, out, running_sum)
        return out, None
    out_n = _buffer(out_n, F, V)
    _kernels.cor_points_normals(rest32, centres, np.ascontiguousarray(normals, dtype=np.float32), joints32, weights32,
                                table, out, out_n, running_sum)
    return out, out_n


def _buffer(out, F, V):
    """A caller's (F, V, 3) float32 buffer (reused across chunks: no page faults), or a new one."""
    if out is None:
        return np.empty((F, V, 3), dtype=np.float32)
    if out.shape != (F, V, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise MocapskinError(f"out must be a C-contiguous float32 array of shape {(F, V, 3)}")
    return out


def _frames_last(table):
    """(F, J, C) per-frame joint table -> (J, G, C, 16) float32, the kernels' layout: frames in
    groups of 16 (G = F / 16 rounded up, the last group padded with 0), each group's C rows of 16
    frames contiguous and 64-byte aligned. A vertex's influence then reads one contiguous run per
    group of frames, where rows a chunk apart made C streams per influence: the kernels alone,
    with DQBS's normalisation saved as well, +6 % LBS, +4 % CoR, +30 % DQBS on one thread and
    +10 %, +15 %, +38 % on two (measured on the 2-core AVX2 machine); the 64-byte alignment
    alone gave +8 % at 111-frame chunks."""
    from skinning._kernels import GROUP

    F, J, C = table.shape
    G = -(-F // GROUP)
    flat = np.zeros(J * G * C * GROUP + 16, dtype=np.float32)
    start = (-flat.ctypes.data % 64) // 4
    out = flat[start:start + J * G * C * GROUP].reshape(J, G, C, GROUP)
    padded = np.zeros((G * GROUP, J, C), dtype=np.float32)
    padded[:F] = table
    out[...] = padded.reshape(G, GROUP, J, C).transpose(2, 0, 3, 1)
    return out


def _kernel_inputs(rest, joints, weights):
    return (np.ascontiguousarray(rest, dtype=np.float32), np.ascontiguousarray(joints, dtype=np.int32),
            np.ascontiguousarray(weights, dtype=np.float32))


_IMPLEMENTATIONS = {
    ("lbs", "numpy"): _lbs_numpy,
    ("dqbs", "numpy"): _dqbs_numpy,
    ("lbs", "compiled"): _lbs_compiled,
    ("dqbs", "compiled"): _dqbs_compiled,
    ("cor", "numpy"): _cor_numpy,
    ("cor", "compiled"): _cor_compiled,
}


def available_backend() -> str:
    """The default backend: ``"compiled"`` (:mod:`skinning._native` builds it where missing)."""
    return "compiled"


def skin(method: str, rest: np.ndarray, joints: np.ndarray, weights: np.ndarray, transforms: np.ndarray,
         normals: np.ndarray | None = None, backend: str = "auto", out: tuple | None = None, *,
         dq_signs: str = "blender", parents: np.ndarray | None = None, centres: np.ndarray | None = None) -> tuple:
    """Skin a mesh for a batch of frames.

    Parameters
    ----------
    method : str
        ``"lbs"``, ``"dqbs"`` or ``"cor"``.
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
        ``"compiled"`` (C kernels, float32), ``"numpy"`` (reference, float64) or ``"auto"``.
    out : (points, normals) of (F, V, 3) float32 buffers, optional
        Written in place by the compiled backend (``normals`` may be None); saves the page
        faults of a fresh allocation per chunk, which cost as much as the skinning itself.
    dq_signs : str
        Sign rule of dqbs and cor (:data:`DQ_SIGNS`): ``"blender"`` (per vertex, the running
        sum; the default here, as it needs no skeleton) or ``"hierarchy"`` (per bone, needs
        ``parents``; the chain's default, :data:`DEFAULT_DQ_SIGNS`).
    parents : (J,) int, optional
        Parent of each joint (-1 for the root), parents before children.
    centres : (V, 3) float, optional
        Centres of rotation for ``"cor"`` (:func:`skinning.cor.centres_of_rotation`; NaN rows:
        none).

    Returns
    -------
    points : (F, V, 3) float32
    normals : (F, V, 3) float32 unit vectors, or None
    """
    if method not in METHODS:
        raise MocapskinError(f"unknown skinning method {method!r} (expected one of {', '.join(METHODS)})")
    if dq_signs not in DQ_SIGNS:
        raise MocapskinError(f"unknown sign rule {dq_signs!r} (expected one of {', '.join(DQ_SIGNS)})")
    if dq_signs == "hierarchy" and parents is None:
        raise MocapskinError("dq_signs 'hierarchy' needs the skeleton's parents")
    if np.ndim(joints) != 2 or np.shape(joints) != np.shape(weights) or np.shape(joints)[1] < 1:
        raise MocapskinError(f"joints {np.shape(joints)} and weights {np.shape(weights)} must both be (V, K) with "
                             "K >= 1 influences per vertex")
    backend = available_backend() if backend == "auto" else backend
    transforms = np.asarray(transforms, dtype=np.float64)
    scaled = has_scale(transforms)
    if backend == "compiled" and not scaled:
        # The kernels' float32 inputs, converted here unless the caller has (skin_stream does, once).
        rest32, joints32, weights32 = _kernel_inputs(rest, joints, weights)
        args = (rest32, None if normals is None else np.ascontiguousarray(normals, dtype=np.float32), joints32,
                weights32, transforms)
    else:
        args = (np.asarray(rest, dtype=np.float64), None if normals is None else np.asarray(normals, dtype=np.float64),
                np.asarray(joints), np.asarray(weights, dtype=np.float64), transforms)
    options = {"parents": None if dq_signs == "blender" else np.asarray(parents), "centres": centres,
               "scaled": scaled}
    if backend == "compiled" and out is not None and not scaled:
        points, out_normals = _IMPLEMENTATIONS[(method, backend)](*args, out=out[0], out_n=out[1], **options)
    else:
        points, out_normals = _IMPLEMENTATIONS[(method, backend)](*args, **options)
    return (points.astype(np.float32, copy=False),
            None if out_normals is None else out_normals.astype(np.float32, copy=False))


def skin_stream(methods: Iterable[str], rest: np.ndarray, joints: np.ndarray, weights: np.ndarray,
                transform_chunks: Iterable[np.ndarray], normals: np.ndarray | None = None,
                backend: str = "auto", take=None, **options) -> Iterator[dict]:
    """Skin chunk after chunk: for each (F_c, J, 4, 4) chunk of skinning transforms, yield
    ``{method: (points (F_c, V, 3) float32, normals or None)}``. ``options``: :func:`skin`'s
    ``dq_signs``, ``parents``, ``centres``.

    Memory holds two chunks per method: the arrays yielded are views of two buffers used in
    turn, so a chunk stays valid while the next one is computed (see :func:`skinning.threads.prefetch`) and is
    overwritten by the one after; a consumer that keeps them longer must copy. ``take(shape)``
    makes those buffers (float32; default new arrays; a :meth:`BufferPool.lease` reuses a
    finished pass's).
    """
    take = take or _new_buffer
    methods = tuple(methods)
    V = len(rest)
    backend = available_backend() if backend == "auto" else backend
    if backend == "compiled":
        # The kernels' inputs once for the stream, not per chunk (and CoR's centres resolved).
        rest, joints, weights = _kernel_inputs(rest, joints, weights)
        normals = None if normals is None else np.ascontiguousarray(normals, dtype=np.float32)
        if "cor" in methods and options.get("centres") is not None:
            centres = _centres_or_rest(options["centres"], rest)
            options = dict(options, centres=np.ascontiguousarray(centres, dtype=np.float32))
    buffers: dict = {}
    for n, chunk in enumerate(transform_chunks):
        F = len(chunk)
        result = {}
        for m in methods:
            held = buffers.get((m, n % 2))
            if held is None or held[0].shape[0] < F:
                held = (take((F, V, 3)), None if normals is None else take((F, V, 3)))
                buffers[(m, n % 2)] = held
            views = (held[0][:F], None if held[1] is None else held[1][:F])
            result[m] = skin(m, rest, joints, weights, chunk, normals=normals, backend=backend, out=views, **options)
        yield result
