"""The one home of rotation math: Euler angles, rotation matrices, quaternions, dual quaternions.

Glossary (every function accepts any leading dimensions ``...``):

=========  ===================  ===========================================================
symbol     shape                meaning
=========  ===================  ===========================================================
angles     (..., n) float       Euler angles in radians, listed a1 .. an
order      str of n letters     axes of a1 .. an, e.g. ``"XYZ"`` (case-insensitive)
R          (..., 3, 3) float    rotation matrix acting on column vectors: x' = R @ x
T          (..., 4, 4) float    rigid transform [R | t; 0 0 0 1]
q          (..., 4) float       quaternion, components (w, x, y, z); unit for rotations
dq         (..., 8) float       dual quaternion (real w x y z, dual w x y z):
                                q_hat = q_r + eps q_d with q_d = 1/2 (0, t) q_r
=========  ===================  ===========================================================

q and -q (dq and -dq) are the same rotation (transform); functions that return them make no
promise about the sign.

Convention: Euler angles listed a1 a2 a3 are applied first to last, so with column vectors
``R = R(a3) @ R(a2) @ R(a1)``; ``order="XYZ"`` therefore gives ``Rz(az) @ Ry(ay) @ Rx(ax)``,
which is the Acclaim ASF/AMC convention.
"""

from __future__ import annotations

import numpy as np

from skinning.errors import MocapskinError

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def matrices_about_axis(angle: np.ndarray, axis: str) -> np.ndarray:
    """Rotation matrices about one coordinate axis.

    Parameters
    ----------
    angle : (...) float
        Angles in radians (any magnitude: they are not wrapped).
    axis : str
        ``"X"``, ``"Y"`` or ``"Z"``.

    Returns
    -------
    R : (..., 3, 3) float
    """
    angle = np.asarray(angle, dtype=np.float64)
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., k, j] = s
    R[..., j, k] = -s
    return R


def matrices_from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices from Euler angles applied first to last: ``R = R(an) @ ... @ R(a1)``.

    Parameters
    ----------
    angles : (..., n) float
        Radians, listed in the order of ``order``.
    order : str
        n axis letters (n may be 0 .. 3, letters may not repeat consecutively in practice,
        but any sequence is accepted), e.g. ``"XYZ"`` or ``"ZX"``.

    Returns
    -------
    R : (..., 3, 3) float
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape[-1] != len(order):
        raise MocapskinError(f"{angles.shape[-1]} angles for Euler order {order!r}")
    R = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        # Left-multiply: the later angle acts after the earlier ones.
        R = matrices_about_axis(angles[..., n], axis) @ R
    return R


def matmul_about_axis(A: np.ndarray, angle: np.ndarray, axis: str, inplace: bool = False) -> np.ndarray:
    """``A @ R_axis(angle)`` without forming R: a right product with an elementary rotation
    only mixes two columns of A.

    Parameters
    ----------
    A : (..., 3, 3) float
    angle : (...) float
        Radians.
    axis : str
        ``"X"``, ``"Y"`` or ``"Z"``.
    inplace : bool
        Overwrite A (saves a copy in hot loops) instead of returning a new array.

    Returns
    -------
    (..., 3, 3) float: A itself when ``inplace``, else a new array with A's memory layout (so a
    frames-last view stays fast).
    """
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    c = np.cos(angle)[..., None]
    s = np.sin(angle)[..., None]
    out = A if inplace else A.copy(order="K")
    column_j = A[..., :, j].copy()
    out[..., :, j] = column_j * c + A[..., :, k] * s
    out[..., :, k] = A[..., :, k] * c - column_j * s
    return out


# ------------------------------------------------------------------------------ quaternions


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of (..., 4) quaternions (w, x, y, z); broadcasts."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """(w, -x, -y, -z) of (..., 4) quaternions."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def quats_from_matrices(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3), stable at any angle.

    Shepperd's method: of 4w^2, 4x^2, 4y^2, 4z^2 (all read off the diagonal) the largest is
    computed directly and the other components divided by it, so nothing divides by a small
    number (the paper's eq. 12 divides by 4w, which fails near 180 degrees). Column-vector
    convention: x = (R[2,1] - R[1,2]) / 4w, and so on. The result has w >= 0 where w is the
    pivot, otherwise the sign of the pivot component is positive.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Rows: candidates computed with w, x, y, z as the pivot (each times 4 * pivot).
    candidates = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
    ], -2)                                                           # ... x 4 x 4
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    pivot = np.argmax(diag, axis=-1)
    q = np.take_along_axis(candidates, pivot[..., None, None], axis=-2)[..., 0, :]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def matrices_from_quats(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) by unit quaternions (..., 4): v + 2w (u x v) + 2 u x (u x v)."""
    q = np.asarray(q, dtype=np.float64)
    w, u = q[..., :1], q[..., 1:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


# ------------------------------------------------------------------------- dual quaternions


def dual_quats_from_transforms(T: np.ndarray) -> np.ndarray:
    """Unit dual quaternions (..., 8) of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    real = quats_from_matrices(T[..., :3, :3])
    t = np.concatenate([np.zeros(T.shape[:-2] + (1,)), T[..., :3, 3]], axis=-1)
    return np.concatenate([real, 0.5 * quat_multiply(t, real)], axis=-1)


def dual_quat_normalize(dq: np.ndarray) -> np.ndarray:
    """Divide (..., 8) dual quaternions by the norm of their real part."""
    dq = np.asarray(dq, dtype=np.float64)
    return dq / np.linalg.norm(dq[..., :4], axis=-1, keepdims=True)


def dual_quat_translation(dq: np.ndarray) -> np.ndarray:
    """Translation (..., 3) of dual quaternions whose real part is unit (normalise first).

    ``t = 2 (w_r v_d - w_d v_r + v_r x v_d)``, the vector part of ``2 q_d conj(q_r)``; it is
    also right for blended dual quaternions whose dual part is not orthogonal to the real part
    (Kavan et al. 2007).
    """
    r, d = dq[..., :4], dq[..., 4:]
    return 2.0 * (r[..., :1] * d[..., 1:] - d[..., :1] * r[..., 1:] + np.cross(r[..., 1:], d[..., 1:]))


def transforms_from_dual_quats(dq: np.ndarray) -> np.ndarray:
    """Rigid transforms (..., 4, 4) of dual quaternions (..., 8) (normalised first)."""
    dq = dual_quat_normalize(dq)
    T = np.zeros(dq.shape[:-1] + (4, 4))
    T[..., :3, :3] = matrices_from_quats(dq[..., :4])
    T[..., :3, 3] = dual_quat_translation(dq)
    T[..., 3, 3] = 1.0
    return T


def dual_quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product ``a b`` of (..., 8) dual quaternions: (a_r b_r, a_r b_d + a_d b_r)."""
    ar, ad = a[..., :4], a[..., 4:]
    br, bd = b[..., :4], b[..., 4:]
    return np.concatenate([quat_multiply(ar, br), quat_multiply(ar, bd) + quat_multiply(ad, br)], axis=-1)


def dual_quat_apply_points(dq: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (..., 8) dual quaternions to points (..., 3): normalise, rotate, translate."""
    dq = dual_quat_normalize(dq)
    return quat_rotate(dq[..., :4], p) + dual_quat_translation(dq)


def dual_quat_apply_normals(dq: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Apply the rotation of (..., 8) dual quaternions to normals (..., 3)."""
    dq = dual_quat_normalize(dq)
    return quat_rotate(dq[..., :4], n)


def hemisphere_along_hierarchy(q: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Flip each joint's quaternion (or dual quaternion) into the hemisphere of its parent's,
    from the root down, so that every bone's sign is chosen once per frame and all vertices
    blend the same signs.

    Parameters
    ----------
    q : (..., J, C) float
        Per joint, C >= 4 components whose first four are the (real) quaternion (w, x, y, z):
        quaternions (C = 4) or dual quaternions (C = 8).
    parents : (J,) int
        Parent index per joint, -1 for a root; a parent must come before its children.

    Returns
    -------
    (..., J, C) float64: q with some joints negated (the same transforms).
    """
    out = np.array(q, dtype=np.float64, copy=True)
    parents = np.asarray(parents, dtype=np.int64)
    if parents.shape != (out.shape[-2],):
        raise MocapskinError(f"{len(parents)} parents for {out.shape[-2]} joints")
    bad = np.flatnonzero(parents >= np.arange(len(parents)))
    if len(bad):
        raise MocapskinError(f"joint {bad[0]}'s parent {parents[bad[0]]} does not come before it (parents must be "
                             "in topological order)")
    # Joint j turns to its parent's side as flipped: sign s_j = -1 where q_j . (s_p q_p) < 0,
    # i.e. s_p times the sign of the dot with the parent as given (+1 where that dot is 0).
    # The dots in one pass; the signs then from the root down, one (...,) product per joint.
    dots = np.einsum("...ji,...ji->...j", out[..., :4], out[..., np.maximum(parents, 0), :4])
    edge = np.moveaxis(np.sign(np.nan_to_num(dots, nan=0.0)), -1, 0).copy()   # (J, ...): -1, 0 or +1
    zero = edge == 0
    signs = np.ones_like(edge)
    for j, p in enumerate(parents):
        if p >= 0:
            signs[j] = signs[p] * edge[j] + zero[j]                  # (a 0 dot: +1, whatever s_p)
    out *= np.moveaxis(signs, 0, -1)[..., None]
    return out


# ------------------------------------------------------------------------ general matrices


def polar_decompositions(A: np.ndarray) -> tuple:
    """A = R @ S with R a rotation and S symmetric (scale / shear), for (..., 3, 3) A.

    Returns (R, S), both (..., 3, 3). Reflections (det A < 0) are kept in S.
    """
    U, sigma, Vt = np.linalg.svd(np.asarray(A, dtype=np.float64))
    flip = np.linalg.det(U @ Vt) < 0
    U = U.copy()
    U[flip, :, -1] *= -1                                            # R proper; S takes the sign
    sigma = sigma.copy()
    sigma[flip, -1] *= -1
    R = U @ Vt
    S = np.swapaxes(Vt, -1, -2) @ (sigma[..., :, None] * Vt)
    return R, S


def matrix_rotating(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` (3,) to direction ``b`` (3,)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # 180 degrees: any axis perpendicular to a.
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        s = np.linalg.norm(axis)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = np.arctan2(s, c)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
