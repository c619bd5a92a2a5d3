"""The npz archive: every array of a run in one ``np.savez`` file, no pickled objects.

Keys (F frames, J joints; see the README for the full table):

=================  =====================  =============================================
key                shape, dtype           meaning
=================  =====================  =============================================
joint_names        (J,) str               root first, then topological order
parents            (J,) int64             parent index, -1 for the root
bone_lengths       (J,) float64           bone lengths the frames use (``length_unit``)
joint_world        (F, J, 4, 4) float64   world-from-bone ``[R_j C_j | start_j]``
bind_world         (J, 4, 4) float64      the same in the bind (rest) pose
frame_numbers      (F,) int64             AMC frame numbers
fps                () float64             frames per second
length_unit        () str                 ``"m"`` or ``"asf"``
=================  =====================  =============================================

With a bound mesh (see the README): ``rest_vertices`` (V, 3), ``faces`` (T, 3) triangulated,
``influence_joints`` (V, K) int64, ``influence_weights`` (V, K) float64, and per skinning
method ``vertices_<method>`` (F, V, 3) float32 (``normals_<method>`` with normals); then
``joint_world`` and ``bind_world`` are in the mesh's coordinates (their 3x3 blocks carry the
alignment's scale, so a bone there is ``scale * bone_lengths`` long) and ``bone_lengths`` are
those of the binding's skeleton (arms fitted to the mesh with ``bind --limbs fit``).

Per-frame arrays are streamed: each is spooled to a temporary file chunk by chunk and copied
into the archive, so memory does not grow with the number of frames.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterable

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import atomic_open


def skeleton_arrays(names, parents, joint_world, bind_world, frame_numbers, fps, length_unit, lengths) -> dict:
    """The parse stage's npz arrays, with the documented dtypes (see the module table)."""
    return {
        "joint_names": np.asarray(names, dtype=str),
        "parents": np.asarray(parents, dtype=np.int64),
        "bone_lengths": np.asarray(lengths, dtype=np.float64),
        "joint_world": np.asarray(joint_world, dtype=np.float64),
        "bind_world": np.asarray(bind_world, dtype=np.float64),
        "frame_numbers": np.asarray(frame_numbers, dtype=np.int64),
        "fps": np.float64(fps),
        "length_unit": np.asarray(length_unit, dtype=str),
    }


def write_npz(path: str | os.PathLike, arrays: dict, chunked: dict | None = None,
              chunks: Iterable[dict] = ()) -> None:
    """Write an uncompressed npz (what ``np.savez`` writes, readable by ``np.load``), atomically.

    Parameters
    ----------
    arrays : dict name -> array
        Written as they are, after ``chunks`` is exhausted (so a caller may fill it while the
        chunks stream).
    chunked : dict name -> (dtype, trailing shape), optional
        Arrays that arrive in pieces along their first axis ...
    chunks : iterable of dict name -> (n_i, *trailing) array
        ... one dict per piece, covering every name of ``chunked``; the first axis of each
        array is the sum of its pieces.
    """
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"npz array {key!r} has dtype object; it would need pickle")
    chunked = chunked or {}
    directory = os.path.dirname(os.path.abspath(os.fspath(path)))
    spools: dict = {}
    try:
        os.makedirs(directory, exist_ok=True)
        for name in chunked:
            spools[name] = tempfile.TemporaryFile(dir=directory, prefix=".spool-")
        counts = dict.fromkeys(chunked, 0)
        for piece in chunks:
            for name, (dtype, trailing) in chunked.items():
                block = np.ascontiguousarray(piece[name], dtype=dtype)
                if block.shape[1:] != tuple(trailing):
                    raise ValueError(f"{name}: chunk of shape {block.shape}, expected (n, {trailing})")
                spools[name].write(block.tobytes())
                counts[name] += block.shape[0]
        with atomic_open(path, "wb") as handle, zipfile.ZipFile(handle, "w", zipfile.ZIP_STORED,
                                                                 allowZip64=True) as archive:
            for name, value in arrays.items():
                with archive.open(name + ".npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            for name, (dtype, trailing) in chunked.items():
                header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
                          "shape": (counts[name], *trailing)}
                with archive.open(name + ".npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array_header_1_0(member, header)
                    spools[name].seek(0)
                    shutil.copyfileobj(spools[name], member, 1 << 22)
    except OSError as error:
        raise MocapskinError(f"{os.fspath(path)}: cannot write: {error.strerror or error}") from None
    finally:
        for spool in spools.values():
            spool.close()
