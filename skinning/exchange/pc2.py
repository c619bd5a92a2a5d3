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

from skinning.exchange.atomic import atomic_open

MAGIC = b"POINTCACHE2\0"
HEADER = struct.Struct("<12siiffi")


def read_pc2(path: str | os.PathLike) -> tuple:
    """(start_frame, sample_rate, points (S, P, 3) float32) of a PC2 file."""
    with open(path, "rb") as handle:
        magic, version, points, start, rate, samples = HEADER.unpack(handle.read(HEADER.size))
        if magic != MAGIC or version != 1:
            raise ValueError(f"{path}: not a PC2 file (version 1)")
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
            raise ValueError(f"expected frames of ({self.n_points}, 3) points, got {block.shape[1:]}")
        self._handle.write(block.tobytes())
        self.samples += block.shape[0]
        return block.nbytes

    def __exit__(self, kind, value, traceback):
        if kind is None:
            self._handle.seek(0)
            self._handle.write(HEADER.pack(MAGIC, 1, self.n_points, self.start_frame, self.sample_rate,
                                           self.samples))
        return self._context.__exit__(kind, value, traceback)
