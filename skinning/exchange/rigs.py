"""The skeleton as interchange formats (USD, glTF) want it: rigid joint frames in mesh coordinates,
joint-local rotations and translations, and joint names that USD paths accept.

Glossary (F frames, J joints; parents precede children, ``parents[root] == -1``):

==============  =====================  ======================================================
symbol          shape                  meaning
==============  =====================  ======================================================
joint_world     (F, J, 4, 4) float     :class:`skinning.stream.Chunk`'s transforms: mesh
                                       coordinates, ``mesh_from_skeleton @ FK``, so their 3x3
                                       carries the alignment's uniform scale ``s``
bind_world      (J, 4, 4) float        the same in the bind pose (:attr:`Binding.bind_world`)
frames          (..., J, 4, 4) float   the rigid joint frames ``[R | t]``: ``joint_world``
                                       with its 3x3 divided by ``s``
local           (..., J, 4, 4) float   ``inv(frames[parent]) @ frames[j]`` (the root's: its frame)
==============  =====================  ======================================================

Why rigid frames: LBS's transform ``joint_world @ inv(bind_world)`` is the same with the frames
(``s`` cancels, :func:`skinning.deform.skinning_transforms`), and a rig whose joints carry no
scale imports as bones (a scaled root joint would scale every child's translation in a DCC).
"""

from __future__ import annotations

import re

import numpy as np

from skinning.errors import MocapskinError
from skinning.rotations import quats_from_matrices


def frame_scale(bind_world: np.ndarray) -> float:
    """The uniform scale ``s`` of the bind pose's 3x3 parts (cube root of their determinant, the
    same for every joint: the alignment is a similarity)."""
    det = np.linalg.det(np.asarray(bind_world, dtype=np.float64)[..., :3, :3])
    if not (det > 0).all():
        raise MocapskinError("the bind pose has a mirrored or degenerate joint frame: it cannot be exported as a rig")
    scales = np.cbrt(det)
    if np.ptp(scales) > 1e-9 * scales.max():
        raise MocapskinError("the bind pose's joint frames carry different scales: they cannot be exported as a rig")
    return float(scales.mean())


def rigid_frames(joint_world: np.ndarray, scale: float) -> np.ndarray:
    """(..., J, 4, 4) float64 ``[R | t]``: ``joint_world`` with its 3x3 divided by ``scale``."""
    frames = np.array(joint_world, dtype=np.float64, copy=True)
    frames[..., :3, :3] /= scale
    return frames


def rigid_inverse(frames: np.ndarray) -> np.ndarray:
    """(..., 4, 4) inverses of rigid transforms: ``[R^T | -R^T t]``."""
    R, t = frames[..., :3, :3], frames[..., :3, 3]
    out = np.zeros_like(frames)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, t)
    out[..., 3, 3] = 1.0
    return out


def local_from_world(frames: np.ndarray, parents) -> np.ndarray:
    """(..., J, 4, 4) joint-local transforms ``inv(frames[parent]) @ frames[j]`` (the root: its frame)."""
    parents = np.asarray(parents, dtype=np.int64)
    local = np.array(frames, dtype=np.float64, copy=True)
    child = np.flatnonzero(parents >= 0)
    local[..., child, :, :] = rigid_inverse(frames[..., parents[child], :, :]) @ frames[..., child, :, :]
    return local


def translations_rotations(local: np.ndarray) -> tuple:
    """``(translations (..., 3) float64, rotations (..., 4) float64 (w, x, y, z))`` of rigid transforms.

    Each joint's quaternions are made continuous over the frames (``q`` and ``-q`` are the same
    rotation; an interpolating player would take the long way between opposite signs).
    """
    q = quats_from_matrices(local[..., :3, :3])
    if q.ndim == 3 and q.shape[0] > 1:                    # F x J x 4: flip against the previous frame
        dots = np.einsum("fji,fji->fj", q[1:], q[:-1])
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return local[..., :3, 3].copy(), q


def continue_signs(q: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """``q`` (F, J, 4) with every joint's first frame flipped into the hemisphere of ``previous``
    (J, 4) (the last frame of the chunk before), and the flips carried through the chunk."""
    if previous is None:
        return q
    sign = np.where(np.einsum("ji,ji->j", q[0], previous) < 0, -1.0, 1.0)
    return q * sign[None, :, None]


_TOKEN = re.compile(r"[^A-Za-z0-9_]")


def usd_identifier(name: str) -> str:
    """``name`` as a USD path element: every character but letters, digits and ``_`` becomes
    ``_``, and a leading digit (or an empty name) gets a ``_`` before it (``mixamorig:Hips`` ->
    ``mixamorig_Hips``, ``09_12`` -> ``_09_12``)."""
    token = _TOKEN.sub("_", name)
    return token if token and not token[0].isdigit() else "_" + token


def usd_joint_paths(names, parents) -> list:
    """USD joint paths along the hierarchy (``root``, ``root/lhipjoint``, ...), one per joint.

    Names are made identifiers by :func:`usd_identifier`; siblings (or roots) that come out the
    same get ``_2``, ``_3`` ... in joint order, so the paths are unique and the same for the same
    skeleton.
    """
    paths: list = []
    taken: set = set()
    for j, name in enumerate(names):
        parent = int(parents[j])
        prefix = paths[parent] + "/" if parent >= 0 else ""
        base = usd_identifier(str(name))
        candidate, n = prefix + base, 1
        while candidate in taken:
            n += 1
            candidate = f"{prefix}{base}_{n}"
        taken.add(candidate)
        paths.append(candidate)
    return paths
