"""Joints past what skinning can show: rotations relative to the parent beyond a threshold, and
channels outside the skeleton's own limits, with the frame ranges where they are.

A pure function of a :class:`Skeleton` and a :class:`Motion` (generic fields only: an ASF's
``limits``, or none for a skeleton read from elsewhere). Shapes: F frames, J joints.

**Relative rotation.** For joint j with parent p, ``D_j = (W0_p^T W0_j)^T (W_p^T W_j)`` with W
the rotation parts of the forward-kinematics transforms ``world_from_joint`` and W0 those of
the rest pose (all angles zero): the joint's rotation relative to its parent, against rest.
Its angle, ``2 atan2(|v|, |w|)`` of its quaternion, lies in [0, 180] degrees; a joint passes
the threshold in a frame where the angle is above it. The root (no parent) and joints without
rotation channels are not tested.

**Limits.** Each rotation channel with finite limits (``Skeleton.limits[j][k]``, radians) is
outside them in a frame where its value is below the lower or above the upper limit by more
than :data:`LIMIT_SLACK` (CMU files write knees of 0 as tiny negatives against a limit of 0).
Values are compared unwrapped, as the file has them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skinning.kinematics import bind_pose, motion_world
from skinning.rotations import quats_from_matrices
from skinning.types import Motion, Skeleton

#: Default threshold on the rotation relative to the parent, degrees.
THRESHOLD_DEG = 150.0
#: How far (radians) a channel may pass its limit before it counts: rounding, not motion.
LIMIT_SLACK = 1e-6
#: Frames of forward kinematics at once.
BLOCK_FRAMES = 2048


@dataclass(frozen=True)
class Extreme:
    """One joint (and cause) past the limits.

    Attributes
    ----------
    joint : str
    cause : str
        ``"rotation"`` (relative rotation above the threshold) or the channel, e.g. ``"rx"``
        (outside the skeleton's limits for it).
    limit_deg : (float, float)
        The threshold ``(threshold, 180)`` for a rotation, the channel's ``(lower, upper)`` limits.
    peak_deg : float
        The worst value: the largest angle, or the channel's value farthest outside its limits.
    peak_frame : int
        The AMC frame number of the peak.
    runs : tuple of (int, int)
        ``(first, last)`` AMC frame numbers of each run of consecutive motion frames (rows)
        where the joint is past the limit, inclusive.
    frames : int
        How many frames are past it.
    """

    joint: str
    cause: str
    limit_deg: tuple
    peak_deg: float
    peak_frame: int
    runs: tuple
    frames: int


@dataclass(frozen=True)
class Extremes:
    """Every joint past the limits over a motion.

    Attributes
    ----------
    threshold_deg : float
    found : tuple of Extreme
        In skeleton order, rotations before limits for one joint.
    flagged : (F,) bool
        Frames (rows of the motion) where any joint is past a limit.
    frame_numbers : (F,) int64
        The motion's frame numbers.
    """

    threshold_deg: float
    found: tuple
    flagged: np.ndarray
    frame_numbers: np.ndarray

    @property
    def n_flagged(self) -> int:
        return int(self.flagged.sum())

    @property
    def joints(self) -> tuple:
        """The joints found, each once, in skeleton order."""
        return tuple(dict.fromkeys(e.joint for e in self.found))


def runs_of(mask: np.ndarray, frame_numbers: np.ndarray) -> tuple:
    """``((first, last), ...)`` frame numbers of each run of True in the (F,) bool ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return tuple((int(frame_numbers[a]), int(frame_numbers[b])) for a, b in zip(starts, stops))


def relative_angles(skeleton: Skeleton, motion: Motion, block: int = BLOCK_FRAMES) -> np.ndarray:
    """(F, J) float64: each joint's rotation angle relative to its parent against the rest pose,
    radians in [0, pi] (see the module docstring); 0 for the root. Computed ``block`` frames at
    a time (memory stays bounded on a long clip)."""
    F = motion.n_frames
    if F > block:
        return np.concatenate([relative_angles(skeleton, motion.select(np.arange(s, min(F, s + block))), block)
                               for s in range(0, F, block)])
    world, _ = motion_world(skeleton, motion)                                 # F x J x 4 x 4
    rest, _ = bind_pose(skeleton)
    W, W0 = world[..., :3, :3], rest[:, :3, :3]
    parents = np.asarray(skeleton.parents)
    has_parent = parents >= 0
    p = np.where(has_parent, parents, 0)
    local = np.swapaxes(W[:, p], -1, -2) @ W                                  # F x J x 3 x 3: W_p^T W_j
    local0 = np.swapaxes(W0[p], -1, -2) @ W0                                   # J x 3 x 3
    D = np.swapaxes(local0, -1, -2)[None] @ local
    q = quats_from_matrices(D)
    angle = 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))
    angle[:, ~has_parent] = 0.0
    return angle


def find_extremes(skeleton: Skeleton, motion: Motion, threshold_deg: float = THRESHOLD_DEG) -> Extremes:
    """The joints of ``motion`` whose rotation relative to the parent passes ``threshold_deg``
    or whose channels leave the skeleton's limits, with their frame runs (module docstring)."""
    numbers = np.asarray(motion.frame_numbers, dtype=np.int64)
    angles = relative_angles(skeleton, motion)
    threshold = math.radians(threshold_deg)
    found, flagged = [], np.zeros(motion.n_frames, dtype=bool)

    def add(joint, cause, limit, over, values, worst):
        k = int(np.argmax(np.where(over, worst, -np.inf)))
        found.append(Extreme(joint=joint, cause=cause, limit_deg=limit, peak_deg=float(np.degrees(values[k])),
                             peak_frame=int(numbers[k]), runs=runs_of(over, numbers), frames=int(over.sum())))
        flagged[:] |= over

    for j, name in enumerate(skeleton.names):
        if skeleton.parents[j] < 0:
            continue
        dofs = skeleton.dofs[j]
        if dofs:
            over = angles[:, j] > threshold
            if over.any():
                add(name, "rotation", (float(threshold_deg), 180.0), over, angles[:, j], angles[:, j])
        limits = np.asarray(skeleton.limits[j], dtype=np.float64).reshape(-1, 2)
        for k, dof in enumerate(dofs[:len(limits)]):
            low, high = limits[k]
            if not (math.isfinite(low) or math.isfinite(high)):
                continue
            values = motion.angles[:, j, k]
            outside = np.maximum(low - values, values - high)                 # > 0 outside
            over = outside > LIMIT_SLACK
            if over.any():
                add(name, dof, (float(np.degrees(low)), float(np.degrees(high))), over, values, outside)
    return Extremes(threshold_deg=float(threshold_deg), found=tuple(found), flagged=flagged, frame_numbers=numbers)


#: Metres the feet of a capture may stand off its floor (height 0) before the chain says so:
#: capture toes are 2-6 cm up (CMU's 5 cm); a motion with its root height taken out stood 0.93 m
#: below it, one on a stage 0.5 m above.
FLOOR_WARN = 0.25


def floor_height(skeleton: Skeleton, motion: Motion, up=(0.0, 1.0, 0.0), block: int = BLOCK_FRAMES) -> float:
    """Metres above height 0 (along ``up``, the skeleton's up axis in its own coordinates) of the
    capture's lowest joint or bone end, the median over frames: where its feet meet its floor,
    a few cm for a capture whose floor is at 0 (what bind assumes, :attr:`Alignment.lift`)."""
    up = np.asarray(up, dtype=np.float64)
    lowest = []
    for start in range(0, motion.n_frames, block):
        world, ends = motion_world(skeleton, motion.select(np.arange(start, min(motion.n_frames, start + block))))
        lowest.append(np.minimum((world[..., :3, 3] @ up).min(axis=1), (ends @ up).min(axis=1)))
    if not lowest:
        return 0.0
    return float(np.median(np.concatenate(lowest))) * float(skeleton.metres_per_unit)
