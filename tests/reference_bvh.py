"""A plain BVH reader and forward kinematics, written separately from skinning.bvh: line by line,
one frame at a time, 4x4 matrices per joint. The independent check of the vectorised reader (and
the baseline of bench/bench_bvh.py).

Conventions (the BVH format as Blender's importer reads it): a joint's local transform is
``T(offset, position channels replacing it per axis) @ R(c1) @ R(c2) @ R(c3)`` for rotation
channels listed c1 c2 c3; world = parent world @ local.
"""

from __future__ import annotations

import math

import numpy as np


def _rot(axis: str, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    if axis == "x":
        m = [[1, 0, 0], [0, c, -s], [0, s, c]]
    elif axis == "y":
        m = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    else:
        m = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    out = np.eye(4)
    out[:3, :3] = m
    return out


def read(path):
    """(joints, frame_time, frames): joints as dicts name/parent/offset/channels/ends in file
    order; frames as a list of lists of floats, one per motion line."""
    with open(path, encoding="utf-8", newline=None) as handle:
        lines = handle.read().split("\n")
    joints, stack, pending_end = [], [], False
    i = 0
    while i < len(lines):
        words = lines[i].split()
        i += 1
        if not words:
            continue
        key = words[0].upper()
        if key in ("ROOT", "JOINT"):
            parent = stack[-1] if stack and stack[-1] is not None else None
            joints.append({"name": " ".join(words[1:]), "parent": parent, "offset": None, "channels": [],
                           "ends": []})
        elif key == "END":
            pending_end = True
        elif key == "{":
            if pending_end:
                stack.append(None)
            else:
                stack.append(len(joints) - 1)
        elif key == "}":
            stack.pop()
            pending_end = False
        elif key == "OFFSET":
            offset = [float(v) for v in words[1:4]]
            if pending_end:
                joints[[j for j in stack if j is not None][-1]]["ends"].append(offset)
            else:
                joints[-1]["offset"] = offset
        elif key == "CHANNELS":
            joints[-1]["channels"] = words[2:2 + int(words[1])]
        elif key == "MOTION":
            break
    frames_line = lines[i].split()
    n = int(frames_line[-1])
    frame_time = float(lines[i + 1].split()[-1])
    frames = []
    for line in lines[i + 2:]:
        if line.strip():
            frames.append([float(v) for v in line.split()])
    assert len(frames) == n
    return joints, frame_time, frames


def positions(joints, frame) -> tuple:
    """(joint positions (J, 3), end-site positions (E, 3)) of one frame, in file units."""
    world = []
    values = iter(frame)
    ends = []
    for joint in joints:
        offset = list(joint["offset"])
        rotation = np.eye(4)
        for channel in joint["channels"]:
            value = next(values)
            axis, kind = channel[0].lower(), channel[1:].lower()
            if kind == "position":
                offset["xyz".index(axis)] = value
            else:
                rotation = rotation @ _rot(axis, value)
        local = np.eye(4)
        local[:3, 3] = offset
        local = local @ rotation
        parent = joint["parent"]
        w = local if parent is None else world[parent] @ local
        world.append(w)
        for end in joint["ends"]:
            ends.append((w @ np.array([*end, 1.0]))[:3])
    return np.array([w[:3, 3] for w in world]), np.array(ends).reshape(-1, 3)
