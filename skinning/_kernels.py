"""Compiled skinning kernels (numba), the fast path of :mod:`skinning.deform`.

Layout, chosen by measurement on the 2-core AVX-512 development machine (50k vertices, K = 4,
200 frames): the parallel loop runs over blocks of :data:`BLOCK` vertices; for each vertex the
work is vectorised **over frames**. The per-frame joint tables are passed frames-last, (J, C, F)
(C = 12 for 3x4 matrices, 8 for dual quaternions), so for a vertex's k-th joint the F values of
each component are contiguous and the blend of a whole chunk of frames is a few straight SIMD
loops, with no gathers. Results go to a block buffer (F, BLOCK, 3) copied out frame by frame as
contiguous runs. Earlier layouts measured: vertex-outer with frames inside and strided writes
47 M vertex-frames/s (LBS); frames outer, vertices inner 73 M (LBS), 70-75 M (DQBS) — scalar
code, since LLVM does not vectorise the per-vertex gathers; this layout about 105 M for DQBS.

All arrays are float32 / int32 and C-contiguous; :mod:`skinning.deform` prepares them. Its numpy
functions are the reference these must agree with (tests compare them to 1e-5).

**Exact per frame.** A frame's result must not depend on where it sits in its chunk (a
``--resume`` or a re-run clip skins only the missing frames, so the same frame lands elsewhere).
Full ``fastmath`` breaks that: with reassociation and approximate reciprocals the SIMD body and
the scalar remainder of a frame loop round differently (measured: hundreds of differing frames
in windows of one clip, on AVX2 and AVX-512 machines alike), and a resumed export differed from
an uninterrupted one in the last bit. The kernels allow only the flags that keep every lane's
arithmetic identical: no NaN/Inf/signed-zero care and contraction to FMA (applied alike to
vector and scalar code on one machine), see :data:`_FM`. Loops whose vectorisation needed
reassociation were split into plain per-frame loops (the hemisphere signs go to a scratch row),
which keeps the speed (bench/bench_skin.py).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

#: The fast-math flags of every kernel: not reassoc, arcp or afn (see the module docstring).
_FM = {"nnan", "ninf", "nsz", "contract"}
_OPTS = {"parallel": True, "fastmath": _FM, "cache": True, "nogil": True, "error_model": "numpy"}

#: Vertices per block of the parallel loop.
BLOCK = 128


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _blend_matrices(table, joints, weights, v, acc):
    """acc[c, f] = sum_k w_vk table[j_vk, c, f] (3x4 matrices, frames last)."""
    K = joints.shape[1]
    F = table.shape[2]
    t = table[joints[v, 0]]
    w = weights[v, 0]
    for c in range(12):
        for f in range(F):
            acc[c, f] = w * t[c, f]
    for k in range(1, K):
        t = table[joints[v, k]]
        w = weights[v, k]
        for c in range(12):
            for f in range(F):
                acc[c, f] += w * t[c, f]


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _blend_dual_quats(table, joints, weights, v, acc, running_sum):
    """acc[c, f] = sum_k s_k w_vk table[j_vk, c, f], s_k = +-1 flipping each dual quaternion
    into the hemisphere of the running sum (Blender's rule; with ``running_sum`` False s_k = 1:
    the table's signs were chosen per bone already); then divided by the real norm."""
    K = joints.shape[1]
    F = table.shape[2]
    t = table[joints[v, 0]]
    w = weights[v, 0]
    for c in range(8):
        for f in range(F):
            acc[c, f] = w * t[c, f]
    for k in range(1, K):
        t = table[joints[v, k]]
        w = weights[v, k]
        if not running_sum:
            for c in range(8):
                for f in range(F):
                    acc[c, f] += w * t[c, f]
            continue
        for f in range(F):
            dot = acc[0, f] * t[0, f] + acc[1, f] * t[1, f] + acc[2, f] * t[2, f] + acc[3, f] * t[3, f]
            acc[8, f] = w if dot >= 0.0 else -w       # the signed weight (row 8: scratch)
        for c in range(8):
            for f in range(F):
                acc[c, f] += acc[8, f] * t[c, f]
    for f in range(F):
        inv = np.float32(1.0) / np.sqrt(acc[0, f] * acc[0, f] + acc[1, f] * acc[1, f]
                                        + acc[2, f] * acc[2, f] + acc[3, f] * acc[3, f])
        for c in range(8):
            acc[c, f] *= inv


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _dq_point(acc, f, x, y, z):
    """Apply the f-th blended (unit-real) dual quaternion of ``acc`` to a point:
    p' = p + 2 u x (u x p + w p) + t, u = (rx, ry, rz), t = 2 (w_r v_d - w_d v_r + v_r x v_d)."""
    rw, rx, ry, rz = acc[0, f], acc[1, f], acc[2, f], acc[3, f]
    dw, dx, dy, dz = acc[4, f], acc[5, f], acc[6, f], acc[7, f]
    cx = ry * z - rz * y + rw * x
    cy = rz * x - rx * z + rw * y
    cz = rx * y - ry * x + rw * z
    return (x + 2.0 * (ry * cz - rz * cy + rw * dx - dw * rx + ry * dz - rz * dy),
            y + 2.0 * (rz * cx - rx * cz + rw * dy - dw * ry + rz * dx - rx * dz),
            z + 2.0 * (rx * cy - ry * cx + rw * dz - dw * rz + rx * dy - ry * dx))


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _dq_normal(acc, f, x, y, z):
    """Turn a normal by the f-th blended rotation only."""
    rw, rx, ry, rz = acc[0, f], acc[1, f], acc[2, f], acc[3, f]
    cx = ry * z - rz * y + rw * x
    cy = rz * x - rx * z + rw * y
    cz = rx * y - ry * x + rw * z
    return x + 2.0 * (ry * cz - rz * cy), y + 2.0 * (rz * cx - rx * cz), z + 2.0 * (rx * cy - ry * cx)


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _store(out, buf, v0, v1):
    for f in range(out.shape[0]):
        out[f, v0:v1] = buf[f, : v1 - v0]


@njit(**_OPTS)
def lbs_points(rest, joints, weights, table, out):
    """out[f, v] = (sum_k w_vk M_f[j_vk]) @ [rest_v, 1]; table (J, 12, F): row-major 3x4."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((12, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_matrices(table, joints, weights, v, acc)
            x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
            i = v - v0
            for f in range(F):
                buf[f, i, 0] = acc[0, f] * x + acc[1, f] * y + acc[2, f] * z + acc[3, f]
                buf[f, i, 1] = acc[4, f] * x + acc[5, f] * y + acc[6, f] * z + acc[7, f]
                buf[f, i, 2] = acc[8, f] * x + acc[9, f] * y + acc[10, f] * z + acc[11, f]
        _store(out, buf, v0, v1)


@njit(**_OPTS)
def lbs_points_normals(rest, rest_normals, joints, weights, table, out, out_normals):
    """LBS of points, and of normals by the cofactor (det x inverse transpose) of the blend."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((12, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        nbuf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_matrices(table, joints, weights, v, acc)
            x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
            nx, ny, nz = rest_normals[v, 0], rest_normals[v, 1], rest_normals[v, 2]
            i = v - v0
            for f in range(F):
                m0, m1, m2, m3 = acc[0, f], acc[1, f], acc[2, f], acc[3, f]
                m4, m5, m6, m7 = acc[4, f], acc[5, f], acc[6, f], acc[7, f]
                m8, m9, m10, m11 = acc[8, f], acc[9, f], acc[10, f], acc[11, f]
                buf[f, i, 0] = m0 * x + m1 * y + m2 * z + m3
                buf[f, i, 1] = m4 * x + m5 * y + m6 * z + m7
                buf[f, i, 2] = m8 * x + m9 * y + m10 * z + m11
                # Columns c0 = (m0, m4, m8), c1 = (m1, m5, m9), c2 = (m2, m6, m10):
                # cof(M) n = n0 (c1 x c2) + n1 (c2 x c0) + n2 (c0 x c1).
                ox = nx * (m5 * m10 - m9 * m6) + ny * (m6 * m8 - m10 * m4) + nz * (m4 * m9 - m8 * m5)
                oy = nx * (m9 * m2 - m1 * m10) + ny * (m10 * m0 - m2 * m8) + nz * (m8 * m1 - m0 * m9)
                oz = nx * (m1 * m6 - m5 * m2) + ny * (m2 * m4 - m6 * m0) + nz * (m0 * m5 - m4 * m1)
                inv = np.float32(1.0) / max(np.sqrt(ox * ox + oy * oy + oz * oz), np.float32(1e-30))
                nbuf[f, i, 0] = ox * inv
                nbuf[f, i, 1] = oy * inv
                nbuf[f, i, 2] = oz * inv
        _store(out, buf, v0, v1)
        _store(out_normals, nbuf, v0, v1)


@njit(**_OPTS)
def dqbs_points(rest, joints, weights, table, out, running_sum):
    """Dual quaternion blend skinning of points; table (J, 8, F) = (real wxyz, dual wxyz);
    ``running_sum``: Blender's per-vertex sign rule (else the table's signs are used as they are)."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((9, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_dual_quats(table, joints, weights, v, acc, running_sum)
            x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
            i = v - v0
            for f in range(F):
                buf[f, i, 0], buf[f, i, 1], buf[f, i, 2] = _dq_point(acc, f, x, y, z)
        _store(out, buf, v0, v1)


@njit(**_OPTS)
def dqbs_points_normals(rest, rest_normals, joints, weights, table, out, out_normals, running_sum):
    """DQBS of points, and of normals by the blended rotation only."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((9, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        nbuf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_dual_quats(table, joints, weights, v, acc, running_sum)
            x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
            nx, ny, nz = rest_normals[v, 0], rest_normals[v, 1], rest_normals[v, 2]
            i = v - v0
            for f in range(F):
                buf[f, i, 0], buf[f, i, 1], buf[f, i, 2] = _dq_point(acc, f, x, y, z)
                nbuf[f, i, 0], nbuf[f, i, 1], nbuf[f, i, 2] = _dq_normal(acc, f, nx, ny, nz)
        _store(out, buf, v0, v1)
        _store(out_normals, nbuf, v0, v1)


@njit(**_OPTS)
def frame_bounds(points, out):
    """out[f] = (min, max) over the vertices of points[f], one pass per frame (parallel over
    frames); points (F, V, 3), out (F, 2, 3). :func:`skinning.geometry.frame_bounds` is the
    numpy reference."""
    F, V = points.shape[0], points.shape[1]
    for f in prange(F):
        lo0, lo1, lo2 = points[f, 0, 0], points[f, 0, 1], points[f, 0, 2]
        hi0, hi1, hi2 = lo0, lo1, lo2
        for v in range(1, V):
            x, y, z = points[f, v, 0], points[f, v, 1], points[f, v, 2]
            lo0, hi0 = min(lo0, x), max(hi0, x)
            lo1, hi1 = min(lo1, y), max(hi1, y)
            lo2, hi2 = min(lo2, z), max(hi2, z)
        out[f, 0, 0], out[f, 0, 1], out[f, 0, 2] = lo0, lo1, lo2
        out[f, 1, 0], out[f, 1, 1], out[f, 1, 2] = hi0, hi1, hi2


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _blend_cor(table, joints, weights, v, acc, running_sum):
    """acc[0:12, f]: the LBS blend of the 3x4 matrices; acc[12:16, f]: the weighted sum of the
    rotation quaternions, each flipped into the running sum's hemisphere when ``running_sum``
    (not normalised: :func:`_cor_rotate` divides by the norm). Unused slots (weight 0) after the
    first are skipped: real bindings use about 2 of 4."""
    K = joints.shape[1]
    F = table.shape[2]
    t = table[joints[v, 0]]
    w = weights[v, 0]
    for c in range(16):
        for f in range(F):
            acc[c, f] = w * t[c, f]
    for k in range(1, K):
        w = weights[v, k]
        if w == 0.0:                   # an unused slot
            continue
        t = table[joints[v, k]]
        if not running_sum:
            for c in range(16):
                for f in range(F):
                    acc[c, f] += w * t[c, f]
            continue
        for c in range(12):
            for f in range(F):
                acc[c, f] += w * t[c, f]
        for f in range(F):
            dot = acc[12, f] * t[12, f] + acc[13, f] * t[13, f] + acc[14, f] * t[14, f] + acc[15, f] * t[15, f]
            acc[16, f] = w if dot >= 0.0 else -w      # the signed weight (row 16: scratch)
        for c in range(12, 16):
            for f in range(F):
                acc[c, f] += acc[16, f] * t[c, f]


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _cor_rotate(acc, f, x, y, z):
    """Rotate (x, y, z) by the blended quaternion acc[12:16, f], not normalised:
    v + 2 / |q|^2 (w t + u x t), t = u x v, u = (qx, qy, qz) (one division, no matrix)."""
    qw, qx, qy, qz = acc[12, f], acc[13, f], acc[14, f], acc[15, f]
    s = np.float32(2.0) / (qw * qw + qx * qx + qy * qy + qz * qz)
    tx = qy * z - qz * y
    ty = qz * x - qx * z
    tz = qx * y - qy * x
    return (x + s * (qw * tx + qy * tz - qz * ty), y + s * (qw * ty + qz * tx - qx * tz),
            z + s * (qw * tz + qx * ty - qy * tx))


@njit(inline="always", fastmath=_FM, error_model="numpy")
def _lbs_row(acc, r, f, x, y, z):
    """Row r // 4 of the f-th blended 3x4 matrix applied to the point (x, y, z)."""
    return acc[r, f] * x + acc[r + 1, f] * y + acc[r + 2, f] * z + acc[r + 3, f]


@njit(**_OPTS)
def cor_points(rest, centres, joints, weights, table, out, running_sum):
    """Centre-of-rotation skinning of points: v' = R (v - p*) + M~ [p*, 1], R from the blended
    quaternion, M~ the LBS blend; table (J, 16, F) = (row-major 3x4, quaternion wxyz)."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((17, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_cor(table, joints, weights, v, acc, running_sum)
            cx, cy, cz = centres[v, 0], centres[v, 1], centres[v, 2]
            dx, dy, dz = rest[v, 0] - cx, rest[v, 1] - cy, rest[v, 2] - cz
            i = v - v0
            for f in range(F):
                rx, ry, rz = _cor_rotate(acc, f, dx, dy, dz)
                buf[f, i, 0] = rx + _lbs_row(acc, 0, f, cx, cy, cz)
                buf[f, i, 1] = ry + _lbs_row(acc, 4, f, cx, cy, cz)
                buf[f, i, 2] = rz + _lbs_row(acc, 8, f, cx, cy, cz)
        _store(out, buf, v0, v1)


@njit(**_OPTS)
def cor_points_normals(rest, centres, rest_normals, joints, weights, table, out, out_normals, running_sum):
    """CoR skinning of points, and of normals by the blended rotation R."""
    V = joints.shape[0]
    F = table.shape[2]
    for b in prange((V + BLOCK - 1) // BLOCK):
        v0, v1 = b * BLOCK, min(V, (b + 1) * BLOCK)
        acc = np.empty((17, F), dtype=np.float32)
        buf = np.empty((F, BLOCK, 3), dtype=np.float32)
        nbuf = np.empty((F, BLOCK, 3), dtype=np.float32)
        for v in range(v0, v1):
            _blend_cor(table, joints, weights, v, acc, running_sum)
            cx, cy, cz = centres[v, 0], centres[v, 1], centres[v, 2]
            dx, dy, dz = rest[v, 0] - cx, rest[v, 1] - cy, rest[v, 2] - cz
            nx, ny, nz = rest_normals[v, 0], rest_normals[v, 1], rest_normals[v, 2]
            i = v - v0
            for f in range(F):
                rx, ry, rz = _cor_rotate(acc, f, dx, dy, dz)
                buf[f, i, 0] = rx + _lbs_row(acc, 0, f, cx, cy, cz)
                buf[f, i, 1] = ry + _lbs_row(acc, 4, f, cx, cy, cz)
                buf[f, i, 2] = rz + _lbs_row(acc, 8, f, cx, cy, cz)
                nbuf[f, i, 0], nbuf[f, i, 1], nbuf[f, i, 2] = _cor_rotate(acc, f, nx, ny, nz)
        _store(out, buf, v0, v1)
        _store(out_normals, nbuf, v0, v1)


def thread_count() -> int:
    """Threads the kernels use (numba's setting; the NUMBA_NUM_THREADS variable changes it)."""
    return numba.get_num_threads()
