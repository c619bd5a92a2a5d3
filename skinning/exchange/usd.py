"""USD (Pixar's Universal Scene Description) through ``usd-core`` (``pxr``): the skinned frames baked
as time-sampled mesh points, and with ``--skel`` a UsdSkel rig that a DCC re-skins itself (LBS).

The stage (``/ROOT`` is the clip's name made a USD identifier, the default prim)::

    /ROOT               Xform
      lbs, dqbs         Mesh per method: the input's faces (quads stay quads, subdivisionScheme
                        "none"), ``st`` (face-varying and indexed when the input's UVs are),
                        ``displayColor`` (per vertex) when an OBJ input colours every vertex,
                        time-sampled ``points``, ``extent`` (and ``normals`` with --normals)
      rig               SkelRoot (--skel)
        skeleton        Skeleton: ``joints`` as paths along the hierarchy (``root/lhipjoint/lfemur``),
                        ``jointNames`` the original names, ``bindTransforms``, ``restTransforms``
        motion          SkelAnimation: per-frame joint-local ``translations``, ``rotations``
        mesh            Mesh: the rest points, ``primvars:skel:jointIndices``/``jointWeights``

Stage metadata: ``upAxis`` the mesh's, ``metersPerUnit`` the mesh's units (:meth:`Binding.metres_per_mesh_unit`),
``timeCodesPerSecond`` = ``framesPerSecond`` = the clip's fps, a time code per AMC frame number
(``startTimeCode``/``endTimeCode`` the first and last frame numbers).

**Several methods: one mesh prim per method, one prim visible.** A variant set ``method``
would compose one method at a time: a DCC that imports the composed stage (Blender does) would
see only the selected variant, with no way to put LBS and DQBS side by side or compare their
vertices, and time samples written into variant specs are harder for other tools to reach. Plain
sibling prims are read by every USD reader; since they lie at the same place, one is visible: the
rig with ``--skel`` (what that option asks for), else the first method; the others carry
``visibility = invisible``. usdview, Houdini and Omniverse show the visible one and toggle the
others; Blender's importer (4.2, checked) imports the visible prims only by default ("Visible
Primitives Only"; unticked, it imports every prim, all shown: hide all but one), and takes the
clip's frames as time codes = Blender frames (set the scene's frame rate to the clip's fps).

The joints are rigid frames in mesh coordinates (:mod:`skinning.exchange.rigs`: the alignment's
scale taken out), so a DCC's UsdSkel LBS ``sum_k w_k joint_k(t) inv(bind_k) p`` equals the
project's. USD matrices are row-vector: every 4x4 goes in transposed.

Streaming: the layer is saved after every chunk; the crate format (``.usdc``, ``.usd``) appends
the new samples to the file and lets go of them, so memory stays flat in the clip length. A
``.usda`` (text) layer is held in memory and written once at the end: for short clips and
inspection. The file is written under a temporary name beside the final one (keeping the
extension, which tells USD the format) and renamed when complete.
"""

from __future__ import annotations

import errno
import os

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange import rigs
from skinning.exchange.atomic import PART, create_temporary, remove, replace, sweep_stale
from skinning.exchange.formats import Format, register
from skinning.exchange.meshes import colour_warnings, vertex_colours
from skinning.exchange.sequence import FileSink, ensure_directory
from skinning.geometry import frame_bounds
from skinning.sinks import Summary

EXTENSIONS = (".usdc", ".usd", ".usda")
DEFAULT_EXTENSION = ".usdc"


def usd_path(path: str, stem: str) -> str:
    """The output file: a directory (existing, or ending in a separator) gets ``{stem}.usdc``
    inside, a path without an extension gets ``.usdc``; other extensions than
    :data:`EXTENSIONS` are an error."""
    if not path:
        raise MocapskinError("export usd needs a file name, got an empty path")
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        return os.path.join(path, stem + DEFAULT_EXTENSION)
    root, ext = os.path.splitext(path)
    if not ext:
        return path + DEFAULT_EXTENSION
    if ext.lower() not in EXTENSIONS:
        raise MocapskinError(f"{path}: export usd writes {', '.join(EXTENSIONS)} files, not {ext}")
    return path


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
    except ImportError:
        raise MocapskinError("export usd needs Pixar's USD library: pip install usd-core (make setup installs it)") \
            from None
    return Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


#: Free bytes under which a failed save is put down to a full disk (pxr's own message names an
#: internal function: "Corrupt asset", "Could not close").
FULL_DISK = 1 << 20


def _disk_full(path: str) -> str:
    """"No space left on device" when the file system of ``path`` has (about) no room left, else ""."""
    try:
        stat = os.statvfs(os.path.dirname(os.path.abspath(path)))
    except OSError:
        return ""
    return os.strerror(errno.ENOSPC) if stat.f_bavail * stat.f_frsize < FULL_DISK else ""


class UsdSink(FileSink):
    """``export usd FILE``: baked points per method, and a UsdSkel rig with ``--skel``."""

    kind, expected = "usd", "a USD file name"
    path_rule, requires = staticmethod(usd_path), staticmethod(_pxr)

    def __init__(self, fmt: str, options):
        super().__init__(fmt, options)
        self.layer = self.stage = self.tmp = None

    def open(self, context) -> None:
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        job, binding = context.job, context.binding
        numbers = np.asarray(job.frame_numbers)
        self.frames, self.methods = len(numbers), tuple(job.methods)
        if self.skipped:
            self.wanted = np.zeros(self.frames, dtype=bool)
            return
        ensure_directory(os.path.dirname(os.path.abspath(self.path)))
        sweep_stale([self.path])            # a dead writer's temporaries (live ones are kept)
        ext = os.path.splitext(self.path)[1].lower()
        self.streamed = ext != ".usda"
        fd, self.tmp = create_temporary(self.path, suffix=PART + ext)
        os.close(fd)
        args = {"format": "usdc"} if ext == ".usd" else {}
        self.layer = Sdf.Layer.CreateNew(self.tmp, args=args)
        if self.layer is None:                                 # pragma: no cover  (USD reports its own errors)
            raise MocapskinError(f"{self.path}: cannot write: USD could not create the layer")
        stage = self.stage = Usd.Stage.Open(self.layer)
        mesh = binding.mesh
        rig = binding.rig(context.skeleton)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if binding.up == "z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, binding.metres_per_mesh_unit(context.skeleton))
        stage.SetTimeCodesPerSecond(float(job.fps))
        stage.SetFramesPerSecond(float(job.fps))
        stage.SetStartTimeCode(float(numbers[0]))
        stage.SetEndTimeCode(float(numbers[-1]))
        root = UsdGeom.Xform.Define(stage, "/" + rigs.usd_identifier(job.stem))
        stage.SetDefaultPrim(root.GetPrim())
        normals = self.options.normals if self.options.normals is not None else job.normals
        self.normals = "vertex" if normals else None
        rest = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
        self.meshes, self.warnings = {}, []
        for k, method in enumerate(self.methods):
            hidden = k > 0 or self.options.skel
            prim = self._mesh(root.GetPath().AppendChild(rigs.usd_identifier(method)), mesh, rest, hidden=hidden)
            self.meshes[method] = (prim.GetPointsAttr().GetPath(), prim.GetExtentAttr().GetPath(),
                                   prim.GetNormalsAttr().GetPath() if self.normals else None)
        self.animation = None
        if self.options.skel:
            self._rig(root.GetPath().AppendChild("rig"), rig, binding, rest)
        self._save()

    def _mesh(self, path, mesh, rest, hidden):
        """A Mesh prim with the input's topology, UVs and rest points (the default value)."""
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        prim = UsdGeom.Mesh.Define(self.stage, path)
        prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.diff(mesh.face_offsets).astype(np.int32)))
        prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.face_vertices, dtype=np.int32)))
        prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        prim.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))
        prim.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([rest.min(0), rest.max(0)])))
        if self.normals:
            from skinning.stream import vertex_normals

            prim.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(mesh).astype(np.float32)))
            prim.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        self._uvs(prim, mesh)
        colours = vertex_colours(mesh)
        for warning in colour_warnings(mesh, "usd"):
            if warning not in self.warnings:
                self.warnings.append(warning)
        if colours is not None:
            prim.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(
                Vt.Vec3fArray.FromNumpy(colours.astype(np.float32)))
        if hidden:
            self._hide(prim)
        return prim

    def _uvs(self, prim, mesh) -> None:
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        if mesh.uvs is None or mesh.face_uvs is None:
            return
        face_uvs = np.asarray(mesh.face_uvs)
        if (face_uvs < 0).any():
            if not any("UVs" in w for w in self.warnings):
                self.warnings.append(f"{mesh.source}: some face corners have no UV: the USD mesh has no st primvar")
            return
        values = Vt.Vec2fArray.FromNumpy(np.asarray(mesh.uvs, dtype=np.float32))
        per_vertex = len(mesh.uvs) == mesh.n_vertices and np.array_equal(face_uvs, mesh.face_vertices)
        interpolation = UsdGeom.Tokens.vertex if per_vertex else UsdGeom.Tokens.faceVarying
        st = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
        st.Set(values)
        if not per_vertex:
            st.SetIndices(Vt.IntArray.FromNumpy(face_uvs.astype(np.int32)))

    def _hide(self, imageable) -> None:
        imageable.CreateVisibilityAttr().Set("invisible")

    def _rig(self, path, rig, binding, rest) -> None:
        """SkelRoot, Skeleton, SkelAnimation and the bound rest mesh (see the module docstring)."""
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        self.scale = rigs.frame_scale(binding.bind_world)
        bind = rigs.rigid_frames(binding.bind_world, self.scale)
        self.parents = np.asarray(rig.parents, dtype=np.int64)
        joints = Vt.TokenArray(rigs.usd_joint_paths(rig.names, self.parents))
        UsdSkel.Root.Define(self.stage, path)
        skeleton = UsdSkel.Skeleton.Define(self.stage, path.AppendChild("skeleton"))
        skeleton.CreateJointsAttr(joints)
        skeleton.CreateJointNamesAttr(Vt.TokenArray([str(n) for n in rig.names]))
        skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(np.swapaxes(bind, -1, -2)))
        local = rigs.local_from_world(bind, self.parents)
        skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(np.swapaxes(local, -1, -2)))
        animation = UsdSkel.Animation.Define(self.stage, path.AppendChild("motion"))
        animation.CreateJointsAttr(joints)
        animation.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((len(rig.names), 3), dtype=np.float16)))
        self.animation = (animation.CreateTranslationsAttr().GetPath(), animation.CreateRotationsAttr().GetPath())
        self.previous_q = None
        UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
        mesh = binding.mesh
        prim = self._mesh(path.AppendChild("mesh"), mesh, rest, hidden=False)
        skin = UsdSkel.BindingAPI.Apply(prim.GetPrim())
        skin.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        K = binding.weights.n_influences
        skin.CreateJointIndicesPrimvar(False, K).Set(
            Vt.IntArray.FromNumpy(np.asarray(binding.weights.joints, dtype=np.int32).ravel()))
        skin.CreateJointWeightsPrimvar(False, K).Set(
            Vt.FloatArray.FromNumpy(np.asarray(binding.weights.weights, dtype=np.float32).ravel()))
        skin.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))

    def _save(self) -> None:
        if not self.streamed:
            return
        try:
            saved = self.layer.Save()
        except Exception as error:                     # pxr raises Tf errors of its own types, over lines
            lines = [line.strip(" '") for line in str(error).splitlines() if line.strip()]
            raise MocapskinError(f"{self.path}: cannot write: "
                                 f"{_disk_full(self.path) or (lines[-1] if lines else type(error).__name__)}") \
                from None
        if not saved:
            why = _disk_full(self.path) or "USD could not save the layer"
            raise MocapskinError(f"{self.path}: cannot write: {why}")

    def write(self, chunk) -> None:
        if self.layer is None:
            return
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        with Sdf.ChangeBlock():          # samples go straight into the layer's specs, notices once a chunk
            self._write(chunk, Sdf, Vt)
        self._save()

    def _write(self, chunk, Sdf, Vt) -> None:
        times = [float(n) for n in chunk.frame_numbers]
        sample = self.layer.SetTimeSample
        for method, (points, extent, normals) in self.meshes.items():
            block = chunk.points[method]
            bounds = frame_bounds(block)
            for i, time in enumerate(times):
                sample(points, time, Vt.Vec3fArray.FromNumpy(block[i]))
                sample(extent, time, Vt.Vec3fArray.FromNumpy(bounds[i]))
            if normals is not None:
                turned = chunk.normals[self.normals][method]
                for i, time in enumerate(times):
                    sample(normals, time, Vt.Vec3fArray.FromNumpy(turned[i]))
        if self.animation is not None:
            frames = rigs.rigid_frames(chunk.joint_world, self.scale)
            translations, q = rigs.translations_rotations(rigs.local_from_world(frames, self.parents))
            q = rigs.continue_signs(q, self.previous_q)
            self.previous_q = q[-1].copy()
            xyzw = np.ascontiguousarray(q[..., [1, 2, 3, 0]], dtype=np.float32)
            translations = np.ascontiguousarray(translations, dtype=np.float32)
            path_t, path_r = self.animation
            for i, time in enumerate(times):
                sample(path_t, time, Vt.Vec3fArray.FromNumpy(translations[i]))
                sample(path_r, time, Vt.QuatfArray.FromNumpy(xyzw[i]))

    def close(self) -> Summary:
        if self.layer is None:
            return Summary(label=self.label, frames=self.frames, skipped=1)
        self.streamed = True                 # a .usda layer is written now, once
        self._save()
        self.stage = self.layer = None
        replace(self.tmp, self.path)
        self.tmp = None
        return Summary(label=self.label, frames=self.frames, files=1, bytes=os.path.getsize(self.path),
                       warnings=tuple(self.warnings))

    def abort(self) -> None:
        self.stage = self.layer = None
        if self.tmp is not None:
            remove(self.tmp)
            self.tmp = None


register(Format("usd", "FILE", "one USD stage (.usdc default, .usd, .usda): a mesh prim per method with "
                "time-sampled points (the first visible); --skel adds a UsdSkel rig (skeleton, animation, "
                "weights)", "Blender, Houdini, Maya, Omniverse, usdview", UsdSink))
