"""Write the project's own sample body mesh, ``body.obj``, around ``sample.asf``'s rest pose.

    python samples/make_body.py [OUTDIR]      (default: the folder of this script)

The body is an implicit surface: one rounded primitive per bone (round cones for the limbs,
elliptic round cones for the trunk, an ellipsoid head, rounded boxes for hands and feet),
blended with a polynomial smooth minimum so joints are smooth, then polygonised with marching
cubes on a padded grid. The result is one closed, manifold, outward-oriented surface of
about 16,500 vertices, in metres, Y up, facing +Z, the skeleton's rest (T-) pose.

Deterministic: running it twice writes identical bytes (tests check the committed file
against a fresh run).

Shapes: N points, V vertices, T triangles, J joints.
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from skimage.measure import marching_cubes  # noqa: E402

from skinning.asfamc import load_asf  # noqa: E402
from skinning.kinematics import bind_pose  # noqa: E402

#: Marching cubes grid step, metres (sets the vertex count: about 16.5k at 1.2 cm).
STEP = 0.012
#: Empty margin around the body's bounding box, in grid steps, so the surface closes.
PAD = 2
#: Smooth-minimum radius between body parts, metres.
BLEND = 0.025
#: Field value far from every part (any value well above the blend radii).
FAR = 1.0
#: How far beyond a part's box its field is evaluated on the grid, metres (> 1.6 x 1.25 x blend).
REACH = 0.12
#: Smooth-minimum radius between the trunk's own pieces (a softer waist), metres.
TRUNK_BLEND = 0.05

# Limb round cones: bone name -> (radius at the bone's start, radius at its end), metres.
# Each left bone also gives its mirrored right bone ("l" -> "r").
_LIMBS = {
    "lfemur": (0.078, 0.052),
    "ltibia": (0.050, 0.036),
    "lhumerus": (0.047, 0.039),
    "lradius": (0.039, 0.033),
    "lwrist": (0.033, 0.027),
    "lclavicle": (0.050, 0.050),
}
# Trunk pieces: (bone, t0, t1, half-width in X, start depth radius, end depth radius), where
# t0, t1 are fractions along the bone. The cross-section is an ellipse, wider in X than deep.
_TRUNK = [
    ("lowerback", -0.55, 0.45, 0.155, 0.105, 0.098),   # pelvis, reaching below the root
    ("lowerback", 0.45, 1.0, 0.135, 0.092, 0.092),     # waist
    ("upperback", 0.0, 1.0, 0.145, 0.096, 0.105),      # lower ribs
    ("thorax", 0.0, 0.7, 0.16, 0.105, 0.095),          # chest, up to the shoulder line
]


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields: ``min(a, b)`` blended over ``k``."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def round_cone(points: np.ndarray, a, b, r1: float, r2: float) -> np.ndarray:
    """Exact signed distance to a round cone (spheres of radii r1 at a, r2 at b, and their hull).

    Parameters
    ----------
    points : (N, 3) float
    a, b : (3,) float
    r1, r2 : float
        Radii at ``a`` and ``b``; ``|r1 - r2|`` must be below ``|b - a|``.

    Returns
    -------
    distance : (N,) float64
    """
    # After Inigo Quilez's sdRoundCone: one square root per point, three regions along the axis.
    a, b = np.asarray(a, float), np.asarray(b, float)
    ba = b - a
    l2 = ba @ ba
    rr = r1 - r2
    a2 = l2 - rr * rr
    pa = points - a
    y = pa @ ba
    z = y - l2
    x2 = np.sum((pa * l2 - y[:, None] * ba) ** 2, axis=1)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    side = (np.sqrt(np.maximum(x2 * a2 / l2, 0.0)) + y * rr) / l2 - r1
    out = np.where(np.sign(y) * a2 * y2 < k, np.sqrt(x2 + y2) / l2 - r1, side)
    return np.where(np.sign(z) * a2 * z2 > k, np.sqrt(x2 + z2) / l2 - r2, out)


def elliptic_round_cone(points: np.ndarray, a, b, half_width: float, r1: float, r2: float) -> np.ndarray:
    """Approximate signed distance to a round cone squashed to an elliptic cross-section.

    The cone runs (nearly) along Y with depth radii ``r1`` -> ``r2`` (in Z); X is stretched so
    its half-width at ``a`` is ``half_width``. The field is exact in Y and Z, scaled in X; its
    zero set is the intended shape, which is all marching cubes needs.
    """
    stretch = np.array([r1 / half_width, 1.0, 1.0])
    return round_cone(points * stretch, np.asarray(a) * stretch, np.asarray(b) * stretch, r1, r2)


def ellipsoid(points: np.ndarray, centre, radii) -> np.ndarray:
    """Approximate signed distance to an axis-aligned ellipsoid (exact on the surface)."""
    q = (points - np.asarray(centre)) / np.asarray(radii)
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / np.asarray(radii), axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def rounded_box(points: np.ndarray, centre, half_extents, rounding: float) -> np.ndarray:
    """Signed distance to an axis-aligned box with edges rounded by ``rounding``."""
    q = np.abs(points - np.asarray(centre)) - (np.asarray(half_extents) - rounding)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return outside + np.minimum(q.max(axis=1), 0.0) - rounding


class _Part:
    """One body part: a field function of (N, 3) points and the box its surface lies in."""

    def __init__(self, field, lo, hi):
        self.field, self.lo, self.hi = field, np.asarray(lo, float), np.asarray(hi, float)


def _cone_part(a, b, r1, r2) -> _Part:
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo = np.minimum(a - r1, b - r2)
    hi = np.maximum(a + r1, b + r2)
    return _Part(lambda p: round_cone(p, a, b, r1, r2), lo, hi)


def _elliptic_part(a, b, half_width, r1, r2) -> _Part:
    a, b = np.asarray(a, float), np.asarray(b, float)
    extent_a = np.array([half_width, r1, r1])
    extent_b = np.array([half_width * r2 / r1, r2, r2])
    lo = np.minimum(a - extent_a, b - extent_b)
    hi = np.maximum(a + extent_a, b + extent_b)
    return _Part(lambda p: elliptic_round_cone(p, a, b, half_width, r1, r2), lo, hi)


def _ellipsoid_part(centre, radii) -> _Part:
    centre, radii = np.asarray(centre, float), np.asarray(radii, float)
    return _Part(lambda p: ellipsoid(p, centre, radii), centre - radii, centre + radii)


def _box_part(centre, half_extents, rounding) -> _Part:
    centre, half = np.asarray(centre, float), np.asarray(half_extents, float)
    return _Part(lambda p: rounded_box(p, centre, half, rounding), centre - half, centre + half)


def _body_parts(skeleton) -> list:
    """The body as (list of pieces, blend radius) groups, in a fixed order.

    The pieces of a group are blended with each other by the group's radius, the groups
    with the body so far by theirs.
    """
    bind_world, ends = bind_pose(skeleton)
    starts = bind_world[:, :3, 3]

    def bone(name):
        j = skeleton.index(name)
        return starts[j], ends[j]

    def along(name, t):
        s, e = bone(name)
        return s + t * (e - s)

    groups = [([_elliptic_part(along(name, t0), along(name, t1), w, r1, r2) for name, t0, t1, w, r1, r2 in _TRUNK],
               TRUNK_BLEND)]
    groups.append(([_cone_part(bone("lowerneck")[0], bone("upperneck")[1], 0.058, 0.05)], BLEND))
    head_s, head_e = bone("head")
    head_centre = head_s + 0.55 * (head_e - head_s) + np.array([0.0, 0.0, 0.012])
    groups.append(([_ellipsoid_part(head_centre, (0.082, 0.108, 0.097))], BLEND))
    # A nose, so the figure's front (+Z) is visible at a glance.
    groups.append(([_ellipsoid_part(head_centre + np.array([0.0, -0.012, 0.095]), (0.012, 0.022, 0.018))], 0.01))

    for side, sign in (("l", 1.0), ("r", -1.0)):
        for left_name, (r1, r2) in _LIMBS.items():
            groups.append(([_cone_part(*bone(side + left_name[1:]), r1, r2)], BLEND))
        # Hand: a flat rounded box (a mitten) from the wrist bone's end past the fingers' end.
        wrist_end = bone(side + "wrist")[1]
        fingers_end = bone(side + "fingers")[1]
        hand_centre = 0.5 * (wrist_end + fingers_end) + np.array([sign * 0.004, 0.0, 0.0])
        hand_half = (0.5 * abs(fingers_end[0] - wrist_end[0]) + 0.016, 0.014, 0.042)
        groups.append(([_box_part(hand_centre, hand_half, 0.012)], 0.015))
        thumb_a = wrist_end + np.array([sign * 0.005, 0.0, 0.03])
        thumb_b = wrist_end + np.array([sign * 0.045, 0.0, 0.062])
        groups.append(([_cone_part(thumb_a, thumb_b, 0.012, 0.01)], 0.012))
        # Foot: a rounded box from behind the ankle to past the toes' end, sole just below the toes.
        ankle = bone(side + "foot")[0]
        toes_end = bone(side + "toes")[1]
        sole, top = toes_end[1] - 0.03, ankle[1] + 0.012
        heel, tip = ankle[2] - 0.065, toes_end[2] + 0.012
        foot_centre = np.array([0.5 * (ankle[0] + toes_end[0]), 0.5 * (sole + top), 0.5 * (heel + tip)])
        foot_half = (0.045, 0.5 * (top - sole), 0.5 * (tip - heel))
        groups.append(([_box_part(foot_centre, foot_half, 0.025)], BLEND))
    return groups


def body_field(skeleton, points: np.ndarray) -> np.ndarray:
    """The body's implicit function at ``points``: negative inside, about the distance in metres.

    Parameters
    ----------
    skeleton : Skeleton
    points : (N, 3) float

    Returns
    -------
    field : (N,) float64
    """
    points = np.asarray(points, dtype=np.float64)
    field = np.full(len(points), FAR)
    for pieces, k in _body_parts(skeleton):
        group = pieces[0].field(points)
        for piece in pieces[1:]:
            group = smooth_min(group, piece.field(points), k)
        field = smooth_min(field, group, k)
    return field


def _grid_axes(groups) -> tuple:
    """Grid coordinates along X, Y, Z: the parts' boxes and a margin, symmetric about X = 0."""
    lo = np.min([p.lo for pieces, _ in groups for p in pieces], axis=0) - PAD * STEP
    hi = np.max([p.hi for pieces, _ in groups for p in pieces], axis=0) + PAD * STEP
    half_x = np.ceil(max(-lo[0], hi[0]) / STEP)
    x = np.arange(-half_x, half_x + 1) * STEP                    # mirrored body, mirrored grid
    y = (np.floor(lo[1] / STEP) + np.arange(np.ceil((hi[1] - lo[1]) / STEP) + 2)) * STEP
    z = (np.floor(lo[2] / STEP) + np.arange(np.ceil((hi[2] - lo[2]) / STEP) + 2)) * STEP
    return x, y, z


def _grid_field(groups, axes) -> np.ndarray:
    """:func:`body_field` on the grid of ``axes``, each group evaluated only near its box.

    Outside a group's box grown by ``REACH`` its field is at least ``REACH`` / 1.6 (the
    trunk's X stretch), so it cannot change the union's sign there: leaving it out keeps
    the zero set (and every value near it) as the full evaluation gives.

    Returns
    -------
    field : (X, Y, Z) float64
    """
    field = np.full([len(a) for a in axes], FAR)
    for pieces, k in groups:
        lo = np.min([p.lo for p in pieces], axis=0) - REACH
        hi = np.max([p.hi for p in pieces], axis=0) + REACH
        block = tuple(slice(np.searchsorted(a, low), np.searchsorted(a, high, side="right"))
                      for a, low, high in zip(axes, lo, hi))
        sub = [a[s] for a, s in zip(axes, block)]
        points = np.stack(np.meshgrid(*sub, indexing="ij"), axis=-1).reshape(-1, 3)
        group = pieces[0].field(points)
        for piece in pieces[1:]:
            group = smooth_min(group, piece.field(points), k)
        field[block] = smooth_min(field[block], group.reshape(field[block].shape), k)
    return field


def _field_gradient(skeleton, points: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Central-difference gradient of :func:`body_field`: (N, 3) float64."""
    offsets = np.eye(3) * eps
    stacked = np.concatenate([points + o for o in offsets] + [points - o for o in offsets])
    values = body_field(skeleton, stacked).reshape(6, len(points))
    return (values[:3] - values[3:]).T / (2 * eps)


def body_mesh(skeleton) -> tuple:
    """Polygonise the body around ``skeleton``'s rest pose.

    Returns
    -------
    vertices : (V, 3) float64
        Metres, in the skeleton's world frame.
    faces : (T, 3) int64
        Counter-clockwise seen from outside (normals point out).
    normals : (V, 3) float64
        Unit outward normals, the implicit function's normalised gradient.
    """
    groups = _body_parts(skeleton)
    x, y, z = _grid_axes(groups)
    field = _grid_field(groups, (x, y, z))                       # X x Y x Z
    # A field value exactly 0 at a grid point would give coincident vertices; nudge it.
    field[field == 0.0] = 1e-9
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(STEP, STEP, STEP),
                                        gradient_direction="ascent", allow_degenerate=False)
    vertices = verts.astype(np.float64) + np.array([x[0], y[0], z[0]])
    faces = faces.astype(np.int64)
    normals = _field_gradient(skeleton, vertices)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # Orient the faces with the outward normals (marching cubes' winding depends on the sign
    # convention of the field): flip all when the average face normal points inward.
    tri = vertices[faces]
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.sum(face_normals * normals[faces].sum(axis=1)) < 0:
        faces = faces[:, ::-1].copy()
    return vertices, faces, normals


def obj_text(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> str:
    """The mesh as OBJ text: ``v``, ``vn`` (one per vertex) and ``f a//a b//b c//c`` lines, 1-based."""
    lines = ["# generated by samples/make_body.py",
             f"# {len(vertices)} vertices, {len(faces)} triangles; metres, Y up, facing +Z"]
    # Rounded first (and + 0.0) so that no "-0.00000" appears.
    v = "\n".join("v {:.5f} {:.5f} {:.5f}".format(*row) for row in (np.round(vertices, 5) + 0.0).tolist())
    vn = "\n".join("vn {:.5f} {:.5f} {:.5f}".format(*row) for row in (np.round(normals, 5) + 0.0).tolist())
    f = "\n".join("f {0}//{0} {1}//{1} {2}//{2}".format(*row) for row in (faces + 1).tolist())
    return "\n".join(lines + [v, vn, f, ""])


def write_body(outdir: str, asf: str | None = None) -> str:
    """Write ``body.obj`` into ``outdir`` (atomically) around ``asf`` (default: the bundled sample)."""
    here = os.path.dirname(os.path.abspath(__file__))
    skeleton = load_asf(asf or os.path.join(here, "sample.asf"))
    text = obj_text(*body_mesh(skeleton))
    os.makedirs(outdir, exist_ok=True)
    path = os.path.join(outdir, "body.obj")
    # A temporary file beside the target, then one rename: readers never see half a mesh.
    # (Opened normally rather than with tempfile.mkstemp, so it gets the umask's permissions.)
    temp = os.path.join(outdir, f".body.obj.{os.getpid()}.tmp")
    try:
        with open(temp, "w", newline="\n") as out:
            out.write(text)
        os.replace(temp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
    return path


if __name__ == "__main__":
    target = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    print(write_body(target))
