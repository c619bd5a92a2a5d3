"""The npz archive: every array of a run in one uncompressed zip of ``.npy`` members, no pickle.

Keys (F frames, J joints; see the README for the full table):

=================  =====================  =============================================
key                shape, dtype           meaning
=================  =====================  =============================================
joint_names        (J,) str               root first, then topological order
parents            (J,) int64             parent index, -1 for the root
bone_lengths       (J,) float64           bone lengths the frames use (``length_unit``)
joint_world        (F, J, 4, 4) float64   world-from-bone ``[R_j C_j | start_j]``
bind_world         (J, 4, 4) float64      the same in the bind (rest) pose
frame_numbers      (F,) int64             frame numbers
fps                () float64             frames per second
length_unit        () str                 ``"m"``, ``"asf"`` or, with a mesh, ``"mesh"``
metres_per_unit    () float64             metres per ``length_unit``
=================  =====================  =============================================

With a bound mesh (see the README): ``rest_vertices`` (V, 3), ``faces`` (T, 3) triangulated,
``influence_joints`` (V, K) int64, ``influence_weights`` (V, K) float64, ``cor_centres`` (V, 3)
float64 when ``cor`` is skinned (its centres of rotation, NaN rows: none, as in a weight file),
and per skinning method ``vertices_<method>`` (F, V, 3) float32 (``normals_<method>`` with
normals); then every
length of the archive (``joint_world``, ``bind_world``, ``bone_lengths``, vertices) is in the
mesh's own units (``length_unit`` ``"mesh"``, ``metres_per_unit`` = the skeleton's metres per
unit over the alignment's scale), and ``bone_lengths`` are those of the binding's skeleton
(arms fitted to the mesh with ``bind --limbs fit``).

Streaming: every member's size is known when the archive opens (F is the job's frame count), so
:class:`NpzArchive` lays the zip out once and writes each chunk at its place (``pwrite``), at
disk speed, with memory flat in the clip length. Zip64 headers throughout, fixed timestamps
(the same input gives the same bytes); read with ``np.load(PATH, allow_pickle=False)``.
"""

from __future__ import annotations

import io
import os
import struct

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import create_temporary, discard, replace, sweep_stale, write_at
from skinning.exchange.formats import Format, register
from skinning.exchange.sequence import FileSink, ensure_directory
from skinning.geometry import triangulate
from skinning.sinks import Summary

try:        # ISA-L's CRC-32 (zip's polynomial, the same values) runs at 3x zlib's speed
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover  (a platform without isal's wheel)
    from zlib import crc32

_LOCAL = struct.Struct("<IHHHHHIIIHH")            # local file header, 30 bytes
_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")     # central directory entry, 46 bytes
_ZIP64_EXTRA_LOCAL = struct.Struct("<HHQQ")
_ZIP64_EXTRA_CENTRAL = struct.Struct("<HHQQQ")
_ZIP64_END = struct.Struct("<IQHHIIQQQQ")
_ZIP64_LOCATOR = struct.Struct("<IIQI")
_END = struct.Struct("<IHHHHIIH")
_DATE = (1 << 5) | 1                              # 1980-01-01, as zipfile's default ZipInfo
_VERSION = 45                                     # zip64


def skeleton_arrays(names, parents, bind_world, frame_numbers, fps, length_unit, lengths,
                    metres_per_unit) -> dict:
    """The skeleton's npz arrays but ``joint_world``, with the documented dtypes."""
    return {
        "joint_names": np.asarray(names, dtype=str),
        "parents": np.asarray(parents, dtype=np.int64),
        "bone_lengths": np.asarray(lengths, dtype=np.float64),
        "bind_world": np.asarray(bind_world, dtype=np.float64),
        "frame_numbers": np.asarray(frame_numbers, dtype=np.int64),
        "fps": np.float64(fps),
        "length_unit": np.asarray(length_unit, dtype=str),
        "metres_per_unit": np.float64(metres_per_unit),
    }


def _npy_header(dtype, shape) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                  "fortran_order": False, "shape": tuple(shape)})
    return buffer.getvalue()


def _npy_bytes(value) -> bytes:
    value = np.asanyarray(value)
    if value.dtype == object:
        raise MocapskinError("an npz array of dtype object would need pickle")
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, value, allow_pickle=False)
    return buffer.getvalue()


class NpzArchive:
    """An npz file written in place: whole arrays at once, streamed arrays chunk by chunk.

    Parameters
    ----------
    path : str
        The final name; the archive is built in an exclusive temporary beside it and renamed
        by :meth:`close` (:meth:`abort` removes it).
    arrays : dict name -> array
        Written whole, first.
    streamed : dict name -> (dtype, shape)
        Arrays that arrive in pieces along their first axis (:meth:`append`), in order.
    """

    def __init__(self, path: str, arrays: dict, streamed: dict):
        self.path = os.fspath(path)
        self.fd, self.tmp = create_temporary(self.path)
        self.members = []             # [name, header offset, data offset, size, crc]
        self.fill = {}                # streamed name -> [member index, dtype, row bytes, rows left]
        try:
            offset = 0
            for name, value in arrays.items():
                data = _npy_bytes(value)
                index = self._layout(name + ".npy", offset, len(data))
                self._pwrite(data, self.members[index][2])
                self.members[index][4] = crc32(data)
                offset = self.members[index][2] + len(data)
            for name, (dtype, shape) in streamed.items():
                header = _npy_header(dtype, shape)
                rows = int(shape[0])
                row_bytes = int(np.dtype(dtype).itemsize * np.prod(shape[1:], dtype=np.int64))
                index = self._layout(name + ".npy", offset, len(header) + rows * row_bytes)
                start = self.members[index][2]
                self._pwrite(header, start)
                self.members[index][4] = crc32(header)
                self.fill[name] = [index, np.dtype(dtype), tuple(shape[1:]), start + len(header), rows]
                offset = start + self.members[index][3]
            self.end = offset
        except BaseException:
            self.abort()
            raise

    def _layout(self, name: str, offset: int, size: int) -> int:
        encoded = name.encode()
        data = offset + _LOCAL.size + len(encoded) + _ZIP64_EXTRA_LOCAL.size
        self.members.append([encoded, offset, data, size, 0])
        return len(self.members) - 1

    def _pwrite(self, data, position: int) -> None:
        try:
            write_at(self.fd, data, position)
        except OSError as error:
            self.abort()
            raise MocapskinError(f"{self.path}: cannot write: {error.strerror or error}") from None

    def append(self, name: str, block: np.ndarray) -> None:
        """Write the next rows of streamed array ``name``."""
        index, dtype, trailing, position, left = self.fill[name]
        block = np.ascontiguousarray(block, dtype=dtype)
        if block.shape[1:] != trailing or block.shape[0] > left:
            raise MocapskinError(f"{self.path}: {name}: {block.shape[0]} rows of {block.shape[1:]} do not fit "
                                 f"({left} rows of {trailing} left)")
        self._pwrite(block, position)
        member = self.members[index]
        member[4] = crc32(memoryview(block).cast("B"), member[4])
        self.fill[name][3:] = [position + block.nbytes, left - block.shape[0]]

    def close(self) -> int:
        """Write the headers and the central directory, rename to the final name; returns the size."""
        short = [name for name, f in self.fill.items() if f[4]]
        if short:
            self.abort()
            raise MocapskinError(f"{self.path}: {short[0]} is missing {self.fill[short[0]][4]} rows")
        central = []
        for name, header, _, size, crc in self.members:
            local = _LOCAL.pack(0x04034B50, _VERSION, 0, 0, 0, _DATE, crc, 0xFFFFFFFF, 0xFFFFFFFF, len(name),
                                _ZIP64_EXTRA_LOCAL.size)
            self._pwrite(local + name + _ZIP64_EXTRA_LOCAL.pack(1, 16, size, size), header)
            central.append(_CENTRAL.pack(0x02014B50, _VERSION, _VERSION, 0, 0, 0, _DATE, crc, 0xFFFFFFFF,
                                         0xFFFFFFFF, len(name), _ZIP64_EXTRA_CENTRAL.size, 0, 0, 0, 0x01800000,
                                         0xFFFFFFFF)
                           + name + _ZIP64_EXTRA_CENTRAL.pack(1, 24, size, size, header))
        directory = b"".join(central)
        n = len(self.members)
        tail = (directory
                + _ZIP64_END.pack(0x06064B50, 44, _VERSION, _VERSION, 0, 0, n, n, len(directory), self.end)
                + _ZIP64_LOCATOR.pack(0x07064B50, 0, self.end + len(directory), 1)
                + _END.pack(0x06054B50, 0, 0, min(n, 0xFFFF), min(n, 0xFFFF), 0xFFFFFFFF, 0xFFFFFFFF, 0))
        self._pwrite(tail, self.end)
        try:
            os.close(self.fd)
            self.fd = None
            replace(self.tmp, self.path)
        except OSError as error:
            self.abort()
            raise MocapskinError(f"{self.path}: cannot write: {error.strerror or error}") from None
        return self.end + len(tail)

    def abort(self) -> None:
        """Close and remove the temporary (idempotent)."""
        discard(self.fd, self.tmp)
        self.fd = None


class NpzSink(FileSink):
    """``export npz FILE``: the skeleton's frames, and after ``bind``/``skin`` the binding and the
    skinned frames, in one archive. Without ``skin`` it writes the skeleton (the one sink that
    needs no skinned frames)."""

    needs_skin = False
    kind, expected = "npz", "an .npz file name"

    def __init__(self, fmt: str, options):
        super().__init__(fmt, options)
        self.archive = None

    def open(self, context) -> None:
        path, job, binding = self.path, context.job, context.binding
        F = len(job.frame_numbers)
        self.frames = F
        if self.skipped:
            self.wanted = np.zeros(F, dtype=bool)
            return
        ensure_directory(os.path.dirname(os.path.abspath(path)))
        sweep_stale([path])                 # a dead writer's temporaries (live ones are kept)
        rig = context.skeleton if binding is None else binding.rig(context.skeleton)
        if binding is None:
            from skinning.kinematics import bind_pose

            bind_world, lengths, unit, metres = bind_pose(rig)[0], rig.lengths, rig.length_unit, rig.metres_per_unit
        else:
            bind_world, lengths, unit = binding.bind_world, np.asarray(rig.lengths) * binding.scale, "mesh"
            metres = binding.metres_per_mesh_unit(context.skeleton)
        arrays = skeleton_arrays(rig.names, rig.parents, bind_world, job.frame_numbers, job.fps, unit, lengths, metres)
        streamed = {"joint_world": (np.float64, (F, rig.n_joints, 4, 4))}
        self.methods = job.methods if binding is not None else ()
        normals = self.options.normals if self.options.normals is not None else job.normals
        self.normals = "vertex" if normals and self.methods else None
        if binding is not None:
            mesh = binding.mesh
            arrays.update(rest_vertices=mesh.vertices, faces=triangulate(mesh.face_offsets, mesh.face_vertices),
                          influence_joints=binding.weights.joints, influence_weights=binding.weights.weights)
            if "cor" in self.methods:
                from skinning.stream import centres

                arrays["cor_centres"] = np.asarray(centres(binding), dtype=np.float64)
            for method in self.methods:
                streamed[f"vertices_{method}"] = (np.float32, (F, mesh.n_vertices, 3))
                if self.normals:
                    streamed[f"normals_{method}"] = (np.float32, (F, mesh.n_vertices, 3))
        self.archive = NpzArchive(path, arrays, streamed)

    def write(self, chunk) -> None:
        if self.archive is None:
            return
        self.archive.append("joint_world", chunk.joint_world)
        for method in self.methods:
            self.archive.append(f"vertices_{method}", chunk.points[method])
            if self.normals:
                self.archive.append(f"normals_{method}", chunk.normals[self.normals][method])

    def close(self) -> Summary:
        if self.archive is None:
            return Summary(label=self.label, frames=self.frames, skipped=1)
        size = self.archive.close()
        self.archive = None
        return Summary(label=self.label, frames=self.frames, files=1, bytes=size)

    def abort(self) -> None:
        if self.archive is not None:
            self.archive.abort()
            self.archive = None


register(Format("npz", "FILE", "every array in one archive: skeleton, frames, binding, skinned vertices (below)",
                "numpy (np.load), any zip reader", NpzSink))
