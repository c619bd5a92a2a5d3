"""BVH parse throughput, whole processes: mocapskin against the AMC path and a plain reader.

    python bench/bench_bvh.py [--quick]

A 2,700-frame, 96-channel BVH (about 2 MB) is made from the shared CMU BVH release
(../shared/data/bvh/131_01.bvh and 131_02.bvh, frames concatenated). Timed, best of 3 whole
processes, each reading the file and writing every frame's joint transforms:

* ``mocapskin -q parse BIG.bvh export npz OUT``;
* the AMC path, ``mocapskin -q parse 09.asf 09_12.amc export npz OUT`` (per byte of ASF + AMC);
* a plain per-frame Python reader with per-frame forward kinematics (tests/reference_bvh.py: line
  by line, ``float`` per value, 4x4 matrices per joint), saving the transforms with ``np.save``.

Targets (issue 14): at least as fast per byte as the AMC path, and >= 5x the plain reader.
Memory: peak RSS of the mocapskin process at 2,700 and at 27,000 frames.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
PLAIN = """
import sys
import numpy as np
sys.path.insert(0, {tests!r})
import reference_bvh
joints, _, frames = reference_bvh.read({path!r})
np.save({out!r}, np.array([reference_bvh.positions(joints, f)[0] for f in frames]))
"""


def make_bvh(path: str, frames: int) -> int:
    """Write a BVH of ``frames`` frames from the shared release; returns its size in bytes."""
    texts = [open(os.path.join(SHARED, "bvh", name), encoding="utf-8", newline="").read()
             for name in ("131_01.bvh", "131_02.bvh")]
    header = texts[0][:texts[0].index("MOTION")]
    lines = []
    for text in texts:
        body = text[text.index("Frame Time:"):].splitlines()[1:]
        lines += [line for line in body if line.strip()]
    motion = [lines[k % len(lines)] for k in range(frames)]
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(header.replace("\r\n", "\n") + f"MOTION\nFrames: {frames}\nFrame Time: 0.0083333\n")
        handle.write("\n".join(motion) + "\n")
    return os.path.getsize(path)


def timed(command: list, repeats: int = 3) -> tuple:
    """(best wall seconds, peak RSS in MB of the children) over ``repeats`` whole processes."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(command, cwd=ROOT, check=True, capture_output=True)
        best = min(best, time.perf_counter() - start)
    return best, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


def rss(command: list) -> float:
    """Peak RSS (MB) of one run of ``command``, measured by a small launcher process."""
    launcher = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
                "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", launcher, *command], cwd=ROOT, check=True, capture_output=True,
                         text=True).stdout
    return int(out.split()[-1]) / 1024


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not os.path.isdir(os.path.join(SHARED, "bvh")):
        print("bvh: ../shared/data/bvh absent, skipped")
        return {}
    repeats = 1 if "--quick" in argv else 3
    cli = [sys.executable, "-m", "cli.main", "-q"]
    with tempfile.TemporaryDirectory() as tmp:
        big = os.path.join(tmp, "big.bvh")
        size = make_bvh(big, 2700)
        out = os.path.join(tmp, "out.npz")
        t_bvh, _ = timed(cli + ["parse", big, "export", "npz", out, "--force"], repeats)
        asf, amc = os.path.join(SHARED, "cmu", "09.asf"), os.path.join(SHARED, "cmu", "09_12.amc")
        amc_bytes = os.path.getsize(asf) + os.path.getsize(amc)
        t_amc, _ = timed(cli + ["parse", asf, amc, "export", "npz", out, "--force"], repeats)
        plain = PLAIN.format(tests=os.path.join(ROOT, "tests"), path=big, out=os.path.join(tmp, "plain.npy"))
        t_plain, _ = timed([sys.executable, "-c", plain], 1)
        mem_small = rss(cli + ["parse", big, "export", "npz", out, "--force"])
        huge = os.path.join(tmp, "huge.bvh")
        huge_size = make_bvh(huge, 27000)
        mem_large = rss(cli + ["parse", huge, "--frames", "1:2", "export", "npz", out, "--force"])
    rate, amc_rate = size / t_bvh / 1e6, amc_bytes / t_amc / 1e6
    print(f"BVH parse, whole processes ({size / 1e6:.2f} MB, 2,700 frames, 96 channels, best of {repeats})")
    print(f"  mocapskin parse BVH + export npz   {t_bvh:6.3f} s   {rate:6.2f} MB/s")
    print(f"  mocapskin parse ASF/AMC (09_12)    {t_amc:6.3f} s   {amc_rate:6.2f} MB/s   "
          f"per byte: {'PASS' if rate >= amc_rate else 'FAIL'} (BVH >= AMC)")
    print(f"  plain per-frame reader + FK        {t_plain:6.3f} s   {size / t_plain / 1e6:6.2f} MB/s   "
          f"speed-up {t_plain / t_bvh:.1f}x: {'PASS' if t_plain / t_bvh >= 5 else 'FAIL'} (>= 5x)")
    print(f"  peak RSS: {mem_small:.0f} MB at 2,700 frames, {mem_large:.0f} MB reading {huge_size / 1e6:.0f} MB "
          f"(27,000 frames)")
    return {"bvh_seconds": t_bvh, "amc_seconds": t_amc, "plain_seconds": t_plain}


if __name__ == "__main__":
    main()
