"""Mesh geometry as free functions of arrays: volumes, edges, inside tests, segment distances.

Shapes: V vertices, T triangles, E edges, P query points, B segments.
"""

from __future__ import annotations

import numpy as np

#: Canonical axes (Y up, the character facing +Z) from mesh axes, per up axis of the mesh.
CANONICAL_FROM_MESH = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),     # Z up, facing -Y -> Y up, facing +Z
}
#: 180 degrees about Y (a character facing -Z of the canonical frame).
TURN = np.diag([-1.0, 1.0, -1.0])
#: Turns about the canonical Y that make a character facing canonical +Z (``facing`` 1), -Z (-1),
#: +X (2) or -X (-2) face +Z (its left then at +X).
FACING_TURNS = {
    1: np.eye(3),
    -1: TURN,
    2: np.array([[0.0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),       # 90 degrees about Y, clockwise from above
    -2: np.array([[0.0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),
}


def mesh_from_canonical(up: str = "y", facing: int = 1) -> np.ndarray:
    """(3, 3) rotation from the canonical frame (Y up, character facing +Z) to mesh axes, for a
    mesh whose up axis is ``up`` and whose character faces canonical +Z (``facing`` 1), -Z (-1),
    +X (2) or -X (-2) (:data:`FACING_TURNS`)."""
    return CANONICAL_FROM_MESH[up].T @ FACING_TURNS[int(facing)].T




def signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float | np.ndarray:
    """Signed volume enclosed by triangles (divergence theorem); exact for closed, outward-
    oriented surfaces. ``vertices`` (V, 3) or (F, V, 3) -> float or (F,) float."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[..., triangles[:, 0], :], v[..., triangles[:, 1], :], v[..., triangles[:, 2], :]
    # a . (b x c) written out per component: np.cross on (..., T, 3) costs several times more.
    det = (a[..., 0] * (b[..., 1] * c[..., 2] - b[..., 2] * c[..., 1])
           + a[..., 1] * (b[..., 2] * c[..., 0] - b[..., 0] * c[..., 2])
           + a[..., 2] * (b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0]))
    return det.sum(axis=-1) / 6.0


def pieces(n: int, pairs: np.ndarray) -> np.ndarray:
    """(n,) int64: the connected piece of each of ``n`` points joined by (E, 2) ``pairs`` (the
    edges of a mesh), numbered 0, 1, ... by their smallest point. Union by hooking each root to
    the smaller, then halving paths until every point names its root: a few rounds of vectorised
    passes, with no sparse-graph library (scipy's import alone cost 0.19 s of a bind)."""
    parent = np.arange(n)
    a, b = np.asarray(pairs, dtype=np.int64).reshape(-1, 2).T
    while True:
        ra, rb = parent[a], parent[b]
        differ = ra != rb
        if not differ.any():
            break
        low = np.minimum(ra[differ], rb[differ])
        np.minimum.at(parent, ra[differ], low)
        np.minimum.at(parent, rb[differ], low)
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped
    return np.unique(parent, return_inverse=True)[1].astype(np.int64)


def coincident(vertices: np.ndarray) -> tuple | None:
    """Vertices at exactly the same position (a glTF's UV seams, an STL's unshared corners):
    (first (U,) int: the first vertex at each distinct position, inverse (V,) int: each vertex's
    position in ``first``), or None when all V positions differ."""
    _, first, inverse = np.unique(np.asarray(vertices), axis=0, return_index=True, return_inverse=True)
    if len(first) == len(inverse):
        return None
    return first, inverse.ravel()


def unique_edges(triangles: np.ndarray) -> np.ndarray:
    """(E, 2) int64 undirected edges of (T, 3) triangles, each once, smaller index first."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e = np.sort(e, axis=1)
    if not len(e):
        return e.reshape(0, 2)
    n = int(e.max()) + 1                  # one int64 key per edge: 1-D unique is ~10x a row unique
    keys = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([keys // n, keys % n], axis=1)


def winding_numbers(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray,
                    chunk: int = 256) -> np.ndarray:
    """Generalised winding number of each point (P,) with respect to the triangle soup:
    about 1 inside a closed outward surface, 0 outside (robust to small holes). Van Oosterom-
    Strackee solid angles, summed; O(P T), chunked over points."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[triangles]                                             # T x 3 x 3
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = np.asarray(points[s:s + chunk], dtype=np.float64)
        a, b, c = (tri[None, :, k, :] - p[:, None, :] for k in range(3))      # P x T x 3
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ptk,ptk->pt", a, b) * lc + np.einsum("ptk,ptk->pt", b, c) * la
               + np.einsum("ptk,ptk->pt", c, a) * lb)
        out[s:s + chunk] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return out


def points_inside(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P,) bool: winding number above 1/2."""
    return winding_numbers(vertices, triangles, points) > 0.5


def segment_distances(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple:
    """Distance from every point to every segment, and the position along it.

    Parameters
    ----------
    points : (P, 3) float
    starts, ends : (B, 3) float

    Returns
    -------
    distance : (P, B) float
    t : (P, B) float
        Unclamped projection parameter: 0 at the start, 1 at the end.
    """
    d = ends - starts                                              # B x 3
    length2 = np.maximum(np.einsum("bi,bi->b", d, d), 1e-300)
    rel = points[:, None, :] - starts[None, :, :]                   # P x B x 3
    t = np.einsum("pbi,bi->pb", rel, d) / length2
    closest = np.clip(t, 0.0, 1.0)[..., None] * d[None] - rel
    return np.linalg.norm(closest, axis=-1), t


def triangulate(face_offsets: np.ndarray, face_vertices: np.ndarray) -> np.ndarray:
    """Fan triangulation of CSR faces: face ``(a, b, c, d, ...)`` -> ``(a, b, c), (a, c, d), ...``.

    Parameters
    ----------
    face_offsets : (n_faces + 1,) int
        Start of each face in ``face_vertices``.
    face_vertices : (N,) int
        Vertex index per corner.

    Returns
    -------
    triangles : (T, 3) int64
        ``sizes - 2`` triangles per face, in face order (none for a face under 3 corners).
    """
    face_offsets = np.asarray(face_offsets, dtype=np.int64)
    face_vertices = np.asarray(face_vertices, dtype=np.int64)
    per_face = np.maximum(np.diff(face_offsets) - 2, 0)
    first = np.repeat(face_offsets[:-1], per_face)  # T: the fan's apex corner
    fan = np.arange(first.shape[0]) - np.repeat(np.cumsum(per_face) - per_face, per_face)  # T: 0, 1, ... per face
    corners = np.stack([first, first + fan + 1, first + fan + 2], axis=1)  # T x 3
    return face_vertices[corners]


def normal_accumulator(triangles: np.ndarray, n_vertices: int):
    """(V, T) float32 sparse matrix summing each triangle's value into its three vertices."""
    from scipy import sparse

    triangles = np.asarray(triangles, dtype=np.int64)
    T = triangles.shape[0]
    rows = triangles.T.reshape(-1)                              # 3T: corner k of every triangle, k-major
    cols = np.tile(np.arange(T), 3)
    return sparse.csr_matrix((np.ones(3 * T, dtype=np.float32), (rows, cols)), shape=(n_vertices, T))


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray, accumulator=None) -> np.ndarray:
    """(V, 3) unit vertex normals (float32 for float32 input, else float64): area-weighted
    triangle normals summed at the vertices (a vertex no triangle uses gets +Y).

    Parameters
    ----------
    vertices : (V, 3) float
    triangles : (T, 3) int
    accumulator : (V, T) sparse, optional
        :func:`normal_accumulator` of ``triangles``, to reuse across frames.
    """
    v = np.asarray(vertices)
    v = v if v.dtype in (np.float32, np.float64) else v.astype(np.float64)
    if accumulator is None:
        accumulator = normal_accumulator(triangles, v.shape[0])
    a, b, c = v.take(np.ascontiguousarray(np.asarray(triangles).T), axis=0)   # 3 x T x 3: the corners
    face_normals = np.cross(b - a, c - a)                       # T x 3, length twice the area
    n = np.asarray(accumulator @ face_normals, dtype=v.dtype)
    length = np.sqrt(np.einsum("ij,ij->i", n, n))
    unused = length == 0
    length[unused] = 1.0
    n /= length[:, None]
    n[unused] = (0.0, 1.0, 0.0)
    return n


def frame_bounds(points: np.ndarray, backend: str = "auto", width: int = 1024) -> np.ndarray:
    """(F, 2, 3) per-frame bounding boxes (min, max) of (F, V, 3) points (V >= 1), in their dtype.

    ``backend="auto"`` runs the compiled kernel (:func:`skinning._kernels.frame_bounds`, one pass)
    on float32 input, numpy otherwise; ``"numpy"``: numpy, the reference. numpy reduces a
    (F, V, 3) array over V with an inner loop of 3 values (about 10x below memory speed); viewed
    as (F, V / m, 3 m) blocks the inner loop runs over 3 m values, then the m partial results of
    each frame are reduced.
    """
    if backend == "auto" and points.dtype == np.float32 and points.shape[1]:
        from skinning import _kernels

        out = np.empty((points.shape[0], 2, 3), dtype=np.float32)
        _kernels.frame_bounds(np.ascontiguousarray(points), out)
        return out
    F, V, _ = points.shape
    m = max(1, min(V, width))
    head = (V // m) * m
    out = np.empty((F, 2, 3), dtype=points.dtype)
    for k, reduce in enumerate((np.minimum, np.maximum)):
        partial = reduce.reduce(points[:, :head].reshape(F, head // m, 3 * m), axis=1).reshape(F, m, 3)
        out[:, k] = reduce.reduce(partial, axis=1)
        if head < V:
            out[:, k] = reduce(out[:, k], reduce.reduce(points[:, head:], axis=1))
    return out
