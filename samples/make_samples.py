"""Write the project's own sample motion capture: a CMU-style 31-joint skeleton and two clips.

    python samples/make_samples.py [OUTDIR]      (default: the folder of this script)

* ``sample.asf``: the CMU bone names, hierarchy, dof layout (62 dof) and ``:units length
  0.45``, with bone lengths and directions of the project's own choosing (about 1.7 m tall).
* ``walk.amc``: 3 s of a procedural walk at 120 fps (root moving along +Z, legs and arms
  swinging in opposite phase, knees and elbows flexing).
* ``stress.amc``: 4 s that bend both elbows and knees to 150 deg and twist both forearms
  (the wrist ``ry`` channel, as in CMU) to 170 deg, one after another, arms held out: the
  poses where linear blend skinning collapses.
* ``demo.amc``: the walk followed by the stress clip (7 s), for ``make demo``.

Deterministic: running it twice writes identical bytes (tests check the committed files
against a fresh run).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from skinning.asfamc import format_amc, parse_asf  # noqa: E402
from skinning.types import Motion  # noqa: E402

FPS = 120.0

# name, parent, direction, length (ASF units: inches / 0.45), axis (deg, XYZ), dofs, limits (deg)
_LEFT = [
    ("lhipjoint", "root", (0.62, -0.74, 0.25), 2.45, (0, 0, 0), "", []),
    ("lfemur", "lhipjoint", (0.34202, -0.939693, 0), 7.3, (0, 0, 20), "rx ry rz", [(-160, 20), (-70, 70), (-60, 70)]),
    ("ltibia", "lfemur", (0.34202, -0.939693, 0), 7.5, (0, 0, 20), "rx", [(-10, 170)]),
    ("lfoot", "ltibia", (0.08, -0.21, 0.974), 2.2, (-90, 0, 20), "rx rz", [(-45, 90), (-70, 20)]),
    ("ltoes", "lfoot", (0, 0, 1), 1.1, (-90, 0, 20), "rx", [(-90, 20)]),
    ("lclavicle", "thorax", (0.92, 0.38, -0.05), 3.5, (0, 0, 0), "ry rz", [(-20, 10), (-20, 0)]),
    ("lhumerus", "lclavicle", (1, 0, 0), 5.4, (0, 0, -90), "rx ry rz", [(-60, 90), (-90, 90), (-90, 90)]),
    ("lradius", "lhumerus", (1, 0, 0), 3.6, (0, 0, -90), "rx", [(-10, 170)]),
    ("lwrist", "lradius", (1, 0, 0), 1.8, (0, 0, -90), "ry", [(-180, 180)]),
    ("lhand", "lwrist", (1, 0, 0), 0.7, (0, 0, -90), "rx rz", [(-90, 90), (-20, 20)]),
    ("lfingers", "lhand", (1, 0, 0), 0.56, (0, 0, -90), "rx", [(0, 180)]),
    ("lthumb", "lhand", (0.7071, 0, 0.7071), 0.8, (0, 0, -90), "rx rz", [(-45, 45), (-45, 45)]),
]
_SPINE = [
    ("lowerback", "root", (0, 0.999, -0.045), 2.1, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
    ("upperback", "lowerback", (0, 0.9998, 0.02), 2.1, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
    ("thorax", "upperback", (0, 1, 0), 2.1, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
    ("lowerneck", "thorax", (0, 0.995, -0.1), 1.7, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
    ("upperneck", "lowerneck", (0, 0.999, 0.05), 1.7, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
    ("head", "upperneck", (0, 0.9998, 0.02), 1.8, (0, 0, 0), "rx ry rz", [(-20, 45), (-30, 30), (-30, 30)]),
]


def _mirror(bone):
    name, parent, (x, y, z), length, (ax, ay, az), dofs, limits = bone
    swap = {"l": "r"}
    mirrored_parent = swap.get(parent[0], parent[0]) + parent[1:] if parent[0] == "l" else parent
    return ("r" + name[1:], mirrored_parent, (-x, y, z), length, (ax, -ay, -az), dofs, limits)


BONES = _LEFT[:5] + [_mirror(b) for b in _LEFT[:5]] + _SPINE + _LEFT[5:] + [_mirror(b) for b in _LEFT[5:]]


def asf_text() -> str:
    lines = [
        "# mocapskin sample skeleton (CMU layout, the project's own measurements)",
        ":version 1.10", ":name mocapskin-sample",
        ":units", "  mass 1.0", "  length 0.45", "  angle deg",
        ":documentation", "  Written by samples/make_samples.py.",
        ":root", "   order TX TY TZ RX RY RZ", "   axis XYZ", "   position 0 0 0", "   orientation 0 0 0",
        ":bonedata",
    ]
    for i, (name, _parent, direction, length, axis, dofs, limits) in enumerate(BONES, start=1):
        norm = math.sqrt(sum(c * c for c in direction))
        lines += ["  begin", f"     id {i}", f"     name {name}",
                  "     direction " + " ".join(f"{c / norm:.6f}" for c in direction),
                  f"     length {length:g}", "     axis " + " ".join(f"{a:g}" for a in axis) + " XYZ"]
        if dofs:
            lines.append(f"    dof {dofs}")
            for k, (lo, hi) in enumerate(limits):
                lines.append(("    limits " if k == 0 else "           ") + f"({lo:.1f} {hi:.1f})")
        lines.append("  end")
    lines += [":hierarchy", "  begin"]
    parents = ["root"] + [b[0] for b in BONES]
    for parent in parents:
        children = [b[0] for b in BONES if b[1] == parent]
        if children:
            lines.append(f"    {parent} " + " ".join(children))
    lines += ["  end", ""]
    return "\n".join(lines)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _set(angles, skeleton, name, dof, values_deg):
    j = skeleton.index(name)
    angles[:, j, skeleton.dofs[j].index(dof)] = np.radians(values_deg)


def walk(skeleton, seconds=3.0) -> Motion:
    """A procedural walk: 1 stride per second, 1.2 m/s along +Z."""
    t = np.arange(int(seconds * FPS)) / FPS
    phase = 2 * np.pi * t  # one stride (two steps) per second
    angles = np.zeros((t.size, skeleton.n_joints, 3))
    translation = np.zeros((t.size, 3))
    translation[:, 1] = 0.93 + 0.02 * np.cos(2 * phase)       # metres; bob twice per stride
    translation[:, 2] = 1.2 * t
    for side, sign in (("l", 1.0), ("r", -1.0)):
        p = phase + (0.0 if side == "l" else np.pi)
        _set(angles, skeleton, side + "femur", "rx", -25 * np.sin(p) - 5)
        _set(angles, skeleton, side + "femur", "rz", sign * -18)  # bring the CMU-spread legs together
        _set(angles, skeleton, side + "tibia", "rx", 30 + 30 * np.sin(p - 1.2))
        _set(angles, skeleton, side + "foot", "rx", 10 * np.sin(p + 0.5))
        _set(angles, skeleton, side + "humerus", "rz", np.full_like(p, sign * -65))  # arms down
        _set(angles, skeleton, side + "humerus", "rx", 20 * np.sin(p + np.pi))  # swing opposite to the leg
        _set(angles, skeleton, side + "radius", "rx", 25 + 15 * np.sin(p + np.pi))
    _set(angles, skeleton, "lowerback", "ry", 4 * np.sin(phase))
    _set(angles, skeleton, "thorax", "ry", -6 * np.sin(phase))
    return Motion(frame_numbers=np.arange(1, t.size + 1), root_translation=translation, angles=angles, fps=FPS)


def stress(skeleton, seconds=4.0) -> Motion:
    """Elbows and knees to 150 deg, then forearm twists to 170 deg, arms held out sideways."""
    t = np.arange(int(seconds * FPS)) / FPS
    bend = _smoothstep(t / 1.0) - _smoothstep((t - 1.5) / 0.5)        # up in 1 s, hold, back down
    twist = _smoothstep((t - 2.0) / 1.0) - _smoothstep((t - 3.5) / 0.5)
    angles = np.zeros((t.size, skeleton.n_joints, 3))
    translation = np.zeros((t.size, 3))
    translation[:, 1] = 0.95
    for side, sign in (("l", 1.0), ("r", -1.0)):
        _set(angles, skeleton, side + "radius", "rx", 150 * bend)
        _set(angles, skeleton, side + "tibia", "rx", 150 * bend)
        _set(angles, skeleton, side + "femur", "rx", -60 * bend)
        _set(angles, skeleton, side + "wrist", "ry", sign * 170 * twist)
    return Motion(frame_numbers=np.arange(1, t.size + 1), root_translation=translation, angles=angles, fps=FPS)


def _concatenate(first: Motion, second: Motion) -> Motion:
    """``first`` then ``second`` (numbered on), the stress clip starting where the walk ended."""
    shift = first.root_translation[-1] * [1.0, 0.0, 1.0]
    return Motion(frame_numbers=np.arange(1, first.n_frames + second.n_frames + 1),
                  root_translation=np.concatenate([first.root_translation, second.root_translation + shift]),
                  angles=np.concatenate([first.angles, second.angles]), fps=first.fps)


def write_samples(outdir: str) -> list:
    """Write sample.asf, walk.amc, stress.amc, demo.amc into ``outdir``; return the paths."""
    os.makedirs(outdir, exist_ok=True)
    text = asf_text()
    skeleton = parse_asf(text, source="sample.asf")
    files = {"sample.asf": text}
    clips = {"walk.amc": walk(skeleton), "stress.amc": stress(skeleton)}   # root translation in metres
    clips["demo.amc"] = _concatenate(clips["walk.amc"], clips["stress.amc"])
    for name, motion in clips.items():
        files[name] = format_amc(skeleton, motion, digits=6)  # 6 significant digits, as capture software
    paths = []
    for name, body in files.items():
        path = os.path.join(outdir, name)
        with open(path, "w", newline="\n") as handle:
            handle.write(body)
        paths.append(path)
    return paths


if __name__ == "__main__":
    target = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    for written in write_samples(target):
        print(written)
