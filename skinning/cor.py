"""Centres of rotation for CoR skinning (Le & Hodgins 2016), once per binding.

For vertex i the centre is the similarity-weighted mean of the rest-pose triangle centroids::

    p*_i = sum_t s(w_i, w_t) a_t c_t / sum_t s(w_i, w_t) a_t
    s(w_p, w_v) = sum_{j<k} w_pj w_pk w_vj w_vk exp(-(w_pj w_vk - w_pk w_vj)^2 / sigma^2)

with ``a_t`` the triangle's area, ``c_t`` its centroid and ``w_t`` the mean of its corners'
weights. A term is non-zero only for joint pairs (j, k) that both the vertex and the triangle
are influenced by, so triangles are grouped by their influence pairs once, and each vertex
visits only the groups of its own pairs (a few hundred triangles each) instead of all T
triangles. A vertex whose denominator is 0 (one influence) has no centre (NaN): it is skinned
by the blend of its bones alone, which for one influence is the bone's rigid transform.

Shapes: V vertices, T triangles, K influences per vertex, P (triangle, pair) entries.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from skinning.errors import MocapskinError

#: The similarity's width (Le & Hodgins' sigma).
SIGMA = 0.1
#: Largest argument of the exponential's polynomial, after scaling by 1/256; the exponent is at
#: most max(w)^4 / sigma^2 (100 for sigma 0.1), a larger one takes libm's exp.
EXP_REACH = 0.4


def centres_of_rotation(vertices: np.ndarray, triangles: np.ndarray, joints: np.ndarray, weights: np.ndarray,
                        sigma: float = SIGMA) -> np.ndarray:
    """Centres of rotation per vertex.

    Parameters
    ----------
    vertices : (V, 3) float
        Rest positions.
    triangles : (T, 3) int
        Rest-pose triangles (:func:`skinning.geometry.triangulate`).
    joints : (V, K) int
        Influencing joint per vertex and slot (a slot of weight 0 is unused).
    weights : (V, K) float
        Non-negative weights.
    sigma : float
        Width of the similarity.

    Returns
    -------
    centres : (V, 3) float64
        NaN rows for vertices without a centre (fewer than two influences, or no triangle
        sharing two of them).
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
    joints = np.ascontiguousarray(joints, dtype=np.int64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if not (np.isfinite(sigma) and sigma > 0):
        raise MocapskinError(f"the centres' sigma must be a positive number, got {sigma!r}")
    V = len(vertices)
    if joints.shape != weights.shape or joints.shape[0] != V:
        raise MocapskinError(f"joints {joints.shape} and weights {weights.shape} must both be ({V}, K)")
    if triangles.size and (triangles.min() < 0 or triangles.max() >= V):
        raise MocapskinError(f"triangles use vertices outside 0..{V - 1}")
    n_joints = int(joints.max(initial=0)) + 1
    corners = vertices[triangles]                                        # T x 3 x 3
    areas = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    centroids = corners.mean(axis=1)
    counts = _pair_counts(triangles, joints, weights)
    offsets = np.zeros(len(triangles) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    keys = np.empty(offsets[-1], dtype=np.int64)
    entries = np.empty(offsets[-1], dtype=np.int64)
    pair_weights = np.empty((offsets[-1], 2), dtype=np.float64)
    _fill_pairs(triangles, joints, weights, n_joints, offsets, keys, entries, pair_weights)
    order = np.argsort(keys, kind="stable")                              # group by pair: P entries
    keys, entries, pair_weights = keys[order], entries[order], pair_weights[order]
    groups, starts = np.unique(keys, return_index=True)
    starts = np.append(starts, len(keys)).astype(np.int64)
    # Per entry, contiguous in group order: w_tj, w_tk, w_tj w_tk a_t, and that times c_t.
    mass = pair_weights[:, 0] * pair_weights[:, 1] * areas[entries]
    table = np.ascontiguousarray(np.column_stack([pair_weights, mass, mass[:, None] * centroids[entries]]).T)
    kappa = 1.0 / (sigma * sigma)
    largest = max(1.0, float(weights.max(initial=0.0))) ** 4      # (w_pj w_vk - w_pk w_vj)^2 at most
    centres = np.empty((V, 3), dtype=np.float64)
    _vertex_centres(joints, weights, n_joints, groups, starts, table, kappa, kappa * largest <= 256 * EXP_REACH,
                    centres)
    return centres


@njit(cache=True)
def _triangle_influences(triangles, joints, weights, t, tj, tw):
    """The dense mean weights of triangle t as (joint, weight) lists; returns their count."""
    n = 0
    K = joints.shape[1]
    for c in range(3):
        v = triangles[t, c]
        for k in range(K):
            w = weights[v, k]
            if w <= 0.0:
                continue
            j = joints[v, k]
            found = False
            for m in range(n):
                if tj[m] == j:
                    tw[m] += w / 3.0
                    found = True
                    break
            if not found:
                tj[n] = j
                tw[n] = w / 3.0
                n += 1
    return n


@njit(cache=True)
def _pair_counts(triangles, joints, weights):
    T = triangles.shape[0]
    counts = np.zeros(T, dtype=np.int64)
    tj = np.empty(3 * joints.shape[1], dtype=np.int64)
    tw = np.empty(3 * joints.shape[1], dtype=np.float64)
    for t in range(T):
        n = _triangle_influences(triangles, joints, weights, t, tj, tw)
        counts[t] = n * (n - 1) // 2
    return counts


@njit(cache=True)
def _fill_pairs(triangles, joints, weights, n_joints, offsets, keys, entries, pair_weights):
    """Per (triangle, pair): key j * J + k with j < k, the triangle, (w_tj, w_tk)."""
    tj = np.empty(3 * joints.shape[1], dtype=np.int64)
    tw = np.empty(3 * joints.shape[1], dtype=np.float64)
    for t in range(triangles.shape[0]):
        n = _triangle_influences(triangles, joints, weights, t, tj, tw)
        p = offsets[t]
        for a in range(n):
            for b in range(a + 1, n):
                if tj[a] < tj[b]:
                    j, k, wj, wk = tj[a], tj[b], tw[a], tw[b]
                else:
                    j, k, wj, wk = tj[b], tj[a], tw[b], tw[a]
                keys[p] = j * n_joints + k
                entries[p] = t
                pair_weights[p, 0] = wj
                pair_weights[p, 1] = wk
                p += 1


@njit(inline="always", fastmath=True)
def _exp_fast(x):
    """exp(-x) for 0 <= x <= 256 EXP_REACH, straight-line (vectorises, where libm's exp does not):
    a degree-14 Taylor polynomial of exp(-x / 256), squared 8 times; relative error ~1e-14."""
    y = x * (1.0 / 256.0)
    e = 1.0 - y * (1.0 - y * (1.0 / 2) * (1.0 - y * (1.0 / 3) * (1.0 - y * (1.0 / 4) * (1.0 - y * (1.0 / 5) * (
        1.0 - y * (1.0 / 6) * (1.0 - y * (1.0 / 7) * (1.0 - y * (1.0 / 8) * (1.0 - y * (1.0 / 9) * (
            1.0 - y * (1.0 / 10) * (1.0 - y * (1.0 / 11) * (1.0 - y * (1.0 / 12) * (1.0 - y * (1.0 / 13) * (
                1.0 - y * (1.0 / 14))))))))))))))
    e = e * e
    e = e * e
    e = e * e
    e = e * e
    e = e * e
    e = e * e
    e = e * e
    return e * e


@njit(parallel=True, cache=True, fastmath=True)
def _vertex_centres(joints, weights, n_joints, groups, starts, table, kappa, fast, centres):
    """centres[v] = sum s a_t c_t / sum s a_t over the groups of v's influence pairs; ``kappa``
    = 1 / sigma^2; ``fast``: every exponent is in :func:`_exp_fast`'s range."""
    V, K = joints.shape
    tj, tk, mass, mx, my, mz = table[0], table[1], table[2], table[3], table[4], table[5]
    for v in prange(V):
        num0 = 0.0
        num1 = 0.0
        num2 = 0.0
        den = 0.0
        for a in range(K):
            wa = weights[v, a]
            if wa <= 0.0:
                continue
            for b in range(K):
                wb = weights[v, b]
                ja, jb = joints[v, a], joints[v, b]
                if wb <= 0.0 or ja >= jb:            # each pair once, as j < k
                    continue
                key = ja * n_joints + jb
                g = np.searchsorted(groups, key)
                if g >= groups.shape[0] or groups[g] != key:
                    continue
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                if fast:
                    for p in range(starts[g], starts[g + 1]):
                        d = wa * tk[p] - wb * tj[p]
                        e = _exp_fast(d * d * kappa)
                        s0 += mass[p] * e
                        s1 += mx[p] * e
                        s2 += my[p] * e
                        s3 += mz[p] * e
                else:
                    for p in range(starts[g], starts[g + 1]):
                        d = wa * tk[p] - wb * tj[p]
                        e = np.exp(-d * d * kappa)
                        s0 += mass[p] * e
                        s1 += mx[p] * e
                        s2 += my[p] * e
                        s3 += mz[p] * e
                ab = wa * wb
                den += ab * s0
                num0 += ab * s1
                num1 += ab * s2
                num2 += ab * s3
        if den > 0.0:
            centres[v, 0] = num0 / den
            centres[v, 1] = num1 / den
            centres[v, 2] = num2 / den
        else:
            centres[v, 0] = np.nan
            centres[v, 1] = np.nan
            centres[v, 2] = np.nan
