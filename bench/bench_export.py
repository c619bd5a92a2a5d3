"""Export throughput (issue 5): OBJ / PLY / PC2 writing, and the whole chain as a process.

    python bench/bench_export.py

1. 200 frames of a 50,000-vertex quad mesh: MB/s and frames/s per format (writing only: the
   frames are computed up front). Targets: PLY, PC2 and npz >= 300 MB/s, OBJ >= 100 MB/s.
2. makehuman_body.obj (13,380 vertices, with UVs and groups kept): OBJ files/s, target >= 250.
3. The whole chain on 09_12.amc (1,918 frames) with makehuman_body.obj, both methods, to PLY,
   as one `mocapskin` process, parse to last byte: frames/s, target >= 500.
Files go to out/bench/ (on disk) and are removed afterwards.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from skinning.exchange.meshes import load_mesh  # noqa: E402
from skinning.exchange.obj import ObjFrames  # noqa: E402
from skinning.exchange.pc2 import Pc2Writer  # noqa: E402
from skinning.exchange.ply import PlyFrames  # noqa: E402
from skinning.exchange.sequence import FrameFiles  # noqa: E402
from skinning.types import Mesh  # noqa: E402

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
OUT = os.path.join(ROOT, "out", "bench")


def grid_mesh(n=224):
    """n x n vertices (50,176 for n=224) in quads."""
    y, x = np.mgrid[0:n, 0:n]
    vertices = np.stack([x.ravel() * 0.01, y.ravel() * 0.01, np.zeros(n * n)], 1)
    q = (y[:-1, :-1] * n + x[:-1, :-1]).ravel()
    quads = np.stack([q, q + 1, q + n + 1, q + n], 1)
    return Mesh(vertices=vertices, face_offsets=np.arange(0, quads.size + 1, 4), face_vertices=quads.ravel())


def frames_for(mesh, count, seed=0):
    rng = np.random.default_rng(seed)
    base = mesh.vertices.astype(np.float32)
    return [base + rng.normal(scale=0.01, size=base.shape).astype(np.float32) for _ in range(count)]


def write_sequence(kind, mesh, frames, directory):
    writer = ObjFrames(mesh) if kind == "obj" else PlyFrames(mesh)
    numbers = np.arange(1, len(frames) + 1)
    files = FrameFiles(directory, kind, "bench", ("lbs",), numbers, None, force=True)
    files.prepare()
    t = time.perf_counter()
    for number, points in zip(numbers, frames):
        files.write("lbs", number, writer.frame(points))
    return time.perf_counter() - t, files.bytes


def write_pc2(mesh, frames, path):
    t = time.perf_counter()
    with Pc2Writer(path, mesh.n_vertices, 1, 1) as cache:
        for start in range(0, len(frames), 50):
            cache.write(np.stack(frames[start:start + 50]))
    return time.perf_counter() - t, os.path.getsize(path)


def write_npz(mesh, frames, path):
    from skinning.exchange.npz import NpzArchive

    t = time.perf_counter()
    archive = NpzArchive(path, {"rest_vertices": mesh.vertices}, {"vertices_lbs": (np.float32, (len(frames),
                                                                                              mesh.n_vertices, 3))})
    for start in range(0, len(frames), 50):
        archive.append("vertices_lbs", np.stack(frames[start:start + 50]))
    size = archive.close()
    return time.perf_counter() - t, size


def main(argv=None):
    os.makedirs(OUT, exist_ok=True)
    try:
        mesh = grid_mesh()
        frames = frames_for(mesh, 200)
        print(f"export  {mesh.n_vertices} vertices, {mesh.n_faces} quads, {len(frames)} frames -> {OUT}")
        targets = {"obj": 100, "ply": 300, "pc2": 300, "npz": 300}
        before = {"obj": 250, "ply": 3560, "pc2": 339, "npz": 28}
        for kind in ("ply", "pc2", "npz", "obj"):
            if kind == "pc2":
                seconds, size = write_pc2(mesh, frames, os.path.join(OUT, "bench.pc2"))
            elif kind == "npz":
                seconds, size = write_npz(mesh, frames, os.path.join(OUT, "bench.npz"))
            else:
                seconds, size = write_sequence(kind, mesh, frames, os.path.join(OUT, kind))
            mbs = size / seconds / 1e6
            print(f"  {kind}  {mbs:7.0f} MB/s  {len(frames) / seconds:7.0f} frames/s  ({size / 1e6:.0f} MB)  "
                  f"(before: {before[kind]} MB/s)  target >= {targets[kind]} MB/s: "
                  f"{'PASS' if mbs >= targets[kind] else 'FAIL'}")
            shutil.rmtree(os.path.join(OUT, kind), ignore_errors=True)
        body = os.path.join(SHARED, "meshes", "makehuman_body.obj")
        if os.path.exists(body):
            human = load_mesh(body)
            seconds, size = write_sequence("obj", human, frames_for(human, 200), os.path.join(OUT, "human"))
            rate = 200 / seconds
            print(f"  makehuman_body.obj: {rate:.0f} OBJ files/s (before: 717), {size / seconds / 1e6:.0f} MB/s  "
                  f"target >= 250 files/s: {'PASS' if rate >= 250 else 'FAIL'}")
            chain(body)
        else:
            print("  (../shared/data absent: makehuman and whole-chain figures skipped)")
    finally:
        shutil.rmtree(OUT, ignore_errors=True)


def chain(body):
    asf, amc = os.path.join(SHARED, "cmu", "09.asf"), os.path.join(SHARED, "cmu", "09_12.amc")
    exe = os.path.join(os.path.dirname(sys.executable), "mocapskin")
    command = [exe, "-q", "parse", asf, amc, "bind", body, "skin", "export", "ply", os.path.join(OUT, "chain"),
               "--force"]
    best = None
    for _ in range(2):
        t = time.perf_counter()
        subprocess.run(command, check=True)
        seconds = time.perf_counter() - t
        best = seconds if best is None else min(best, seconds)
    rate = 1918 / best
    print(f"  whole chain 09_12 (1918 frames) + makehuman, LBS+DQBS -> PLY: {best:.2f} s, {rate:.0f} frames/s "
          f"(before: 1.96-3.5 s, 550-980 frames/s) "
          f"({2 * rate:.0f} files/s)  target >= 500 frames/s: {'PASS' if rate >= 500 else 'FAIL'}")


if __name__ == "__main__":
    main()
