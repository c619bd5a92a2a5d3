"""Batch over the shared motion library (issue 15), whole processes.

    python bench/bench_batch.py [--quick]

Every clip of ../shared/data/cmu/ (8 clips, 4,874 frames) with makehuman_body.obj, LBS and
DQBS, ``export npz`` (about 1.6 GB a run), as

* a shell loop of single commands (``mocapskin parse ASF AMC bind MESH skin export npz``, one
  process per clip: start-up, compilation and bind paid every time);
* ``batch --workers 1`` (its kernels on both cores), ``--workers 2`` (one kernel thread each,
  the default split on 2 cores) and ``--workers 2 --threads 2`` (both kernels on both cores);
* ``batch --scheduler local --workers 2`` (a Dask LocalCluster: a scheduler and two worker
  processes).

Targets: ``--workers 2`` >= 2x the loop and >= 1.5x ``--workers 1``; the LocalCluster within
1.3x of ``--workers 2``. Prints wall and CPU seconds (user + system, all processes), clips/s and
frames/s of each, and the peak RSS of each worker (from the batch summary: every clip records
its worker's peak). On a machine others use too, the CPU seconds are the steadier figure.
``--quick``: the first 200 frames of each clip. One run each (the figures on a shared machine
move by 10-20 %); outputs go to out/bench_batch/ and are removed after each run.
"""

from __future__ import annotations

import glob
import json
import os
import resource
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
OUT = os.path.join(ROOT, "out", "bench_batch")
EXE = os.path.join(os.path.dirname(sys.executable), "mocapskin")


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _clean() -> None:
    shutil.rmtree(OUT, ignore_errors=True)
    os.makedirs(OUT)
    os.sync()


def _command() -> list:
    """How to start mocapskin: the venv's script, else this interpreter on the checkout."""
    return [EXE] if os.path.exists(EXE) else [sys.executable, "-m", "cli.main"]


def _cpu() -> float:
    """CPU seconds (user + system) of every finished child process so far (workers included:
    their parents wait for them)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_shell(script: str) -> tuple:
    """(seconds, CPU seconds) of a shell script."""
    _clean()
    cpu, started = _cpu(), time.perf_counter()
    subprocess.run(["bash", "-c", script], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started, _cpu() - cpu


def timed_batch(args: list) -> tuple:
    """(seconds, frames, peak RSS MB per worker, CPU seconds) of one ``mocapskin -q batch ...``."""
    _clean()
    summary = os.path.join(OUT, "summary.json")
    cpu, started = _cpu(), time.perf_counter()
    process = subprocess.run([*_command(), "-q", "batch", *args[0], "--summary", summary, *args[1]], cwd=ROOT,
                             capture_output=True, text=True)
    seconds, cpu = time.perf_counter() - started, _cpu() - cpu
    if process.returncode != 0:
        raise SystemExit(f"failed: batch {' '.join(args[0])}: {process.stderr}")
    with open(summary) as handle:
        rows = json.load(handle)
    peaks: dict = {}
    for row in rows:
        peaks[row["worker"]] = max(peaks.get(row["worker"], 0.0), row["rss_mb"])
    return seconds, sum(r["frames"] for r in rows), sorted(peaks.values()), cpu


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    cmu, body = os.path.join(SHARED, "cmu"), os.path.join(SHARED, "meshes", "makehuman_body.obj")
    clips = sorted(glob.glob(os.path.join(cmu, "*.amc")))
    if not clips or not os.path.exists(body):
        print("batch   (../shared/data absent: skipped)")
        return
    frames = ["--frames", "1:201"] if quick else []
    line = ["bind", body, "skin", "export", "npz", os.path.join(OUT, "{stem}.npz")]
    print(f"batch   {len(clips)} clips of {cmu}{' (first 200 frames)' if quick else ''} + makehuman_body.obj, "
          "LBS + DQBS, export npz, whole processes (one run each; the machine is shared)")
    try:
        exe = " ".join(_command())
        loop = "; ".join(
            f"{exe} -q parse {os.path.join(cmu, os.path.basename(c).split('_')[0] + '.asf')} {c} {' '.join(frames)} "
            f"bind {body} skin export npz {os.path.join(OUT, os.path.basename(c)[:-4] + '.npz')} || exit 1"
            for c in clips)
        loop_s, loop_cpu = timed_shell(loop)
        runs = {}
        for name, extra in (("workers 1", ["--workers", "1"]), ("workers 2", ["--workers", "2"]),
                            ("workers 2 x threads 2", ["--workers", "2", "--threads", "2"]),
                            ("workers 1 x threads 1", ["--workers", "1", "--threads", "1"]),
                            ("scheduler local, 2 workers", ["--scheduler", "local", "--workers", "2"])):
            runs[name] = timed_batch(([*clips, *frames, *extra], line))
        total_frames = runs["workers 2"][1]
        print(f"  shell loop of {len(clips)} commands: {loop_s:.2f} s ({loop_cpu:.1f} CPU s), "
              f"{len(clips) / loop_s:.2f} clips/s, {total_frames / loop_s:.0f} frames/s")
        for name, (seconds, n, peaks, cpu) in runs.items():
            rss = ", ".join(f"{p:.0f}" for p in peaks)
            print(f"  batch --{name}: {seconds:.2f} s ({cpu:.1f} CPU s), {len(clips) / seconds:.2f} clips/s, "
                  f"{n / seconds:.0f} frames/s; peak RSS per worker {rss} MB")
        w1, w2, local = runs["workers 1"][0], runs["workers 2"][0], runs["scheduler local, 2 workers"][0]
        print(f"  --workers 2 is {loop_s / w2:.2f} x the loop (target >= 2: {verdict(loop_s >= 2 * w2)}), "
              f"{w1 / w2:.2f} x --workers 1 (target >= 1.5: {verdict(w1 >= 1.5 * w2)}); "
              f"--scheduler local {local / w2:.2f} x --workers 2 (target <= 1.3: {verdict(local <= 1.3 * w2)})")
    finally:
        shutil.rmtree(OUT, ignore_errors=True)


if __name__ == "__main__":
    main()
