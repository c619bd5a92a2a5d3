"""``export bvh FILE``: the parsed motion as BVH (the ASF/AMC -> BVH converter), streamed.

The skeleton's rest pose is the file's (every rotation channel zero), joints named as in the
source, the root with six channels and every other joint three (``Zrotation Yrotation
Xrotation``, which compose ``Rz Ry Rx`` as Blender's importer and the CMU BVH releases read
them), lengths in metres unless ``--units`` says otherwise, six decimals. It needs no ``skin``:
it writes the skeleton's motion as parsed (and ``--frames``-selected), whatever a binding fitted.
The text is written through a temporary file and renamed when complete.
"""

from __future__ import annotations

import os

import numpy as np

from skinning.bvh import UNITS, format_frames, format_header, moved_joints
from skinning.errors import MocapskinError
from skinning.exchange.atomic import create_temporary, discard, removed_on_error, replace, sweep_stale, write_all
from skinning.exchange.formats import Format, register
from skinning.exchange.sequence import FileSink, ensure_directory
from skinning.kinematics import forward_kinematics
from skinning.sinks import Summary, uneven_steps


def unit_metres(units: str | None) -> float:
    """Metres per written unit for ``--units`` (None: metres)."""
    if units is None:
        return 1.0
    if units in UNITS:
        return UNITS[units]
    try:
        value = float(units)
    except ValueError:
        value = float("nan")
    if not (value > 0 and np.isfinite(value)):
        raise MocapskinError(f"export bvh --units must be one of {', '.join(UNITS)} or metres per unit, "
                             f"not {units!r}")
    return value


class BvhSink(FileSink):
    """Writes the motion's frames as BVH text, one chunk of frames at a time."""

    needs_skin = False
    kind, expected = "bvh", "a .bvh file name"

    def __init__(self, fmt: str, options):
        super().__init__(fmt, options)
        self.fd = self.tmp = None
        self.warnings = ()

    def check(self) -> None:
        super().check()
        self.unit = unit_metres(getattr(self.options, "units", None))

    def open(self, context) -> None:
        path, job = self.path, context.job
        numbers = np.asarray(job.frame_numbers)
        self.frames, self.written = len(numbers), 0
        if self.skipped:
            self.wanted = np.zeros(len(numbers), dtype=bool)
            return
        self.skeleton = context.parsed if context.parsed is not None else context.skeleton    # (not the fitted rig)
        self.motion = context.motion
        self.moved = moved_joints(self.skeleton, self.motion)
        step = int(numbers[1] - numbers[0]) if len(numbers) > 1 else 1
        self.warnings = uneven_steps(numbers, self.label, "BVH")
        per_frame = self.motion.frame_time if self.motion.frame_time else 1.0 / job.fps
        ensure_directory(os.path.dirname(os.path.abspath(path)))
        sweep_stale([path])                 # a dead writer's temporaries (live ones are kept)
        self.fd, self.tmp = create_temporary(path)
        self._write(format_header(self.skeleton, len(numbers), per_frame * step, self.unit,
                                  self.moved).encode())

    def _write(self, data: bytes) -> None:
        with removed_on_error(self.tmp, self.path):
            write_all(self.fd, data)
        self.written += len(data)

    def write(self, chunk) -> None:
        if self.fd is None:
            return
        m = self.motion
        rows = np.searchsorted(m.frame_numbers, chunk.frame_numbers)
        moved = None if m.translations is None else m.translations[rows]
        world, _ = forward_kinematics(self.skeleton, m.root_translation[rows], m.angles[rows], moved)
        self._write(format_frames(self.skeleton, world, self.unit, self.moved))

    def close(self) -> Summary:
        if self.fd is None:
            return Summary(label=self.label, frames=self.frames, skipped=1)
        with removed_on_error(self.tmp, self.path):
            fd, self.fd = self.fd, None              # (closed even when close fails: never closed twice)
            os.close(fd)
            replace(self.tmp, self.path)
        return Summary(label=self.label, frames=self.frames, files=1, bytes=self.written, warnings=self.warnings)

    def abort(self) -> None:
        if self.fd is not None:
            discard(self.fd, self.tmp)
            self.fd = None


register(Format("bvh", "FILE", "the parsed motion as BVH (skeleton and joint rotations; no skin needed), in "
                               "metres or --units", "Blender, MotionBuilder, Maya, any BVH reader", BvhSink))
