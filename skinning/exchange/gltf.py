"""glTF 2.0 (``.glb`` binary, or ``.gltf`` with its buffer embedded): the mesh with its skin and one
animation, for engines, three.js and every browser viewer. The container is pygltflib's.

glTF has one kind of skinning, linear blend (LBS), done by the player: the file carries the
binding (joints, inverse bind matrices, weights) and the joints' motion, not skinned vertices, so
DQBS cannot be expressed. (Baked DQBS as morph targets, one target per frame, would weigh at least
as much as the point caches, 12 bytes per glTF vertex and frame: 174 MB for 1,000 frames of
makehuman_body.obj, 14,517 glTF vertices after the UV split, plus a weights animation of F x F
floats, 4 MB for 1,000 frames and 15 MB for 1,918, with a thousand targets a player blends every
frame: not offered. Use ``export usd`` or ``pc2`` for DQBS.)

What the asset holds:

* one mesh, triangulated (:func:`skinning.geometry.triangulate`): ``POSITION`` (the rest
  vertices), ``NORMAL`` (per-vertex rest normals, :func:`skinning.stream.vertex_normals`),
  ``TEXCOORD_0`` when the input has UVs (V flipped: glTF's origin is the top left), ``COLOR_0``
  (float RGB, as the file gives them) when an OBJ input colours every vertex
  (:func:`skinning.exchange.meshes.vertex_colours`), ``JOINTS_0``
  / ``WEIGHTS_0`` (and ``_1`` for more than 4 influences). A vertex whose corners have different
  UVs is split into one glTF vertex per UV (:func:`split_vertices` keeps the input vertex of
  each, so positions, normals and weights follow it);
* one skin: a node per joint along the hierarchy, named as the skeleton names it, its rest
  translation and rotation, and ``inverseBindMatrices`` (inverses of the rigid bind frames,
  :mod:`skinning.exchange.rigs`);
* one animation: per joint a rotation and a translation sampler (LINEAR) at the clip's frame
  times, ``(frame - first frame) / fps`` seconds;
* above the joints, a node ``mocapskin_units`` taking the mesh's coordinates to glTF's (metres,
  Y up): uniform scale ``metres per mesh unit`` (:meth:`Binding.metres_per_mesh_unit`, as USD's
  ``metersPerUnit``)
  and, for a Z-up mesh, -90 degrees about X. The player's skinned vertex is that node's transform
  times the project's LBS vertex (the skinned mesh node itself is a root without a transform, as
  glTF asks).

The motion is kept in memory (28 bytes per joint and frame: 1.7 MB for 1,918 frames of 31 joints)
and the file written at ``close``, atomically.
"""

from __future__ import annotations

import base64
import os

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange import rigs
from skinning.exchange.atomic import sweep_stale, write_atomic
from skinning.exchange.formats import Format, register
from skinning.exchange.meshes import colour_warnings, vertex_colours
from skinning.exchange.sequence import FileSink, ensure_directory
from skinning.geometry import triangulate
from skinning.sinks import Summary

EXTENSIONS = (".glb", ".gltf")

#: glTF component types and accessor types.
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def gltf_path(path: str, stem: str) -> str:
    """The output file: a directory gets ``{stem}.glb`` inside, no extension gets ``.glb``."""
    if not path:
        raise MocapskinError("export gltf needs a file name, got an empty path")
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        return os.path.join(path, stem + ".glb")
    ext = os.path.splitext(path)[1]
    if not ext:
        return path + ".glb"
    if ext.lower() not in EXTENSIONS:
        raise MocapskinError(f"{path}: export gltf writes .glb or .gltf files, not {ext}")
    return path


def split_vertices(mesh) -> tuple:
    """glTF vertices for a :class:`Mesh` whose corners may carry different UVs at one vertex.

    Returns
    -------
    source : (V', ) int64
        The input vertex of every glTF vertex (positions, normals and weights follow it).
    uv : (V',) int64 or None
        The UV index of every glTF vertex (-1: the corner had none), None without UVs.
    corners : (N,) int64
        The glTF vertex of every face corner.
    """
    vertices = np.asarray(mesh.face_vertices, dtype=np.int64)
    if mesh.uvs is None or mesh.face_uvs is None:
        return np.arange(mesh.n_vertices), None, vertices
    pairs = np.stack([vertices, np.asarray(mesh.face_uvs, dtype=np.int64)], axis=1)
    unique, corners = np.unique(pairs, axis=0, return_inverse=True)
    return unique[:, 0], unique[:, 1], corners.reshape(-1)


def float32_weights(weights: np.ndarray) -> np.ndarray:
    """(V, K) float32 weights summing to 1 in float32 arithmetic as closely as it allows: the
    rounding residue goes to each row's largest weight."""
    w = np.asarray(weights, dtype=np.float32)
    residue = 1.0 - w.astype(np.float64).sum(axis=1)
    rows = np.arange(w.shape[0])
    top = np.argmax(w, axis=1)
    w[rows, top] = (w[rows, top].astype(np.float64) + residue).astype(np.float32)
    return w


def _pygltflib():
    try:
        import pygltflib
    except ImportError:
        raise MocapskinError("export gltf needs pygltflib: pip install pygltflib (make setup installs it)") from None
    return pygltflib


class _Blob:
    """The one buffer: bufferViews and accessors appended as arrays arrive."""

    def __init__(self, lib):
        self.lib, self.parts, self.size = lib, [], 0
        self.views, self.accessors = [], []

    def add(self, array, component, kind, target=None, bounds=False, normalized=False) -> int:
        data = np.ascontiguousarray(array)
        pad = -self.size % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        view = self.lib.BufferView(buffer=0, byteOffset=self.size, byteLength=data.nbytes)
        if target is not None:
            view.target = target
        self.views.append(view)
        self.parts.append(data.tobytes())
        self.size += data.nbytes
        count = data.shape[0]
        accessor = self.lib.Accessor(bufferView=len(self.views) - 1, componentType=component, count=count, type=kind)
        if normalized:
            accessor.normalized = True
        if bounds:
            flat = data.reshape(count, -1)
            accessor.min = [float(v) for v in flat.min(axis=0)]
            accessor.max = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


class GltfSink(FileSink):
    """``export gltf FILE``: a skinned, animated glTF 2.0 asset (LBS, played by the viewer). Needs
    a bound mesh, not skinned frames."""

    needs_skin = False
    needs_binding = True
    kind, expected = "gltf", "a glTF file name"
    path_rule, requires = staticmethod(gltf_path), staticmethod(_pygltflib)

    def __init__(self, fmt: str, options):
        super().__init__(fmt, options)
        self.translations = None

    def open(self, context) -> None:
        binding = context.binding
        if binding is None:
            raise MocapskinError(f"'{self.label}' needs a bound mesh: put 'bind MESH' before it")
        job = context.job
        self.frames = len(job.frame_numbers)
        if self.skipped:
            self.wanted = np.zeros(self.frames, dtype=bool)
            return
        ensure_directory(os.path.dirname(os.path.abspath(self.path)))
        sweep_stale([self.path])            # a dead writer's temporaries (live ones are kept)
        self.context = context
        self.rig = binding.rig(context.skeleton)
        self.parents = np.asarray(self.rig.parents, dtype=np.int64)
        self.scale = rigs.frame_scale(binding.bind_world)
        J = self.rig.n_joints
        self.translations = np.empty((self.frames, J, 3), dtype=np.float32)
        self.rotations = np.empty((self.frames, J, 4), dtype=np.float32)    # x, y, z, w
        self.row, self.previous_q = 0, None

    def write(self, chunk) -> None:
        if self.translations is None:
            return
        frames = rigs.rigid_frames(chunk.joint_world, self.scale)
        translations, q = rigs.translations_rotations(rigs.local_from_world(frames, self.parents))
        q = rigs.continue_signs(q, self.previous_q)
        self.previous_q = q[-1].copy()
        rows = slice(self.row, self.row + len(chunk.frame_numbers))
        self.translations[rows] = translations
        self.rotations[rows] = q[..., [1, 2, 3, 0]]
        self.row = rows.stop

    def close(self) -> Summary:
        if self.translations is None:
            return Summary(label=self.label, frames=self.frames, skipped=1)
        if self.row != self.frames:
            raise MocapskinError(f"{self.path}: {self.frames - self.row} frames of the motion are missing")
        gltf = self._asset()
        if self.path.lower().endswith(".gltf"):
            gltf.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(
                gltf.binary_blob()).decode("ascii")
            gltf.set_binary_blob(None)
            buffers = [gltf.gltf_to_json().encode("utf-8")]
        else:
            buffers = gltf.save_to_bytes()
        size = write_atomic(self.path, buffers)
        self.translations = None
        methods = self.context.job.methods
        warnings = () if not methods or "lbs" in methods else (
            f"{self.path}: glTF players skin with LBS, the only skinning glTF has: "
            f"'skin --method {' '.join(methods)}' does not apply to it (export usd or pc2 bake other methods)",)
        warnings += colour_warnings(self.context.binding.mesh, "gltf")
        return Summary(label=self.label, frames=self.frames, files=1, bytes=size, warnings=warnings)

    def abort(self) -> None:
        self.translations = None                 # nothing is on disk before close's atomic write

    def _asset(self):
        """The pygltflib document with its buffer (see the module docstring)."""
        lib = _pygltflib()
        binding, rig, job = self.context.binding, self.rig, self.context.job
        mesh, weights = binding.mesh, binding.weights
        blob = _Blob(lib)
        source, uv, corners = split_vertices(mesh)
        positions = np.asarray(mesh.vertices, dtype=np.float32)[source]
        from skinning.stream import vertex_normals

        normals = vertex_normals(mesh).astype(np.float32)[source]
        attributes = lib.Attributes(POSITION=blob.add(positions, _FLOAT, "VEC3", _ARRAY_BUFFER, bounds=True),
                                    NORMAL=blob.add(normals, _FLOAT, "VEC3", _ARRAY_BUFFER))
        if uv is not None:
            st = np.zeros((len(uv), 2), dtype=np.float32)
            has = uv >= 0
            st[has] = np.asarray(mesh.uvs, dtype=np.float32)[uv[has]]
            st[:, 1] = 1.0 - st[:, 1]
            attributes.TEXCOORD_0 = blob.add(st, _FLOAT, "VEC2", _ARRAY_BUFFER)
        colours = vertex_colours(mesh)
        if colours is not None:
            attributes.COLOR_0 = blob.add(colours.astype(np.float32)[source], _FLOAT, "VEC3", _ARRAY_BUFFER)
        K = weights.n_influences
        groups = -(-K // 4)
        joints = np.zeros((mesh.n_vertices, 4 * groups), dtype=np.uint16)
        w = np.zeros((mesh.n_vertices, 4 * groups), dtype=np.float32)
        w[:, :K] = float32_weights(weights.weights)
        used = w[:, :K] > 0
        joints[:, :K] = np.where(used, weights.joints, 0)    # unused slots: joint 0, weight 0
        for g in range(groups):
            cols = slice(4 * g, 4 * g + 4)
            setattr(attributes, f"JOINTS_{g}", blob.add(joints[source, cols], _USHORT, "VEC4", _ARRAY_BUFFER))
            setattr(attributes, f"WEIGHTS_{g}", blob.add(w[source, cols], _FLOAT, "VEC4", _ARRAY_BUFFER))
        triangles = triangulate(mesh.face_offsets, corners).astype(np.uint32)
        indices = blob.add(triangles.reshape(-1), _UINT, "SCALAR", _ELEMENT_ARRAY_BUFFER)
        primitive = lib.Primitive(attributes=attributes, indices=indices, mode=4)
        bind = rigs.rigid_frames(binding.bind_world, self.scale)
        inverse = rigs.rigid_inverse(bind).astype(np.float32)
        ibm = blob.add(np.swapaxes(inverse, -1, -2).reshape(-1, 16), _FLOAT, "MAT4")     # column-major
        rest_t, rest_q = rigs.translations_rotations(rigs.local_from_world(bind, self.parents))
        J = rig.n_joints
        first = 2                                      # nodes: 0 the mesh, 1 mocapskin_units, then the joints
        nodes = [lib.Node(name=rigs.usd_identifier(job.stem) if job.stem else "mesh", mesh=0, skin=0)]
        units = lib.Node(name="mocapskin_units", children=[first + j for j in range(J) if self.parents[j] < 0])
        metres = binding.metres_per_mesh_unit(self.context.skeleton)
        if metres != 1.0:
            units.scale = [metres] * 3
        if binding.up == "z":
            units.rotation = [-float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5))]
        nodes.append(units)
        for j in range(J):
            children = [first + c for c in np.flatnonzero(self.parents == j)]
            node = lib.Node(name=str(rig.names[j]), translation=[float(v) for v in rest_t[j]],
                            rotation=[float(v) for v in rest_q[j, [1, 2, 3, 0]]])
            if children:
                node.children = [int(c) for c in children]
            nodes.append(node)
        numbers = np.asarray(job.frame_numbers, dtype=np.float64)
        times = ((numbers - numbers[0]) / float(job.fps)).astype(np.float32)
        time_accessor = blob.add(times, _FLOAT, "SCALAR", bounds=True)
        samplers, channels = [], []
        for j in range(J):
            for path, values, kind in (("translation", self.translations[:, j], "VEC3"),
                                       ("rotation", self.rotations[:, j], "VEC4")):
                samplers.append(lib.AnimationSampler(input=time_accessor, output=blob.add(values, _FLOAT, kind),
                                                     interpolation="LINEAR"))
                channels.append(lib.AnimationChannel(sampler=len(samplers) - 1,
                                                     target=lib.AnimationChannelTarget(node=first + j, path=path)))
        roots = [first + j for j in range(J) if self.parents[j] < 0]
        data = blob.bytes()
        gltf = lib.GLTF2(
            asset=lib.Asset(version="2.0", generator="mocapskin"),
            scene=0, scenes=[lib.Scene(nodes=[0, 1])], nodes=nodes,
            meshes=[lib.Mesh(name="skin", primitives=[primitive])],
            skins=[lib.Skin(name="skeleton", joints=[first + j for j in range(J)], inverseBindMatrices=ibm,
                            skeleton=roots[0] if len(roots) == 1 else None)],
            animations=[lib.Animation(name=job.stem or "motion", samplers=samplers, channels=channels)],
            accessors=blob.accessors, bufferViews=blob.views, buffers=[lib.Buffer(byteLength=len(data))])
        gltf.set_binary_blob(data)
        return gltf


register(Format("gltf", "FILE", "a skinned glTF 2.0 asset (.glb default, .gltf): mesh, skin, one animation; "
                "LBS only, played by the viewer (the only skinning glTF has)",
                "Blender, three.js and browser viewers (model-viewer, Babylon.js), engines' glTF importers, trimesh",
                GltfSink))
