"""The worst frames of each method, kept while the pass streams and rendered as thumbnails for
the metrics report (:class:`skinning.report.MetricsSink`).

:class:`WorstFrames` is fed every chunk's rows (:func:`skinning.metrics.rows_of_chunk`) and the
chunk itself; per method and :data:`CRITERIA` it keeps a copy of the positions of the worst frame
so far (the first of ties, as :func:`skinning.report.summarize` picks it, so the pictures show the
summary's frames). :func:`render_thumbnails` draws each as a close-up on the renderer
(:mod:`skinning.render`), centred on the worst stretched edge or on the joint. Memory: one
(V, 3) float32 copy per method and criterion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinning.errors import MocapskinError
from skinning.metrics import ALL

#: What makes a frame worst: name -> (column, row kind, how): "max" the largest value, "min" the
#: smallest, "far" the farthest from 1.
CRITERIA = {
    "stretch": ("max_stretch", "mesh", "max"),
    "collapse": ("collapse_ratio", "joint", "min"),
    "volume": ("local_volume_ratio", "joint", "far"),
}
#: Captions of the criteria.
CAPTIONS = {"stretch": "largest edge stretch", "collapse": "lowest collapse ratio",
            "volume": "local volume farthest from rest"}
#: Pixel size of one thumbnail.
SIZE = (320, 240)


def thumbnail_name(method: str, criterion: str) -> str:
    """The report's file name of one thumbnail."""
    return f"worst_{method}_{criterion}.png"


def thumbnail_names(methods) -> list:
    """Every thumbnail file name for ``methods``."""
    return [thumbnail_name(m, c) for m in methods for c in CRITERIA]


@dataclass
class Worst:
    """The worst frame so far of one method and criterion.

    Attributes
    ----------
    score : float
        Larger is worse (the column's value, its negation for "min", ``|x - 1|`` for "far").
    value : float
        The column's value there.
    frame : int
    joint : str
        The joint row's joint, ``"*"`` for whole-mesh rows.
    focus : (3,) float64 or None
        The joint's position (joint rows); None: the worst edge's midpoint, found when drawn.
    points : (V, 3) float32
    """

    score: float
    value: float
    frame: int
    joint: str
    focus: np.ndarray | None
    points: np.ndarray


class WorstFrames:
    """Keeps the worst frame per method and criterion over the chunks of a pass.

    Parameters
    ----------
    methods : tuple of str
    joints : dict str -> int
        Joint name -> index of its child bone in the chunk's ``joint_world`` (the focus point).
    """

    def __init__(self, methods, joints: dict):
        self.methods = tuple(methods)
        self.joints = dict(joints)
        self.worst: dict = {}

    def update(self, rows: np.ndarray, chunk) -> None:
        """Take one chunk's rows and the chunk (its ``points`` and ``joint_world``)."""
        numbers = np.asarray(chunk.frame_numbers)
        for method in self.methods:
            mine = rows[rows["method"] == method]
            for criterion, (column, kind, how) in CRITERIA.items():
                sel = mine[(mine["joint"] == ALL) if kind == "mesh" else (mine["joint"] != ALL)]
                values = sel[column]
                score = {"max": values, "min": -values, "far": np.abs(values - 1.0)}[how]
                finite = np.flatnonzero(np.isfinite(score))
                if not len(finite):
                    continue
                k = finite[np.argmax(score[finite])]          # the first of ties: rows are frame-major
                best = self.worst.get((method, criterion))
                if best is not None and not score[k] > best.score:
                    continue
                row = sel[k]
                i = int(np.flatnonzero(numbers == row["frame"])[0])
                joint = str(row["joint"])
                focus = None
                if joint != ALL and joint in self.joints:
                    focus = np.asarray(chunk.joint_world[i, self.joints[joint], :3, 3], dtype=np.float64).copy()
                self.worst[(method, criterion)] = Worst(score=float(score[k]), value=float(row[column]),
                                                        frame=int(row["frame"]), joint=joint, focus=focus,
                                                        points=np.array(chunk.points[method][i], dtype=np.float32))

    def caption(self, method: str, criterion: str) -> str | None:
        """``"lbs: largest edge stretch x3.12 @754"`` for the page, None when nothing was measured."""
        w = self.worst.get((method, criterion))
        if w is None:
            return None
        value = f"x{w.value:.2f}" if criterion == "stretch" else f"{w.value:.3f} {w.joint}"
        return f"{method}: {CAPTIONS[criterion]} {value} @{w.frame}"


def worst_edge_midpoint(points: np.ndarray, edges: np.ndarray, rest_lengths: np.ndarray) -> np.ndarray:
    """(3,) float64: the midpoint of the most stretched of (E, 2) ``edges`` at (V, 3) ``points``."""
    p = np.asarray(points, dtype=np.float64)
    stretch = np.linalg.norm(p[edges[:, 1]] - p[edges[:, 0]], axis=1) / rest_lengths
    a, b = edges[int(np.argmax(stretch))]
    return 0.5 * (p[a] + p[b])


def render_thumbnails(worst: WorstFrames, triangles: np.ndarray, binding, reference, fps: float,
                      gl: str = "osmesa") -> tuple:
    """PNG bytes of every kept worst frame, or why there are none.

    Parameters
    ----------
    triangles : (T, 3) int
        The mesh's triangles (the rendered surface).
    binding : Binding
        For the mesh's up axis and facing.
    reference : skinning.metrics.MeshReference
        Its edges and rest lengths locate the worst stretched edge.
    fps : float
        For the time shown in the corner (frame 1 at 0 s).
    gl : str
        The offscreen GL platform (``"osmesa"`` or ``"egl"``); the one already loaded in this
        process, if any, wins (PyOpenGL cannot switch).

    Returns
    -------
    images : dict file name -> bytes
    note : str or None
        Why no thumbnail was drawn (no GL context: the message names the package to install).
    """
    import os
    import sys

    from skinning.exchange.video import png_bytes
    from skinning.render.platform import PLATFORMS
    from skinning.render.renderer import Renderer

    loaded = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL.platform" in sys.modules and loaded in PLATFORMS:
        gl = loaded                  # a render stage of the same command chose it: one GL per process
    images = {}
    for method in worst.methods:
        kept = [(c, worst.worst[(method, c)]) for c in CRITERIA if (method, c) in worst.worst]
        if not kept:
            continue
        try:
            renderer = Renderer(triangles, len(kept[0][1].points), [method], size=SIZE, camera="follow", gl=gl,
                                up=binding.up, facing=binding.facing, ground=False, follow_seconds=0.0,
                                zoom_seconds=0.0)
        except MocapskinError as error:
            return {}, f"thumbnails not rendered: {error}"
        with renderer:
            for criterion, w in kept:
                focus = w.focus if w.focus is not None else worst_edge_midpoint(w.points, reference.edges,
                                                                                 reference.rest_lengths)
                image = renderer.render_frame([w.points], w.frame, (w.frame - 1) / fps, focus=focus)
                images[thumbnail_name(method, criterion)] = png_bytes(image)
    return images, None
