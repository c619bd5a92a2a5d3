"""One clip in: an AMC motion with its ASF skeleton, or a BVH file -> (Skeleton, Motion).

The parse stage, ``info`` and ``batch`` (every worker) all read clips through
:func:`load_clip`, so options mean the same everywhere: ``units``, ``fps``, ``frames`` (an
AMC/BVH frame-number slice), ``rest`` (joints held at their rest rotation, by name, role or group
such as ``hands``) and ``joint_map`` (a ``--joint-map`` file naming joint roles).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from skinning import asfamc, bvh
from skinning.errors import MocapskinError
from skinning.roles import expand, read_joint_map
from skinning.types import Motion, Skeleton

#: Motion file extensions :func:`load_clip` knows (a batch's discovery looks for these).
MOTION_EXTENSIONS = (".amc", ".bvh")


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


def load_clip(motion_path: str | os.PathLike, skeleton_path: str | os.PathLike | None = None,
              options: ClipOptions = ClipOptions(), frames_required: bool = True) -> tuple:
    """(Skeleton, Motion) of one clip: a BVH file (``skeleton_path`` None), or an AMC motion read
    with the ASF ``skeleton_path``; frames selected, joints held and roles mapped as ``options`` say.
    ``frames_required`` False lets a BVH of ``Frames: 0`` through (a Motion of no frames: ``info``).

    Raises MocapskinError (ParseError with file and line for a damaged file).
    """
    motion_path = os.fspath(motion_path)
    if skeleton_path is None:
        if not bvh.is_bvh(motion_path):
            raise MocapskinError(f"{motion_path}: an AMC motion needs its ASF skeleton (or give a BVH file)")
        skeleton, motion = bvh.load_bvh(motion_path, units=options.units, frames_required=frames_required,
                                        fps=options.fps)
        if options.fps is not None:          # (as given, not snapped to a common rate; export bvh writes it)
            motion = replace(motion, fps=float(options.fps), frame_time=1.0 / float(options.fps))
    else:
        skeleton = asfamc.load_asf(skeleton_path, length_unit=asf_units(options))
        motion = asfamc.load_amc(motion_path, skeleton, fps=120.0 if options.fps is None else options.fps)
    if options.joint_map:
        skeleton = replace(skeleton, joint_map=tuple(read_joint_map(options.joint_map, skeleton.names).items()))
    if options.frames is not None and motion.n_frames:
        motion = motion.frames_between(*options.frames, source=motion_path)
    if options.rest:
        motion = hold_at_rest(motion, expand(options.rest, skeleton.names, skeleton.roles))
    return skeleton, motion


#: The ``--units`` an ASF skeleton takes: metres, or the file's own units.
ASF_UNITS = ("m", "asf")


def asf_units(options: ClipOptions) -> str:
    """The ASF ``length_unit`` of ``options`` (default ``"m"``); raises MocapskinError for a unit
    only a BVH file takes (an ASF states its own)."""
    units = options.units or "m"
    if units not in ASF_UNITS:
        raise MocapskinError(f"--units {units}: an ASF skeleton converts to metres (m) or keeps its own "
                             "units (asf); the other units are for BVH files")
    return units


def hold_at_rest(motion: Motion, joints) -> Motion:
    """``motion`` with the rotation channels of ``joints`` (indices) zero in every frame."""
    angles = np.array(motion.angles, copy=True)
    angles[:, list(joints)] = 0.0
    return replace(motion, angles=angles)


def skeleton_only(path: str, options: ClipOptions = ClipOptions()) -> Skeleton:
    """The skeleton of an ASF or BVH file (``info`` with one file)."""
    if bvh.is_bvh(path):
        return load_clip(path, None, options, frames_required=False)[0]
    skeleton = asfamc.load_asf(path, length_unit=asf_units(options))
    if options.joint_map:
        skeleton = replace(skeleton, joint_map=tuple(read_joint_map(options.joint_map, skeleton.names).items()))
    return skeleton


def clip_stem(motion_path: str | os.PathLike) -> str:
    """``{stem}`` of a clip: the motion file's name without its extension."""
    return os.path.splitext(os.path.basename(os.fspath(motion_path)))[0]


def clip_subject(motion_path: str | os.PathLike, skeleton_path: str | os.PathLike | None = None) -> str:
    """``{subject}`` of a clip: its skeleton file's name without extension (CMU ``07.asf``: ``07``);
    for a file that carries its own skeleton (BVH), the part of the stem before the trial number
    in CMU naming (``131_01.bvh``: ``131``), else the whole stem."""
    if skeleton_path is not None:
        return clip_stem(skeleton_path)
    stem = clip_stem(motion_path)
    head, _, tail = stem.rpartition("_")
    return head if head and tail.isdigit() else stem


def floor_warnings(skeleton, motion, source: str) -> tuple:
    """One line when the capture's feet stand off its floor (height 0) by more than
    :data:`skinning.extremes.FLOOR_WARN`: bind puts that floor on the mesh's, so the skinned frames
    stand as far off it; else ()."""
    from skinning.align import axis_name, stance
    from skinning.extremes import FLOOR_WARN, floor_height

    if not motion.n_frames:
        return ()
    up = stance(skeleton).turn[1]
    height = floor_height(skeleton, motion, up)
    if abs(height) <= FLOOR_WARN:
        return ()
    where = "above" if height > 0 else "below"
    return (f"{source}: its feet are {abs(height):.2f} m {where} its floor (height 0 along {axis_name(up)}) in most "
            f"frames, and the skinned frames stand as far {where} the mesh's floor (the root's height taken out "
            "of the motion? a capture on a stage?)",)

