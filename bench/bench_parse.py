"""Parse + forward kinematics throughput, against a per-line, per-frame pure Python baseline.

    python bench/bench_parse.py [ASF AMC]     (default: ../shared/data/cmu/09.asf 09_12.amc,
                                              else the bundled samples/walk.amc)

Targets (issue 2): whole-file parse + FK >= 20x the baseline and < 0.2 s for 09_12 (1918 frames).
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from skinning.asfamc import load_amc, load_asf  # noqa: E402
from skinning.kinematics import motion_world  # noqa: E402


def _rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def baseline(asf_skeleton, amc_path):
    """What a straightforward implementation does: read line by line, float() each value,
    then for every frame walk the joints with small numpy matrices."""
    sk = asf_skeleton
    frames = []
    with open(amc_path) as fh:
        for line in fh:
            parts = line.split()
            if not parts or parts[0][0] in "#:":
                continue
            if parts[0].isdigit():
                frames.append({})
            else:
                frames[-1][parts[0]] = [float(v) for v in parts[1:]]
    C = [np.eye(3) for _ in sk.names]
    for j in range(sk.n_joints):
        for a, axis in zip(sk.axis_angles[j], sk.axis_orders[j].lower()):
            C[j] = _rot(axis, a) @ C[j]
    out = np.zeros((len(frames), sk.n_joints, 4, 4))
    for f, frame in enumerate(frames):
        R, ends = [None] * sk.n_joints, [None] * sk.n_joints
        for j, name in enumerate(sk.names):
            M = np.eye(3)
            if j == 0:
                vals = dict(zip(sk.root_order, frame["root"]))
                for ch in sk.root_order:
                    if ch[0] == "r":
                        M = _rot(ch[1], math.radians(vals[ch])) @ M
                start = np.array([vals.get(c, 0.0) for c in ("tx", "ty", "tz")]) * sk.length_scale
                R[j] = C[j] @ M @ C[j].T
            else:
                for dof, v in zip(sk.dofs[j], frame.get(name, [])):
                    M = _rot(dof[1], math.radians(v)) @ M
                R[j] = R[sk.parents[j]] @ C[j] @ M @ C[j].T
                start = ends[sk.parents[j]]
            ends[j] = start + R[j] @ (sk.directions[j] * sk.lengths[j])
            out[f, j, :3, :3] = R[j] @ C[j]
            out[f, j, :3, 3] = start
            out[f, j, 3, 3] = 1
    return out


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    shared = os.path.join(os.path.dirname(ROOT), "shared", "data", "cmu")
    if argv:
        asf, amc = argv
    elif os.path.exists(os.path.join(shared, "09_12.amc")):
        asf, amc = os.path.join(shared, "09.asf"), os.path.join(shared, "09_12.amc")
    else:
        asf, amc = os.path.join(ROOT, "samples", "sample.asf"), os.path.join(ROOT, "samples", "walk.amc")
    skeleton = load_asf(asf)

    def fast():
        motion = load_amc(amc, load_asf(asf))
        return motion_world(skeleton, motion)[0]

    t_fast, world = best_of(fast, 7)
    t_parse, motion = best_of(lambda: load_amc(amc, skeleton), 7)
    t_fk, _ = best_of(lambda: motion_world(skeleton, motion), 7)
    t_base, world_base = best_of(lambda: baseline(skeleton, amc), 1)
    np.testing.assert_allclose(world, world_base, atol=1e-9)  # the two agree
    n = world.shape[0]
    ratio = t_base / t_fast
    print(f"parse+FK  {os.path.basename(amc)}: {n} frames, {skeleton.n_joints} joints")
    print(f"  mocapskin  {t_fast * 1e3:8.1f} ms  {n / t_fast:10.0f} frames/s   (whole file: read, parse, FK)")
    print(f"    parse    {t_parse * 1e3:8.1f} ms  {n / t_parse:10.0f} frames/s")
    print(f"    FK       {t_fk * 1e3:8.1f} ms  {n / t_fk:10.0f} frames/s")
    print(f"  baseline   {t_base * 1e3:8.1f} ms  {n / t_base:10.0f} frames/s   (per-line parser, per-frame FK)")
    print(f"  speed-up   {ratio:8.1f}x   target >= 20x: {'PASS' if ratio >= 20 else 'FAIL'};"
          f"  target < 0.2 s: {'PASS' if t_fast < 0.2 else 'FAIL'}")
    return {"parse_fk_seconds": t_fast, "baseline_seconds": t_base, "speedup": ratio}


if __name__ == "__main__":
    main()
