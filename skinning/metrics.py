"""The paper's artefacts as numbers: LBS volume loss at bent joints ("collapse") and at twists
(the "candy wrapper"), per method, joint and frame, measured chunk by chunk of the pass.

:func:`prepare` measures the rest values once (a :class:`Measurement`), :func:`rows_of_chunk`
turns one :class:`skinning.stream.Chunk` into rows of the table and :class:`Accumulator` keeps
them (the report's sink, :class:`skinning.report.MetricsSink`, feeds one the chunks of the
command's pass); :func:`iter_rows` and :func:`measure` make their own :func:`skinning.stream.frames`.

Glossary (mesh coordinates throughout, lengths in the mesh's units but in the table's distances,
which are metres):

=========  ==================  ==============================================================
symbol     shape               meaning
=========  ==================  ==============================================================
F, F_c     int                 frames of the motion, frames of one chunk
V, T, E    int                 mesh vertices, triangles (fan-triangulated faces), unique edges
n, t       int                 a joint region's vertices and triangles
p, c       int                 a joint's parent bone and its own (child) bone: "the elbow
                               lradius" is where lhumerus (p) ends and lradius (c) starts
o          (3,) float          the joint's position: the start of bone c
a_p, a_c   (3,) float          unit directions of bones p and c
omega      (n,) float          the child's share of a vertex's weight on p and c,
                               ``w_c / (w_p + w_c)``, in [0, 1]
=========  ==================  ==============================================================

**The joint region.** Vertices whose strongest influence is p or c and whose coordinate along
that bone, measured from o, is within ``reach`` (default 0.5) times the length of bone p, and the
triangles with all three corners among them.

**local_volume_ratio.** The region's triangles are an open piece of skin (a tube section with a
boundary loop at each end). Each boundary loop is closed with a fan of triangles to the loop's
centroid, and the volume is the signed volume of that closed surface, over its value in the rest
mesh. The loops are cut where the bones move rigidly, so their caps move with them and the figure
only sees the skin's deformation near the joint; it is 1 at rest and under any rigid motion of the
region. (One cone from the whole region's centroid, which needs no loops, is not used: it leaves
out the volume between the apex and the end rings, which changes as a joint bends and the centroid
moves, +20 % for DQBS at the sample's 150 degree elbow.)

**collapse_ratio.** Radius of the limb's cross-sections about the blended bone axis: each region
vertex is measured from the line through o along ``normalize((1 - omega) a_p + omega a_c)`` (the
axis a vertex with that blend should follow). Cross-sections are iso-weight slices, vertices
binned by omega into ``SLICES`` bins of equal width; a bin orders the vertices along the limb as
a distance slice would, but keeps together the vertices the artefact treats alike (on the sample
body the blend zone is two or three edges wide, and slices a few centimetres thick along the bone
would average it with the rigid skin beside it). Per bin the mean radius in the pose over the same
vertices' mean radius at rest; the ratio is the smallest over bins with at least
``MIN_SLICE_VERTICES`` vertices. An LBS twist by theta drives the omega = 1/2 slice to
``|cos(theta / 2)|`` (0 at 180 degrees); DQBS keeps it at 1.

**bend_deg, twist_deg.** Swing-twist decomposition of the joint's local rotation relative to the
bind pose, ``D = (R_p0^T R_c0)^T (R_p^T R_c)`` (R the rotation part of the joint transforms, 0 the
bind pose), about the child bone's axis in its own bind frame, ``b = R_c0^T a_c0``: the bend is
the swing angle, between the bind child direction and the posed one carried back by the parent's
motion (for a hinge whose bones are collinear at rest, as the elbows and knees, this is the angle
between the parent and the child directions minus its rest value); the twist is the angle of the
twist factor about b, wrapped to (-180, 180]. For CMU forearms the twist sits on the wrist bone
(``lwrist`` ry), so the ``lwrist`` rows carry the forearm's twist relative to lradius. The
reference is the binding's bind pose, the pose of the rest mesh: an automatically aligned binding
re-aims the limbs, so the skeleton's all-zero pose reads a few degrees there (sample knees: 5.9).

**Whole mesh.** ``volume_ratio``: signed volume (:func:`skinning.geometry.signed_volume`) over the
rest mesh's; exact when :attr:`MeshReference.closed` (every edge used by exactly two triangles),
otherwise approximate (the open boundary is closed implicitly through the origin). ``edge_mean``,
``edge_p99``: mean and 99th percentile of ``|length / rest length - 1|`` over the unique edges,
skipping edges shorter than ``EDGE_SKIP`` times the median rest edge (relative: no unit).
**The tear measure**: ``tear_fraction``, the fraction of those edges longer than
:data:`TEAR_STRETCH` (2) times their rest length, and ``max_stretch``, the largest
``length / rest length``: neighbouring vertices that land far apart (weights that change
abruptly, a hemisphere flip of DQBS) show here, where volume and collapse figures average them
away. **The fold measure** (local self-intersection, cheaply): ``folded_fraction``, per joint
row, the fraction of the region's triangles that turned over, their posed normal pointing away
from the rest normal turned by their bone (the child's where the corners' mean omega is above
1/2, else the parent's): skin that folds through itself at the inside of a bent joint or in a
twist's wrinkle turns triangles over; two sheets that meet without turning (a thigh into the
belly) are not seen. Pair
rows: largest and mean distance between two methods' positions of the same vertex, in metres:
mesh units times :func:`metres_per_mesh_unit` (the skeleton's metres per unit over the binding's
scale, mesh units per skeleton unit: 0.1 for a mesh in decimetres).

**The table** (:data:`COLUMNS`, tidy: one row per frame x method x joint):

====================  =========================================================================
frame                 AMC frame number
method                ``"lbs"``, ``"dqbs"``; ``"a-b"`` (e.g. ``"lbs-dqbs"``) for pair rows
joint                 child bone name of a joint row; ``"*"`` for whole-mesh and pair rows
bend_deg, twist_deg   joint rows: degrees, as above
local_volume_ratio    joint rows
collapse_ratio        joint rows
folded_fraction       joint rows: the fold measure (above)
volume_ratio          whole-mesh rows
edge_mean, edge_p99   whole-mesh rows
tear_fraction,        whole-mesh rows: the tear measure (above)
max_stretch
max_distance_m,       pair rows, metres
mean_distance_m
====================  =========================================================================

A column outside its row kind is NaN (an empty cell in :func:`skinning.report.write_csv`). Inside
its kind a figure is NaN only where it cannot be measured: a region with no triangles or no
cross-section of ``MIN_SLICE_VERTICES`` vertices, a zero rest volume.

The skinned positions are float32, so a rest pose reproduces the ratios to about 1e-6 and the
edge distortion to a few 1e-5 (a float32 rounding of a 1 mm edge), not to float64 precision.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from skinning.deform import METHODS
from skinning.errors import MocapskinError
from skinning.geometry import coincident, signed_volume, triangulate, unique_edges
from skinning.kinematics import bone_ends
from skinning.rotations import quats_from_matrices
from skinning.stream import frames
from skinning.types import Binding, Motion, Skeleton

#: Joints measured by default, by role (:mod:`skinning.roles`; those the skeleton has): elbows
#: (the forearm bone starts there), knees, forearm twists (CMU's wrist bone, else the hand, which
#: twists about the forearm), shoulders, hips. For a CMU skeleton: lradius rradius ltibia rtibia
#: lwrist rwrist lhumerus rhumerus lfemur rfemur.
DEFAULT_ROLES = ("left_forearm", "right_forearm", "left_shin", "right_shin", ("left_forearm_twist", "left_hand"),
                 ("right_forearm_twist", "right_hand"), "left_upper_arm", "right_upper_arm", "left_thigh",
                 "right_thigh")
#: The report's joint groups, by role: (label, roles).
GROUP_ROLES = (("elbows", DEFAULT_ROLES[0:2]), ("knees", DEFAULT_ROLES[2:4]), ("forearms", DEFAULT_ROLES[4:6]))


def _role_joint(skeleton: Skeleton, role) -> str | None:
    """The joint name of ``role`` (or of the first present of a tuple of roles) that can be
    measured (its bone and its parent's have a length: a BVH release may drop the CMU wrist
    bone), None if none."""
    lengths = skeleton.lengths
    for r in (role,) if isinstance(role, str) else role:
        j = skeleton.role(r)
        if j is not None and skeleton.parents[j] >= 0 and lengths[j] > 0 and lengths[skeleton.parents[j]] > 0:
            return skeleton.names[j]
    return None


def default_joints(skeleton: Skeleton) -> tuple:
    """The joint names of :data:`DEFAULT_ROLES` that ``skeleton`` has."""
    return tuple(n for n in (_role_joint(skeleton, r) for r in DEFAULT_ROLES) if n is not None)


def joint_groups(skeleton: Skeleton) -> tuple:
    """(label, joint names) of :data:`GROUP_ROLES` for ``skeleton``."""
    return tuple((label, tuple(n for n in (_role_joint(skeleton, r) for r in roles) if n is not None))
                 for label, roles in GROUP_ROLES)


def named_joints(skeleton: Skeleton, words) -> tuple:
    """Joint names for names, roles or role groups (``metrics --joints``)."""
    from skinning.roles import expand

    return tuple(skeleton.names[j] for j in expand(words, skeleton.names, skeleton.roles, "metrics --joint"))
#: Region reach from the joint along its bones, as a fraction of the parent bone's length.
REACH = 0.5
#: Iso-weight cross-sections per region (bins of omega of width 1 / SLICES).
SLICES = 10
#: Cross-sections with fewer vertices are not used for the collapse ratio.
MIN_SLICE_VERTICES = 8
#: Edges shorter than this fraction of the median rest edge are left out of the edge distortion.
EDGE_SKIP = 0.1
#: An edge stretched beyond this factor of its rest length counts as torn (the tear measure).
TEAR_STRETCH = 2.0
#: Frames measured at once inside a chunk: bounds the (frames, E, 3) temporaries (about 19 MB at 50k edges).
SUB_FRAMES = 16

#: Value of ``joint`` in whole-mesh and pair rows.
ALL = "*"

#: The table's columns, in order; a row of one kind leaves the other kinds' columns NaN.
COLUMNS = ("frame", "method", "joint", "bend_deg", "twist_deg", "local_volume_ratio", "collapse_ratio",
           "folded_fraction", "volume_ratio", "edge_mean", "edge_p99", "tear_fraction", "max_stretch", "max_distance_m",
           "mean_distance_m")
#: Columns filled per row kind: joint rows, whole-mesh rows (joint ``"*"``), pair rows (method ``"a-b"``).
JOINT_COLUMNS = ("bend_deg", "twist_deg", "local_volume_ratio", "collapse_ratio", "folded_fraction")
MESH_COLUMNS = ("volume_ratio", "edge_mean", "edge_p99", "tear_fraction", "max_stretch")
PAIR_COLUMNS = ("max_distance_m", "mean_distance_m")

def row_dtype(methods, joints) -> np.dtype:
    """The table's structured dtype, its text columns as wide as the longest of ``methods``
    (and method pairs) and ``joints`` (a row is about 170 B for CMU names instead of 330 B with
    fixed widths: the table is the metrics sink's memory, 23 rows a frame for two methods)."""
    width = max((len(m) for m in methods), default=1)
    joint_width = max((len(j) for j in joints), default=1)
    return np.dtype([("frame", np.int64), ("method", f"U{max(width, 1)}"), ("joint", f"U{max(joint_width, 1)}")]
                    + [(name, np.float64) for name in COLUMNS[3:]])


#: The table's dtype for names up to 24 (methods) and 32 (joints) characters.
ROW_DTYPE = row_dtype(["m" * 24], ["j" * 32])


@dataclass(frozen=True)
class MeshReference:
    """Rest-mesh quantities the whole-mesh figures compare against.

    Attributes
    ----------
    triangles : (T, 3) int64
    closed : bool
        Every undirected edge is used by exactly two triangles (the signed volume is exact).
    rest_volume : float
    edges : (E', 2) int64
        The unique edges kept for the distortion (those long enough), as vertex index pairs.
    rest_lengths : (E',) float64
    """

    triangles: np.ndarray
    closed: bool
    rest_volume: float
    edges: np.ndarray
    rest_lengths: np.ndarray


@dataclass(frozen=True)
class JointRegion:
    """One measured joint: its bones and the rest values of its region.

    Attributes
    ----------
    name : str
        The child bone's name (the joint is where it starts).
    child, parent : int
        Joint indices of bones c and p.
    vertices : (n,) int64
        Mesh vertices of the region.
    omega : (n,) float64
        Child share of each vertex's weight on p and c.
    triangles : (t + b, 3) int64
        The region's t triangles, indexing ``vertices``, then b cap triangles closing its boundary
        loops, whose third corner ``n + k`` is the centroid of loop k.
    loop_means : (L, n) float64
        Row k averages the vertices of boundary loop k.
    slices : (n,) int64
        Cross-section (omega bin) of each vertex; -1 for bins too small to use.
    rest_volume : float
        The region's capped volume at rest.
    rest_radius : (SLICES,) float64
        Mean rest distance to the blended axis per cross-section (NaN where unused).
    own_triangles : (t', 3) int64
        The region's own triangles of non-zero rest area (indexing ``vertices``), for the folds.
    rest_normals : (t', 3) float64
        Their unit rest normals.
    child_side : (t',) bool
        The triangle follows bone c (its corners' mean omega above 1/2), else bone p.
    """

    name: str
    child: int
    parent: int
    vertices: np.ndarray
    omega: np.ndarray
    triangles: np.ndarray
    loop_means: np.ndarray
    slices: np.ndarray
    rest_volume: float
    rest_radius: np.ndarray
    own_triangles: np.ndarray | None = None
    rest_normals: np.ndarray | None = None
    child_side: np.ndarray | None = None


@dataclass(frozen=True)
class Metrics:
    """The measured table and what it was measured on.

    Attributes
    ----------
    rows : (R,) structured array of :func:`row_dtype` (:data:`ROW_DTYPE` at most)
        One row per frame x method x joint (joint rows), per frame x method (whole-mesh rows,
        ``joint == "*"``) and per frame x method pair (``method == "lbs-dqbs"``, ``joint == "*"``),
        frame-major. Columns that do not apply to a row's kind are NaN.
    closed : bool
        The mesh is a closed manifold (volume figures exact); otherwise they are approximate.
    methods : tuple of str
    joints : tuple of str
        The joints measured, in row order.
    pairs : tuple of str
        The pair labels, ``"a-b"`` for each pair of methods in the given order.
    metres_per_mesh_unit : float
        The factor the distances were converted with (mesh units to metres).
    groups : tuple of (str, tuple of str)
        The report's joint groups (elbows, knees, forearms) as joint names (:func:`joint_groups`).
    """

    rows: np.ndarray
    closed: bool
    methods: tuple
    joints: tuple
    pairs: tuple
    metres_per_mesh_unit: float = 1.0
    groups: tuple = ()

    def select(self, method: str | None = None, joint: str | None = None) -> np.ndarray:
        """The rows of one method (or pair label) and/or one joint (``"*"`` for whole-mesh rows)."""
        keep = np.ones(len(self.rows), dtype=bool)
        if method is not None:
            keep &= self.rows["method"] == method
        if joint is not None:
            keep &= self.rows["joint"] == joint
        return self.rows[keep]


# ------------------------------------------------------------------------------- rest values


def is_closed(triangles: np.ndarray) -> bool:
    """True when every undirected edge of (T, 3) triangles is used by exactly two of them."""
    if len(triangles) == 0:
        return False
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def mesh_reference(rest: np.ndarray, triangles: np.ndarray, edge_skip: float = EDGE_SKIP) -> MeshReference:
    """Rest values of the whole-mesh figures of (V, 3) ``rest`` positions and (T, 3) triangles."""
    rest = np.asarray(rest, dtype=np.float64)
    edges = unique_edges(triangles)
    lengths = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1)
    keep = lengths >= edge_skip * np.median(lengths) if len(lengths) else np.zeros(0, dtype=bool)
    keep &= lengths > 0
    return MeshReference(triangles=triangles, closed=is_closed(triangles),
                         rest_volume=float(signed_volume(rest, triangles)),
                         edges=edges[keep], rest_lengths=lengths[keep])


def welded_triangles(mesh) -> np.ndarray:
    """(T, 3) the mesh's fan triangles with each vertex replaced by the first vertex at its exact
    position, so an STL (every triangle with its own corners) or a glTF split at UV seams is
    measured as the closed surface it is: volumes, closedness and edges see one surface. (The
    copies have equal weights and move together; see ``weights.smooth_weights``.)"""
    triangles = triangulate(mesh.face_offsets, mesh.face_vertices)
    copies = coincident(mesh.vertices)
    if copies is None:
        return triangles
    first, inverse = copies
    return first[inverse][triangles]


def _bone_axes(skeleton: Skeleton, joint_world: np.ndarray) -> tuple:
    """Unit bone directions (..., J, 3) and joint positions (..., J, 3) of a pose (..., J, 4, 4)."""
    starts = joint_world[..., :3, 3]
    d = bone_ends(skeleton, joint_world) - starts
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.divide(d, length, out=np.zeros_like(d), where=length > 0), starts


def _blended_axes(omega: np.ndarray, parent_axis: np.ndarray, child_axis: np.ndarray) -> np.ndarray:
    """(..., n, 3) unit blended axes of the region's vertices, from (..., 3) bone directions."""
    d = (1.0 - omega)[:, None] * parent_axis[..., None, :] + omega[:, None] * child_axis[..., None, :]
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    fallback = np.broadcast_to(child_axis[..., None, :], d.shape)   # opposite bones, equal shares
    return np.where(length > 1e-9, d / np.maximum(length, 1e-300), fallback)


def axis_distances(points: np.ndarray, origin: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Distance of points (..., n, 3) from the lines through ``origin`` (..., 3) along unit
    ``axes`` (..., n, 3): (..., n) float64."""
    rel = np.asarray(points, dtype=np.float64) - origin[..., None, :]
    along = np.einsum("...ni,...ni->...n", rel, axes)
    return np.linalg.norm(rel - along[..., None] * axes, axis=-1)


def capped_triangles(triangles: np.ndarray, n: int) -> tuple:
    """Close a triangle patch: one fan per boundary loop to the loop's centroid.

    Parameters
    ----------
    triangles : (t, 3) int
        Consistently oriented triangles over n vertices.

    Returns
    -------
    closed : (t + b, 3) int64
        The triangles, then a cap triangle ``(b, a, n + k)`` for each boundary edge ``(a, b)``
        (an edge no other triangle shares) of loop k.
    loop_means : (L, n) float64
        Row k averages loop k's vertices, so ``loop_means @ points`` are the fans' apexes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.reshape(-1)] == 1]                       # b x 2, as oriented
    if len(boundary) == 0:
        return triangles, np.zeros((0, n))
    graph = coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    on_loop = np.unique(boundary)
    loops, loop_of_vertex = np.unique(component[on_loop], return_inverse=True)
    loop_means = np.zeros((len(loops), n))
    loop_means[loop_of_vertex, on_loop] = 1.0
    loop_means /= loop_means.sum(axis=1, keepdims=True)
    loop_of_edge = np.searchsorted(loops, component[boundary[:, 0]])
    caps = np.stack([boundary[:, 1], boundary[:, 0], n + loop_of_edge], axis=1)
    return np.concatenate([triangles, caps]), loop_means


def capped_volumes(points: np.ndarray, triangles: np.ndarray, loop_means: np.ndarray) -> np.ndarray:
    """Signed volume of a patch closed by :func:`capped_triangles`, for (..., n, 3) points: (...) float64."""
    p = np.asarray(points, dtype=np.float64)
    p = p - p.mean(axis=-2, keepdims=True)                       # conditioning: the sum is origin-free
    return signed_volume(np.concatenate([p, loop_means @ p], axis=-2), triangles)


def joint_regions(skeleton: Skeleton, binding: Binding, joints=None, reach: float = REACH,
                  slices: int = SLICES, min_slice_vertices: int = MIN_SLICE_VERTICES) -> tuple:
    """The :class:`JointRegion` of each joint (default: :func:`default_joints`).

    Raises MocapskinError for an unknown joint, or one without a parent bone of non-zero length.
    """
    skeleton = binding.rig(skeleton)
    names = skeleton.names
    if tuple(binding.weights.joint_names) != tuple(names):
        raise MocapskinError("the binding's weights are not indexed by this skeleton's joints")
    if joints is None:
        joints = default_joints(skeleton)
    elif any(n not in names for n in joints):
        joints = named_joints(skeleton, joints)
    rest = np.asarray(binding.mesh.vertices, dtype=np.float64)
    triangles = welded_triangles(binding.mesh)
    axes, starts = _bone_axes(skeleton, np.asarray(binding.bind_world, dtype=np.float64))
    lengths = np.linalg.norm(bone_ends(skeleton, binding.bind_world) - starts, axis=-1)
    w_joints, w = binding.weights.joints, binding.weights.weights
    strongest = w_joints[:, 0]
    regions = []
    for name in joints:
        if name not in names:
            raise MocapskinError(f"unknown joint {name!r} (the skeleton has {', '.join(names[1:])})")
        c = names.index(name)
        p = int(skeleton.parents[c])
        if p < 0 or lengths[p] <= 0 or lengths[c] <= 0:
            raise MocapskinError(f"joint {name!r} needs a bone of non-zero length and a parent bone of "
                                 f"non-zero length to be measured")
        o = starts[c]
        along = np.where(strongest == c, (rest - o) @ axes[c], (rest - o) @ axes[p])
        vertices = np.flatnonzero(np.isin(strongest, (p, c)) & (np.abs(along) <= reach * lengths[p]))
        wc = (w[vertices] * (w_joints[vertices] == c)).sum(axis=1)
        wp = (w[vertices] * (w_joints[vertices] == p)).sum(axis=1)
        omega = wc / (wc + wp)                                     # > 0: p or c is the strongest
        local = np.full(len(rest), -1, dtype=np.int64)
        local[vertices] = np.arange(len(vertices))
        region_triangles = local[triangles]
        own = region_triangles[(region_triangles >= 0).all(axis=1)]
        region_triangles, loop_means = capped_triangles(own, len(vertices))
        a, b, cc = (rest[vertices][own[:, k]] for k in range(3))
        normals = np.cross(b - a, cc - a)
        area = np.linalg.norm(normals, axis=1)
        keep = area > 0
        own, normals = own[keep], normals[keep] / area[keep, None]
        bins = np.minimum((omega * slices).astype(np.int64), slices - 1)
        counts = np.bincount(bins, minlength=slices)
        bins = np.where(counts[bins] >= min_slice_vertices, bins, -1)
        radius = axis_distances(rest[vertices], o, _blended_axes(omega, axes[p], axes[c]))
        rest_radius = _slice_means(radius, bins, slices)
        regions.append(JointRegion(name=name, child=c, parent=p, vertices=vertices, omega=omega,
                                   triangles=region_triangles, loop_means=loop_means, slices=bins,
                                   rest_volume=float(capped_volumes(rest[vertices], region_triangles, loop_means)),
                                   rest_radius=rest_radius, own_triangles=own, rest_normals=normals,
                                   child_side=omega[own].mean(axis=1) > 0.5))
    return tuple(regions)


def _slice_means(values: np.ndarray, bins: np.ndarray, slices: int) -> np.ndarray:
    """Mean of (..., n) values per bin: (..., slices), NaN for bins without vertices (bin -1 dropped)."""
    used = bins >= 0
    one_hot = (bins[used, None] == np.arange(slices)[None, :]).astype(np.float64)     # n' x slices
    counts = one_hot.sum(axis=0)
    sums = values[..., used] @ one_hot
    return np.divide(sums, counts, out=np.full(sums.shape, np.nan), where=counts > 0)


# ---------------------------------------------------------------------------- per-frame figures


def _twist_angles(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle (...) of the twist factor of unit quaternions (..., 4) (w, x, y, z) about the unit
    ``axis`` (3,): ``2 atan2(v . axis, w)``, wrapped to (-pi, pi] (q and -q give the same)."""
    angle = 2.0 * np.arctan2(q[..., 1:] @ axis, q[..., 0])
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def _rotations(M: np.ndarray) -> np.ndarray:
    """Rotation parts (..., 3, 3) of similarity transforms (..., 4, 4): the 3x3 over its scale."""
    A = M[..., :3, :3]
    return A / np.cbrt(np.linalg.det(A))[..., None, None]


def joint_angles(skeleton: Skeleton, joint_world: np.ndarray, bind_world: np.ndarray, child: int,
                 parent: int) -> tuple:
    """Bend and twist (radians) of bone ``child`` relative to ``parent`` against the bind pose.

    Parameters
    ----------
    joint_world : (F, J, 4, 4) float
        Posed joint transforms (mesh coordinates).
    bind_world : (J, 4, 4) float

    Returns
    -------
    bend : (F,) float64
        Swing angle, in [0, pi].
    twist : (F,) float64
        Twist about the child bone's axis, in (-pi, pi].
    """
    R = _rotations(np.asarray(joint_world, dtype=np.float64)[:, [parent, child]])      # F x 2 x 3 x 3
    R0 = _rotations(np.asarray(bind_world, dtype=np.float64)[[parent, child]])          # 2 x 3 x 3
    axes0, _ = _bone_axes(skeleton, np.asarray(bind_world, dtype=np.float64))
    b = R0[1].T @ axes0[child]                                      # child axis in its bind frame
    local0 = R0[0].T @ R0[1]
    D = local0.T @ np.swapaxes(R[:, 0], -1, -2) @ R[:, 1]           # F x 3 x 3
    Db = D @ b
    bend = np.arctan2(np.linalg.norm(np.cross(b, Db), axis=-1), Db @ b)
    return bend, _twist_angles(quats_from_matrices(D), b)


def region_figures(points: np.ndarray, region: JointRegion, origin: np.ndarray, parent_axis: np.ndarray,
                   child_axis: np.ndarray) -> tuple:
    """Local volume ratio and collapse ratio of one region for a batch of frames.

    Parameters
    ----------
    points : (F, V, 3) float
        Skinned positions.
    origin : (F, 3) float
        The joint's position per frame.
    parent_axis, child_axis : (F, 3) float
        Unit directions of bones p and c per frame.

    Returns
    -------
    local_volume_ratio : (F,) float64 (NaN when the region has no triangles)
    collapse_ratio : (F,) float64 (NaN when no cross-section has enough vertices)
    """
    p = np.asarray(points[:, region.vertices], dtype=np.float64)                # F x n x 3
    volume = (capped_volumes(p, region.triangles, region.loop_means) if len(region.triangles)
              else np.full(len(p), np.nan))
    local = volume / region.rest_volume if region.rest_volume != 0 else np.full(len(p), np.nan)
    radius = axis_distances(p, origin, _blended_axes(region.omega, parent_axis, child_axis))   # F x n
    ratio = _slice_means(radius, region.slices, len(region.rest_radius)) / region.rest_radius
    used = np.isfinite(region.rest_radius) & (region.rest_radius > 0)
    collapse = ratio[:, used].min(axis=1) if used.any() else np.full(len(p), np.nan)
    return local, collapse


def folded_fractions(points: np.ndarray, region: JointRegion, parent_rotation: np.ndarray,
                     child_rotation: np.ndarray) -> np.ndarray:
    """The fold measure of one region for a batch of frames: the fraction of its own triangles
    whose posed normal points away (negative dot product) from their rest normal carried by their
    bone's rotation (:attr:`JointRegion.child_side`); a triangle collapsed to no area counts as
    folded. (F,) float64, NaN for a region without triangles.

    Parameters
    ----------
    points : (F, V, 3) float
    parent_rotation, child_rotation : (F, 3, 3) float
        The rotations of bones p and c relative to the bind pose.
    """
    t = region.own_triangles
    if t is None or len(t) == 0:
        return np.full(len(points), np.nan)
    p = np.asarray(points[:, region.vertices], dtype=np.float64)                # F x n x 3
    a, b, c = p[:, t[:, 0]], p[:, t[:, 1]], p[:, t[:, 2]]
    posed = np.cross(b - a, c - a)                                              # F x t x 3
    along_parent = np.einsum("fij,tj->fti", parent_rotation, region.rest_normals)
    along_child = np.einsum("fij,tj->fti", child_rotation, region.rest_normals)
    expected = np.where(region.child_side[None, :, None], along_child, along_parent)
    return (np.einsum("fti,fti->ft", posed, expected) <= 0).mean(axis=1)


def mesh_figures(points: np.ndarray, reference: MeshReference, tear_stretch: float = TEAR_STRETCH) -> tuple:
    """Whole-mesh figures of (F, V, 3) points, five (F,) float64: the volume ratio, the mean and
    99th-percentile edge distortion, the tear fraction (edges longer than ``tear_stretch`` times
    their rest length, over all edges) and the largest stretch (length / rest length)."""
    p = np.asarray(points, dtype=np.float64)
    volume = signed_volume(p, reference.triangles)
    ratio = volume / reference.rest_volume if reference.rest_volume != 0 else np.full(len(p), np.nan)
    if len(reference.edges) == 0:
        nan = np.full(len(p), np.nan)
        return ratio, nan, nan, nan, nan
    e = reference.edges
    components = np.ascontiguousarray(np.swapaxes(p, -1, -2))                       # F x 3 x V: gathers stay contiguous
    d = components[:, :, e[:, 1]] - components[:, :, e[:, 0]]                      # F x 3 x E
    stretch = np.sqrt(np.einsum("fke,fke->fe", d, d)) / reference.rest_lengths                # F x E
    distortion = np.abs(stretch - 1.0)
    return (ratio, distortion.mean(axis=1), np.percentile(distortion, 99, axis=1),
            (stretch > tear_stretch).mean(axis=1), stretch.max(axis=1))


def pair_figures(a: np.ndarray, b: np.ndarray) -> tuple:
    """Largest and mean vertex distance between two (F, V, 3) position arrays: two (F,)."""
    d = np.linalg.norm(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64), axis=-1)
    return d.max(axis=1), d.mean(axis=1)


# ------------------------------------------------------------------------------------ the table


def _rows(dtype, frame_numbers: np.ndarray, method: str, joint: str, **columns) -> np.ndarray:
    out = np.zeros(len(frame_numbers), dtype=dtype)
    for name in COLUMNS[3:]:
        out[name] = np.nan
    out["frame"], out["method"], out["joint"] = frame_numbers, method, joint
    for name, values in columns.items():
        out[name] = values
    return out


def _checked_methods(methods) -> tuple:
    methods = tuple(methods)
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown or len(set(methods)) != len(methods):
        raise MocapskinError(f"metrics need distinct skinning methods among {', '.join(METHODS)}, "
                             f"got {', '.join(methods) or 'none'}")
    return methods


def metres_per_mesh_unit(skeleton: Skeleton, binding: Binding) -> float:
    """:meth:`Binding.metres_per_mesh_unit`, its scale checked."""
    scale = float(binding.scale)
    if not (math.isfinite(scale) and scale > 0):
        raise MocapskinError(f"the binding's scale must be a positive number of mesh units per skeleton unit, "
                             f"got {scale}")
    return binding.metres_per_mesh_unit(skeleton)


@dataclass(frozen=True)
class Measurement:
    """What the rows of a chunk are measured against: made once by :func:`prepare`, then
    :func:`rows_of_chunk` per chunk of the pass.

    Attributes
    ----------
    skeleton : Skeleton
        The rig the frames are played on (:meth:`Binding.rig`).
    bind_world : (J, 4, 4) float64
    methods : tuple of str
    pairs : tuple of (str, str)
        Every pair of methods, in the given order.
    regions : tuple of JointRegion
    reference : MeshReference
    metres_per_mesh_unit : float
        Factor from mesh units to the table's metres (:func:`metres_per_mesh_unit`).
    """

    skeleton: Skeleton
    bind_world: np.ndarray
    methods: tuple
    pairs: tuple
    regions: tuple
    reference: MeshReference
    metres_per_mesh_unit: float

    @property
    def joints(self) -> tuple:
        return tuple(r.name for r in self.regions)

    @property
    def row_dtype(self) -> np.dtype:
        """:func:`row_dtype` of these methods, pairs and joints."""
        return row_dtype([*self.methods, *(f"{a}-{b}" for a, b in self.pairs)], [ALL, *self.joints])


def prepare(skeleton: Skeleton, binding: Binding | None, methods=("lbs", "dqbs"), joints=None,
            reach: float = REACH) -> Measurement:
    """The rest values of every figure for ``binding`` (see :func:`measure` for the parameters).

    Raises MocapskinError without a binding, for bad methods and for unknown joints.
    """
    if binding is None:
        raise MocapskinError("metrics need skinned frames: put 'bind MESH skin' before 'metrics'")
    methods = _checked_methods(methods)
    rig = binding.rig(skeleton)
    return Measurement(skeleton=rig, bind_world=np.asarray(binding.bind_world, dtype=np.float64), methods=methods,
                       pairs=tuple(itertools.combinations(methods, 2)),
                       regions=joint_regions(rig, binding, joints, reach=reach),
                       reference=mesh_reference(binding.mesh.vertices, welded_triangles(binding.mesh)),
                       metres_per_mesh_unit=metres_per_mesh_unit(skeleton, binding))


def rows_of_chunk(measurement: Measurement, chunk) -> np.ndarray:
    """The table's rows of one :class:`skinning.stream.Chunk` (its ``points`` hold every
    method of ``measurement``): (R_c,) structured array of ``measurement.row_dtype``, sorted by frame
    (stable). Keeps no reference to the chunk's arrays."""
    m, skeleton = measurement, measurement.skeleton
    missing = [name for name in m.methods if name not in chunk.points]
    if missing:
        raise MocapskinError(f"metrics: the frames carry no skinned positions for {', '.join(missing)}")
    numbers = np.asarray(chunk.frame_numbers)
    axes, starts = _bone_axes(skeleton, chunk.joint_world)                           # F_c x J x 3
    turned = _rotations(np.asarray(chunk.joint_world, dtype=np.float64)) @ np.swapaxes(
        _rotations(m.bind_world), -1, -2)                                            # F_c x J x 3 x 3
    angles = {r.name: joint_angles(skeleton, chunk.joint_world, m.bind_world, r.child, r.parent)
              for r in m.regions}
    dtype = m.row_dtype
    blocks = [np.zeros(0, dtype=dtype)]
    for lo in range(0, len(numbers), SUB_FRAMES):
        sl = slice(lo, lo + SUB_FRAMES)
        n = numbers[sl]
        points = {name: np.asarray(chunk.points[name][sl], dtype=np.float64) for name in m.methods}
        for name in m.methods:
            volume, edge_mean, edge_p99, tear, stretch = mesh_figures(points[name], m.reference)
            blocks.append(_rows(dtype, n, name, ALL, volume_ratio=volume, edge_mean=edge_mean, edge_p99=edge_p99,
                                tear_fraction=tear, max_stretch=stretch))
            for r in m.regions:
                local, collapse = region_figures(points[name], r, starts[sl, r.child], axes[sl, r.parent],
                                                 axes[sl, r.child])
                bend, twist = angles[r.name]
                folded = folded_fractions(points[name], r, turned[sl, r.parent], turned[sl, r.child])
                blocks.append(_rows(dtype, n, name, r.name, bend_deg=np.degrees(bend[sl]),
                                    twist_deg=np.degrees(twist[sl]), local_volume_ratio=local, collapse_ratio=collapse,
                                    folded_fraction=folded))
        for a, b in m.pairs:
            largest, mean = pair_figures(points[a], points[b])
            blocks.append(_rows(dtype, n, f"{a}-{b}", ALL, max_distance_m=largest * m.metres_per_mesh_unit,
                                mean_distance_m=mean * m.metres_per_mesh_unit))
    rows = np.concatenate(blocks)
    return rows[np.argsort(rows["frame"], kind="stable")]


class Accumulator:
    """The table, fed chunk after chunk (:meth:`add`); :meth:`metrics` gives the whole of it.

    Memory holds the rows only (per frame a few dozen), never a chunk's vertices.
    """

    def __init__(self, measurement: Measurement):
        self.measurement = measurement
        self.frames = 0
        self._blocks: list = []

    def add(self, chunk) -> np.ndarray:
        """Measure one chunk; returns its rows (also kept)."""
        rows = rows_of_chunk(self.measurement, chunk)
        self._blocks.append(rows)
        self.frames += len(chunk.frame_numbers)
        return rows

    def metrics(self) -> Metrics:
        m = self.measurement
        rows = np.concatenate(self._blocks) if self._blocks else np.zeros(0, dtype=m.row_dtype)
        return Metrics(rows=rows, closed=m.reference.closed, methods=m.methods, joints=m.joints,
                       pairs=tuple(f"{a}-{b}" for a, b in m.pairs), metres_per_mesh_unit=m.metres_per_mesh_unit,
                       groups=joint_groups(m.skeleton))


def iter_rows(skeleton: Skeleton, motion: Motion, binding: Binding, methods=("lbs", "dqbs"), joints=None,
              chunk_frames: int | None = None, backend: str = "auto", reach: float = REACH) -> Iterator[np.ndarray]:
    """Stream the table: :func:`rows_of_chunk` of each chunk of :func:`skinning.stream.frames`
    (see :class:`Metrics` for the row kinds). Memory holds one chunk of skinned positions."""
    measurement = prepare(skeleton, binding, methods, joints, reach)
    for chunk in frames(skeleton, motion, binding, measurement.methods, chunk_frames=chunk_frames, backend=backend):
        yield rows_of_chunk(measurement, chunk)


def measure(skeleton: Skeleton, motion: Motion, binding: Binding, methods=("lbs", "dqbs"), joints=None,
            chunk_frames: int | None = None, backend: str = "auto", reach: float = REACH) -> Metrics:
    """Measure every frame of ``motion`` skinned onto ``binding`` with each of ``methods``
    (an :class:`Accumulator` fed :func:`skinning.stream.frames`).

    Parameters
    ----------
    methods : sequence of str
        Skinning methods (``"lbs"``, ``"dqbs"``); every pair of them gets distance rows.
    joints : sequence of str, optional
        Child bone names (or roles) of the joints to measure; default :func:`default_joints`.
    reach : float
        Region reach from the joint, in parent-bone lengths.

    Returns
    -------
    Metrics
    """
    accumulator = Accumulator(prepare(skeleton, binding, methods, joints, reach))
    for chunk in frames(skeleton, motion, binding, accumulator.measurement.methods, chunk_frames=chunk_frames,
                        backend=backend):
        accumulator.add(chunk)
    return accumulator.metrics()
