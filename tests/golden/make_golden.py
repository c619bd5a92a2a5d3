"""Render the golden frames (tests/golden/*.png) or a fresh set to compare with them.

    python tests/golden/make_golden.py [OUTDIR]      (default: tests/golden, i.e. regenerate)

Eight frames of the bundled samples, LBS | DQBS panels of 320x240: four walk key frames, as in
the paper's Fig. 5, and the stress clip's elbow bend and forearm twist close-ups, as in its
Fig. 6. Frames are named ``{set}_{frame:05d}.png``; `mocapskin compare` pairs them by name.
Labels show the clip time of the frame, ``(frame - 1) / fps``, as ``render`` does.
"""

from __future__ import annotations

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

#: name, clip, frames (AMC numbers), render options
SETS = (
    ("walk", "walk.amc", (1, 31, 61, 91), {"view": "front"}),
    ("elbow", "stress.amc", (61, 121), {"view": "side", "focus": "lradius"}),
    ("twist", "stress.amc", (301, 361), {"view": "front", "focus": "lwrist"}),
)
SIZE = (320, 240)
METHODS = ("lbs", "dqbs")


def render_set(name, clip, frames, options, outdir, swap=False, offset=None):
    """Render one set into ``outdir``; ``swap`` feeds DQBS into the LBS panel and vice versa,
    ``offset`` (3,) moves every vertex (both for the tests that prove the tolerance)."""
    import numpy as np

    from skinning import stream
    from skinning.asfamc import load_amc, load_asf
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh
    from skinning.exchange.video import write_png
    from skinning.geometry import triangulate
    from skinning.render import Renderer

    samples = os.path.join(ROOT, "samples")
    skeleton = load_asf(os.path.join(samples, "sample.asf"))
    motion = load_amc(os.path.join(samples, clip), skeleton)
    motion = motion.select(np.flatnonzero(np.isin(motion.frame_numbers, frames)))
    binding = bind(skeleton, load_mesh(os.path.join(samples, "body.obj")))
    faces = triangulate(binding.mesh.face_offsets, binding.mesh.face_vertices)
    focus = skeleton.index(options["focus"]) if "focus" in options else None
    order = METHODS[::-1] if swap else METHODS
    written = []
    with Renderer(faces, binding.mesh.n_vertices, [m.upper() for m in METHODS], size=SIZE, view=options["view"],
                  camera="fixed" if focus is None else "follow", up=binding.up, facing=binding.facing) as renderer:
        chunks = [(c.frame_numbers, c.joint_world, {m: c.points[m].copy() for m in METHODS})
                  for c in stream.frames(skeleton, motion, binding, METHODS)]
        if focus is None:     # one framing for the whole set: the box of all its frames
            points = np.concatenate([p for _, _, skinned in chunks for p in skinned.values()]).reshape(-1, 3)
            renderer.fit_fixed(points.min(0), points.max(0))
        for frame_numbers, joint_world, skinned in chunks:
            for i, frame in enumerate(frame_numbers):
                panels = [skinned[m][i] + (0 if offset is None else np.asarray(offset, np.float32)) for m in order]
                joints = joint_world[i, :, :3, 3]
                image = renderer.render_frame(panels, int(frame), (frame - 1) / motion.fps,
                                              focus=None if focus is None else joints[focus])
                path = os.path.join(outdir, f"{name}_{int(frame):05d}.png")
                write_png(path, image)
                written.append(path)
    return written


def render_all(outdir):
    paths = []
    for name, clip, frames, options in SETS:
        paths += render_set(name, clip, frames, options, outdir)
    return paths


if __name__ == "__main__":
    target = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    for path in render_all(target):
        print(path)
