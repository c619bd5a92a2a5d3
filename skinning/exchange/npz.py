"""The npz archive: every array of a run in one ``np.savez`` file, no pickled objects.

Keys (F frames, J joints; see the README for the full table):

=================  =====================  =============================================
key                shape, dtype           meaning
=================  =====================  =============================================
joint_names        (J,) str               root first, then topological order
parents            (J,) int64             parent index, -1 for the root
joint_world        (F, J, 4, 4) float64   world-from-bone ``[R_j C_j | start_j]``
bind_world         (J, 4, 4) float64      the same in the bind (rest) pose
frame_numbers      (F,) int64             AMC frame numbers
fps                () float64             frames per second
length_unit        () str                 ``"m"`` or ``"asf"``
=================  =====================  =============================================
"""

from __future__ import annotations

import os

import numpy as np

from skinning.exchange.atomic import atomic_open


def skeleton_arrays(names, parents, joint_world, bind_world, frame_numbers, fps, length_unit) -> dict:
    """The parse stage's npz arrays, with the documented dtypes (see the module table)."""
    return {
        "joint_names": np.asarray(names, dtype=str),
        "parents": np.asarray(parents, dtype=np.int64),
        "joint_world": np.asarray(joint_world, dtype=np.float64),
        "bind_world": np.asarray(bind_world, dtype=np.float64),
        "frame_numbers": np.asarray(frame_numbers, dtype=np.int64),
        "fps": np.float64(fps),
        "length_unit": np.asarray(length_unit, dtype=str),
    }


def write_npz(path: str | os.PathLike, arrays: dict) -> None:
    """Write ``arrays`` to ``path`` (uncompressed ``np.savez``), atomically."""
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"npz array {key!r} has dtype object; it would need pickle")
    with atomic_open(path, "wb") as handle:
        np.savez(handle, **arrays)
