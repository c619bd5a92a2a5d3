"""One clip of motion from its files: the one loader of the parse stage and of ``batch``.

A clip is a motion file and, for formats that keep the skeleton apart (Acclaim AMC), its
skeleton file. :func:`load_clip` dispatches on the motion file's extension, so every caller (the
``parse`` stage, a batch worker) reads clips the same way, with the same options.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from skinning.errors import MocapskinError

#: Motion file extensions :func:`load_clip` knows (a batch's discovery looks for these).
MOTION_EXTENSIONS = (".amc", ".bvh")


@dataclass(frozen=True)
class ClipOptions:
    """How every clip is read.

    Attributes
    ----------
    frames : (start, stop, step) or None
        Frame numbers to keep, Python-slice style (:meth:`Motion.frames_between`); None: all.
    fps : float
        Frames per second (AMC files do not store it).
    units : str
        ``"m"`` (metres) or ``"asf"`` (the skeleton's own units).
    """

    frames: tuple | None = None
    fps: float = 120.0
    units: str = "m"


def load_clip(motion_path: str | os.PathLike, skeleton_path: str | os.PathLike | None = None,
              options: ClipOptions = ClipOptions()) -> tuple:
    """(Skeleton, Motion) of one clip, its frames selected by ``options.frames``.

    ``motion_path``: a ``.bvh`` file, or else an AMC motion read with the ASF ``skeleton_path``.
    Raises MocapskinError (ParseError with file and line for a damaged file).
    """
    from skinning import asfamc

    motion_path = os.fspath(motion_path)
    extension = os.path.splitext(motion_path)[1].lower()
    if extension == ".bvh":
        raise MocapskinError(f"{motion_path}: BVH is not supported yet (only ASF/AMC clips)")
    if skeleton_path is None:       # any other name is read as AMC, as 'parse ASF AMC' always did
        raise MocapskinError(f"{motion_path}: an AMC motion needs its ASF skeleton")
    skeleton = asfamc.load_asf(skeleton_path, length_unit=options.units)
    motion = asfamc.load_amc(motion_path, skeleton, fps=options.fps)
    if options.frames is not None:
        motion = motion.frames_between(*options.frames, source=motion_path)
    return skeleton, motion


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
