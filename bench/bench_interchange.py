"""Interchange exports as whole processes (issue 17): USD baked points and glTF.

    python bench/bench_interchange.py

On 09_12.amc (1,918 frames) + makehuman_body.obj (13,380 vertices), both methods:

1. ``export pc2``: the baseline, bytes of both caches.
2. ``export usd FILE.usdc``: frames/s of the whole process (parse to last byte; target >= 300) and
   beyond the fixed cost (the same command on one frame), its CPU time (user + sys) beside the
   PC2 export's, bytes against the PC2 caches of the same frames (target <= 1.1 x); with
   ``--skel``, the rig's extra bytes.
3. ``export usd`` peak RSS, 500 against 5,000 frames (09_12 played 2.6 times, LBS only, chunks of
   100 frames): the layer is saved after every chunk, so memory stays flat (target within 10 %).
4. ``bind MESH export gltf FILE.glb`` (no skinning: the player skins): seconds and bytes.
Every figure is the best of two runs (one for the long runs); files go to out/bench/ and are removed.
"""

from __future__ import annotations

import glob
import os
import resource
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_pass import EXE, OUT, SHARED, clean, long_clip, timed, verdict  # noqa: E402

FRAMES = 1918


def size(pattern: str) -> int:
    return sum(os.path.getsize(p) for p in glob.glob(os.path.join(OUT, pattern)))


def cpu_seconds(args) -> float:
    """User + system CPU seconds of one ``mocapskin -q ARGS`` process (what a quiet machine's wall
    clock cannot go below on one core; on a loaded machine the wall clock is mostly waiting)."""
    clean()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([EXE, "-q", *args], check=True, stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None):
    body = os.path.join(SHARED, "meshes", "makehuman_body.obj")
    asf, amc = os.path.join(SHARED, "cmu", "09.asf"), os.path.join(SHARED, "cmu", "09_12.amc")
    if not os.path.exists(body):
        print("interchange  (../shared/data absent: skipped)")
        return
    os.makedirs(OUT, exist_ok=True)
    try:
        chain = ["parse", asf, amc, "bind", body, "skin"]
        print(f"interchange  09_12 ({FRAMES} frames) + makehuman_body.obj, LBS + DQBS, whole processes")
        seconds, _ = timed([*chain, "export", "pc2", os.path.join(OUT, "run.pc2")])
        pc2 = size("run_*.pc2")
        print(f"  pc2 (baseline): {seconds:.2f} s, {pc2 / 1e6:.1f} MB")
        one, _ = timed(["parse", asf, amc, "--frames", "1", "bind", body, "skin", "export", "usd",
                        os.path.join(OUT, "one.usdc")])
        seconds, _ = timed([*chain, "export", "usd", os.path.join(OUT, "run.usdc")])
        usd = size("run.usdc")
        rate, beyond = FRAMES / seconds, (FRAMES - 1) / max(seconds - one, 1e-9)
        print(f"  usd baked: {seconds:.2f} s, {rate:.0f} frames/s whole process ({beyond:.0f} frames/s beyond the "
              f"fixed cost of {one:.2f} s)  target >= 300 frames/s: {verdict(rate >= 300)}")
        cpu_usd = cpu_seconds([*chain, "export", "usd", os.path.join(OUT, "run.usdc")])
        cpu_pc2 = cpu_seconds([*chain, "export", "pc2", os.path.join(OUT, "run.pc2")])
        print(f"  usd CPU time (user + sys): {cpu_usd:.2f} s ({FRAMES / cpu_usd:.0f} frames per CPU second; "
              f"PC2: {cpu_pc2:.2f} s)")
        print(f"  usd bytes: {usd / 1e6:.1f} MB, {usd / pc2:.3f} x the PC2 caches  target <= 1.1 x: "
              f"{verdict(usd <= 1.1 * pc2)}")
        seconds, _ = timed([*chain, "export", "usd", os.path.join(OUT, "skel.usdc"), "--skel"], runs=1)
        skel = size("skel.usdc")
        print(f"  usd --skel: {seconds:.2f} s, {skel / 1e6:.1f} MB (the rig: {(skel - usd) / 1e6:.1f} MB), "
              f"{skel / pc2:.3f} x the PC2 caches")
        seconds, _ = timed(["parse", asf, amc, "bind", body, "export", "gltf", os.path.join(OUT, "run.glb")])
        print(f"  gltf (skin + animation, no baked frames): {seconds:.2f} s, {size('run.glb') / 1e6:.2f} MB")
        clip = long_clip(5000)
        peaks = []
        for frames in (500, 5000):
            _, peak = timed(["parse", asf, clip, "--frames", f"1:{frames + 1}", "bind", body, "skin", "--method",
                             "lbs", "--chunk-frames", "100", "export", "usd", os.path.join(OUT, "long.usdc")], runs=1)
            peaks.append(peak)
        growth = peaks[1] / peaks[0] - 1
        print(f"  usd peak RSS 500 -> 5000 frames: {peaks[0]:.0f} -> {peaks[1]:.0f} MB ({growth:+.1%})  "
              f"target within 10 %: {verdict(growth <= 0.10)}")
    finally:
        shutil.rmtree(OUT, ignore_errors=True)


if __name__ == "__main__":
    main()
