"""Skin weights for a 50,000-vertex mesh (issue 4): the paper's projection weights and the
default smoothing, on the sample body subdivided to 50k+ vertices. Target: < 2 s.

    python bench/bench_bind.py
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from skinning.align import aligned_bind_pose, estimate_alignment, fitted_skeleton  # noqa: E402
from skinning.asfamc import load_asf  # noqa: E402
from skinning.exchange.meshes import load_mesh  # noqa: E402
from skinning.geometry import triangulate  # noqa: E402
from skinning.kinematics import bone_ends  # noqa: E402
from skinning.weights import projection_weights, smooth_weights  # noqa: E402


def main(argv=None):
    import trimesh

    skeleton = load_asf(os.path.join(ROOT, "samples", "sample.asf"))
    body = load_mesh(os.path.join(ROOT, "samples", "body.obj"))
    vertices, faces = trimesh.remesh.subdivide(body.vertices, triangulate(body.face_offsets, body.face_vertices))
    vertices = vertices[:50_000] if len(vertices) > 50_000 else vertices
    faces = faces[(faces < len(vertices)).all(axis=1)]
    t = time.perf_counter()
    alignment = estimate_alignment(skeleton, vertices)
    t_align = time.perf_counter() - t
    world = aligned_bind_pose(skeleton, alignment)
    starts, ends = world[:, :3, 3], bone_ends(fitted_skeleton(skeleton, alignment), world)
    t = time.perf_counter()
    weights = projection_weights(vertices, starts, ends, skeleton.names)
    t_weights = time.perf_counter() - t
    t = time.perf_counter()
    smooth_weights(weights, faces, 2)
    t_smooth = time.perf_counter() - t
    total = t_weights + t_smooth
    print(f"bind  {len(vertices)} vertices, {skeleton.n_joints} joints")
    print(f"  alignment {t_align:.2f} s; projection weights {t_weights:.2f} s; smoothing x2 {t_smooth:.2f} s")
    print(f"  weights total {total:.2f} s   target < 2 s: {'PASS' if total < 2 else 'FAIL'}")
    assert np.allclose(weights.weights.sum(1), 1.0)


if __name__ == "__main__":
    main()
