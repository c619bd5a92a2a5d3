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

from skinning._native import address, library, parallel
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
    lib, T, K = library(), len(triangles), joints.shape[1]
    counts = np.zeros(T, dtype=np.int64)
    args = (address(triangles), T, address(joints), address(weights), K, n_joints)
    if lib.cor_pairs(*args, address(counts), None, None, None, None):
        raise MemoryError("no memory for the centres' pair lists")
    offsets = np.zeros(T + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    keys = np.empty(offsets[-1], dtype=np.int64)
    entries = np.empty(offsets[-1], dtype=np.int64)
    pair_weights = np.empty((offsets[-1], 2), dtype=np.float64)
    if lib.cor_pairs(*args, address(counts), address(offsets), address(keys), address(entries),
                     address(pair_weights)):
        raise MemoryError("no memory for the centres' pair lists")
    order = np.argsort(keys, kind="stable")                              # group by pair: P entries
    keys, entries, pair_weights = keys[order], entries[order], pair_weights[order]
    groups, starts = np.unique(keys, return_index=True)
    groups = np.ascontiguousarray(groups, dtype=np.int64)
    starts = np.append(starts, len(keys)).astype(np.int64)
    # Per entry, contiguous in group order: w_tj, w_tk, w_tj w_tk a_t, and that times c_t.
    mass = pair_weights[:, 0] * pair_weights[:, 1] * areas[entries]
    table = np.ascontiguousarray(np.column_stack([pair_weights, mass, mass[:, None] * centroids[entries]]).T)
    kappa = 1.0 / (sigma * sigma)
    largest = max(1.0, float(weights.max(initial=0.0))) ** 4      # (w_pj w_vk - w_pk w_vj)^2 at most
    centres = np.empty((V, 3), dtype=np.float64)
    parallel(lib.cor_vertex_centres, V, address(joints), address(weights), K, n_joints, address(groups),
             len(groups), address(starts), address(table), table.shape[1], kappa,
             int(kappa * largest <= 256 * EXP_REACH), address(centres), align=1, grain=64)
    return centres
