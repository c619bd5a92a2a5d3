"""An independent, deliberately plain forward kinematics: per frame, per joint, from the spec.

It shares nothing with skinning.kinematics or skinning.rotations: rotations are built with
Rodrigues' formula about unit axes, and the ASF file is re-read by a tiny dict-based reader
in the tests. Used to check the vectorised code on real clips.
"""

from __future__ import annotations

import math

import numpy as np

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def rodrigues(axis, angle):
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], dtype=float)
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def euler(angles_rad, letters):
    """First angle applied first: R = R(a_n) ... R(a_1)."""
    R = np.eye(3)
    for a, letter in zip(angles_rad, letters):
        R = rodrigues(_AXES[letter.lower()], a) @ R
    return R


def fk_frame(skeleton, root_values, bone_values):
    """World transforms and ends for one frame.

    root_values: dict channel ('tx'..'rz') -> value (metres or radians);
    bone_values: dict bone -> list of radians in dof order.
    """
    J = skeleton.n_joints
    world = [None] * J
    ends = [None] * J
    Rb = [None] * J
    for j in range(J):
        C = euler(skeleton.axis_angles[j], skeleton.axis_orders[j])
        if j == 0:
            rot = [c for c in skeleton.root_order if c.startswith("r")]
            M = euler([root_values[c] for c in rot], [c[1] for c in rot])
            start = np.array(skeleton.root_position, dtype=float) + np.array(
                [root_values.get(c, 0.0) for c in ("tx", "ty", "tz")])
            R = C @ M @ C.T
        else:
            dofs = skeleton.dofs[j]
            M = euler(bone_values.get(skeleton.names[j], []), [d[1] for d in dofs])
            p = skeleton.parents[j]
            R = Rb[p] @ C @ M @ C.T
            start = ends[p]
        Rb[j] = R
        T = np.eye(4)
        T[:3, :3] = R @ C
        T[:3, 3] = start
        world[j] = T
        ends[j] = start + R @ (np.asarray(skeleton.directions[j]) * skeleton.lengths[j])
    return np.array(world), np.array(ends)


def read_amc_frames(path, skeleton, to_rad=math.pi / 180):
    """Per-line, per-frame AMC reader: list of (frame number, root dict, bones dict)."""
    frames = []
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if not parts or parts[0].startswith(("#", ":")):
                continue
            if len(parts) == 1 and parts[0].isdigit():
                frames.append((int(parts[0]), {}, {}))
                continue
            values = [float(v) for v in parts[1:]]
            if parts[0] == "root":
                for channel, v in zip(skeleton.root_order, values):
                    frames[-1][1][channel] = v * to_rad if channel.startswith("r") else v * skeleton.length_scale
            else:
                frames[-1][2][parts[0]] = [v * to_rad for v in values]
    return frames
