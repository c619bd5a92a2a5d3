"""The render stage: skinned frames -> shaded images, panels side by side (one per method).

* :mod:`.platform` the only module that imports pyrender / OpenGL (inside :func:`load_pyrender`),
  and sets ``PYOPENGL_PLATFORM``;
* :mod:`.camera` views, framing and shading, numpy only;
* :mod:`.renderer` :class:`Renderer`: one GL context and scene, reused for every frame;
* :mod:`.sink` :class:`RenderSink`: the render stage as a sink of the one pass
  (:mod:`skinning.sinks`), writing MP4, GIF or PNG frames.

Importing this package costs nothing (no pyrender, OpenGL or matplotlib), so the CLI can
import it eagerly.
"""

from __future__ import annotations

from skinning.geometry import vertex_normals as smooth_normals
from skinning.render.camera import (
    CAMERAS,
    VIEWS,
    YFOV_DEG,
    box_corners,
    even,
    look_rotation,
    nice_ceiling,
    project,
    shade,
    view_rotation,
)
from skinning.render.platform import MIN_PYOPENGL, PLATFORMS, check_pyopengl, load_pyrender, no_context_message
from skinning.render.renderer import SKELETON_COLOR, UPDATES, Renderer
from skinning.render.sink import VIDEO_EXTENSIONS, RenderSink

__all__ = [
    "CAMERAS", "MIN_PYOPENGL", "PLATFORMS", "SKELETON_COLOR", "UPDATES", "VIDEO_EXTENSIONS", "VIEWS", "YFOV_DEG",
    "RenderSink", "Renderer", "box_corners", "check_pyopengl", "even", "load_pyrender", "look_rotation",
    "nice_ceiling", "no_context_message", "project", "shade", "smooth_normals", "view_rotation",
]
