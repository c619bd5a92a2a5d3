"""The export stage: one pass over the frame stream into a format's files.

Formats (:data:`FORMATS`):

* ``obj DIR`` one OBJ per frame and method (:class:`exchange.obj.ObjFrames`);
* ``ply DIR`` one binary PLY per frame and method (:class:`exchange.ply.PlyFrames`);
* ``pc2 FILE`` one point cache per method (:class:`exchange.pc2.Pc2Writer`);
* ``npz FILE`` every array in one archive (:func:`exchange.npz.write_npz`).

Per-frame files follow :mod:`exchange.sequence` (names, resume, force, atomic files).
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass

import numpy as np

from skinning import stream
from skinning.errors import MocapskinError
from skinning.exchange.npz import skeleton_arrays, write_npz
from skinning.exchange.obj import ObjFrames, normal_vertices
from skinning.exchange.pc2 import Pc2Writer
from skinning.exchange.ply import PlyFrames
from skinning.exchange.sequence import FrameFiles, check_existing, ensure_directory
from skinning.geometry import triangulate
from skinning.kinematics import bind_pose
from skinning.threads import Behind, prefetch

FORMATS = ("obj", "ply", "pc2", "npz")
PER_FRAME = ("obj", "ply")


@dataclass
class Summary:
    """What an export wrote."""

    frames: int = 0
    files: int = 0
    bytes: int = 0
    skipped: int = 0
    seconds: float = 0.0
    warnings: tuple = ()


@dataclass(frozen=True)
class Request:
    """An export as the chain asked for it."""

    fmt: str
    path: str
    stem: str = "motion"
    pattern: str | None = None
    resume: bool = False
    force: bool = False
    normals: bool | None = None          # None: when the input mesh has normals (obj), else no
    chunk_frames: int | None = None


def method_path(path: str, method: str, methods: tuple, stem: str = "motion", ext: str = ".pc2") -> str:
    """The single-file output of one method: ``{method}`` in the path is replaced; a directory
    (an existing one, or a path ending in a separator) gets ``{stem}_{method}.pc2`` inside; else,
    with several methods, ``_method`` goes before the extension."""
    if not path:
        raise MocapskinError("export needs a file name, got an empty path")
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        return os.path.join(path, f"{stem}_{method}{ext}")
    if "{method}" in path:
        return path.replace("{method}", method)
    if len(methods) == 1:
        return path
    root, ext = os.path.splitext(path)
    return f"{root}_{method}{ext}"


def run(request: Request, skeleton, motion, binding=None, methods: tuple = (), progress=None) -> Summary:
    """Write ``request`` from the chain's data; ``progress(n_frames)`` is called per chunk."""
    if request.fmt not in FORMATS:
        raise MocapskinError(f"unknown export format {request.fmt!r} (expected {', '.join(FORMATS)})")
    if request.fmt != "npz" and (binding is None or not methods):
        raise MocapskinError(f"'export {request.fmt}' needs skinned frames: put 'bind MESH skin' before it "
                             "(stages run in the order parse -> bind -> skin -> export)")
    started = time.perf_counter()
    summary = {"obj": _per_frame, "ply": _per_frame, "pc2": _pc2, "npz": _npz}[request.fmt](
        request, skeleton, motion, binding, methods, progress or (lambda n: None))
    summary.frames = motion.n_frames
    summary.seconds = time.perf_counter() - started
    return summary


def _normal_set(request: Request, binding):
    """Which normals the format writes, as :func:`stream.frames` takes them."""
    mesh = binding.mesh
    if request.fmt == "obj":
        has_file_normals = mesh.obj_segments is not None and mesh.normals is not None
        if has_file_normals:        # its f lines name them: they are skinned, --no-normals or not
            return (normal_vertices(mesh), mesh.normals), True
        if request.normals is False:
            return None, False
        return (True, True) if request.normals else (None, False)
    if request.fmt in ("ply", "npz") and request.normals:
        return True, True
    return None, False


def _per_frame(request, skeleton, motion, binding, methods, progress) -> Summary:
    normals, with_normals = _normal_set(request, binding)
    files = FrameFiles(request.path, request.fmt, request.stem, methods, motion.frame_numbers, request.pattern,
                       resume=request.resume, force=request.force)
    writer = (ObjFrames(binding.mesh, with_normals) if request.fmt == "obj"
              else PlyFrames(binding.mesh, with_normals))
    wanted = np.array([any(files.wanted(m, f) for m in methods) for f in motion.frame_numbers])
    todo = motion.select(np.flatnonzero(wanted)) if not wanted.all() else motion
    summary = Summary(skipped=len(files.skip))
    if todo.n_frames:
        for chunk in prefetch(stream.frames(skeleton, todo, binding, methods, normals, request.chunk_frames)):
            for method, (points, turned) in chunk.skinned.items():
                for i, frame in enumerate(chunk.frame_numbers):
                    if files.wanted(method, frame):
                        files.write(method, frame, writer.frame(points[i], None if turned is None else turned[i]))
            progress(len(chunk.frame_numbers))
    summary.files, summary.bytes = files.files, files.bytes
    return summary


def _pc2(request, skeleton, motion, binding, methods, progress) -> Summary:
    paths = {m: method_path(request.path, m, methods, request.stem) for m in methods}
    for path in paths.values():
        ensure_directory(os.path.dirname(os.path.abspath(path)))
    skip = check_existing(list(paths.values()), request.resume, request.force)
    todo = {m: p for m, p in paths.items() if p not in skip}
    summary = Summary(skipped=len(paths) - len(todo))
    if not todo:
        return summary
    numbers = motion.frame_numbers
    rate = float(numbers[1] - numbers[0]) if len(numbers) > 1 else 1.0
    with contextlib.ExitStack() as stack:            # every cache is closed (or removed) whatever fails
        writers = {m: stack.enter_context(Pc2Writer(p, binding.mesh.n_vertices, float(numbers[0]), rate))
                   for m, p in todo.items()}
        for chunk in prefetch(stream.frames(skeleton, motion, binding, tuple(todo), None, request.chunk_frames)):
            for method, (points, _) in chunk.skinned.items():
                summary.bytes += writers[method].write(points)
            progress(len(chunk.frame_numbers))
    summary.files = len(todo)
    summary.bytes += 32 * len(todo)
    return summary


def _npz(request, skeleton, motion, binding, methods, progress) -> Summary:
    path = request.path
    ensure_directory(os.path.dirname(os.path.abspath(path)))
    if check_existing([path], request.resume, request.force):
        return Summary(skipped=1)
    normals, with_normals = _normal_set(request, binding) if binding is not None else (None, False)
    methods = methods if binding is not None else ()
    worlds: list = []
    # write_npz reads `arrays` only after the chunks are exhausted, so the per-frame joint
    # transforms collected on the way go in with the small arrays.
    arrays: dict = {}

    def pieces():
        for chunk in stream.frames(skeleton, motion, binding, methods, normals, request.chunk_frames):
            worlds.append(chunk.joint_world)
            piece = {}
            for method, (points, turned) in chunk.skinned.items():
                piece[f"vertices_{method}"] = points
                if turned is not None:
                    piece[f"normals_{method}"] = turned
            progress(len(chunk.frame_numbers))
            yield piece
        rig = binding.rig(skeleton) if binding is not None else skeleton
        bind_world = binding.bind_world if binding is not None else bind_pose(skeleton)[0]
        arrays.update(skeleton_arrays(rig.names, rig.parents, np.concatenate(worlds), bind_world,
                                      motion.frame_numbers, motion.fps, rig.length_unit, rig.lengths))
        if binding is not None:
            mesh = binding.mesh
            arrays.update(rest_vertices=mesh.vertices, faces=triangulate(mesh.face_offsets, mesh.face_vertices),
                          influence_joints=binding.weights.joints, influence_weights=binding.weights.weights)

    chunked = {}
    for method in methods:
        chunked[f"vertices_{method}"] = (np.float32, (binding.mesh.n_vertices, 3))
        if with_normals:
            chunked[f"normals_{method}"] = (np.float32, (binding.mesh.n_vertices, 3))
    write_npz(path, arrays, chunked=chunked, chunks=pieces())
    return Summary(files=1, bytes=os.path.getsize(path))


# ------------------------------------------------------------------------------------ render


@dataclass(frozen=True)
class RenderRequest:
    """A render as the chain asked for it: ``path`` ending .mp4 / .gif, or a directory of PNGs."""

    path: str
    size: tuple = (640, 480)
    view: str = "front"
    camera: str = "follow"
    focus: str | None = None
    diff: bool = False
    skeleton: bool = False
    every: int = 1
    fps: float | None = None
    gl: str = "osmesa"
    resume: bool = False
    force: bool = False
    chunk_frames: int | None = None


VIDEO_EXTENSIONS = (".mp4", ".gif")


def render_frames(request: RenderRequest, skeleton, motion, binding, methods: tuple, progress=None) -> Summary:
    """Render the skinned frames, one panel per method (plus a difference panel), to a video or
    a directory of ``frame_{frame:05d}.png``; returns what was written."""
    from skinning.exchange.video import GIF_MAX_FPS, VideoWriter
    from skinning.render import Renderer

    if binding is None or not methods:
        raise MocapskinError("'render' needs skinned frames: put 'bind MESH skin' before it "
                             "(stages run in the order parse -> bind -> skin -> render)")
    if request.every < 1:
        raise MocapskinError(f"--every must be at least 1, got {request.every}")
    if request.diff and len(methods) < 2:
        raise MocapskinError("render --diff compares two methods: use 'skin' (lbs and dqbs) or "
                             "'skin --method lbs --method dqbs'")
    progress = progress or (lambda n: None)
    started = time.perf_counter()
    motion = motion.select(np.arange(0, motion.n_frames, request.every))
    steps = np.diff(motion.frame_numbers)
    fps = request.fps or motion.fps / (float(np.median(steps)) if steps.size else 1.0)
    focus = None
    if request.focus is not None:
        if request.focus not in skeleton.names:
            raise MocapskinError(f"--focus {request.focus!r}: no such joint (joints: {', '.join(skeleton.names)})")
        focus = skeleton.index(request.focus)
    unit_to_mm = 1000.0 * skeleton.metres_per_unit / binding.scale
    video = os.path.splitext(request.path)[1].lower() in VIDEO_EXTENSIONS
    warnings = ()
    if request.path.lower().endswith(".gif") and fps > GIF_MAX_FPS:
        every = int(-(-fps // GIF_MAX_FPS))
        warnings = (f"{request.path}: a GIF plays at most {GIF_MAX_FPS} fps, so these {fps:g} fps play "
                    f"{fps / GIF_MAX_FPS:.1f}x slow; render every {every}th frame (--every {every}) or an .mp4",)
    files = None
    if video:
        ensure_directory(os.path.dirname(os.path.abspath(request.path)))
        if check_existing([request.path], request.resume, request.force):
            return Summary(frames=motion.n_frames, skipped=1)
    else:
        files = FrameFiles(request.path, "png", "frame", ("render",), motion.frame_numbers, "frame_{frame:05d}.png",
                           resume=request.resume, force=request.force)
    labels = [m.upper() for m in methods]
    faces = triangulate(binding.mesh.face_offsets, binding.mesh.face_vertices)
    summary = Summary(frames=motion.n_frames)
    with contextlib.ExitStack() as stack:
        renderer = stack.enter_context(Renderer(
            faces, binding.mesh.n_vertices, labels, size=request.size, view=request.view, camera=request.camera,
            gl=request.gl, diff=request.diff, skeleton_overlay=request.skeleton,
            up=binding.up, facing=binding.facing, unit_to_mm=unit_to_mm))
        if request.camera == "fixed":
            low, high = _bounds(skeleton, motion, binding, methods, request.chunk_frames)
            renderer.fit_fixed(low, high)
        writer = stack.enter_context(VideoWriter(request.path, fps)) if video else None
        # Frames are encoded and written behind the rendering; entered after the writer, so it is
        # drained (or waited for) before the writer finishes or aborts.
        behind = stack.enter_context(Behind())
        first = motion.frame_numbers[0]
        for chunk in prefetch(stream.frames(skeleton, motion, binding, methods, None, request.chunk_frames)):
            for i, frame in enumerate(chunk.frame_numbers):
                if files is not None and not files.wanted("render", frame):
                    continue
                joints = chunk.joint_world[i, :, :3, 3]
                image = renderer.render_frame([chunk.skinned[m][0][i] for m in methods], int(frame),
                                              (frame - first) / motion.fps, joints=joints if request.skeleton else None,
                                              parents=skeleton.parents if request.skeleton else None,
                                              focus=None if focus is None else joints[focus])
                if writer is not None:
                    behind.submit(writer.append, image)
                else:
                    behind.submit(_write_png_frame, files, int(frame), image)
            progress(len(chunk.frame_numbers))
        behind.drain()
    if video:
        summary.files, summary.bytes = 1, os.path.getsize(request.path)
    else:
        summary.files, summary.bytes, summary.skipped = files.files, files.bytes, len(files.skip)
    summary.seconds = time.perf_counter() - started
    summary.warnings = warnings
    return summary


def _write_png_frame(files, frame: int, image: np.ndarray) -> None:
    from skinning.exchange.video import png_bytes

    files.write("render", frame, [png_bytes(image)])


def _bounds(skeleton, motion, binding, methods, chunk_frames) -> tuple:
    """Bounding box of every skinned vertex of the clip (a first pass, for a fixed camera)."""
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for chunk in stream.frames(skeleton, motion, binding, methods, None, chunk_frames):
        for points, _ in chunk.skinned.values():
            low = np.minimum(low, points.min(axis=(0, 1)))
            high = np.maximum(high, points.max(axis=(0, 1)))
    return low, high
