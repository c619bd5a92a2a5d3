"""The render stage as a sink of the one pass (:mod:`skinning.sinks`): :class:`RenderSink`.

Outputs: ``PATH.mp4`` (H.264), ``PATH.gif``, or a directory of ``frame_{frame:05d}.png``. A
video is one file: complete or absent, ``--resume`` keeps a complete one. PNG frames are one
file each: ``--resume`` draws only the missing ones, and they come out byte for byte as an
uninterrupted run would have made them, in every camera mode:

* the follow camera's smoothing is a function of every frame before (:class:`camera._Camera`),
  so the sink asks the pass for every frame up to the last it draws (``wanted``) and takes the
  ones it does not draw (complete already, or between ``--every`` frames) through
  :meth:`Renderer.advance`;
* the first frame's measurements (ground height, tile size, triangle winding) are taken on the
  job's first frame, drawn or not;
* clip-wide figures come from the prepass over the frames to render (complete or not): the
  fixed camera's box and the diff panels' colour-bar top (one per video: the largest distance
  from the reference method rounded up with :func:`camera.nice_ceiling`, or ``diff_max`` mm).

A frame's label shows its time in the clip, ``(frame_number - 1) / fps`` (frame 1 at 0 s).
Nothing is kept per frame (images go to ffmpeg or a PNG file as they are drawn, one worker
thread behind): memory is flat in the clip's length, except for a GIF (held until close).
"""

from __future__ import annotations

import contextlib
import math
import os

import numpy as np

from skinning.errors import MocapskinError
from skinning.render.camera import CAMERAS, VIEWS, nice_ceiling
from skinning.render.platform import PLATFORMS
from skinning.render.renderer import DIFF_FLOOR_MM
from skinning.sinks import Sink, Summary, check_cancelled, uneven_steps

VIDEO_EXTENSIONS = (".mp4", ".gif")
#: Extensions of image and video formats the render stage does not write: refused rather than
#: taken for a directory's name.
OTHER_EXTENSIONS = (".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".apng", ".png",
                    ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff")
PNG_PATTERN = "frame_{frame:05d}.png"
#: A panel's label per method where it is not the method's name in capitals.
PANEL_LABELS = {"cor": "CoR"}


class RenderSink(Sink):
    """Render the skinned frames, one panel per method side by side (plus a difference panel).

    Parameters
    ----------
    path : str
        ``*.mp4`` (H.264, yuv420p), ``*.gif``, or else a directory of ``frame_{frame:05d}.png``.
    size : (int, int)
        Width and height of one panel, at least 16 each (made even).
    view : str
        Camera direction relative to the character's facing in the bind pose
        (:data:`camera.VIEWS`); it does not turn with the character.
    camera : str
        ``"follow"``: the framing tracks the character's position and zoom, smoothed in time;
        ``"fixed"``: one framing for the whole clip (the box of every rendered frame, or of the
        ``focus`` joint's track).
    focus : str, optional
        A joint to centre on, close up, by name or role (``lradius`` or ``left_forearm`` for the elbow,
        ``lwrist`` or ``left_forearm_twist`` for the forearm).
    diff : bool
        Add a panel per method other than ``diff_ref``, colouring each vertex by its distance
        from ``diff_ref``'s positions (two methods: one panel, the second against the first).
    skeleton : bool
        Draw the bones over every panel.
    every : int
        Render every ``every``-th frame of the job (counted from its first).
    fps : float, optional
        Playback rate; None: the capture's rate over the rendered frames' step.
    gl : str
        ``"osmesa"`` or ``"egl"`` (:data:`platform.PLATFORMS`).
    resume, force : bool
        Keep complete outputs and write the rest / overwrite; without either, an existing
        output is an error.
    diff_max : float, optional
        The colour bar's top in mm; None: from the prepass (one scale for the whole render).
    diff_ref : str, optional
        The method the diff panels measure from; None: the first method of ``skin``.
    """

    needs_skin = True

    def __init__(self, path, size=(640, 480), view: str = "front", camera: str = "follow", focus: str | None = None,
                 diff: bool = False, skeleton: bool = False, every: int = 1, fps: float | None = None,
                 gl: str = "osmesa", resume: bool = False, force: bool = False, diff_max: float | None = None,
                 diff_ref: str | None = None):
        super().__init__()
        self.path = os.fspath(path)
        self.size = tuple(size)
        self.view, self.camera, self.focus = view, camera, focus
        self.diff, self.skeleton, self.every, self.fps = bool(diff), bool(skeleton), every, fps
        self.gl, self.resume, self.force, self.diff_max = gl, bool(resume), bool(force), diff_max
        self.diff_ref = diff_ref
        self.label = f"render {self.path}"
        self.video = os.path.splitext(self.path)[1].lower() in VIDEO_EXTENSIONS
        self.needs_prepass = camera == "fixed" or (self.diff and diff_max is None)
        self.files = None
        self._stack = None
        self._idle = True
        self._drawn = 0
        self._skipped = 0
        self._warnings = ()

    # --- before any work ---------------------------------------------------------------------

    def check(self) -> None:
        path = self.path
        if not path:
            raise MocapskinError("render needs a path: a .mp4 or .gif file, or a directory for PNG frames")
        extension = os.path.splitext(path)[1].lower()
        if extension in OTHER_EXTENSIONS:
            raise MocapskinError(f"render {path}: cannot write {extension} files; use .mp4, .gif, or a directory "
                                 "(PNG frames)")
        if isinstance(self.every, bool) or not isinstance(self.every, (int, np.integer)) or self.every < 1:
            raise MocapskinError(f"--every must be a whole number of at least 1, got {self.every!r}")
        if len(self.size) != 2 or any(int(s) < 16 for s in self.size):
            raise MocapskinError(f"--size: a panel must be at least 16x16 pixels, got {self.size}")
        if self.view not in VIEWS:
            raise MocapskinError(f"unknown view {self.view!r} (expected {', '.join(VIEWS)})")
        if self.camera not in CAMERAS:
            raise MocapskinError(f"unknown camera {self.camera!r} (expected {' or '.join(CAMERAS)})")
        if self.gl not in PLATFORMS:
            raise MocapskinError(f"unknown GL platform {self.gl!r} (expected {' or '.join(PLATFORMS)})")
        for name, value in (("--fps", self.fps), ("--diff-max", self.diff_max)):
            if value is not None and not (math.isfinite(float(value)) and float(value) > 0):
                raise MocapskinError(f"{name} must be a positive number, got {value}")
        if self.video:
            if os.path.isdir(path):
                raise MocapskinError(f"{path}: is a directory; render writes a {extension} file there")
            if os.path.lexists(path) and not (self.resume or self.force):
                raise MocapskinError(f"{path} already exists: use --force to overwrite, --resume to keep it")
        elif os.path.exists(path) and not os.path.isdir(path):
            raise MocapskinError(f"{path}: exists and is not a directory (render writes PNG frames into a "
                                 "directory; name a .mp4 or .gif for a video)")

    def plan(self, job) -> list:
        from skinning.exchange.sequence import FrameFiles, check_existing

        self._check_diff(job.methods)
        numbers = np.asarray(job.frame_numbers)
        rendered = numbers[::self.every]
        if not len(rendered):
            raise MocapskinError(f"render {self.path}: no frames to render")
        self._warnings = self._gif_warning(job, rendered) + (uneven_steps(rendered, self.label, "a video")
                                                             if self.video else ())
        if self.video:
            check_existing([self.path], self.resume, self.force)
            return [self.path]
        self.files = FrameFiles(self.path, "png", "frame", ("render",), rendered, PNG_PATTERN,
                                resume=self.resume, force=self.force)
        return list(self.files.names.values())

    def _check_diff(self, methods) -> int:
        """The index of the diff panels' reference method among ``methods``."""
        if self.diff_ref is not None and self.diff_ref not in methods:
            raise MocapskinError(f"render --diff-ref {self.diff_ref}: not a method of 'skin' ({', '.join(methods)}); "
                                 f"add 'skin --method {self.diff_ref}'")
        if self.diff_ref is not None and not self.diff:
            raise MocapskinError("render --diff-ref names the reference of the diff panels: add --diff")
        if self.diff and len(methods) < 2:
            raise MocapskinError("render --diff compares two methods: use 'skin' (lbs and dqbs) or "
                                 "'skin --method lbs --method dqbs'")
        return 0 if self.diff_ref is None else list(methods).index(self.diff_ref)

    def _playback_fps(self, job, rendered) -> float:
        if self.fps is not None:
            return float(self.fps)
        steps = np.diff(np.asarray(rendered, dtype=np.float64))
        return float(job.fps) / (float(np.median(steps)) if steps.size else 1.0)

    def _gif_warning(self, job, rendered) -> tuple:
        from skinning.exchange.video import GIF_MAX_FPS

        fps = self._playback_fps(job, rendered)
        if not self.path.lower().endswith(".gif") or fps <= GIF_MAX_FPS or len(rendered) < 2:
            return ()           # (one frame has no rate to play it at)
        slow = f"{self.path}: a GIF plays at most {GIF_MAX_FPS} fps, so these {fps:g} fps play " \
               f"{fps / GIF_MAX_FPS:.1f}x slow"
        if self.fps is not None:
            return (f"{slow}; use --fps {GIF_MAX_FPS} or less, or an .mp4",)
        every = int(-(-fps * self.every // GIF_MAX_FPS))       # of the job's frames, --every included
        return (f"{slow}; render every {_ordinal(every)} frame (--every {every}) or an .mp4",)

    # --- the pass ----------------------------------------------------------------------------

    def open(self, context) -> None:
        from skinning.exchange.atomic import sweep_stale
        from skinning.exchange.sequence import check_existing, ensure_directory
        from skinning.exchange.video import VideoWriter
        from skinning.geometry import triangulate
        from skinning.render.renderer import Renderer
        from skinning.threads import Behind

        job, binding, skeleton = context.job, context.binding, context.skeleton
        methods = tuple(context.methods)
        if binding is None or not methods:
            raise MocapskinError(f"'{self.label}' needs skinned frames: put 'bind MESH skin' before it")
        self._reference = self._check_diff(methods)
        self._focus = None
        if self.focus is not None:
            from skinning.roles import expand

            rig = binding.rig(skeleton)       # a name, or a role: left_forearm (the elbow), left_forearm_twist
            self._focus = expand([self.focus], rig.names, rig.roles, "--focus")[0]
        numbers = np.asarray(context.motion.frame_numbers)
        F = len(numbers)
        self._numbers, self._methods, self._capture_fps = numbers, methods, float(job.fps)
        self._parents = np.asarray(skeleton.parents) if self.skeleton else None
        rendered = np.zeros(F, dtype=bool)
        rendered[::self.every] = True
        self._rendered = rendered
        if self.files is None and not self.video:
            self.plan(job)
        if self.video:
            ensure_directory(os.path.dirname(os.path.abspath(self.path)))
            if check_existing([self.path], self.resume, self.force):
                missing = np.zeros(F, dtype=bool)
                self._skipped = 1
            else:
                missing = rendered.copy()
            sweep_stale([self.path])        # a dead writer's temporaries (live ones are kept)
        else:
            self.files.prepare()
            missing = rendered.copy()
            missing[rendered] = [self.files.wanted("render", f) for f in numbers[rendered]]
            self._skipped = len(self.files.skip)
        self._missing = missing
        todo = np.flatnonzero(missing)
        if not len(todo):                       # nothing to draw: no GL context, no prepass, no frames
            self.wanted = missing
            self.needs_prepass = False
            return
        self._idle = False
        if self.camera == "follow":             # every frame up to the last drawn: the camera's history
            self.wanted = np.arange(F) <= todo[-1]
        else:
            self.wanted = missing
        self._last = int(todo[-1])
        self._next = 0                          # the next frame the follow camera needs
        self._cursor = 0                        # where write() looks for the next frame number
        self._seen = 0                          # frames of the prepass so far
        self._low, self._high = np.full(3, np.inf), np.full(3, -np.inf)
        self._largest_mm = 0.0
        self._first_box = None
        self._ready = not self.needs_prepass
        self._unit_to_mm = 1000.0 * binding.metres_per_mesh_unit(skeleton)
        mesh = binding.mesh
        stack = contextlib.ExitStack()
        self._stack = stack
        try:
            self.renderer = stack.enter_context(Renderer(
                triangulate(mesh.face_offsets, mesh.face_vertices), mesh.n_vertices,
                [PANEL_LABELS.get(m, m.upper()) for m in methods],
                size=self.size, view=self.view, camera=self.camera, gl=self.gl, diff=self.diff,
                skeleton_overlay=self.skeleton, up=binding.up, facing=binding.facing, unit_to_mm=self._unit_to_mm,
                diff_max_mm=self.diff_max, diff_reference=self._reference))
            self.writer = None
            if self.video:
                fps = self._playback_fps(job, numbers[rendered])
                # the size now: ffmpeg starts on this thread, not on the worker's (see VideoWriter)
                self.writer = stack.enter_context(VideoWriter(self.path, fps, size=self.renderer.image_size))
            # Frames are encoded and written behind the drawing; entered after the writer, so it
            # is drained (or cancelled) before the writer finishes or aborts.
            self._behind = stack.enter_context(Behind())
        except BaseException:
            self._abandon()
            raise

    def prepass(self, chunk) -> None:
        if self._idle:
            return
        n = len(chunk.frame_numbers)
        start, self._seen = self._seen, self._seen + n
        points = [chunk.points[m] for m in self._methods]
        if start == 0:
            # the first frame's measurements, drawn or not: the winding, and the body's size
            # (the close-up's scale) for a fixed camera on a joint
            self.renderer.orient(points[0][0])
            self._first_box = (np.min([p[0].min(axis=0) for p in points], axis=0),
                               np.max([p[0].max(axis=0) for p in points], axis=0))
        rows = np.flatnonzero(self._rendered[start:start + n])
        if len(rows):
            if self.camera == "fixed" and self._focus is None:
                for p in points:
                    self._low = np.minimum(self._low, p[rows].min(axis=(0, 1)))
                    self._high = np.maximum(self._high, p[rows].max(axis=(0, 1)))
            elif self.camera == "fixed":
                track = chunk.joint_world[rows, self._focus, :3, 3]
                self._low = np.minimum(self._low, track.min(axis=0))
                self._high = np.maximum(self._high, track.max(axis=0))
            if self.diff and self.diff_max is None:
                ref = points[self._reference]
                for other in (p for k, p in enumerate(points) if k != self._reference):
                    for r in rows:
                        d = np.linalg.norm(other[r] - ref[r], axis=1).max(initial=0.0)
                        self._largest_mm = max(self._largest_mm, float(d) * self._unit_to_mm)
        if self._seen >= len(self._numbers):
            self._settle()

    def _settle(self) -> None:
        """The prepass's figures into the renderer (once, before the first frame is drawn)."""
        if self._ready:
            return
        self._ready = True
        r = self.renderer
        if self.diff and self.diff_max is None:
            r.diff_max_mm = nice_ceiling(max(self._largest_mm, DIFF_FLOOR_MM))
        if self.camera == "fixed" and np.isfinite(self._low).all():
            low, high = self._low.astype(np.float64), self._high.astype(np.float64)
            if self._focus is not None:
                r.measure(*self._first_box)
                half = r.close_up * r.body_height / 2
                low, high = low - half, high + half
            r.fit_fixed(low, high)

    def _locate(self, frame: int) -> int | None:
        """The job's index of ``frame``, the pass being a subsequence of the job's frames."""
        numbers, k = self._numbers, self._cursor
        while k < len(numbers) and numbers[k] != frame:
            k += 1
        if k == len(numbers):
            return None
        self._cursor = k + 1
        return k

    def write(self, chunk) -> None:
        if self._idle:
            return
        if not self._ready:
            raise MocapskinError(f"{self.label}: the prepass did not see every frame (the camera's box and the "
                                 "colour scale come from it)")
        renderer, behind = self.renderer, self._behind
        points = [chunk.points[m] for m in self._methods]
        for i, frame in enumerate(chunk.frame_numbers):
            check_cancelled()
            k = self._locate(int(frame))
            if k is None or k > self._last:
                continue
            follow = self.camera == "follow"
            if follow and k != self._next:
                raise MocapskinError(f"{self.label}: frame {self._numbers[self._next]} is missing from the pass "
                                     "(the follow camera needs every frame)")
            self._next = k + 1
            draw = self._missing[k]
            if not (draw or follow):
                continue
            panels = [p[i] for p in points]
            joints = chunk.joint_world[i, :, :3, 3]
            focus = None if self._focus is None else joints[self._focus]
            time_s = (float(frame) - 1.0) / self._capture_fps
            if not draw:
                renderer.advance(panels, int(frame), time_s, focus=focus)
                continue
            image = renderer.render_frame(panels, int(frame), time_s, focus=focus,
                                          joints=joints if self.skeleton else None, parents=self._parents)
            if self.writer is not None:
                behind.submit(self.writer.append, image)
            else:
                behind.submit(_write_png_frame, self.files, int(frame), image)
            self._drawn += 1

    def close(self) -> Summary:
        summary = Summary(label=self.label, skipped=self._skipped, warnings=self._warnings)
        if self._idle:
            return summary
        if self._drawn < int(self._missing.sum()):
            missing = self._numbers[self._missing][self._drawn]
            self.abort()
            raise MocapskinError(f"{self.label}: frame {missing} never came (the pass ended early)")
        stack, self._stack = self._stack, None
        stack.close()                   # drains the writes, finishes the video, frees the GL context
        summary.frames = self._drawn
        if self.video:
            summary.files, summary.bytes = 1, os.path.getsize(self.path)
        else:
            summary.files, summary.bytes = self.files.files, self.files.bytes
        return summary

    def abort(self) -> None:
        self._abandon()

    def _abandon(self) -> None:
        """Cancel pending writes, remove the video's temporary, free the GL context (idempotent).
        PNG frames already written are complete, and stay for ``--resume``."""
        stack, self._stack = self._stack, None
        if stack is not None:
            with contextlib.suppress(BaseException):
                stack.__exit__(MocapskinError, MocapskinError("aborted"), None)


def _write_png_frame(files, frame: int, image: np.ndarray) -> None:
    from skinning.exchange.video import png_bytes

    files.write("render", frame, [png_bytes(image)])


def _ordinal(n: int) -> str:
    """1st, 2nd, 3rd, 4th ... 11th, 12th, 13th, 21st."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"
