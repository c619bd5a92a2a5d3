"""Render throughput: two 640x480 panels of a deforming mesh under OSMesa, encoding included.

    python bench/bench_render.py [MESH] [--frames N]
                                 (default: ../shared/data/meshes/makehuman_body.obj, else the
                                 bundled samples/body.obj; 48 frames)

Compared in the same run: the renderer as the CLI uses it (one scene; vertex buffers
overwritten in place each frame), then the same frames with new mesh nodes each frame, and a
naive baseline that builds a new pyrender scene each frame. Each writes one PNG per frame;
the in-place renderer also writes an H.264 MP4.

Target (the render stage's brief): >= 15 frames/s for two 640x480 panels, encoding included.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from skinning.exchange.meshes import load_mesh  # noqa: E402
from skinning.exchange.video import VideoWriter, write_png  # noqa: E402
from skinning.geometry import triangulate  # noqa: E402
from skinning.render import Renderer  # noqa: E402
from skinning.threads import Behind  # noqa: E402

TARGET_FPS = 15.0
PANELS = ["LBS", "DQBS"]


def deformed_frames(vertices: np.ndarray, n_frames: int):
    """Per frame two (V, 3) float32 position sets: a sideways sway growing with height, the
    second panel's with a larger amplitude (a stand-in for two skinning methods)."""
    v = vertices.astype(np.float32)
    lo, hi = v[:, 1].min(), v[:, 1].max()
    height = (v[:, 1] - lo) / (hi - lo)                        # V: 0 at the feet, 1 at the head
    for f in range(n_frames):
        phase = 2 * np.pi * f / max(n_frames, 1)
        sway = (hi - lo) * 0.06 * np.sin(phase + 3 * height) * height
        a, b = v.copy(), v.copy()
        a[:, 0] += sway
        b[:, 0] += 1.3 * sway
        b[:, 2] += 0.3 * sway
        yield f, [a, b]


def run(faces, vertices, n_frames, update, out_dir, video=None, behind=False):
    """Render ``n_frames`` frames, writing PNGs to ``out_dir`` (and ``video``); with ``behind``
    the writes run on a worker thread as in ``render`` (``encode`` is then the time spent
    waiting for it). Returns seconds per phase and the frame rate."""
    frames = list(deformed_frames(vertices, n_frames))            # made before the clock starts
    with Renderer(faces, len(vertices), PANELS, size=(640, 480), gl="osmesa", update=update) as renderer:
        renderer.render_frame(frames[0][1], 0, 0.0)               # warm-up: shader compile, first upload
        writer = VideoWriter(video, fps=30, size=renderer.image_size) if video else None
        render_s = encode_s = 0.0
        started = time.perf_counter()
        with Behind(depth=2 if behind else 0) as queue:
            for f, panels in frames:
                t0 = time.perf_counter()
                image = renderer.render_frame(panels, f, f / 30.0)
                t1 = time.perf_counter()
                if writer is not None:
                    queue.submit(writer.append, image)
                else:
                    queue.submit(write_png, os.path.join(out_dir, f"frame_{f:05d}.png"), image)
                render_s += t1 - t0
                encode_s += time.perf_counter() - t1
            t1 = time.perf_counter()
            queue.drain()
            encode_s += time.perf_counter() - t1
        if writer is not None:
            t1 = time.perf_counter()
            writer.close()
            encode_s += time.perf_counter() - t1
        total = time.perf_counter() - started
    return {"fps": n_frames / total, "render_ms": render_s / n_frames * 1e3, "encode_ms": encode_s / n_frames * 1e3,
            "size": image.shape}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mesh", nargs="?")
    parser.add_argument("--frames", type=int, default=48)
    args = parser.parse_args(argv)
    shared = os.path.join(os.path.dirname(ROOT), "shared", "data", "meshes", "makehuman_body.obj")
    path = args.mesh or (shared if os.path.exists(shared) else os.path.join(ROOT, "samples", "body.obj"))
    mesh = load_mesh(path)
    faces = triangulate(mesh.face_offsets, mesh.face_vertices)
    n = args.frames
    print(f"render  {os.path.basename(path)}: {mesh.n_vertices} vertices, {len(faces)} triangles; "
          f"{len(PANELS)} panels of 640x480, OSMesa, {n} frames")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        rows = [("behind", "in-place", None, True), ("behind", "in-place", os.path.join(tmp, "b.mp4"), True),
                ("in-place", "in-place", None, False), ("in-place", "in-place", os.path.join(tmp, "i.mp4"), False),
                ("mesh", "mesh", None, False), ("naive", "scene", None, False)]
        for label, update, video, behind in rows:
            out = os.path.join(tmp, f"{label}_{'mp4' if video else 'png'}")
            os.makedirs(out, exist_ok=True)
            r = run(faces, mesh.vertices, n, update, out, video, behind)
            kind = "H.264" if video else "PNG"
            what = {"behind": "as render does: in place, written on a worker thread",
                    "in-place": "vertex buffers overwritten (glBufferSubData), written in line",
                    "mesh": "new mesh nodes each frame", "naive": "new pyrender scene each frame"}[label]
            print(f"  {label:9s}+{kind:5s} {r['fps']:6.1f} frames/s   render {r['render_ms']:5.1f} ms"
                  f"  {'wait' if behind else 'encode'} {r['encode_ms']:5.1f} ms   ({what})")
            results[f"{label}_{kind.lower().replace('.', '')}_fps"] = r["fps"]
    best = min(results["behind_png_fps"], results["behind_h264_fps"])
    speedup = results["in-place_png_fps"] / results["naive_png_fps"]
    print(f"  in-place vs naive (PNG): {speedup:4.2f}x;  target >= {TARGET_FPS:g} frames/s with encoding: "
          f"{'PASS' if best >= TARGET_FPS else 'FAIL'} ({best:.1f})")
    results["speedup_vs_naive"] = speedup
    return results


if __name__ == "__main__":
    main()
