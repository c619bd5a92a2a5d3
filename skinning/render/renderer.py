"""The Renderer: skinned frames -> shaded images, panels side by side (one per method).

How a frame is made. Lighting (a key, a fill and a rim light fixed to the camera, plus ambient,
wrapped diffuse for soft terminators; :func:`camera.shade`) is evaluated per vertex in numpy
from smooth normals of the deformed positions, and pyrender only rasterises the lit colours with
its flat shader. Under OSMesa's llvmpipe (2 cores), a 640x480 panel of makehuman_body.obj over
the ground took 43 ms with pyrender's PBR shader and 9 ms flat; on a mesh this dense, per-vertex
and per-pixel diffuse look alike. Each frame the positions and colours are written into the
vertex buffers pyrender already holds (``glBufferSubData``), so neither the scene nor the GL
context is rebuilt; ``update="mesh"`` / ``"scene"`` rebuild the mesh nodes / the whole scene
instead (the same pixels, slower: for comparison).

A frame's picture depends on the frames before it only through the follow camera's smoothing
and the first frame's measurements (ground height, tile size, triangle winding): a frame that
is not drawn can still be taken through them with :meth:`Renderer.advance`, which is how a
resumed render reproduces an uninterrupted one byte for byte.

Dimensions: V vertices, T triangles, J joints, P panels. Positions are in mesh units; the diff
panel converts distances with ``unit_to_mm`` (metres: 1000).
"""

from __future__ import annotations

import math

import numpy as np

from skinning.errors import MocapskinError
from skinning.geometry import mesh_from_canonical, normal_accumulator, signed_volume
from skinning.geometry import vertex_normals as smooth_normals
from skinning.render import platform
from skinning.render.camera import (
    BACKGROUND,
    CAMERAS,
    GROUND_COLORS,
    GROUND_TILES,
    SKIN_COLOR,
    YFOV_DEG,
    _Camera,
    box_corners,
    even,
    nice_ceiling,
    project,
    shade,
    view_rotation,
)

UPDATES = ("in-place", "mesh", "scene")
TEXT_COLOR = (25, 25, 30)
LABEL_BACKGROUND = (250, 250, 252)
SKELETON_COLOR = (220, 50, 30)
#: The colour bar's smallest top (mm) when it comes from the distances themselves.
DIFF_FLOOR_MM = 1.0


class Renderer:
    """One offscreen GL context and one pyrender scene, reused for every frame.

    Parameters
    ----------
    faces : (T, 3) int
        Triangles (e.g. :func:`skinning.geometry.triangulate` of the mesh's faces).
    n_vertices : int
        V, the vertex count of every panel's positions.
    panels : list of str
        One label per panel (e.g. ``["LBS", "DQBS"]``); :meth:`render_frame` takes positions
        in this order.
    size : (int, int)
        Width and height of one panel in pixels, each rounded up to even.
    view : str
        ``"front"``, ``"side"``, ``"three-quarter"`` or ``"top"`` (:data:`camera.VIEWS`): the
        camera's direction relative to the character's facing in the bind pose (``up`` and
        ``facing``). It does not turn with the character; the follow camera tracks position and
        zoom only.
    camera : str
        ``"follow"``: the framing tracks the first panel's vertex centroid (or the focus point),
        smoothed over ``follow_seconds`` of ``time_s``; ``"fixed"``: one framing, from
        :meth:`fit_fixed` or else from the first frame's bounding box (focus points ignored).
    focus_points : (F, 3) float, optional
        A point per frame to centre on, in the order frames are advanced (a joint, for
        close-ups: the view then spans ``close_up`` times the character's height).
    gl : str
        ``"osmesa"`` (software, no GPU) or ``"egl"``: PYOPENGL_PLATFORM.
    diff : bool
        Add a panel per other panel colouring each vertex by its distance from the reference
        panel's positions (``diff_reference``; drawn at the reference's), with a colour bar in
        millimetres; two panels give one diff panel, the second's distance from the first.
    skeleton_overlay : bool
        Draw the joints given to :meth:`render_frame` over every panel.
    up, facing : str, int
        The mesh's up axis (``"y"`` or ``"z"``) and whether the character faces +Z of the
        canonical frame (1) or -Z (-1) in the bind pose, as :class:`skinning.types.Binding` has them.
    unit_to_mm : float
        Millimetres per mesh unit, for the diff panel (metres: 1000).
    diff_max_mm : float, optional
        The colour bar's top, one for a whole video (:class:`RenderSink` sets it from its
        prepass); None: each frame's own largest distance rounded up to 1, 2, 2.5, 5 x 10^k
        (at least :data:`DIFF_FLOOR_MM`). May be set between frames.
    colormap : str
        A matplotlib colormap name for the diff panel.
    ground : bool
        Draw a checkered ground plane at ``ground_height`` along ``up`` (None: the lowest point
        of :meth:`measure`'s box: :meth:`fit_fixed`'s, or the first frame's).
    update : str
        ``"in-place"`` (overwrite vertex buffers), ``"mesh"`` (new mesh nodes each frame) or
        ``"scene"`` (a new scene each frame): the same pixels, for comparing speed.
    diff_reference : int
        The panel the diff panels measure from (default the first).
    """

    def __init__(self, faces, n_vertices: int, panels, size=(640, 480), view: str = "front",
                 camera: str = "follow", focus_points=None, gl: str = "osmesa", diff: bool = False,
                 skeleton_overlay: bool = False, *, up: str = "y", facing: int = 1, unit_to_mm: float = 1000.0,
                 diff_max_mm: float | None = None, colormap: str = "viridis", ground: bool = True,
                 ground_height: float | None = None, follow_seconds: float = 0.3, zoom_seconds: float = 1.0,
                 close_up: float = 0.3, update: str = "in-place", diff_reference: int = 0):
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0 or not np.issubdtype(faces.dtype, np.integer):
            raise MocapskinError(f"faces must be a non-empty (T, 3) integer array, got {faces.shape} {faces.dtype}")
        self.n_vertices = int(n_vertices)
        if faces.min() < 0 or faces.max() >= self.n_vertices:
            raise MocapskinError(f"faces use vertices {faces.min()}..{faces.max()} of {self.n_vertices}")
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.panels = [str(p) for p in panels]
        if not self.panels:
            raise MocapskinError("nothing to render: no panels")
        if diff and len(self.panels) < 2:
            raise MocapskinError("the diff panel needs two panels to compare")
        if not 0 <= int(diff_reference) < len(self.panels):
            raise MocapskinError(f"diff reference {diff_reference} is not one of the {len(self.panels)} panels")
        self.diff_reference = int(diff_reference)
        #: The panels compared with the reference, one diff panel each (in panel order).
        self._compared = [k for k in range(len(self.panels)) if k != self.diff_reference] if diff else []
        if camera not in CAMERAS:
            raise MocapskinError(f"unknown camera {camera!r} (expected {' or '.join(CAMERAS)})")
        if update not in UPDATES:
            raise MocapskinError(f"unknown update {update!r} (expected {', '.join(UPDATES)})")
        width, height = (int(s) for s in size)
        if width < 16 or height < 16:
            raise MocapskinError(f"panel size {width}x{height} is too small (at least 16x16)")
        self.width, self.height = even(width), even(height)
        self.diff, self.skeleton_overlay, self.update = bool(diff), bool(skeleton_overlay), update
        self.unit_to_mm, self.diff_max_mm = float(unit_to_mm), diff_max_mm
        self.focus_points = None if focus_points is None else np.asarray(focus_points, dtype=np.float64)
        self.close_up = float(close_up)
        self.gl = gl
        self.rotation = view_rotation(view, up, facing)
        self.axes = mesh_from_canonical(up, facing)           # columns: the character's left, up, front
        self.up_axis = self.axes[:, 1]
        self.yfov = math.radians(YFOV_DEG)
        self._camera = _Camera(camera, self.rotation, self.width / self.height, self.yfov, follow_seconds,
                               zoom_seconds)
        self._ground_wanted, self._ground_height = bool(ground), ground_height
        self.body_height = None
        self._tile = None
        self._oriented = False
        self._frames = 0
        self._accumulator = normal_accumulator(self.faces, self.n_vertices)
        self._lut = _colormap_lut(colormap) if self.diff else None
        self._font = None
        self._closed = True

        self._pr = platform.load_pyrender(gl)
        from OpenGL import GL

        self._GL = GL
        try:
            self._offscreen = platform._new_offscreen(self._pr, self.width, self.height)
        except MocapskinError:
            raise
        except MemoryError:
            raise MocapskinError(f"not enough memory for a {self.width}x{self.height} frame: "
                                 "use a smaller --size") from None
        except Exception as error:  # ctypes, GLError, AssertionError, RuntimeError, ... from the platform
            raise MocapskinError(platform.no_context_message(gl, platform.reason(error))) from None
        self._closed = False
        self._material = self._pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0))
        # One mesh per panel (and the diff panel), then the ground once its size is known; each
        # as [x y z | r g b a] per vertex, the layout pyrender gives positions with colours.
        self._n_panels = len(self.panels) + len(self._compared)
        self._data = [np.ones((self.n_vertices, 7), dtype=np.float32) for _ in range(self._n_panels)]
        self._triangles = [self.faces] * self._n_panels
        self._ground = None             # (positions (G, 3), checker colours (G, 3)) about the origin
        self._scene = None
        self._nodes = []
        self._camera_node = None
        if update != "scene":
            self._build_scene()

    @property
    def image_size(self) -> tuple:
        """(width, height) of :meth:`render_frame`'s images: the panels side by side."""
        return self.width * self._n_panels, self.height

    # --- scene -------------------------------------------------------------------------------

    def _node(self, k: int):
        """A new scene node for mesh ``k``, made from ``self._data[k]``."""
        data = self._data[k]
        primitive = self._pr.Primitive(positions=data[:, :3], color_0=data[:, 3:7], indices=self._triangles[k],
                                       material=self._material)
        return self._scene.add(self._pr.Mesh([primitive]), name=f"mesh{k}")

    def _build_scene(self) -> None:
        pr = self._pr
        self._scene = pr.Scene(bg_color=(*BACKGROUND, 1.0))
        self._nodes = [self._node(k) for k in range(len(self._data))]
        self._camera_node = self._scene.add(pr.PerspectiveCamera(yfov=self.yfov, aspectRatio=self.width / self.height),
                                            pose=np.eye(4))

    def _add_ground(self) -> None:
        """A square of GROUND_TILES x GROUND_TILES checkers about the origin, normal to up; its
        positions and fading colours are set each frame by :meth:`_place_ground`."""
        n, tile = GROUND_TILES, self._tile
        left, front = self.axes[:, 0], self.axes[:, 2]
        i, j = (a.reshape(-1) for a in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
        corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
        a = (i[:, None] + corners[:, 0] - n / 2) * tile                      # n^2 x 4
        b = (j[:, None] + corners[:, 1] - n / 2) * tile
        positions = (a[..., None] * left + b[..., None] * front).reshape(-1, 3)
        base = 4 * np.arange(n * n)[:, None]
        # left x front = -up (right-handed axes): corners 0, 2, 1 wind counter-clockwise from above
        triangles = np.concatenate([base + [0, 2, 1], base + [0, 3, 2]], axis=0)
        checker = np.repeat(np.array(GROUND_COLORS)[(i + j) % 2], 4, axis=0)
        self._ground = (positions, checker)
        self._data.append(np.ones((positions.shape[0], 7), dtype=np.float32))
        self._triangles.append(triangles)
        if self._scene is not None:
            self._nodes.append(self._node(len(self._data) - 1))

    def _place_ground(self, centre: np.ndarray) -> None:
        """Move the ground under ``centre`` in steps of two tiles (so the checkers stay put) and
        fade it into the background with the distance from ``centre`` (smoothly: no pop at a step)."""
        positions, checker = self._ground
        step = 2 * self._tile
        along = centre - self.up_axis * (centre @ self.up_axis)
        world = positions + (np.round(along / step) * step + self.up_axis * self._ground_height)
        radius = np.linalg.norm(world - (along + self.up_axis * self._ground_height), axis=1)
        half = (GROUND_TILES / 2 - 1) * self._tile                   # the nearest an edge can be
        fade = np.clip((radius / half - 0.35) / 0.6, 0.0, 1.0)[:, None]
        data = self._data[-1]
        data[:, :3] = world
        data[:, 3:6] = (1 - fade) * checker + fade * np.array(BACKGROUND)

    # --- what the first frame fixes ---------------------------------------------------------

    def fit_fixed(self, bounds_min, bounds_max) -> None:
        """Frame the box ``[bounds_min, bounds_max]`` ((3,) float each: the vertices of every
        frame to come) once, for ``camera="fixed"``; it also sets the ground's height unless
        :meth:`measure` came first."""
        bounds_min = np.asarray(bounds_min, dtype=np.float64)
        bounds_max = np.asarray(bounds_max, dtype=np.float64)
        self._camera.fit(bounds_min, bounds_max)
        self.measure(bounds_min, bounds_max)

    def measure(self, box_min, box_max) -> None:
        """Fix the sizes the whole sequence shares from the box ``[box_min, box_max]`` ((3,)
        float each; the first frame's, or :meth:`fit_fixed`'s): the character's height (the
        close-up's scale), the ground's height and its tile size. Later calls do nothing."""
        if self.body_height is not None:
            return
        box_min, box_max = np.asarray(box_min, dtype=np.float64), np.asarray(box_max, dtype=np.float64)
        heights = box_corners(box_min, box_max) @ self.up_axis
        self.body_height = max(float(np.ptp(heights)), float(np.linalg.norm(box_max - box_min)) / 3, 1e-9)
        if self._ground_height is None:
            self._ground_height = float(heights.min())
        self._tile = nice_ceiling(self.body_height / 4)
        if self._ground_wanted:
            self._add_ground()

    def orient(self, vertices) -> None:
        """Wind the triangles outwards (counter-clockwise seen from outside), judged by the sign
        of the volume they enclose at ``vertices`` ((V, 3) float: the first frame's): back faces
        are culled, and normals follow the winding. Later calls do nothing."""
        if self._oriented:
            return
        self._oriented = True
        vertices = np.asarray(vertices, dtype=np.float64)
        if signed_volume(vertices - vertices.mean(axis=0), self.faces) >= 0:
            return
        self.faces = np.ascontiguousarray(self.faces[:, ::-1])
        self._triangles[:self._n_panels] = [self.faces] * self._n_panels
        if self._scene is not None:
            for k in range(self._n_panels):
                self._scene.remove_node(self._nodes[k])
                self._nodes[k] = self._node(k)

    # --- per frame ---------------------------------------------------------------------------

    def _upload(self, k: int) -> None:
        """Put ``self._data[k]`` into mesh ``k``'s vertex buffer."""
        data = self._data[k]
        if self.update == "scene":
            return                      # the new scene's primitives were made from the data
        if self.update == "mesh":       # a new node; pyrender frees the old one's buffers at the next render
            self._scene.remove_node(self._nodes[k])
            self._nodes[k] = self._node(k)
            return
        mesh = self._nodes[k].mesh
        primitive = mesh.primitives[0]
        if primitive._in_context():
            # pyrender has no API for this (its issue #43): the primitive's first buffer holds
            # [positions | colours] interleaved, as _add_to_context laid it out; overwrite it.
            GL = self._GL
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, primitive._buffers[0])
            GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, data.nbytes, data)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
        else:                           # before the first render: pyrender uploads these itself
            primitive.positions = data[:, :3]
            primitive.color_0 = data[:, 3:7]
        mesh._bounds = primitive._bounds = None          # bounds are cached per mesh and primitive

    def _draw(self, k: int) -> np.ndarray:
        """(H, W, 3) uint8: the scene with panel ``k``'s mesh and the ground visible."""
        for i, node in enumerate(self._nodes):
            node.mesh.is_visible = i == k or i >= self._n_panels
        offscreen = self._offscreen
        flags = self._pr.RenderFlags.FLAT
        if offscreen._platform.supports_framebuffers():
            color, _ = offscreen.render(self._scene, flags)
            return color
        # OSMesa: OffscreenRenderer.render would also read back and linearise the depth buffer,
        # ~10% of a frame; call its Renderer and read only colour.
        offscreen._platform.make_current()
        offscreen._renderer.render(self._scene, flags)
        return offscreen._renderer.read_color_buf()

    def _positions(self, panels_vertices, frame_number) -> list:
        """The panels' positions as P (V, 3) float32, checked."""
        if self._closed:
            raise MocapskinError("the renderer is closed")
        if len(panels_vertices) != len(self.panels):
            raise MocapskinError(f"expected {len(self.panels)} panels of vertices ({', '.join(self.panels)}), "
                                 f"got {len(panels_vertices)}")
        positions = []
        for label, v in zip(self.panels, panels_vertices):
            v = np.asarray(v, dtype=np.float32)
            if v.shape != (self.n_vertices, 3):
                raise MocapskinError(f"panel {label}: expected ({self.n_vertices}, 3) positions, got {v.shape}")
            if not np.isfinite(v).all():
                raise MocapskinError(f"panel {label}: frame {frame_number} has NaN or infinite positions")
            positions.append(v)
        return positions

    def _advance(self, positions: list, time_s: float, focus) -> np.ndarray:
        """The first frame's measurements, then the camera through this frame: its pose (4, 4)."""
        box_min = np.min([v.min(axis=0) for v in positions], axis=0).astype(np.float64)
        box_max = np.max([v.max(axis=0) for v in positions], axis=0).astype(np.float64)
        self.orient(positions[0])
        self.measure(box_min, box_max)
        if focus is None and self.focus_points is not None:
            focus = self.focus_points[min(self._frames, len(self.focus_points) - 1)]
        if focus is not None:
            target = np.asarray(focus, dtype=np.float64).reshape(3)
            half = self.close_up * self.body_height / 2
            box_min, box_max = target - half, target + half
        else:
            target = positions[0].mean(axis=0, dtype=np.float64)
        self._frames += 1
        return self._camera.update(box_min, box_max, target, float(time_s))

    def advance(self, panels_vertices, frame_number: int, time_s: float, focus=None) -> np.ndarray:
        """Take a frame through the camera and the first frame's measurements without drawing it
        (a frame skipped by ``--every`` or already on disk), so that the frames drawn after it
        are the same as when it is drawn. Parameters as :meth:`render_frame`; returns the
        frame's camera pose (4, 4) float64."""
        return self._advance(self._positions(panels_vertices, frame_number), time_s, focus)

    def render_frame(self, panels_vertices, frame_number: int, time_s: float, joints=None, parents=None,
                     focus=None) -> np.ndarray:
        """Render one frame: the panels side by side, labelled.

        Parameters
        ----------
        panels_vertices : list of P (V, 3) float
            Positions per panel, in ``panels`` order, mesh coordinates.
        frame_number : int
            Shown in each panel's corner.
        time_s : float
            The frame's time in the clip, shown, and the clock of the follow camera
            (:class:`RenderSink` passes ``(frame_number - 1) / fps``: frame 1 at 0 s).
        joints : (J, 3) float, optional
            Joint positions (mesh coordinates) for the skeleton overlay.
        parents : (J,) int, optional
            Parent of each joint (-1 for a root): bones are drawn to the parent.
        focus : (3,) float, optional
            The point to centre on this frame (else the next row of ``focus_points``, if any).

        Returns
        -------
        image : (H, W * (P + D), 3) uint8, D the diff panels (P - 1 with ``diff``, else 0)
        """
        positions = self._positions(panels_vertices, frame_number)
        camera_pose = self._advance(positions, time_s, focus)

        normals = [smooth_normals(v, self.faces, self._accumulator) for v in positions]
        for k, v in enumerate(positions):
            self._data[k][:, :3] = v
            self._data[k][:, 3:6] = shade(normals[k], SKIN_COLOR, self.rotation)
        top_mm = None
        if self.diff:
            ref = self.diff_reference
            distances_mm = [np.linalg.norm(positions[k] - positions[ref], axis=1) * self.unit_to_mm
                            for k in self._compared]
            top_mm = self._diff_top(np.concatenate(distances_mm))
            for d, distance in enumerate(distances_mm):
                index = np.clip(distance * ((len(self._lut) - 1) / top_mm), 0, len(self._lut) - 1).astype(np.int64)
                data = self._data[len(self.panels) + d]
                data[:, :3] = positions[ref]
                data[:, 3:6] = shade(normals[ref], self._lut[index], self.rotation)
        if self._ground is not None:
            self._place_ground(self._camera.centre)
        if self.update == "scene":
            self._build_scene()
        self._offscreen._platform.make_current()        # for the buffer uploads
        for k in range(len(self._data)):
            self._upload(k)
        self._scene.set_pose(self._camera_node, camera_pose)
        camera = self._camera_node.camera
        camera.znear = max(self._camera.distance * 0.05, 1e-6)
        camera.zfar = self._camera.distance * 4 + self._tile * GROUND_TILES

        W = self.width
        image = np.empty((self.height, W * self._n_panels, 3), dtype=np.uint8)
        for k in range(self._n_panels):
            image[:, k * W:(k + 1) * W] = self._draw(k)
        return self._annotate(image, frame_number, time_s, camera_pose, joints, parents, top_mm)

    def _diff_top(self, distances_mm: np.ndarray) -> float:
        """The colour bar's top in mm: ``diff_max_mm``, else this frame's own (no running maximum:
        a sequence's frames would then depend on the order they are drawn in)."""
        if self.diff_max_mm is not None:
            return float(self.diff_max_mm)
        return nice_ceiling(max(float(distances_mm.max(initial=0.0)), DIFF_FLOOR_MM))

    # --- 2D overlays -------------------------------------------------------------------------

    def _annotate(self, image, frame_number, time_s, camera_pose, joints, parents, top_mm) -> np.ndarray:
        """Labels, the skeleton and the colour bar, drawn panel by panel (nothing spills over)."""
        from PIL import Image, ImageDraw

        if self._font is None:
            self._font = _font(max(10, round(self.height / 34)))
        font, W, H = self._font, self.width, self.height
        labels = list(self.panels)
        labels += [f"|{self.panels[k]} - {self.panels[self.diff_reference]}|" for k in self._compared]
        pad = max(3, H // 120)
        corner = f"frame {int(frame_number)}   {float(time_s):.3f} s"
        for k, label in enumerate(labels):
            picture = Image.fromarray(np.ascontiguousarray(image[:, k * W:(k + 1) * W]), "RGB")
            draw = ImageDraw.Draw(picture)
            if self.skeleton_overlay and joints is not None:
                self._draw_skeleton(draw, camera_pose, joints, parents)
            _label(draw, (pad, pad), label, font, pad)
            _label(draw, (pad, H - 3 * pad - _text_bottom(draw, corner, font)), corner, font, pad)
            if k >= len(self.panels):
                self._colour_bar(picture, draw, top_mm, font, pad)
            image[:, k * W:(k + 1) * W] = np.asarray(picture)
        return image

    def _draw_skeleton(self, draw, camera_pose, joints, parents) -> None:
        pixels = project(np.asarray(joints, dtype=np.float64).reshape(-1, 3), camera_pose, self.yfov, self.width,
                         self.height)
        width = max(2, self.height // 200)
        if parents is not None:
            for j, p in enumerate(np.asarray(parents, dtype=np.int64)):
                if p >= 0 and np.isfinite(pixels[[j, p]]).all():
                    (xa, ya), (xb, yb) = pixels[p], pixels[j]
                    draw.line([(xa, ya), (xb, yb)], fill=SKELETON_COLOR, width=width)
        r = width + 1
        for x, y in pixels[np.isfinite(pixels).all(axis=1)]:
            draw.ellipse([x - r, y - r, x + r, y + r], fill=SKELETON_COLOR)

    def _colour_bar(self, picture, draw, top_mm: float, font, pad: int) -> None:
        from PIL import Image

        (left, top, right, bottom), ticks = colour_bar_layout(draw, top_mm, font, pad, self.width, self.height)
        n = bottom - top
        ramp = self._lut[np.linspace(len(self._lut) - 1, 0, n).round().astype(np.int64)]   # the maximum on top
        column = (ramp * 255 + 0.5).astype(np.uint8)
        picture.paste(Image.fromarray(np.ascontiguousarray(np.repeat(column[:, None, :], right - left, axis=1)),
                                      "RGB"), (left, top))
        draw.rectangle([left - 1, top - 1, right, bottom], outline=TEXT_COLOR)
        for y, text, xy in ticks:
            draw.line([(right, y), (right + pad, y)], fill=TEXT_COLOR)
            draw.text(xy, text, fill=TEXT_COLOR, font=font)

    # --- lifetime ----------------------------------------------------------------------------

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._offscreen.delete()
            except Exception:  # noqa: S110  the context is already gone: nothing left to free
                pass

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def colour_bar_layout(draw, top_mm: float, font, pad: int, width: int, height: int) -> tuple:
    """Where the diff panel's colour bar and its labels go in a ``width`` x ``height`` panel.

    The bar's left edge leaves room for the widest of the three labels (0, half and the top),
    so every label lies inside the panel with a margin of ``pad``.

    Returns
    -------
    bar : (left, top, right, bottom) int
        The ramp's pixels, columns ``left:right``, rows ``top:bottom`` (the top value at the top).
    ticks : list of (y float, text str, (x, y) float)
        Per label: its tick's row, its text and where :meth:`ImageDraw.text` puts it.
    """
    bar_w, top, bottom = max(8, width // 48), height // 6, height - height // 6
    texts = [f"{top_mm * fraction:g} mm" for fraction in (0.0, 0.5, 1.0)]
    # tick (pad), gap (pad), the text, margin (pad); x1 of a box from the origin includes any bearing
    widest = max(int(math.ceil(draw.textbbox((0, 0), t, font=font)[2])) for t in texts)
    left = width - bar_w - 3 * pad - widest
    ticks = []
    for fraction, text in zip((0.0, 0.5, 1.0), texts):
        y = bottom - fraction * (bottom - top)
        _, y0, _, y1 = draw.textbbox((0, 0), text, font=font)
        # centred by its box: the bitmap font of Pillow < 10.1 takes no anchor
        ticks.append((y, text, (left + bar_w + 2 * pad, y - (y0 + y1) / 2)))
    return (left, top, left + bar_w, bottom), ticks


def _colormap_lut(name: str) -> np.ndarray:
    """(256, 3) float32 RGB of a matplotlib colormap."""
    try:
        from matplotlib import colormaps
    except ImportError:
        raise MocapskinError("the diff panel needs matplotlib: pip install matplotlib") from None
    try:
        cmap = colormaps[name]
    except KeyError:
        raise MocapskinError(f"unknown colormap {name!r} (a matplotlib name: viridis, magma, turbo, ...)") from None
    return np.asarray(cmap(np.linspace(0.0, 1.0, 256))[:, :3], dtype=np.float32)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: only the fixed bitmap font
        return ImageFont.load_default()


def _text_bottom(draw, text: str, font) -> int:
    return int(math.ceil(draw.textbbox((0, 0), text, font=font)[3]))


def _label(draw, xy, text: str, font, pad: int) -> None:
    """``text`` on a light box whose top-left corner is ``xy``."""
    x, y = xy
    _, _, x1, y1 = draw.textbbox((x + pad, y + pad), text, font=font)
    draw.rectangle([x, y, x1 + pad, y1 + pad], fill=LABEL_BACKGROUND)
    draw.text((x + pad, y + pad), text, fill=TEXT_COLOR, font=font)
