"""Forward kinematics of an Acclaim skeleton, vectorised over frames.

Conventions (kept everywhere in the project):

* Matrices act on column vectors, ``x' = M @ x``. Euler angles listed a1 a2 a3 (in ``axis``
  or ``dof`` order) are applied first to last: ``R = R(a3) @ R(a2) @ R(a1)``.
* For bone b with parent p: ``R_b = R_p @ C_b @ M_b @ C_b^-1``, where ``C_b`` comes from the
  bone's ``axis`` line and ``M_b`` from the frame's angles in ``dof`` order. The bone starts
  where its parent ends and ends at ``start + R_b @ direction_b * length_b``.
* The root: ``C`` from ``axis``/``orientation``; ``M`` from the AMC root rotation channels in
  the root ``order``; it starts (and ends) at ``root_position + root_translation``.
* A joint with an ``attach`` offset (BVH: not its parent's main child) starts at
  ``end_p + W_p @ attach_j`` (plus ``W_p @ translations[f, j]`` for position channels).
* ``world_from_joint[f, j]`` (the npz's ``joint_world``) is the 4x4 world-from-bone transform
  ``[R_j @ C_j | start_j]``; the bind pose is the same with all angles zero and the root at
  its ASF ``position``.

Shapes: F frames, J joints. Only the loop over joints in topological order runs in Python.
"""

from __future__ import annotations

import numpy as np

from skinning.rotations import matmul_about_axis
from skinning.types import Motion, Skeleton


def forward_kinematics(skeleton: Skeleton, root_translation: np.ndarray, angles: np.ndarray,
                       translations: np.ndarray | None = None) -> tuple:
    """World transforms of every joint for every frame.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation : (F, 3) float
        Root translation channels, in ``skeleton.length_unit``.
    angles : (F, J, 3) float
        Rotation channels, radians, per joint in ``dofs`` order.
    translations : (F, J, 3) float, optional
        Per-frame change of each joint's start in its parent's bone frame (BVH position
        channels on non-root joints, :attr:`Motion.translations`).

    Returns
    -------
    world_from_joint : (F, J, 4, 4) float64
        ``[R_j @ C_j | start_j]`` per frame and joint.
    ends : (F, J, 3) float64
        Where each bone ends (the root's end is its start).
    """
    F, J = angles.shape[0], skeleton.n_joints
    C = skeleton.axis_matrices                                   # J x 3 x 3
    # With W_j = R_j C_j (the stored rotation) and R_p = W_p C_p^T, the spec's
    # R_j = R_p C_j M_j C_j^-1 becomes W_j = W_p (C_p^T C_j) M_j: one constant product,
    # then the Euler factors of M_j applied as column mixes. The bone's offset in its own
    # frame, C_j^T direction_j length_j, turns with W_j.
    local_offsets = bone_offsets(skeleton)
    attach = skeleton.attach
    # Each W is kept as a (3, 3, F) array (frames last, contiguous) and handed to the rotation
    # code as the (F, 3, 3) view W.transpose(2, 0, 1): the column mixes then run on
    # contiguous rows of F values.
    Ws: list = [None] * J
    starts = np.empty((F, J, 3))
    ends = np.empty((F, J, 3))
    for j in range(J):
        p = skeleton.parents[j]
        if p < 0:
            W = np.repeat(C[j][:, :, None], F, axis=2)                    # a writable copy
            starts[:, j] = skeleton.root_position[None, :] + root_translation
        else:
            W = np.matmul((C[p].T @ C[j]).T, Ws[p])             # (W_p K)^T per row block
            starts[:, j] = ends[:, p]
            if attach is not None and attach[j].any():
                starts[:, j] += np.matmul(attach[j], Ws[p]).T
            if translations is not None and translations[:, j].any():
                starts[:, j] += np.einsum("ikf,fk->fi", Ws[p], translations[:, j])
        dofs = skeleton.dofs[j]
        for k in reversed(range(len(dofs))):                     # M = R(a_n) ... R(a_1)
            matmul_about_axis(W.transpose(2, 0, 1), angles[:, j, k], dofs[k][1], inplace=True)
        Ws[j] = W
        ends[:, j] = starts[:, j] + np.matmul(local_offsets[j], W).T
    world = np.zeros((F, J, 4, 4))
    world[:, :, :3, :3] = np.stack(Ws).transpose(3, 0, 1, 2)     # J x 3 x 3 x F -> F x J x 3 x 3
    world[:, :, :3, 3] = starts
    world[:, :, 3, 3] = 1.0
    return world, ends


def motion_world(skeleton: Skeleton, motion: Motion) -> tuple:
    """:func:`forward_kinematics` of a whole :class:`Motion`: ((F, J, 4, 4), (F, J, 3))."""
    return forward_kinematics(skeleton, motion.root_translation, motion.angles, motion.translations)


def bind_pose(skeleton: Skeleton) -> tuple:
    """The rest pose (all angles zero, root at its ASF position).

    Returns
    -------
    bind_world : (J, 4, 4) float64
    ends : (J, 3) float64
    """
    world, ends = forward_kinematics(skeleton, np.zeros((1, 3)), np.zeros((1, skeleton.n_joints, 3)))
    return world[0], ends[0]


def rest_height(skeleton: Skeleton, up: int = 1) -> float:
    """Extent of the rest-pose joints along axis ``up`` (Y for ASF): head top to toe tip."""
    world, ends = bind_pose(skeleton)
    points = np.concatenate([world[:, :3, 3], ends])
    return float(points[:, up].max() - points[:, up].min())


def bone_ends(skeleton: Skeleton, world_from_joint: np.ndarray) -> np.ndarray:
    """Bone end points of any pose: (..., J, 4, 4) world transforms -> (..., J, 3).

    The bone's offset in its own frame is ``C_j^T direction_j length_j``; the transform carries
    it (this also holds for a bind pose adapted to a mesh, or one mapped to mesh space).
    """
    W = np.asarray(world_from_joint)
    return np.einsum("...jik,jk->...ji", W[..., :3, :3], bone_offsets(skeleton)) + W[..., :3, 3]


def bone_offsets(skeleton: Skeleton) -> np.ndarray:
    """(J, 3) each bone's end in its own frame: ``C_j^T direction_j length_j``."""
    return np.einsum("jki,jk->ji", skeleton.axis_matrices, skeleton.directions * skeleton.lengths[:, None])


def subtree(skeleton: Skeleton, joint: int) -> np.ndarray:
    """(n,) int: ``joint`` and all its descendants (parents precede children)."""
    inside = np.zeros(skeleton.n_joints, dtype=bool)
    inside[joint] = True
    for j in range(joint + 1, skeleton.n_joints):
        if skeleton.parents[j] >= 0 and inside[skeleton.parents[j]]:
            inside[j] = True
    return np.flatnonzero(inside)
