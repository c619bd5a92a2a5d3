"""The chain's frame stream: motion -> (mesh-space) joint transforms -> skinned vertices, in chunks.

Every sink consumes :func:`frames` (through :func:`skinning.sinks.run`, which makes the stream
once per command); memory holds about two chunks per method (see :data:`deform.CHUNK_BYTES`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from skinning import geometry
from skinning.deform import DEFAULT_DQ_SIGNS, frames_per_chunk, skin_stream, skinning_transforms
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
    points : dict method -> (F_c, V, 3) float32
        Skinned positions; empty without a binding and methods.
    normals : dict set -> dict method -> (F_c, N, 3) float32
        Skinned unit normals per normal set asked of :func:`frames` (``"vertex"``, ``"file"``).

    The arrays are reused two chunks later: copy to keep.
    """

    frame_numbers: np.ndarray
    joint_world: np.ndarray
    points: dict = field(default_factory=dict)
    normals: dict = field(default_factory=dict)


def frames(skeleton: Skeleton, motion: Motion, binding: Binding | None = None, methods: tuple = (),
           normals: dict | None = None, chunk_frames: int | None = None, backend: str = "auto",
           dq_signs: str = DEFAULT_DQ_SIGNS, take=None) -> Iterator[Chunk]:
    """Yield :class:`Chunk` after chunk over the whole motion.

    ``normals``: a dict naming the normal sets to skin, each either True (per-vertex normals,
    :func:`vertex_normals`) or a pair ``(vertex_index (N,) int, rest_normals (N, 3))`` of
    normals each skinned with the influences of its vertex (an OBJ's ``vn`` list; index -1 for
    a normal no corner uses). With a binding, the frames are played on its skeleton
    (:meth:`Binding.rig`: lengths fitted to the mesh). ``dq_signs``: the sign rule of dqbs and
    cor (:data:`skinning.deform.DQ_SIGNS`). ``cor`` uses the binding's centres of rotation
    (:func:`centres`). ``take``: how the skinned chunks' buffers are made
    (:func:`skinning.deform.skin_stream`).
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
            moved = None if motion.translations is None else motion.translations[sl]
            world, _ = forward_kinematics(skeleton, motion.root_translation[sl], motion.angles[sl], moved)
            if binding is not None:
                world = binding.mesh_from_skeleton @ world
            yield sl, world

    if binding is None or not methods:
        for sl, world in worlds():
            yield Chunk(motion.frame_numbers[sl], world)
        return
    mesh, w = binding.mesh, binding.weights
    cor = centres(binding) if "cor" in methods else None
    options = {"dq_signs": dq_signs, "parents": np.asarray(skeleton.parents)}
    pending, queues = [], {name: [] for name in (normals or {})}

    def transform_chunks():
        for sl, world in worlds():
            pending.append((sl, world))
            transforms = skinning_transforms(world, binding.bind_world)
            for queue in queues.values():
                queue.append(transforms)
            yield transforms

    def queued(name):
        while queues[name]:
            yield queues[name].pop(0)

    streams, main_normals = {}, None
    for name, spec in (normals or {}).items():
        if spec is True:         # per-vertex normals: skinned with the positions, in one kernel call
            main_normals = name
            queues.pop(name)
            continue
        index, rest = np.maximum(np.asarray(spec[0], dtype=np.int64), 0), spec[1]
        # a file normal turns with its vertex: a centre's R is the rotation of its vertex's blend
        streams[name] = skin_stream(methods, mesh.vertices[index], w.joints[index], w.weights[index], queued(name),
                                    normals=np.asarray(rest, dtype=np.float64), backend=backend, **options,
                                    centres=None if cor is None else cor[index], take=take)
    rest_normals = None if main_normals is None else vertex_normals(mesh)
    for skinned in skin_stream(methods, mesh.vertices, w.joints, w.weights, transform_chunks(), normals=rest_normals,
                               backend=backend, centres=cor, take=take, **options):
        sl, world = pending.pop(0)
        turned = {name: {m: arr[1] for m, arr in next(s).items()} for name, s in streams.items()}
        if main_normals is not None:
            turned[main_normals] = {m: skinned[m][1] for m in methods}
        yield Chunk(motion.frame_numbers[sl], world, {m: skinned[m][0] for m in methods}, turned)


def centres(binding: Binding) -> np.ndarray:
    """(V, 3) centres of rotation of a binding (NaN: none): its own (computed by ``bind`` or read
    from a weight file), else computed here from its mesh and weights."""
    if binding.centres is not None:
        return binding.centres
    from skinning.cor import centres_of_rotation

    triangles = geometry.triangulate(binding.mesh.face_offsets, binding.mesh.face_vertices)
    return centres_of_rotation(binding.mesh.vertices, triangles, binding.weights.joints, binding.weights.weights)


def vertex_normals(mesh) -> np.ndarray:
    """(V, 3) unit rest normals of a :class:`Mesh` (:func:`geometry.vertex_normals` of its
    triangulated faces; the file's own normals are per corner and may be split at seams,
    per-vertex ones follow the skinning)."""
    triangles = geometry.triangulate(mesh.face_offsets, mesh.face_vertices)
    return geometry.vertex_normals(np.asarray(mesh.vertices, dtype=np.float64), triangles)
