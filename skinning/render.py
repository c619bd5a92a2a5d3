"""The render stage: skinned frames -> shaded images, panels side by side (one per method).

The only module that imports pyrender / OpenGL, and only inside :func:`load_pyrender` (called
by :class:`Renderer`): importing this module costs nothing, so the CLI can import it eagerly.
PyOpenGL picks its platform from ``PYOPENGL_PLATFORM`` when it is first imported, which is why
the variable is set there, just before the import.

Two known traps of pyrender 0.1.45 are handled there, in one place:

* it pins PyOpenGL==3.1.0, whose OSMesa binding lacks ``OSMesaCreateContextAttribs``; the
  Makefile installs pyrender with ``--no-deps`` and PyOpenGL>=3.1.5, and an older PyOpenGL is
  refused with a message saying so;
* it uses ``np.infty`` (``Mesh.bounds``), which NumPy 2 removed; the alias is restored when absent.

How a frame is made. Lighting (a key, a fill and a rim light fixed to the camera, plus ambient,
wrapped diffuse for soft terminators) is evaluated per vertex in numpy from smooth normals of
the deformed positions, and pyrender only rasterises the lit colours with its flat shader.
Under OSMesa's llvmpipe (2 cores), a 640x480 panel of makehuman_body.obj over the ground took
43 ms with pyrender's PBR shader and 9 ms flat; on a mesh this dense, per-vertex and per-pixel
diffuse look alike. Each frame the positions and colours are written into the vertex buffers pyrender
already holds (``glBufferSubData``), so neither the scene nor the GL context is rebuilt;
``update="mesh"`` / ``"scene"`` rebuild the mesh nodes / the whole scene instead (the same
pixels, slower: for comparison).

Dimensions: V vertices, T triangles, J joints, P panels. Positions are in mesh units; the diff
panel converts distances with ``unit_to_mm`` (metres: 1000).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from skinning.errors import MocapskinError
from skinning.geometry import mesh_from_canonical, normal_accumulator, signed_volume
from skinning.geometry import vertex_normals as smooth_normals

#: PYOPENGL_PLATFORM values and the Debian package that provides each one's library.
PLATFORMS = {
    "osmesa": "libosmesa6",
    "egl": "libegl1 and a GPU driver's EGL (libnvidia-gl-* for NVIDIA, libegl-mesa0 for Mesa)",
}
#: The shared libraries PyOpenGL loads for each platform (for messages).
LIBRARIES = {"osmesa": "libOSMesa.so", "egl": "libEGL.so / libOpenGL.so"}
#: Oldest PyOpenGL whose OSMesa binding has OSMesaCreateContextAttribs.
MIN_PYOPENGL = (3, 1, 5)
#: Camera directions: (azimuth from the character's front towards its left, elevation), degrees.
VIEWS = {"front": (0.0, 8.0), "side": (90.0, 8.0), "three-quarter": (40.0, 18.0), "top": (0.0, 90.0)}
CAMERAS = ("follow", "fixed")
UPDATES = ("in-place", "mesh", "scene")

YFOV_DEG = 35.0
MARGIN = 1.15                      # framed extent / the box's extent (room for the zoom's lag)
ZOOM_OUT_SECONDS = 0.05            # time constant of the follow camera's zooming out
SKIN_COLOR = (0.80, 0.64, 0.54)
BACKGROUND = (0.94, 0.95, 0.97)
GROUND_COLORS = ((0.83, 0.84, 0.86), (0.74, 0.75, 0.78))
GROUND_TILES = 24                  # tiles along a side of the ground plane (llvmpipe pays per triangle)
#: Directional lights, fixed to the camera: (direction towards the light in camera axes, x right,
#: y up, z towards the viewer; intensity). Key from the upper left, fill from the right, rim behind.
LIGHTS = (((-0.45, 0.55, 0.70), 0.72), ((0.70, 0.05, 0.70), 0.26), ((0.0, 0.55, -0.85), 0.30))
AMBIENT = 0.26
WRAP = 0.3                         # wrapped diffuse: (n.l + WRAP) / (1 + WRAP), a softer terminator
SPECULAR = (0.10, 24.0)            # Blinn highlight of the key light: strength, exponent
TEXT_COLOR = (25, 25, 30)
LABEL_BACKGROUND = (250, 250, 252)
SKELETON_COLOR = (220, 50, 30)


def _version(text: str) -> tuple:
    """'3.1.10' -> (3, 1, 10): compared as numbers, since '3.1.10' < '3.1.5' as strings."""
    parts = []
    for piece in str(text).split("."):
        digits = ""
        for c in piece:
            if not c.isdigit():
                break
            digits += c
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


def check_pyopengl(version: str) -> None:
    """Raise MocapskinError unless PyOpenGL ``version`` is at least :data:`MIN_PYOPENGL`."""
    if _version(version) < MIN_PYOPENGL:
        need = ".".join(map(str, MIN_PYOPENGL))
        raise MocapskinError(f"PyOpenGL {version} is too old for offscreen rendering (its OSMesa binding lacks "
                             f"OSMesaCreateContextAttribs; pyrender 0.1.45 pins 3.1.0): run 'make setup', which "
                             f"installs PyOpenGL>={need} and pyrender with --no-deps")


def no_context_message(gl: str, reason: str) -> str:
    """The one-line message for a GL context that cannot be created."""
    reason = " ".join(str(reason).split())[:200] or "unknown error"
    package = PLATFORMS[gl]
    return (f"cannot create an offscreen OpenGL context (PYOPENGL_PLATFORM={gl}: {reason}); "
            f"install the Debian package {package} (apt-get install {package.split()[0]})")


def load_pyrender(gl: str = "osmesa"):
    """Import pyrender for platform ``gl`` (``"osmesa"`` or ``"egl"``) and return the module.

    Sets ``PYOPENGL_PLATFORM`` first, checks PyOpenGL's version and restores ``np.infty``.
    Raises MocapskinError when PyOpenGL was already imported for another platform in this
    process, is too old, or its GL library cannot be loaded.
    """
    if gl not in PLATFORMS:
        raise MocapskinError(f"unknown GL platform {gl!r} (expected {' or '.join(PLATFORMS)})")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL.platform" in sys.modules and current != gl:
        raise MocapskinError(f"OpenGL is already loaded in this process for platform {current or 'default'}; "
                             f"cannot switch to {gl}")
    os.environ["PYOPENGL_PLATFORM"] = gl
    try:
        import OpenGL
    except ImportError:
        raise MocapskinError("rendering needs PyOpenGL and pyrender: run 'make setup'") from None
    check_pyopengl(OpenGL.__version__)
    # pyrender 0.1.45 uses np.infty (Mesh.bounds), an alias NumPy 2 removed: put it back, only
    # when missing, before pyrender is imported.
    if not hasattr(np, "infty"):
        np.infty = np.inf
    _probe_libraries(gl)
    try:
        import pyrender
    except ModuleNotFoundError as error:
        if (error.name or "").split(".")[0] in ("pyrender", "OpenGL"):
            raise MocapskinError("rendering needs pyrender 0.1.45: run 'make setup'") from None
        raise
    except (ImportError, OSError) as error:  # PyOpenGL could not load the platform's GL library
        raise MocapskinError(no_context_message(gl, _reason(error))) from None
    return pyrender


def _probe_libraries(gl: str) -> None:
    """Raise MocapskinError when PyOpenGL cannot load the platform's GL library (it then leaves
    ``PLATFORM.GL`` None, and importing OpenGL.GL fails later with an AttributeError)."""
    try:
        from OpenGL import platform

        libraries = [platform.PLATFORM.GL] + ([platform.PLATFORM.EGL] if gl == "egl" else [])
    except (ImportError, OSError, AttributeError) as error:
        raise MocapskinError(no_context_message(gl, _reason(error))) from None
    if any(library is None for library in libraries):
        raise MocapskinError(no_context_message(gl, f"{LIBRARIES[gl]} not found"))


def _reason(error: BaseException) -> str:
    text = " ".join(str(a) for a in error.args if a)
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _new_offscreen(pyrender, width: int, height: int):
    """A pyrender OffscreenRenderer (one seam, where tests simulate a GL library that fails)."""
    return pyrender.OffscreenRenderer(width, height)


# --------------------------------------------------------------------------------------------
# Geometry and shading (numpy only)


def shade(normals: np.ndarray, base_rgb, camera_rotation: np.ndarray) -> np.ndarray:
    """(V, 3) float32 lit colours in [0, 1]: :data:`LIGHTS` (fixed to the camera) and :data:`AMBIENT`.

    Parameters
    ----------
    normals : (V, 3) float32
        Unit normals, mesh axes.
    base_rgb : (3,) or (V, 3) float
        Albedo.
    camera_rotation : (3, 3) float
        Camera-to-mesh rotation (its columns are the camera's x, y, z in mesh axes).
    """
    directions = np.array([d for d, _ in LIGHTS], dtype=np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    world = (directions @ camera_rotation.T).astype(np.float32)          # L x 3, towards each light
    intensity = np.array([i for _, i in LIGHTS], dtype=np.float32)
    cosines = normals @ world.T                                            # V x L
    light = AMBIENT + np.maximum((cosines + WRAP) / (1 + WRAP), 0) @ intensity
    half = world[0] + camera_rotation[:, 2].astype(np.float32)             # key light, viewer far away
    half /= np.linalg.norm(half)
    strength, exponent = SPECULAR
    highlight = strength * np.maximum(normals @ half, 0) ** exponent * (cosines[:, 0] > 0)
    rgb = np.asarray(base_rgb, dtype=np.float32) * light[:, None] + highlight[:, None]
    return np.clip(rgb, 0.0, 1.0, out=rgb)


def look_rotation(direction: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """(3, 3) camera-to-world rotation of a camera on ``direction`` from its target (OpenGL
    convention: the camera looks along its -Z, +Y is screen up)."""
    z = direction / np.linalg.norm(direction)
    x = np.cross(up_hint, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def view_rotation(view: str, up: str = "y", facing: int = 1) -> np.ndarray:
    """(3, 3) camera-to-mesh rotation of a named view (:data:`VIEWS`)."""
    if view not in VIEWS:
        raise MocapskinError(f"unknown view {view!r} (expected {', '.join(VIEWS)})")
    if view == "top":   # straight down, the character's front at the top of the picture
        rotation = look_rotation(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    else:
        azimuth, elevation = np.radians(VIEWS[view])
        direction = np.array([np.sin(azimuth) * np.cos(elevation), np.sin(elevation),
                              np.cos(azimuth) * np.cos(elevation)])
        rotation = look_rotation(direction, np.array([0.0, 1.0, 0.0]))
    if up not in ("y", "z"):
        raise MocapskinError(f"up axis must be y or z, not {up!r}")
    return mesh_from_canonical(up, facing) @ rotation


def box_corners(box_min: np.ndarray, box_max: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box."""
    return np.array(np.meshgrid(*zip(box_min, box_max), indexing="ij")).reshape(3, -1).T


def half_extents(box_min: np.ndarray, box_max: np.ndarray, centre: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(3,) half extents along the camera's x, y, z of the box ``[box_min, box_max]`` about
    ``centre`` (the box need not be centred there)."""
    return np.abs((box_corners(box_min, box_max) - centre) @ rotation).max(axis=0)


def framing_distance(extents: np.ndarray, aspect: float, yfov: float) -> float:
    """Camera distance at which half extents (x, y, z in camera axes) fill the view, with :data:`MARGIN`."""
    tan_y = math.tan(yfov / 2)
    return float(max(extents[0] / (tan_y * aspect), extents[1] / tan_y) * MARGIN + extents[2])


def project(points: np.ndarray, camera_pose: np.ndarray, yfov: float, width: int, height: int) -> np.ndarray:
    """(N, 2) pixel coordinates (x right, y down) of (N, 3) points; NaN behind the camera."""
    camera_from_world = np.linalg.inv(camera_pose)
    p = np.asarray(points, dtype=np.float64) @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
    depth = -p[:, 2]
    f = 1.0 / math.tan(yfov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = f * height / width * p[:, 0] / depth
        y = f * p[:, 1] / depth
    out = np.stack([(x + 1) * width / 2, (1 - y) * height / 2], axis=1)
    out[depth <= 0] = np.nan
    return out


def nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that is at least ``value`` (> 0)."""
    exponent = math.floor(math.log10(value))
    for step in (1.0, 2.0, 2.5, 5.0):
        if step * 10.0 ** exponent >= value * (1 - 1e-9):
            return step * 10.0 ** exponent
    return 10.0 ** (exponent + 1)


def even(n: int) -> int:
    """``n`` rounded up to even (H.264 in 4:2:0 needs even frame sizes)."""
    n = int(n)
    return n + (n % 2)


class _Camera:
    """Framing state: a smoothed centre and distance (follow), or one framing (fixed)."""

    def __init__(self, mode: str, rotation: np.ndarray, aspect: float, yfov: float, follow_seconds: float,
                 zoom_seconds: float):
        self.mode, self.rotation, self.aspect, self.yfov = mode, rotation, aspect, yfov
        self.follow_seconds, self.zoom_seconds = follow_seconds, zoom_seconds
        self.centre = None
        self.distance = None
        self.time = None
        self.fitted = False

    def fit(self, box_min: np.ndarray, box_max: np.ndarray) -> None:
        self.centre = (box_min + box_max) / 2
        self.distance = framing_distance(half_extents(box_min, box_max, self.centre, self.rotation), self.aspect,
                                         self.yfov)
        self.fitted = True

    def update(self, box_min: np.ndarray, box_max: np.ndarray, target: np.ndarray, time_s: float) -> np.ndarray:
        """(4, 4) camera pose (camera-to-mesh) for this frame."""
        if self.mode == "fixed":
            if not self.fitted:
                self.fit(box_min, box_max)     # fixed without fit_fixed(): the first frame's box
        else:
            dt = None if self.time is None else time_s - self.time
            if dt is None or dt <= 0:        # the first frame, or a jump back: no history to smooth
                keep_centre = keep_zoom = 0.0
            else:
                keep_centre = math.exp(-dt / self.follow_seconds) if self.follow_seconds > 0 else 0.0
                keep_zoom = math.exp(-dt / self.zoom_seconds) if self.zoom_seconds > 0 else 0.0
            self.centre = target if keep_centre == 0.0 else keep_centre * self.centre + (1 - keep_centre) * target
            # Extents about the smoothed centre include its lag, so the box stays in view; zoom
            # out quickly when needed, in slowly otherwise (no pumping with the arm swing).
            wanted = framing_distance(half_extents(box_min, box_max, self.centre, self.rotation), self.aspect,
                                      self.yfov)
            if keep_zoom == 0.0:
                self.distance = wanted
            else:
                keep = keep_zoom if wanted < self.distance else math.exp(-dt / ZOOM_OUT_SECONDS)
                self.distance = keep * self.distance + (1 - keep) * wanted
            self.time = time_s
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.centre + self.rotation[:, 2] * self.distance
        return pose


# --------------------------------------------------------------------------------------------
# Rendering


class Renderer:
    """One offscreen GL context and one pyrender scene, reused for every frame.

    Parameters
    ----------
    faces : (T, 3) int
        Triangles (e.g. :func:`skinning.exchange.obj.triangulate` of the mesh's faces).
    n_vertices : int
        V, the vertex count of every panel's positions.
    panels : list of str
        One label per panel (e.g. ``["LBS", "DQBS"]``); :meth:`render_frame` takes positions
        in this order.
    size : (int, int)
        Width and height of one panel in pixels, each rounded up to even.
    view : str
        ``"front"``, ``"side"``, ``"three-quarter"`` or ``"top"`` (:data:`VIEWS`).
    camera : str
        ``"follow"``: the framing tracks the first panel's vertex centroid (or the focus point),
        smoothed over ``follow_seconds`` of ``time_s``; ``"fixed"``: one framing, from
        :meth:`fit_fixed` or else from the first frame's bounding box (focus points ignored).
    focus_points : (F, 3) float, optional
        A point per frame to centre on, in the order frames are rendered (a joint, for
        close-ups: the view then spans ``close_up`` times the character's height).
    gl : str
        ``"osmesa"`` (software, no GPU) or ``"egl"``: PYOPENGL_PLATFORM.
    diff : bool
        Add a panel colouring each vertex by its distance between the first two panels'
        positions (drawn at the first's), with a colour bar in millimetres.
    skeleton_overlay : bool
        Draw the joints given to :meth:`render_frame` over every panel.
    up, facing : str, int
        The mesh's up axis (``"y"`` or ``"z"``) and whether the character faces +Z of the
        canonical frame (1) or -Z (-1), as :class:`skinning.align.Alignment` has them.
    unit_to_mm : float
        Millimetres per mesh unit, for the diff panel (metres: 1000).
    diff_max_mm : float, optional
        The colour bar's top; None: the largest distance so far, rounded up to 1, 2, 2.5, 5 x 10^k
        (so the scale only ever grows, in a few steps).
    colormap : str
        A matplotlib colormap name for the diff panel.
    ground : bool
        Draw a checkered ground plane at ``ground_height`` along ``up`` (None: the lowest point
        of :meth:`fit_fixed`'s box or of the first frame).
    update : str
        ``"in-place"`` (overwrite vertex buffers), ``"mesh"`` (new mesh nodes each frame) or
        ``"scene"`` (a new scene each frame): the same pixels, for comparing speed.
    """

    def __init__(self, faces, n_vertices: int, panels, size=(640, 480), view: str = "front",
                 camera: str = "follow", focus_points=None, gl: str = "osmesa", diff: bool = False,
                 skeleton_overlay: bool = False, *, up: str = "y", facing: int = 1, unit_to_mm: float = 1000.0,
                 diff_max_mm: float | None = None, colormap: str = "viridis", ground: bool = True,
                 ground_height: float | None = None, follow_seconds: float = 0.3, zoom_seconds: float = 1.0,
                 close_up: float = 0.3, update: str = "in-place"):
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
        self._body_height = None
        self._tile = None
        self._oriented = False
        self._frames = 0
        self._running_max_mm = 0.0
        self._accumulator = normal_accumulator(self.faces, self.n_vertices)
        self._lut = _colormap_lut(colormap) if self.diff else None
        self._font = None
        self._closed = True

        self._pr = load_pyrender(gl)
        from OpenGL import GL

        self._GL = GL
        try:
            self._offscreen = _new_offscreen(self._pr, self.width, self.height)
        except MocapskinError:
            raise
        except MemoryError:
            raise MocapskinError(f"not enough memory for a {self.width}x{self.height} frame: "
                                 "use a smaller --size") from None
        except Exception as error:  # ctypes, GLError, AssertionError, RuntimeError, ... from the platform
            raise MocapskinError(no_context_message(gl, _reason(error))) from None
        self._closed = False
        self._material = self._pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0))
        # One mesh per panel (and the diff panel), then the ground once its size is known; each
        # as [x y z | r g b a] per vertex, the layout pyrender gives positions with colours.
        self._n_panels = len(self.panels) + self.diff
        self._data = [np.ones((self.n_vertices, 7), dtype=np.float32) for _ in range(self._n_panels)]
        self._triangles = [self.faces] * self._n_panels
        self._ground = None             # (positions (G, 3), checker colours (G, 3)) about the origin
        self._scene = None
        self._nodes = []
        self._camera_node = None
        if update != "scene":
            self._build_scene()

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

    def fit_fixed(self, bounds_min, bounds_max) -> None:
        """Frame the box ``[bounds_min, bounds_max]`` ((3,) float each: the vertices of every
        frame to come) once, for ``camera="fixed"``; it also sets the ground's height."""
        bounds_min = np.asarray(bounds_min, dtype=np.float64)
        bounds_max = np.asarray(bounds_max, dtype=np.float64)
        self._camera.fit(bounds_min, bounds_max)
        self._measure(bounds_min, bounds_max)

    def _measure(self, box_min: np.ndarray, box_max: np.ndarray) -> None:
        """Sizes fixed at the first frame (or fit_fixed): the character's height, the ground's
        height and its tile size."""
        if self._body_height is not None:
            return
        heights = box_corners(box_min, box_max) @ self.up_axis
        self._body_height = max(float(np.ptp(heights)), float(np.linalg.norm(box_max - box_min)) / 3, 1e-9)
        if self._ground_height is None:
            self._ground_height = float(heights.min())
        self._tile = nice_ceiling(self._body_height / 4)
        if self._ground_wanted:
            self._add_ground()

    def _orient(self, vertices: np.ndarray) -> None:
        """Wind the triangles outwards (counter-clockwise seen from outside), judged by the sign
        of the enclosed volume at the first frame: back faces are culled, and normals follow
        the winding."""
        self._oriented = True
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
            Seconds since the motion's start: shown, and the clock of the follow camera.
        joints : (J, 3) float, optional
            Joint positions (mesh coordinates) for the skeleton overlay.
        parents : (J,) int, optional
            Parent of each joint (-1 for a root): bones are drawn to the parent.
        focus : (3,) float, optional
            The point to centre on this frame (else the next row of ``focus_points``, if any).

        Returns
        -------
        image : (H, W * (P + diff), 3) uint8
        """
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
        box_min = np.min([v.min(axis=0) for v in positions], axis=0).astype(np.float64)
        box_max = np.max([v.max(axis=0) for v in positions], axis=0).astype(np.float64)
        if not self._oriented:
            self._orient(positions[0])
        self._measure(box_min, box_max)
        if focus is None and self.focus_points is not None:
            focus = self.focus_points[min(self._frames, len(self.focus_points) - 1)]
        if focus is not None:
            target = np.asarray(focus, dtype=np.float64).reshape(3)
            half = self.close_up * self._body_height / 2
            box_min, box_max = target - half, target + half
        else:
            target = positions[0].mean(axis=0, dtype=np.float64)
        camera_pose = self._camera.update(box_min, box_max, target, float(time_s))
        self._frames += 1

        normals = [smooth_normals(v, self.faces, self._accumulator) for v in positions]
        for k, v in enumerate(positions):
            self._data[k][:, :3] = v
            self._data[k][:, 3:6] = shade(normals[k], SKIN_COLOR, self.rotation)
        top_mm = None
        if self.diff:
            distances_mm = np.linalg.norm(positions[1] - positions[0], axis=1) * self.unit_to_mm
            top_mm = self._diff_top(distances_mm)
            index = np.clip(distances_mm * ((len(self._lut) - 1) / top_mm), 0, len(self._lut) - 1).astype(np.int64)
            data = self._data[len(self.panels)]
            data[:, :3] = positions[0]
            data[:, 3:6] = shade(normals[0], self._lut[index], self.rotation)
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
        if self.diff_max_mm is not None:
            return float(self.diff_max_mm)
        self._running_max_mm = max(self._running_max_mm, float(distances_mm.max(initial=0.0)))
        return nice_ceiling(max(self._running_max_mm, 1.0))

    # --- 2D overlays -------------------------------------------------------------------------

    def _annotate(self, image, frame_number, time_s, camera_pose, joints, parents, top_mm) -> np.ndarray:
        """Labels, the skeleton and the colour bar, drawn panel by panel (nothing spills over)."""
        from PIL import Image, ImageDraw

        if self._font is None:
            self._font = _font(max(10, round(self.height / 34)))
        font, W, H = self._font, self.width, self.height
        labels = list(self.panels)
        if self.diff:
            labels.append(f"|{self.panels[1]} - {self.panels[0]}|")
        pad = max(3, H // 120)
        corner = f"frame {int(frame_number)}   {float(time_s):.3f} s"
        for k, label in enumerate(labels):
            picture = Image.fromarray(np.ascontiguousarray(image[:, k * W:(k + 1) * W]), "RGB")
            draw = ImageDraw.Draw(picture)
            if self.skeleton_overlay and joints is not None:
                self._draw_skeleton(draw, camera_pose, joints, parents)
            _label(draw, (pad, pad), label, font, pad)
            _label(draw, (pad, H - 3 * pad - _text_bottom(draw, corner, font)), corner, font, pad)
            if k == len(self.panels):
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

        W, H = self.width, self.height
        bar_w, top, bottom = max(8, W // 48), H // 6, H - H // 6
        left = W - bar_w - 4 * pad - _text_width(draw, f"{top_mm:g} mm", font)
        n = bottom - top
        ramp = self._lut[np.linspace(len(self._lut) - 1, 0, n).round().astype(np.int64)]   # the maximum on top
        column = (ramp * 255 + 0.5).astype(np.uint8)
        picture.paste(Image.fromarray(np.ascontiguousarray(np.repeat(column[:, None, :], bar_w, axis=1)), "RGB"),
                      (left, top))
        draw.rectangle([left - 1, top - 1, left + bar_w, bottom], outline=TEXT_COLOR)
        for fraction in (0.0, 0.5, 1.0):
            y = bottom - fraction * n
            draw.line([(left + bar_w, y), (left + bar_w + pad, y)], fill=TEXT_COLOR)
            text = f"{top_mm * fraction:g} mm"
            _, y0, _, y1 = draw.textbbox((0, 0), text, font=font)
            # centred by its box: the bitmap font of Pillow < 10.1 takes no anchor
            draw.text((left + bar_w + 2 * pad, y - (y0 + y1) / 2), text, fill=TEXT_COLOR, font=font)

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


def _text_width(draw, text: str, font) -> int:
    x0, _, x1, _ = draw.textbbox((0, 0), text, font=font)
    return int(math.ceil(x1 - x0))


def _text_bottom(draw, text: str, font) -> int:
    return int(math.ceil(draw.textbbox((0, 0), text, font=font)[3]))


def _label(draw, xy, text: str, font, pad: int) -> None:
    """``text`` on a light box whose top-left corner is ``xy``."""
    x, y = xy
    _, _, x1, y1 = draw.textbbox((x + pad, y + pad), text, font=font)
    draw.rectangle([x, y, x1 + pad, y1 + pad], fill=LABEL_BACKGROUND)
    draw.text((x + pad, y + pad), text, fill=TEXT_COLOR, font=font)
