"""Heat-diffusion weights (issue 16): ``bind --weights heat`` against the default projection
weights on makehuman_body.obj (13,380 vertices; the bundled body without ../shared), as whole
processes (``mocapskin parse ... --frames 1 bind MESH --weights W``: start-up, parse, alignment,
weights and smoothing), best of three; and the heat solve alone, in process.

    python bench/bench_heat.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
SHARED = os.environ.get("MOCAPSKIN_SHARED", os.path.join(os.path.dirname(ROOT), "shared"))
MESH = os.path.join(SHARED, "data", "meshes", "makehuman_body.obj")
CLIP = (os.path.join(SHARED, "data", "cmu", "09.asf"), os.path.join(SHARED, "data", "cmu", "09_12.amc"))


def whole_process(mesh: str, clip: tuple, weights: str, repeat: int = 3) -> float:
    command = [sys.executable, "-m", "cli.main", "-q", "parse", *clip, "--frames", "1", "bind", mesh,
               "--weights", weights]
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(command, cwd=ROOT, check=True, env={**os.environ, "PYTHONPATH": ROOT})
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    from skinning.asfamc import load_asf
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh
    from skinning.geometry import triangulate
    from skinning.kinematics import bone_ends
    from skinning.weights import heat_weights

    if os.path.exists(MESH) and all(os.path.exists(p) for p in CLIP):
        mesh_path, clip = MESH, CLIP
    else:
        mesh_path = os.path.join(ROOT, "samples", "body.obj")
        clip = (os.path.join(ROOT, "samples", "sample.asf"), os.path.join(ROOT, "samples", "walk.amc"))
    times = {w: whole_process(mesh_path, clip, w) for w in ("projection", "heat")}
    skeleton = load_asf(clip[0])
    mesh = load_mesh(mesh_path)
    binding = bind(skeleton, mesh, smooth=0)
    starts, ends = binding.bind_world[:, :3, 3], bone_ends(binding.rig(skeleton), binding.bind_world)
    triangles = triangulate(mesh.face_offsets, mesh.face_vertices)
    t = time.perf_counter()
    heat_weights(mesh.vertices, triangles, starts, ends, skeleton.names)
    solve = time.perf_counter() - t
    print(f"bind --weights heat  {os.path.basename(mesh_path)} ({mesh.n_vertices} vertices, "
          f"{skeleton.n_joints} joints)")
    print(f"  whole process (parse 1 frame + bind), best of 3: projection {times['projection']:.2f} s, "
          f"heat {times['heat']:.2f} s")
    print(f"  heat weights alone (grid, Laplacian, one factorisation, {skeleton.n_joints - 1} solves): {solve:.2f} s")


if __name__ == "__main__":
    main()
