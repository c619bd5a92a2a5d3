"""Heat-diffusion skin weights (Baran & Popovic 2007, "Automatic rigging and animation of 3D
characters"; Blender's "automatic weights"), and the surface operators they need.

Shapes: V vertices, U distinct positions (welded vertices), T triangles, B bones, S samples.

For each bone j the weights solve, over the welded surface,

    (-Delta + H) w_j = H p_j

with ``Delta = M^-1 L`` the cotangent Laplace-Beltrami operator (``L`` the cotangent matrix:
``L_ik = (cot a_ik + cot b_ik) / 2`` off the diagonal, rows summing to 0; ``M`` the barycentric
vertex areas, a third of the incident triangles' areas), ``p_j(i) = 1`` where bone j is the
nearest *visible* bone of vertex i (``1/n`` each for n bones equally near), ``H_ii = c / d_i^2``
with ``d_i`` the distance to that bone (c = :data:`HEAT`, 1 as in Blender and Pinocchio) and
``H_ii = 0`` where no bone is visible (such vertices get their weights by diffusion alone).
Multiplied by ``M`` the system is symmetric, ``(-L + M H) w_j = M H p_j``; it is factorised once
(:func:`scipy.sparse.linalg.splu`) and solved for every bone. The welded surface's pieces are
independent blocks of the one matrix, so each piece diffuses its own heat; a piece none of whose
vertices sees a bone uses the nearest bone regardless of visibility, and a vertex on no triangle
is wholly its nearest bone's. Then at most K weights per vertex (the largest) are kept and
normalised.

**Visibility, approximated.** The issue's test (the segment from the vertex to the nearest
point of the bone stays inside the mesh) is approximated on a voxel grid of the mesh's inside:
:func:`inside_grid` fills the voxels whose centres lie inside the surface by the parity of
crossings along Z (exact scan conversion of the triangles, per grid column), dilated by one voxel
so that the voxels the surface passes through count as inside; a segment is visible when
:data:`VISIBILITY_SAMPLES` points spread along it (its two ends excluded) all fall in inside voxels.
Gaps thinner than a voxel (:data:`GRID_CELLS` cells across the mesh's largest extent: 13 mm on a
1.7 m body) are not seen, and an open mesh's parity can be wrong (a vertex then sees fewer
bones, and diffusion fills in).
"""

from __future__ import annotations

import numpy as np

from skinning.errors import MocapskinError
from skinning.geometry import coincident, segment_distances

#: The heat constant c of ``H = c / d^2`` (Blender, Pinocchio: 1).
HEAT = 1.0
#: Voxels across the mesh's largest extent for the visibility test.
GRID_CELLS = 128
#: Points tested along each vertex-to-bone segment (at (k + 1) / (S + 1), ends excluded).
VISIBILITY_SAMPLES = 8
#: Bones this much (relative) farther than the nearest visible one still share its heat (ties).
TIE = 1e-7
#: Where the inside test's rays cross a voxel column, off its centre (in voxels).
RAY_OFFSET = np.array([0.0123, 0.0345])
#: Grid columns tested against triangles at once (memory of the inside test).
CANDIDATES = 1 << 21
#: Triangles whose doubled area is below this fraction of the mean are left out of the Laplacian.
DEGENERATE = 1e-12


def welded(vertices: np.ndarray, triangles: np.ndarray) -> tuple:
    """The surface with vertices at the same position made one.

    Returns
    -------
    positions : (U, 3) float64
    triangles : (T', 3) int64
        Into ``positions``; triangles that welding collapsed (a repeated corner) are dropped.
    inverse : (V,) int64
        Each vertex's row of ``positions``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    copies = coincident(vertices)
    if copies is None:
        positions, inverse = vertices, np.arange(len(vertices))
    else:
        first, inverse = copies
        positions, triangles = vertices[first], inverse[triangles]
    keep = (triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2]) & (
        triangles[:, 2] != triangles[:, 0])
    return positions, triangles[keep], np.asarray(inverse, dtype=np.int64)


def sound(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangles whose doubled area is at least :data:`DEGENERATE` times the mean
    (the others have unbounded cotangents)."""
    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    double_area = np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    return double_area > DEGENERATE * max(float(double_area.mean()) if len(t) else 0.0, 1e-300)


def cotangent_laplacian(positions: np.ndarray, triangles: np.ndarray) -> tuple:
    """The cotangent matrix and the barycentric vertex areas of a triangle mesh.

    Parameters
    ----------
    positions : (U, 3) float
    triangles : (T, 3) int

    Returns
    -------
    L : (U, U) scipy.sparse.csc_matrix float64
        Symmetric, ``L_ik = (cot a_ik + cot b_ik) / 2`` for each edge (the angles opposite it),
        ``L_ii = -sum_k L_ik``: negative semi-definite for a mesh without obtuse angles.
    areas : (U,) float64
        A third of the area of every triangle using the vertex (0 for a vertex on none).

    Degenerate triangles (doubled area below :data:`DEGENERATE` times the mean) contribute
    nothing: their cotangents are unbounded.
    """
    from scipy import sparse

    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    U = len(p)
    t = t[sound(p, t)]
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    double_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)            # T
    rows, cols, values = [], [], []
    for k in range(3):                       # the angle at corner k is opposite edge (k+1, k+2)
        i, j, o = t[:, (k + 1) % 3], t[:, (k + 2) % 3], t[:, k]
        u, v = p[i] - p[o], p[j] - p[o]
        cot = np.einsum("ti,ti->t", u, v) / double_area                    # cos / sin = dot / |cross|
        rows += [i, j]
        cols += [j, i]
        values += [0.5 * cot, 0.5 * cot]
    rows, cols, values = np.concatenate(rows), np.concatenate(cols), np.concatenate(values)
    off = sparse.coo_matrix((values, (rows, cols)), shape=(U, U)).tocsc()
    L = off - sparse.diags(np.asarray(off.sum(axis=1)).ravel())
    areas = np.bincount(t.ravel(), weights=np.repeat(double_area / 6.0, 3), minlength=U)
    return L.tocsc(), areas


def inside_grid(positions: np.ndarray, triangles: np.ndarray, cells: int = GRID_CELLS) -> tuple:
    """Voxels inside a closed surface, dilated by one voxel (see the module docstring).

    Returns
    -------
    inside : (nx, ny, nz) bool
    origin : (3,) float64
        The centre of voxel (0, 0, 0).
    step : float
        The voxel's edge length.
    """
    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    low, high = p.min(axis=0), p.max(axis=0)
    step = max(float((high - low).max()) / cells, 1e-300)
    low = low - 2 * step
    shape = np.maximum(np.ceil((high + 2 * step - low) / step).astype(np.int64), 1)
    origin = low + 0.5 * step
    tri = (p[t] - origin) / step                                              # T x 3 x 3, in voxel units
    # Every grid column (x, y) whose centre lies in a triangle's XY shadow gets a crossing at the
    # triangle's z there; the columns are enumerated per triangle over its XY bounding box, in
    # blocks of triangles of at most CANDIDATES columns (a mesh of large triangles stays bounded).
    lo = np.ceil(tri[:, :, :2].min(axis=1) - RAY_OFFSET).astype(np.int64)
    hi = np.floor(tri[:, :, :2].max(axis=1) - RAY_OFFSET).astype(np.int64)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, shape[:2] - 1)
    n = np.prod(np.maximum(hi - lo + 1, 0), axis=1)
    block = np.cumsum(n) // CANDIDATES
    columns, heights = [], []
    for b in np.unique(block):
        rows = np.flatnonzero(block == b)
        c, z = _crossings(tri[rows], lo[rows], hi[rows], shape)
        columns.append(c)
        heights.append(z)
    column = np.concatenate(columns) if columns else np.zeros(0, dtype=np.int64)
    z = np.concatenate(heights) if heights else np.zeros(0)
    # Voxel centres above an odd number of crossings of their column are inside; a crossing above
    # the column's last centre changes none.
    first_above = np.floor(z).astype(np.int64) + 1
    below = first_above < shape[2]
    crossings = np.zeros(int(shape.prod()), dtype=np.int64)
    np.add.at(crossings, column[below] * shape[2] + np.maximum(first_above[below], 0), 1)
    crossings = crossings.reshape(shape[0], shape[1], shape[2])
    inside = (np.cumsum(crossings, axis=2) % 2).astype(bool)
    dilated = inside.copy()
    for axis in range(3):
        for shift in (1, -1):
            dilated |= np.roll(inside, shift, axis=axis)
    return dilated, origin, step


def _crossings(tri: np.ndarray, lo: np.ndarray, hi: np.ndarray, shape: np.ndarray) -> tuple:
    """Where grid columns cross triangles (voxel units): (column index (n,) int64, z (n,) float)."""
    counts = np.maximum(hi - lo + 1, 0)
    n = counts[:, 0] * counts[:, 1]
    owner = np.repeat(np.arange(len(tri)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    ix = lo[owner, 0] + k % np.maximum(counts[owner, 0], 1)
    iy = lo[owner, 1] + k // np.maximum(counts[owner, 0], 1)
    # The rays run a little off the column centres, so that a synthetic mesh's vertices and edges,
    # which often sit on round coordinates, are not hit exactly (a hit on an edge shared by two
    # triangles would count twice or not at all).
    x, y = ix + RAY_OFFSET[0], iy + RAY_OFFSET[1]
    A, B, C = tri[owner, 0], tri[owner, 1], tri[owner, 2]
    det = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (C[:, 0] - A[:, 0]) * (B[:, 1] - A[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = ((x - A[:, 0]) * (C[:, 1] - A[:, 1]) - (C[:, 0] - A[:, 0]) * (y - A[:, 1])) / det
        l2 = ((B[:, 0] - A[:, 0]) * (y - A[:, 1]) - (x - A[:, 0]) * (B[:, 1] - A[:, 1])) / det
    # Half-open edges so that a column through a shared edge is counted once.
    hit = (det != 0) & (l1 >= 0) & (l2 >= 0) & (l1 + l2 < 1)
    z = A[:, 2] + l1 * (B[:, 2] - A[:, 2]) + l2 * (C[:, 2] - A[:, 2])
    return ix[hit] * shape[1] + iy[hit], z[hit]


def visible_bones(positions: np.ndarray, closest: np.ndarray, grid: tuple,
                  samples: int = VISIBILITY_SAMPLES) -> np.ndarray:
    """(U, B) bool: the segment from each position to its closest point on each bone stays in
    the grid's inside voxels at ``samples`` points (its ends excluded).

    Parameters
    ----------
    positions : (U, 3) float
    closest : (U, B, 3) float
        The nearest point of each bone.
    grid : tuple
        :func:`inside_grid`'s result.
    """
    inside, origin, step = grid
    shape = np.array(inside.shape)
    visible = np.ones(closest.shape[:2], dtype=bool)
    for s in range(samples):
        f = (s + 1) / (samples + 1)
        point = positions[:, None, :] + f * (closest - positions[:, None, :])          # U x B x 3
        cell = np.rint((point - origin) / step).astype(np.int64)
        ok = ((cell >= 0) & (cell < shape)).all(axis=-1)
        cell = np.clip(cell, 0, shape - 1)
        visible &= ok & inside[cell[..., 0], cell[..., 1], cell[..., 2]]
    return visible


def heat_weights_dense(vertices: np.ndarray, triangles: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                       heat: float = HEAT, cells: int = GRID_CELLS, source: str | None = None) -> tuple:
    """The solved heat weights of every bone, before truncation.

    Parameters
    ----------
    vertices : (V, 3) float
        Rest positions, in the bones' space.
    triangles : (T, 3) int
    starts, ends : (B, 3) float
        The bones (each of non-zero length).

    Returns
    -------
    dense : (V, B) float64
        Non-negative (the solve's small negative values, from obtuse triangles, set to 0).
    nearest : (V,) int64
        Each vertex's nearest bone (the fallback of a vertex whose row is all zero).
    stats : dict
        ``"invisible"``: vertices that see no bone; ``"pieces"``: connected pieces of the welded
        surface; ``"blind_pieces"``: pieces that fell back to the nearest bone.
    """
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    where = f"{source}: " if source else ""
    positions, tri, inverse = welded(vertices, triangles)
    tri = tri[sound(positions, tri)]     # a vertex only on degenerate triangles is a piece of its own
    U, B = len(positions), len(starts)
    with np.errstate(all="ignore"):
        dist, t = segment_distances(positions, starts, ends)                          # U x B
    if not (np.isfinite(dist).all() and np.isfinite(t).all()):
        raise MocapskinError(f"{where}the mesh and bones are too far apart or too large to weigh "
                             "(distances overflow): check the mesh's coordinates and --scale/--offset")
    closest = starts[None] + np.clip(t, 0, 1)[..., None] * (ends - starts)[None]       # U x B x 3
    size = float(np.ptp(positions, axis=0).max()) or 1.0
    grid = inside_grid(positions, tri, cells) if len(tri) else None
    visible = visible_bones(positions, closest, grid) if grid is not None else np.zeros((U, B), dtype=bool)
    # Pieces of the welded surface (a vertex on no triangle is a piece of its own).
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    adjacency = sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(U, U))
    n_pieces, piece = connected_components(adjacency, directed=False)
    sees = visible.any(axis=1)
    blind = np.bincount(piece, weights=sees, minlength=n_pieces) == 0                # pieces seeing no bone
    visible[blind[piece]] = True
    masked = np.where(visible, dist, np.inf)
    nearest_visible = masked.min(axis=1)
    sources = visible & (masked <= nearest_visible[:, None] * (1 + TIE) + TIE * size * 1e-3)
    p = sources / np.maximum(sources.sum(axis=1, keepdims=True), 1)                   # U x B
    d = np.maximum(nearest_visible, 1e-6 * size)
    H = np.where(np.isfinite(nearest_visible), heat / d ** 2, 0.0)
    L, areas = cotangent_laplacian(positions, tri)
    # A vertex on no (non-degenerate) triangle has no area: give it one (of a hundredth of the
    # mesh's size, squared), so that its row reads H w = H p (its nearest bone, being a blind
    # piece of its own if it sees none).
    areas = np.where(areas > 0, areas, (size / 100.0) ** 2)
    A = (-L + sparse.diags(areas * H)).tocsc()
    try:
        # (COLAMD, the default ordering: on makehuman_body.obj 0.06 s to factorise and 0.15 s for
        # 30 solves, against 0.48 s and 0.35 s with MMD_AT_PLUS_A, the ordering meant for symmetric A.)
        solve = splu(A).solve
    except RuntimeError as error:            # exactly singular: cannot happen with H > 0 on every piece
        raise MocapskinError(f"{where}the heat system is singular ({error}): the mesh is too degenerate "
                             "for --weights heat") from None
    rhs = (areas * H)[:, None] * p                                                    # U x B
    heated = np.flatnonzero(rhs.any(axis=0))            # a bone that is nobody's source stays cold
    w = np.zeros((U, B))
    if len(heated):
        w[:, heated] = solve(np.asfortranarray(rhs[:, heated]))
    w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
    nearest = np.argmin(dist, axis=1)
    stats = {"invisible": int((~sees).sum()), "pieces": int(n_pieces), "blind_pieces": int(blind.sum())}
    return w[inverse], nearest[inverse], stats
