"""Forward kinematics of an Acclaim skeleton, vectorised over frames.

Conventions (kept everywhere in the project):

* Matrices act on column vectors, ``x' = M @ x``. Euler angles listed a1 a2 a3 (in ``axis``
  or ``dof`` order) are applied first to last: ``R = R(a3) @ R(a2) @ R(a1)``.
* For bone b with parent p: ``R_b = R_p @ C_b @ M_b @ C_b^-1``, where ``C_b`` comes from the
  bone's ``axis`` line and ``M_b`` from the frame's angles in ``dof`` order. The bone starts
  where its parent ends and ends at ``start + R_b @ direction_b * length_b``.
* The root: ``C`` from ``axis``/``orientation``; ``M`` from the AMC root rotation channels in
  the root ``order``; it starts (and ends) at ``root_position + root_translation``.
* ``world_from_joint[f, j]`` (the npz's ``joint_world``) is the 4x4 world-from-bone transform
  ``[R_j @ C_j | start_j]``; the bind pose is the same with all angles zero and the root at
  its ASF ``position``.

Shapes: F frames, J joints. Only the loop over joints in topological order runs in Python.
"""

from __future__ import annotations

import numpy as np

from skinning.rotations import matrices_from_euler
from skinning.types import Motion, Skeleton


def local_rotations(skeleton: Skeleton, angles: np.ndarray) -> list:
    """M per joint from the frame's channel angles.

    Parameters
    ----------
    angles : (F, J, 3) float
        Radians in each joint's ``dofs`` order (see :class:`Motion`).

    Returns
    -------
    list of J arrays (F, 3, 3) float, or None for a joint with no rotation channels.
    """
    out = []
    for j, dofs in enumerate(skeleton.dofs):
        if dofs:
            order = "".join(d[1] for d in dofs).upper()
            out.append(matrices_from_euler(angles[:, j, : len(dofs)], order))
        else:
            out.append(None)
    return out


def forward_kinematics(skeleton: Skeleton, root_translation: np.ndarray, angles: np.ndarray) -> tuple:
    """World transforms of every joint for every frame.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation : (F, 3) float
        Root translation channels, in ``skeleton.length_unit``.
    angles : (F, J, 3) float
        Rotation channels, radians, per joint in ``dofs`` order.

    Returns
    -------
    world_from_joint : (F, J, 4, 4) float64
        ``[R_j @ C_j | start_j]`` per frame and joint.
    ends : (F, J, 3) float64
        Where each bone ends (the root's end is its start).
    """
    F, J = angles.shape[0], skeleton.n_joints
    C = skeleton.axis_matrices                          # J x 3 x 3
    C_inv = np.swapaxes(C, -1, -2)
    offsets = skeleton.directions * skeleton.lengths[:, None]  # J x 3, world rest frame
    M = local_rotations(skeleton, angles)

    world = np.zeros((F, J, 4, 4))
    world[:, :, 3, 3] = 1.0
    ends = np.empty((F, J, 3))
    R = np.empty((F, J, 3, 3))                          # R_b per joint, world rest -> world pose
    for j in range(J):
        p = skeleton.parents[j]
        local = C[j] @ M[j] @ C_inv[j] if M[j] is not None else np.broadcast_to(np.eye(3), (F, 3, 3))
        if p < 0:
            R[:, j] = local
            start = skeleton.root_position[None, :] + root_translation
        else:
            R[:, j] = R[:, p] @ local
            start = ends[:, p]
        world[:, j, :3, :3] = R[:, j] @ C[j]
        world[:, j, :3, 3] = start
        ends[:, j] = start + R[:, j] @ offsets[j]
    return world, ends


def motion_world(skeleton: Skeleton, motion: Motion) -> tuple:
    """:func:`forward_kinematics` of a whole :class:`Motion`: ((F, J, 4, 4), (F, J, 3))."""
    return forward_kinematics(skeleton, motion.root_translation, motion.angles)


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
