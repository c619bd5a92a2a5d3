"""One clip in: an ASF skeleton with its AMC motion, or a BVH file -> (Skeleton, Motion).

The parse stage, ``info`` and ``batch`` all read clips through :func:`read_clip`, so options
mean the same everywhere: ``units``, ``fps``, ``frames`` (an AMC/BVH frame-number slice),
``rest`` (joints held at their rest rotation, by name, role or group such as ``hands``) and
``joint_map`` (a ``--joint-map`` file naming joint roles).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from skinning import asfamc, bvh
from skinning.errors import MocapskinError
from skinning.roles import expand, read_joint_map
from skinning.types import Motion, Skeleton


@dataclass(frozen=True)
class ClipOptions:
    """How to read a clip.

    units : str or None
        ASF/AMC: ``"m"`` (default) or ``"asf"`` (keep ASF units). BVH: the file's unit (a key of
        :data:`skinning.bvh.UNITS` or metres per unit as text); None guesses it.
    fps : float or None
        Frame rate; None: 120 for AMC (CMU), the file's ``Frame Time`` for BVH.
    frames : (start, stop, step) or None
    rest : tuple of str
        Joints (names, roles, groups) held at their rest rotation in every frame.
    joint_map : str or None
        Path of a JSON/TOML joint name -> role file.
    """

    units: str | None = None
    fps: float | None = None
    frames: tuple | None = None
    rest: tuple = ()
    joint_map: str | None = None


def read_clip(path: str, motion_path: str | None = None, options: ClipOptions = ClipOptions()) -> tuple:
    """(Skeleton, Motion) of a BVH file (``motion_path`` None) or an ASF + AMC pair."""
    if motion_path is None:
        if not bvh.is_bvh(path):
            raise MocapskinError(f"{path}: one file given: expected a BVH file (or an ASF file and its AMC motion)")
        skeleton, motion = bvh.load_bvh(path, units=options.units)
        if options.fps is not None:
            motion = replace(motion, fps=float(options.fps))
    else:
        units = options.units or "m"
        if units not in ("m", "asf"):
            raise MocapskinError(f"--units {units}: an ASF skeleton converts to metres (m) or keeps its own "
                                 "units (asf); the other units are for BVH files")
        skeleton = asfamc.load_asf(path, length_unit=units)
        motion = asfamc.load_amc(motion_path, skeleton, fps=120.0 if options.fps is None else options.fps)
    if options.joint_map:
        skeleton = replace(skeleton, joint_map=tuple(read_joint_map(options.joint_map, skeleton.names).items()))
    if options.frames is not None:
        motion = motion.frames_between(*options.frames, source=motion_path or path)
    if options.rest:
        motion = hold_at_rest(motion, expand(options.rest, skeleton.names, skeleton.roles))
    return skeleton, motion


def hold_at_rest(motion: Motion, joints) -> Motion:
    """``motion`` with the rotation channels of ``joints`` (indices) zero in every frame."""
    angles = np.array(motion.angles, copy=True)
    angles[:, list(joints)] = 0.0
    return replace(motion, angles=angles)


def skeleton_only(path: str, options: ClipOptions = ClipOptions()) -> Skeleton:
    """The skeleton of an ASF or BVH file (``info`` with one file)."""
    if bvh.is_bvh(path):
        return read_clip(path, None, options)[0]
    skeleton = asfamc.load_asf(path, length_unit=options.units or "m")
    if options.joint_map:
        skeleton = replace(skeleton, joint_map=tuple(read_joint_map(options.joint_map, skeleton.names).items()))
    return skeleton
