"""Skinning throughput: 50,000 vertices, 31 joints, 4 influences, 200 frames (issue 3).

    python bench/bench_skin.py

Reports vertex-frames per second for LBS and DQBS through the compiled kernels, streamed in
chunks with reused output buffers (the steady state of a long clip), and a cold call that also
allocates its output; and the plain numpy gather-and-einsum baseline in the same run.
Targets: DQBS >= 80 M/s, LBS >= 100 M/s, DQBS cost <= 1.5x LBS.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from skinning.deform import frames_per_chunk, skin, skin_stream  # noqa: E402
from skinning.rotations import matrices_from_quats  # noqa: E402

V, J, K, F = 50_000, 31, 4, 200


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


def best(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    from skinning._kernels import thread_count

    rest, joints, w, T = problem()
    chunk = frames_per_chunk(V)
    print(f"skinning  {V} vertices, {J} joints, K={K}, {F} frames, chunks of {chunk} frames, "
          f"{thread_count()} threads")
    rates = {}
    for method in ("lbs", "dqbs"):
        skin(method, rest[:10], joints[:10], w[:10], T[:2])         # compile / load the cache
        chunks = [T[i:i + chunk] for i in range(0, F, chunk)]
        stream = list(skin_stream([method], rest, joints, w, chunks))  # warm the buffers' pages
        del stream

        def streamed(method=method, chunks=chunks):
            for _ in skin_stream([method], rest, joints, w, chunks):
                pass

        # Steady state: one buffer per method, reused chunk after chunk (pages already mapped).
        held = (np.empty((chunk, V, 3), np.float32), None)
        held[0].fill(0)

        def steady(method=method, chunks=chunks, held=held):
            for c in chunks:
                skin(method, rest, joints, w, c, out=(held[0][: len(c)], None))

        t_steady = best(steady)
        t_stream = best(streamed)
        t_cold = best(lambda method=method: skin(method, rest, joints, w, T), 2)
        rates[method] = V * F / t_steady
        print(f"  {method:5s} steady {V * F / t_steady / 1e6:7.1f} M vertex-frames/s   "
              f"stream (allocating per stream) {V * F / t_stream / 1e6:6.1f} M/s   "
              f"one cold call {V * F / t_cold / 1e6:6.1f} M/s")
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
    return rates


if __name__ == "__main__":
    main()
