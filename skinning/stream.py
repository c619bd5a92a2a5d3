"""The chain's frame stream: motion -> (mesh-space) joint transforms -> skinned vertices, in chunks.

Every export consumes :func:`frames`; memory holds one chunk (see :data:`deform.CHUNK_BYTES`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from skinning.deform import frames_per_chunk, skin_stream, skinning_transforms
from skinning.kinematics import forward_kinematics
from skinning.types import Binding, Motion, Skeleton


@dataclass(frozen=True)
class Chunk:
    """One chunk of frames.

    Attributes
    ----------
    frame_numbers : (F_c,) int64
    joint_world : (F_c, J, 4, 4) float64
        In mesh coordinates when a mesh is bound, else the skeleton's world.
    skinned : dict method -> (points (F_c, V, 3) float32, normals (F_c, N, 3) float32 or None)
        Empty without a binding. The arrays are reused for the next chunk: copy to keep.
    """

    frame_numbers: np.ndarray
    joint_world: np.ndarray
    skinned: dict


def frames(skeleton: Skeleton, motion: Motion, binding: Binding | None = None, methods: tuple = (),
           normals=None, chunk_frames: int | None = None, backend: str = "auto") -> Iterator[Chunk]:
    """Yield :class:`Chunk` after chunk over the whole motion.

    ``normals``: None; True for per-vertex normals (:func:`vertex_normals`); or a pair
    ``(vertex_index (N,) int, rest_normals (N, 3))`` of normals each skinned with the influences
    of its vertex (an OBJ's ``vn`` list; index -1 for a normal no corner uses). With a binding,
    the frames are played on its skeleton (:meth:`Binding.rig`: lengths fitted to the mesh).
    """
    if binding is not None:
        skeleton = binding.rig(skeleton)
    F = motion.n_frames
    if chunk_frames is None:
        chunk_frames = frames_per_chunk(binding.mesh.n_vertices) if binding is not None else 1024
    chunk_frames = max(1, int(chunk_frames))
    slices = [slice(s, min(F, s + chunk_frames)) for s in range(0, F, chunk_frames)]

    def worlds():
        for sl in slices:
            world, _ = forward_kinematics(skeleton, motion.root_translation[sl], motion.angles[sl])
            if binding is not None:
                world = binding.mesh_from_skeleton @ world
            yield sl, world

    if binding is None or not methods:
        for sl, world in worlds():
            yield Chunk(motion.frame_numbers[sl], world, {})
        return
    mesh, w = binding.mesh, binding.weights
    if normals is True:
        normals = (np.arange(mesh.n_vertices), vertex_normals(mesh))
    pending = []
    transforms = []

    def transform_chunks():
        for sl, world in worlds():
            pending.append((sl, world))
            transforms.append(skinning_transforms(world, binding.bind_world))
            yield transforms[-1]

    def normal_transform_chunks():
        while transforms:
            yield transforms.pop(0)

    points = skin_stream(methods, mesh.vertices, w.joints, w.weights, transform_chunks(), backend=backend)
    if normals is None:
        for skinned in points:
            sl, world = pending.pop(0)
            transforms.clear()
            yield Chunk(motion.frame_numbers[sl], world, skinned)
        return
    index = np.maximum(np.asarray(normals[0], dtype=np.int64), 0)
    normal_stream = skin_stream(methods, mesh.vertices[index], w.joints[index], w.weights[index],
                                normal_transform_chunks(), normals=np.asarray(normals[1], dtype=np.float64),
                                backend=backend)
    for skinned in points:
        sl, world = pending.pop(0)
        turned = next(normal_stream)
        yield Chunk(motion.frame_numbers[sl], world, {m: (skinned[m][0], turned[m][1]) for m in methods})


def vertex_normals(mesh) -> np.ndarray:
    """(V, 3) unit rest normals: area-weighted face normals summed at the vertices (the file's
    own normals are per corner and may be split at seams; per-vertex ones follow the skinning)."""
    from skinning.exchange.obj import triangulate

    tri = triangulate(mesh.face_offsets, mesh.face_vertices)
    v = mesh.vertices
    n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, tri[:, k], n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.tile([0.0, 1.0, 0.0], (len(v), 1)), where=length > 0)
