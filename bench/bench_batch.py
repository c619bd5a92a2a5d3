"""Batch over the shared motion library (issue 15), whole processes.

    python bench/bench_batch.py [--quick] [--runs N]

Every shared clip -- ../shared/data/cmu/ (8 AMC clips, 4,874 frames) and ../shared/data/bvh/
(3 BVH clips, 3,236 frames) -- with makehuman_body.obj, LBS and DQBS, ``export npz`` (about
2.9 GB a run), as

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
``--quick``: the first 200 frames of each clip. Each form runs ``--runs`` times (default 3),
the forms in turn, and the best run of each is reported: on this machine one run's wall time
moves by up to 30 % (the page cache's writeback of the 2.9 GB competes for the two cores), and
the best of several is the figure least disturbed by it. Where the machine's speed drifts over
minutes (others' work), the bests of two forms can come from runs minutes apart; the ratios of
the forms within each run (printed too: median and range) pair runs made seconds apart. Outputs
go to out/bench_batch/ and are removed after each run.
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


def _read(path: str) -> str:
    try:
        with open(path) as handle:
            return handle.read()
    except OSError:
        return ""


def _children_of(pid: int) -> list:
    """The child processes of ``pid``: the kernel's list where it keeps one
    (CONFIG_PROC_CHILDREN), else every process's parent read from /proc."""
    listed = f"/proc/{pid}/task/{pid}/children"
    if os.path.exists(listed):
        return [int(c) for c in _read(listed).split()]
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            fields = _read(f"/proc/{entry}/stat").rsplit(")", 1)[-1].split()
            if len(fields) > 1 and fields[1] == str(pid):
                found.append(int(entry))
    return found


def _unreaped(pid: int, seen: dict) -> None:
    """Sample the CPU seconds of the processes under ``pid`` that it never waits for, into
    ``seen`` (pid -> last sample): multiprocessing's fork server (a LocalCluster's) and the
    workers forked from it, which RUSAGE_CHILDREN does not count. Reads a few /proc files."""
    tick = os.sysconf("SC_CLK_TCK")
    for server in _children_of(pid):
        if b"forkserver" not in _read(f"/proc/{server}/cmdline").encode():
            continue
        for p in [server, *_children_of(server)]:
            fields = _read(f"/proc/{p}/stat").rsplit(")", 1)[-1].split()
            if len(fields) > 13:
                seen[p] = (int(fields[11]) + int(fields[12])) / tick      # utime, stime


def timed_batch(args: list) -> tuple:
    """(seconds, frames, peak RSS MB per worker, CPU seconds) of one ``mocapskin -q batch ...``.
    CPU: every process's, the fork server's and its workers' sampled every 0.1 s (each loses at
    most its last 0.1 s)."""
    _clean()
    summary = os.path.join(OUT, "summary.json")
    cpu, started = _cpu(), time.perf_counter()
    errors = os.path.join(OUT, "stderr.txt")         # (a pipe nobody reads while polling could fill up)
    with open(errors, "w") as handle:
        process = subprocess.Popen([*_command(), "-q", "batch", *args[0], "--summary", summary, *args[1]],
                                   cwd=ROOT, stdout=subprocess.DEVNULL, stderr=handle)
        sampled: dict = {}
        while process.poll() is None:
            _unreaped(process.pid, sampled)
            time.sleep(0.1)
    with open(errors) as handle:
        stderr = handle.read()
    seconds, cpu = time.perf_counter() - started, _cpu() - cpu + sum(sampled.values())
    if process.returncode != 0:
        raise SystemExit(f"failed: batch {' '.join(args[0])}: {stderr}")
    with open(summary) as handle:
        rows = json.load(handle)
    peaks: dict = {}
    for row in rows:
        peaks[row["worker"]] = max(peaks.get(row["worker"], 0.0), row["rss_mb"])
    return seconds, sum(r["frames"] for r in rows), sorted(peaks.values()), cpu


def _clip_command(exe: str, clip: str, frames: list, body: str) -> str:
    """One clip as a single command (the shell loop's), its output named as the batch names it."""
    stem = os.path.splitext(os.path.basename(clip))[0]
    if clip.endswith(".bvh"):
        source = clip
    else:
        source = f"{os.path.join(os.path.dirname(clip), stem.split('_')[0] + '.asf')} {clip}"
    return (f"{exe} -q parse {source} {' '.join(frames)} bind {body} skin export npz "
            f"{os.path.join(OUT, stem + '.npz')} || exit 1")


FORMS = (("workers 1", ["--workers", "1"]), ("workers 2", ["--workers", "2"]),
         ("workers 2 x threads 2", ["--workers", "2", "--threads", "2"]),
         ("workers 1 x threads 1", ["--workers", "1", "--threads", "1"]),
         ("scheduler local, 2 workers", ["--scheduler", "local", "--workers", "2"]))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    runs = int(argv[argv.index("--runs") + 1]) if "--runs" in argv else 3
    cmu, body = os.path.join(SHARED, "cmu"), os.path.join(SHARED, "meshes", "makehuman_body.obj")
    clips = sorted(glob.glob(os.path.join(cmu, "*.amc"))) + sorted(glob.glob(os.path.join(SHARED, "bvh", "*.bvh")))
    if not clips or not os.path.exists(body):
        print("batch   (../shared/data absent: skipped)")
        return
    frames = ["--frames", "1:201"] if quick else []
    line = ["bind", body, "skin", "export", "npz", os.path.join(OUT, "{stem}.npz")]
    print(f"batch   {len(clips)} clips of {SHARED}/cmu and /bvh{' (first 200 frames)' if quick else ''} + "
          f"makehuman_body.obj, LBS + DQBS, export npz, whole processes (best of {runs} runs each)")
    try:
        exe = " ".join(_command())
        loop = "; ".join(_clip_command(exe, c, frames, body) for c in clips)
        best: dict = {}
        rounds = []                 # each run's wall seconds per form: ratios within one run
        for _ in range(runs):
            seconds, cpu = timed_shell(loop)
            walls = {"loop": seconds}
            if "loop" not in best or seconds < best["loop"][0]:
                best["loop"] = (seconds, None, [], cpu)
            for name, extra in FORMS:
                run = timed_batch(([*clips, *frames, *extra], line))
                walls[name] = run[0]
                if name not in best or run[0] < best[name][0]:
                    best[name] = run
            rounds.append(walls)
        loop_s, _, _, loop_cpu = best.pop("loop")
        total_frames = best["workers 2"][1]
        print(f"  shell loop of {len(clips)} commands: {loop_s:.2f} s ({loop_cpu:.1f} CPU s), "
              f"{len(clips) / loop_s:.2f} clips/s, {total_frames / loop_s:.0f} frames/s")
        for name, (seconds, n, peaks, cpu) in best.items():
            rss = ", ".join(f"{p:.0f}" for p in peaks)
            print(f"  batch --{name}: {seconds:.2f} s ({cpu:.1f} CPU s), {len(clips) / seconds:.2f} clips/s, "
                  f"{n / seconds:.0f} frames/s; peak RSS per worker {rss} MB")
        w1, w2, local = best["workers 1"][0], best["workers 2"][0], best["scheduler local, 2 workers"][0]
        print(f"  --workers 2 is {loop_s / w2:.2f} x the loop (target >= 2: {verdict(loop_s >= 2 * w2)}), "
              f"{w1 / w2:.2f} x --workers 1 (target >= 1.5: {verdict(w1 >= 1.5 * w2)}); "
              f"--scheduler local {local / w2:.2f} x --workers 2 (target <= 1.3: {verdict(local <= 1.3 * w2)})")
        for label, top, bottom in (("--workers 1 / --workers 2", "workers 1", "workers 2"),
                                   ("--scheduler local / --workers 2", "scheduler local, 2 workers", "workers 2"),
                                   ("loop / --workers 2", "loop", "workers 2")):
            ratios = sorted(r[top] / r[bottom] for r in rounds)
            print(f"  {label} within each run: median {ratios[len(ratios) // 2]:.2f}, "
                  f"{ratios[0]:.2f}-{ratios[-1]:.2f} over {len(ratios)} runs")
        w1_cpu = best["workers 1"][3]
        print(f"  bound on --workers 2 from --workers 1's CPU time on 2 cores: {w1_cpu / 2:.2f} s, "
              f"at most {2 * w1 / w1_cpu:.2f} x --workers 1")
    finally:
        shutil.rmtree(OUT, ignore_errors=True)


if __name__ == "__main__":
    main()
