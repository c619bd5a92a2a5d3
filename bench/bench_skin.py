"""Skinning throughput: 50,000 vertices, 31 joints, 4 influences, 200 frames (issue 3).

    python bench/bench_skin.py

Reports vertex-frames per second for LBS, DQBS and CoR (each with Blender's per-vertex signs,
and ``-h`` with per-bone signs along a chain, the chain's default) through the compiled
kernels, streamed in chunks with reused output buffers (the steady state of a long clip), and
a cold call that also allocates its output; the plain numpy gather-and-einsum baseline in the
same run; and the time of CoR's centres of rotation for the sample body subdivided to 50,000 vertices (issue 16).
The steady rates are a stream's (:func:`skinning.deform.skin_stream`, the chain's path) once its
buffers and inputs are set up, the methods taking turns for ROUNDS rounds, the best of each.
Targets: DQBS >= 80 M/s, LBS >= 100 M/s, DQBS cost <= 1.5x LBS; CoR >= 0.7x LBS's rate,
centres of a 50,000-vertex mesh <= 10 s.
"""

from __future__ import annotations

import itertools
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from skinning.deform import frames_per_chunk, skin, skin_stream  # noqa: E402
from skinning.rotations import matrices_from_quats  # noqa: E402

V, J, K, F = 50_000, 31, 4, 200
#: Rounds of the steady rates (each method once per round; the best counts).
ROUNDS = 20
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: (label, method, options of skin)
VARIANTS = (("lbs", "lbs", {}), ("dqbs", "dqbs", {}),
            ("dqbs-h", "dqbs", {"dq_signs": "hierarchy", "parents": np.arange(-1, J - 1)}),
            ("cor", "cor", {}), ("cor-h", "cor", {"dq_signs": "hierarchy", "parents": np.arange(-1, J - 1)}))


def problem(seed=0):
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(V, 3))
    # Influences as a real binding has them: neighbouring joints, sorted by weight.
    base = rng.integers(0, J - K, V)
    joints = base[:, None] + np.arange(K)[None, :]
    w = rng.random((V, K)) ** 2
    w = -np.sort(-w / w.sum(1, keepdims=True), axis=1)
    T = np.zeros((F, J, 4, 4))
    T[..., :3, :3] = matrices_from_quats(rng.normal(size=(F, J, 4)))
    T[..., :3, 3] = rng.normal(size=(F, J, 3))
    T[..., 3, 3] = 1.0
    return rest, joints, w, T


def centres_problem():
    """The sample body subdivided to 50,000 vertices, its triangles and default weights (as
    bench_bind.py makes them)."""
    import trimesh

    from skinning.align import aligned_bind_pose, estimate_alignment, fitted_skeleton
    from skinning.asfamc import load_asf
    from skinning.exchange.meshes import load_mesh
    from skinning.geometry import triangulate
    from skinning.kinematics import bone_ends
    from skinning.weights import projection_weights, smooth_weights

    skeleton = load_asf(os.path.join(ROOT, "samples", "sample.asf"))
    body = load_mesh(os.path.join(ROOT, "samples", "body.obj"))
    vertices, faces = trimesh.remesh.subdivide(body.vertices, triangulate(body.face_offsets, body.face_vertices))
    vertices = vertices[:50_000] if len(vertices) > 50_000 else vertices
    faces = faces[(faces < len(vertices)).all(axis=1)]
    alignment = estimate_alignment(skeleton, vertices)
    world = aligned_bind_pose(skeleton, alignment)
    starts, ends = world[:, :3, 3], bone_ends(fitted_skeleton(skeleton, alignment), world)
    weights = smooth_weights(projection_weights(vertices, starts, ends, skeleton.names), faces, 2)
    return vertices, faces, weights


def best(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    from skinning._kernels import thread_count
    from skinning.cor import centres_of_rotation

    rest, joints, w, T = problem()
    centres = rest + np.random.default_rng(1).normal(scale=0.1, size=rest.shape)
    chunk = frames_per_chunk(V)
    print(f"skinning  {V} vertices, {J} joints, K={K}, {F} frames, chunks of {chunk} frames, "
          f"{thread_count()} threads")
    rates, steadies = {}, {}
    for label, method, options in VARIANTS:
        options = dict(options, centres=centres) if method == "cor" else options
        skin(method, rest[:10], joints[:10], w[:10], T[:2], **dict(options, centres=centres[:10]))  # compile
        chunks = [T[i:i + chunk] for i in range(0, F, chunk)]
        stream = list(skin_stream([method], rest, joints, w, chunks, **options))  # warm the buffers' pages
        del stream

        def streamed(method=method, chunks=chunks, options=options):
            for _ in skin_stream([method], rest, joints, w, chunks, **options):
                pass

        # Steady state, as in a long clip: one stream per method kept open, fed the chunks over
        # and over, so its two buffers (pages mapped) and its prepared inputs are reused; a
        # round pulls the F frames once more.
        stream = skin_stream([method], rest, joints, w, itertools.cycle(chunks), **options)
        for _ in range(2 * len(chunks)):
            next(stream)

        def steady(stream=stream, chunks=chunks):
            for _ in chunks:
                next(stream)

        steadies[label] = steady
        t_stream = best(streamed)
        t_cold = best(lambda method=method, options=options: skin(method, rest, joints, w, T, **options), 2)
        print(f"  {label:6s} stream (allocating per stream) {V * F / t_stream / 1e6:6.1f} M vertex-frames/s   "
              f"one cold call {V * F / t_cold / 1e6:6.1f} M/s")
    # The steady rates, the methods taking turns (best of 20 rounds): on a shared machine a burst
    # of other work then slows every method alike, so their ratios hold.
    times = {label: np.inf for label in steadies}
    for _ in range(ROUNDS):
        for label, steady in steadies.items():
            times[label] = min(times[label], best(steady, 1))
    for label, t_steady in times.items():
        rates[label] = V * F / t_steady
        print(f"  {label:6s} steady {V * F / t_steady / 1e6:7.1f} M vertex-frames/s "
              f"(methods in turn, best of {ROUNDS})")
    n_base = 10
    t_base = best(lambda: skin("dqbs", rest, joints, w, T[:n_base], backend="numpy"), 1)
    t_base_lbs = best(lambda: skin("lbs", rest, joints, w, T[:n_base], backend="numpy"), 1)
    base = V * n_base / t_base
    print(f"  numpy  dqbs {base / 1e6:7.1f} M vertex-frames/s, lbs {V * n_base / t_base_lbs / 1e6:.1f} M/s "
          f"(gather-and-einsum reference)")
    ratio = rates["lbs"] / rates["dqbs"]
    print(f"  DQBS vs numpy: {rates['dqbs'] / base:.0f}x;  DQBS cost / LBS cost: {ratio:.2f}")
    print(f"  targets: LBS >= 100 M/s {'PASS' if rates['lbs'] >= 100e6 else 'FAIL'}; "
          f"DQBS >= 80 M/s {'PASS' if rates['dqbs'] >= 80e6 else 'FAIL'}; "
          f"DQBS <= 1.5x LBS {'PASS' if ratio <= 1.5 else 'FAIL'}")
    cor, cor_h = rates["cor"] / rates["lbs"], rates["cor-h"] / rates["lbs"]
    print(f"  CoR rate / LBS rate: {cor_h:.2f} with per-bone signs (the chain's default), {cor:.2f} with the "
          f"running sum;   target >= 0.7: {'PASS' if cor_h >= 0.7 else 'FAIL'}")
    vertices, faces, weights = centres_problem()
    centres_of_rotation(vertices[:100], faces[(faces < 100).all(axis=1)], weights.joints[:100],
                        weights.weights[:100])                      # compile / load the cache
    t = time.perf_counter()
    found = centres_of_rotation(vertices, faces, weights.joints, weights.weights)
    t_centres = time.perf_counter() - t
    print(f"  CoR centres, {len(vertices)} vertices, {len(faces)} triangles: {t_centres:.2f} s "
          f"({int(np.isfinite(found[:, 0]).sum())} centres)   target <= 10 s: {'PASS' if t_centres <= 10 else 'FAIL'}")
    rates["centres_s"] = t_centres
    return rates


if __name__ == "__main__":
    main()
