"""PC2 point caches, the format Blender's Mesh Cache modifier reads: one file per method.

Layout (little-endian): ``char[12] "POINTCACHE2\\0"``, ``int32 version = 1``, ``int32 points``,
``float32 start_frame``, ``float32 sample_rate`` (frames between samples), ``int32 samples``,
then ``samples x points x 3`` float32. Written streaming: the header's sample count is filled
in when the last frame is in, and the file appears under its name only then.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import atomic_open, sweep_stale
from skinning.exchange.formats import Format, register
from skinning.exchange.sequence import check_existing, ensure_directory
from skinning.sinks import Sink, Summary, uneven_steps

MAGIC = b"POINTCACHE2\0"
HEADER = struct.Struct("<12siiffi")


def read_pc2(path: str | os.PathLike) -> tuple:
    """(start_frame, sample_rate, points (S, P, 3) float32) of a PC2 file."""
    with open(path, "rb") as handle:
        magic, version, points, start, rate, samples = HEADER.unpack(handle.read(HEADER.size))
        if magic != MAGIC or version != 1:
            raise MocapskinError(f"{path}: not a PC2 file (version 1)")
        data = np.frombuffer(handle.read(), dtype="<f4")
    return start, rate, data.reshape(samples, points, 3)


class Pc2Writer:
    """Context manager appending frames to a PC2 file; atomic on success."""

    def __init__(self, path: str | os.PathLike, n_points: int, start_frame: float, sample_rate: float):
        self.path, self.n_points = os.fspath(path), int(n_points)
        self.start_frame, self.sample_rate = float(start_frame), float(sample_rate)
        self.samples = 0

    def __enter__(self):
        self._context = atomic_open(self.path, "wb")
        self._handle = self._context.__enter__()
        try:
            self._handle.write(HEADER.pack(MAGIC, 1, self.n_points, self.start_frame, self.sample_rate, 0))
        except BaseException as error:           # the temporary goes, the error becomes one line
            if not self._context.__exit__(type(error), error, error.__traceback__):
                raise
        return self

    def write(self, points: np.ndarray) -> int:
        """Append (F, P, 3) frames; return the bytes written."""
        block = np.ascontiguousarray(points, dtype="<f4")
        if block.shape[1:] != (self.n_points, 3):
            raise MocapskinError(f"{self.path}: expected frames of ({self.n_points}, 3) points, got {block.shape[1:]}")
        try:
            self._handle.write(memoryview(block).cast("B"))
        except OSError as error:
            raise MocapskinError(f"{self.path}: cannot write: {error.strerror or error}") from None
        self.samples += block.shape[0]
        return block.nbytes

    def __exit__(self, kind, value, traceback):
        if kind is None:
            self._handle.seek(0)
            self._handle.write(HEADER.pack(MAGIC, 1, self.n_points, self.start_frame, self.sample_rate,
                                           self.samples))
        return self._context.__exit__(kind, value, traceback)


def method_path(path: str, method: str, methods: tuple, stem: str = "motion", ext: str = ".pc2") -> str:
    """The single-file output of one method: ``{method}`` in the path is replaced; a directory
    (an existing one, or a path ending in a separator) gets ``{stem}_{method}.pc2`` inside; a
    path without an extension gets ``ext``; with several methods and no ``{method}``,
    ``_method`` goes before the extension."""
    if not path:
        raise MocapskinError("export needs a file name, got an empty path")
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        return os.path.join(path, f"{stem}_{method}{ext}")
    root, given = os.path.splitext(path)
    if not given:
        root, given = path, ext
    if "{method}" in root:
        return root.replace("{method}", method) + given
    if len(methods) == 1:
        return root + given
    return f"{root}_{method}{given}"


class Pc2Sink(Sink):
    """``export pc2 FILE``: one point cache per method (:func:`method_path`), streamed."""

    concurrent = True

    def __init__(self, fmt: str, options):
        super().__init__()
        self.options = options
        self.label = f"export {fmt} {options.path}"
        self.writers = {}
        self.warnings = ()

    def check(self) -> None:
        if not self.options.path:
            raise MocapskinError("export pc2 needs a file name, got an empty path")

    def plan(self, job) -> list:
        o = self.options
        self.paths = {m: method_path(o.path, m, job.methods, job.stem) for m in job.methods}
        for path in self.paths.values():
            if os.path.isdir(path):
                raise MocapskinError(f"{path}: is a directory, expected a point cache file")
        self.skip = check_existing(list(self.paths.values()), o.resume, o.force)
        return list(self.paths.values())

    def open(self, context) -> None:
        numbers = context.job.frame_numbers
        todo = {m: p for m, p in self.paths.items() if p not in self.skip}
        for path in todo.values():
            ensure_directory(os.path.dirname(os.path.abspath(path)))
        sweep_stale(todo.values())          # dead writers' temporaries (live ones are kept)
        rate = float(numbers[1] - numbers[0]) if len(numbers) > 1 else 1.0
        self.warnings = uneven_steps(numbers, self.label, "PC2") if todo else ()
        n = context.binding.mesh.n_vertices
        self.frames = len(numbers)
        for method, path in todo.items():
            self.writers[method] = Pc2Writer(path, n, float(numbers[0]), rate).__enter__()
        if not todo:
            self.wanted = np.zeros(len(numbers), dtype=bool)

    def write(self, chunk) -> None:
        for method, writer in self.writers.items():
            writer.write(chunk.points[method])

    def close(self) -> Summary:
        written = 0
        for method, writer in list(self.writers.items()):
            writer.__exit__(None, None, None)
            del self.writers[method]              # closed: abort() leaves its file alone
            written += os.path.getsize(writer.path)
        return Summary(label=self.label, frames=self.frames, files=len(self.paths) - len(self.skip), bytes=written,
                       skipped=len(self.skip), warnings=self.warnings)

    def abort(self) -> None:
        error = MocapskinError("aborted")
        for writer in self.writers.values():
            try:
                writer.__exit__(MocapskinError, error, None)
            except Exception:  # noqa: S110  aborting: the temporary is removed either way
                pass
        self.writers = {}


register(Format("pc2", "FILE", "a point cache per method (FILE_lbs.pc2, FILE_dqbs.pc2, or {method} in FILE)",
                "Blender (Mesh Cache modifier), 3ds Max (Point Cache modifier)", Pc2Sink))

