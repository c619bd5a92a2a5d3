"""The one home of rotation math: Euler angles, rotation matrices (and, later, quaternions).

Glossary (every function accepts any leading dimensions ``...``):

=========  ===================  ===========================================================
symbol     shape                meaning
=========  ===================  ===========================================================
angles     (..., n) float       Euler angles in radians, listed a1 .. an
order      str of n letters     axes of a1 .. an, e.g. ``"XYZ"`` (case-insensitive)
R          (..., 3, 3) float    rotation matrix acting on column vectors: x' = R @ x
=========  ===================  ===========================================================

Convention: Euler angles listed a1 a2 a3 are applied first to last, so with column vectors
``R = R(a3) @ R(a2) @ R(a1)``; ``order="XYZ"`` therefore gives ``Rz(az) @ Ry(ay) @ Rx(ax)``,
which is the Acclaim ASF/AMC convention.
"""

from __future__ import annotations

import numpy as np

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
        raise ValueError(f"{angles.shape[-1]} angles for order {order!r}")
    R = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        # Left-multiply: the later angle acts after the earlier ones.
        R = matrices_about_axis(angles[..., n], axis) @ R
    return R


def matmul_about_axis(A: np.ndarray, angle: np.ndarray, axis: str) -> np.ndarray:
    """``A @ R_axis(angle)`` without forming R: a right product with an elementary rotation
    only mixes two columns of A.

    Parameters
    ----------
    A : (..., 3, 3) float
    angle : (...) float
        Radians.
    axis : str
        ``"X"``, ``"Y"`` or ``"Z"``.

    Returns
    -------
    (..., 3, 3) float, a new array with A's memory layout (so a frames-last view stays fast).
    """
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    c = np.cos(angle)[..., None]
    s = np.sin(angle)[..., None]
    out = A.copy(order="K")
    out[..., :, j] = A[..., :, j] * c + A[..., :, k] * s
    out[..., :, k] = A[..., :, k] * c - A[..., :, j] * s
    return out
