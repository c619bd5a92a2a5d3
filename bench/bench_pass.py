"""The one pass as whole processes (issue 12/13): one command, many outputs; fixed cost and
per-frame rate; npz speed; peak memory of every sink against the clip's length.

    python bench/bench_pass.py [--quick]

1. ``export ply A export pc2 B export npz C`` on 09_12.amc (1,918 frames) + makehuman_body.obj,
   both methods, as one process and as three: targets one <= 0.6 x the sum, <= 1.3 x the slowest.
2. The chain to PLY: the fixed cost (the command on one frame: start-up, imports, compiled
   kernels, parse, bind; target <= 1.0 s) and the per-frame rate from a 200- and a 1,918-frame
   run (target >= 1,500 frames/s).
3. ``export npz`` of the 1,918 frames: MB/s of the archive over the time beyond the fixed cost
   (target >= 300 MB/s).
4. Peak RSS per sink, 500 against 5,000 frames (09_12 played 2.6 times, written to out/bench;
   LBS only, to halve the disk traffic): target within 10 %. The stream holds two chunks per
   method (the one written and the next being skinned), so memory grows with the clip only
   until two chunks are full: the runs use chunks of CHUNK frames, so that 500 frames fill them
   too (with the default chunk of 2026-12-16, about 64 MB per method, 418 frames of
   makehuman_body.obj, 500 frames filled one and a sixth of the second, and 5,000 frames used
   54 MB more per method, the size of the rest of that buffer, whatever the length beyond; the
   default is now about 16 MB, 104 frames of that mesh).
Every figure is the best of two runs; files go to out/bench/ and are removed afterwards.
Figures before this change (printed beside): fixed cost 2.2 s, npz 28 MB/s, the three exports
skinned the clip three times; RSS growth 500 -> 5,000 frames: npz 434 -> 579 MB, render
472 -> 665 MB (250 -> 2,000 frames), PLY 405 -> 519 MB.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
OUT = os.path.join(ROOT, "out", "bench")
EXE = os.path.join(os.path.dirname(sys.executable), "mocapskin")
CHUNK = 100
#: Runs argv[1:]; prints its wall time (s) and peak RSS (KB).
_MEASURE = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
            "code = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode; "
            "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(code)")


def clean() -> None:
    """Remove the outputs of earlier runs (all but the long clip) and flush the page cache's dirty
    pages, so that every run writes new files to a quiet disk (replacing 1.9 GB of existing files
    costs ext4 about 2 s more: the old inodes are freed inside the renames)."""
    for entry in os.listdir(OUT):
        if entry != "long.amc":
            path = os.path.join(OUT, entry)
            shutil.rmtree(path) if os.path.isdir(path) else os.unlink(path)
    os.sync()


def timed(args, runs=2) -> tuple:
    """(best seconds, peak RSS in MB) of ``mocapskin -q ARGS``, each run into a clean output folder."""
    best, peak = None, 0.0
    for _ in range(runs):
        clean()
        # Started from a small Python (its own RSS ~10 MB): Linux carries a process's peak RSS over
        # exec, so a child forked straight from this (large) process would report at least ours.
        process = subprocess.run([sys.executable, "-c", _MEASURE, EXE, "-q", *args], capture_output=True, text=True)
        if process.returncode != 0:
            raise SystemExit(f"failed: mocapskin {' '.join(args)}: {process.stderr}")
        seconds, kilobytes = process.stdout.split()[-2:]
        best = float(seconds) if best is None else min(best, float(seconds))
        peak = max(peak, int(kilobytes) / 1024)
    return best, peak


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def long_clip(frames: int) -> str:
    """09_12.amc's frames repeated to ``frames`` frames, renumbered, in out/bench/long.amc."""
    path = os.path.join(OUT, "long.amc")
    with open(os.path.join(SHARED, "cmu", "09_12.amc")) as handle:
        text = handle.read().replace("\r\n", "\n")
    lines = text.split("\n")
    start = next(i for i, line in enumerate(lines) if line.strip().isdigit())
    header, body = lines[:start], lines[start:]
    blocks, current = [], []
    for line in body:
        if line.strip().isdigit():
            if current:
                blocks.append(current)
            current = []
        elif line.strip():
            current.append(line)
    blocks.append(current)
    out = header[:]
    for n in range(frames):
        out.append(str(n + 1))
        out.extend(blocks[n % len(blocks)])
    with open(path, "w") as handle:
        handle.write("\n".join(out) + "\n")
    return path


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    asf, amc = os.path.join(SHARED, "cmu", "09.asf"), os.path.join(SHARED, "cmu", "09_12.amc")
    body = os.path.join(SHARED, "meshes", "makehuman_body.obj")
    if not (os.path.exists(amc) and os.path.exists(body)):
        print("pass    (../shared/data absent: skipped)")
        return
    os.makedirs(OUT, exist_ok=True)
    try:
        chain = ["parse", asf, amc, "bind", body, "skin"]
        print("pass    09_12.amc (1918 frames) + makehuman_body.obj, LBS + DQBS, whole processes")
        outputs = [("ply", os.path.join(OUT, "ply")), ("pc2", os.path.join(OUT, "run.pc2")),
                   ("npz", os.path.join(OUT, "all.npz"))]
        singles = {}
        for fmt, path in outputs:
            singles[fmt], _ = timed([*chain, "export", fmt, path, "--force"])
            print(f"  export {fmt} alone: {singles[fmt]:.2f} s")
        line = list(chain)
        for fmt, path in outputs:
            line += ["export", fmt, path, "--force"]
        together, _ = timed(line)
        total, slowest = sum(singles.values()), max(singles.values())
        print(f"  all three in one command: {together:.2f} s = {together / total:.2f} x the sum "
              f"({total:.2f} s; target <= 0.6: {verdict(together <= 0.6 * total)}), "
              f"{together / slowest:.2f} x the slowest (target <= 1.3: {verdict(together <= 1.3 * slowest)})")
        npz_bytes = os.path.getsize(os.path.join(OUT, "all.npz"))

        ply = ["export", "ply", os.path.join(OUT, "ply"), "--force"]
        one, _ = timed(["parse", asf, amc, "--frames", "1", "bind", body, "skin", *ply])
        t200, _ = timed(["parse", asf, amc, "--frames", "1:201", "bind", body, "skin", *ply])
        t1918, _ = timed([*chain, *ply])
        rate = (1918 - 200) / (t1918 - t200)
        print(f"  chain to PLY: fixed cost (1 frame) {one:.2f} s (before: 2.2 s; target <= 1.0 s: "
              f"{verdict(one <= 1.0)}); 200 frames {t200:.2f} s, 1918 frames {t1918:.2f} s (before: 1.96-3.5 s)")
        print(f"  per-frame rate {rate:.0f} frames/s (target >= 1500: {verdict(rate >= 1500)}); "
              f"whole process {1918 / t1918:.0f} frames/s (before: 550-980)")
        beyond = max(singles["npz"] - one, 1e-9)
        mbs = npz_bytes / beyond / 1e6
        print(f"  export npz: {npz_bytes / 1e6:.0f} MB in {singles['npz']:.2f} s, {mbs:.0f} MB/s beyond the fixed "
              f"cost (before: 28 MB/s; target >= 300: {verdict(mbs >= 300)})")
        shutil.rmtree(os.path.join(OUT, "ply"), ignore_errors=True)

        print("  peak RSS per sink, 500 -> 5000 frames (target: within 10 %)")
        clip = long_clip(5000)
        sinks = {
            "ply": ["export", "ply", os.path.join(OUT, "s"), "--force"],
            "obj": ["export", "obj", os.path.join(OUT, "s"), "--force"],
            "pc2": ["export", "pc2", os.path.join(OUT, "s.pc2"), "--force"],
            "npz": ["export", "npz", os.path.join(OUT, "s.npz"), "--force"],
            "metrics": ["metrics", os.path.join(OUT, "m")],
            "render png": ["render", os.path.join(OUT, "png"), "--size", "64x48", "--force"],
            "render mp4": ["render", os.path.join(OUT, "v.mp4"), "--size", "64x48", "--force"],
            "render gif": ["render", os.path.join(OUT, "v.gif"), "--size", "64x48", "--force"],
        }
        if quick:
            sinks = {k: sinks[k] for k in ("ply", "npz")}
        for name, args in sinks.items():
            rss = []
            for frames in (500, 5000):
                _, peak = timed(["parse", asf, clip, "--frames", f"1:{frames + 1}", "bind", body, "skin",
                                 "--method", "lbs", "--chunk-frames", str(CHUNK), *args], runs=1)
                rss.append(peak)
                for leftover in ("s", "png", "m"):
                    shutil.rmtree(os.path.join(OUT, leftover), ignore_errors=True)
            growth = rss[1] / rss[0] - 1
            print(f"    {name:10s} {rss[0]:6.0f} -> {rss[1]:6.0f} MB ({growth:+.1%}): {verdict(growth <= 0.10)}")
    finally:
        shutil.rmtree(OUT, ignore_errors=True)


if __name__ == "__main__":
    main()
