"""mocapskin batch: a motion library through one command line, per clip, on long-lived workers.

Checked here: discovery (CMU naming, --asf, directories, BVH routed to the one clip loader);
{stem}/{subject} in output paths; two clips on one file refused before any work; the binding
cache (computed once, reused, recomputed for a changed mesh or option, equal to a direct bind);
the summary files read back by csv and json. Slow (whole batches as processes, real shared
clips, short frame ranges): a broken clip among good ones (others complete, summary names it,
exit 1); local pool, Dask LocalCluster (a Dask worker killed mid-run) and a scheduler with two
workers started by hand (``--scheduler tcp://...``) byte-identical;
a local worker killed mid-clip; Ctrl-C and kill -9 of the whole batch, then --resume, equal to
an uninterrupted run.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from skinning.batch import cache as bcache
from skinning.batch.discovery import discover
from skinning.batch.job import ClipResult
from skinning.batch.plan import Recipe, SinkRecipe, expand, plan_clips
from skinning.batch.summary import COLUMNS, write_summary
from skinning.clips import load_clip
from skinning.errors import MocapskinError
from skinning.exchange.formats import export_sink

from conftest import CMU, MESHES, ROOT, SAMPLES, cmu_path, differences

ASF, WALK, BODY = (str(SAMPLES / n) for n in ("sample.asf", "walk.amc", "body.obj"))
MH_BODY = str(MESHES / "makehuman_body.obj")


def cli(*args, check=None, timeout=600):
    """``mocapskin -q ARGS`` as a process (its workers are processes too)."""
    result = subprocess.run([sys.executable, "-m", "cli.main", "-q", *[str(a) for a in args]], cwd=ROOT,
                            capture_output=True, text=True, timeout=timeout)
    if check is not None:
        assert result.returncode == check, result.stderr
    return result


def tree(root, skip=(".mocapskin-cache",)) -> dict:
    """relative path -> bytes of every file under ``root`` (the cache left out)."""
    out = {}
    for folder, dirs, names in os.walk(root):
        dirs[:] = [d for d in dirs if d not in skip]
        for name in names:
            path = os.path.join(folder, name)
            with open(path, "rb") as handle:
                out[os.path.relpath(path, root)] = handle.read()
    return out


def temporaries(root) -> list:
    return [os.path.join(f, n) for f, _, names in os.walk(root) for n in names if ".part" in n]


def summary_rows(path) -> dict:
    with open(path, newline="") as handle:
        return {os.path.basename(r["clip"]): r for r in csv.DictReader(handle)}


# ------------------------------------------------------------------------------- discovery


def test_discovery_pairs_amc_with_asf_by_cmu_naming_and_searches_directories(tmp_path):
    lib = tmp_path / "lib"
    (lib / "a" / ".hidden").mkdir(parents=True)
    (lib / "b").mkdir()
    for name in ("a/07.asf", "a/07_01.amc", "a/07_02.AMC", "b/08_01.amc", "b/131_01.bvh", "a/.07_03.amc",
                 "a/.hidden/07_04.amc", "a/notes.txt"):
        (lib / name).write_text("x")
    clips = discover([lib])
    by_stem = {c.stem: c for c in clips}
    assert sorted(by_stem) == ["07_01", "07_02", "08_01", "131_01"]     # hidden files and folders skipped
    assert by_stem["07_01"].skeleton == str(lib / "a" / "07.asf") and by_stem["07_01"].subject == "07"
    assert by_stem["07_01"].problem is None
    assert by_stem["08_01"].skeleton is None and "08.asf" in by_stem["08_01"].problem
    assert by_stem["131_01"].skeleton is None and by_stem["131_01"].subject == "131"
    given = discover([lib / "b" / "08_01.amc", lib / "b" / "08_01.amc"], asf=str(lib / "a" / "07.asf"))
    assert len(given) == 1 and given[0].skeleton == str(lib / "a" / "07.asf") and given[0].subject == "07"
    for bad in ([tmp_path / "missing"], [lib / "a" / "notes.txt"]):
        with pytest.raises(MocapskinError):
            discover(bad)
    # A linked folder is searched (it was skipped without a word); a link loop ends; a FIFO
    # named like a clip is no clip (its reader would block).
    (lib / "b" / "linked").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "09_06.amc").write_text("x")
    (tmp_path / "elsewhere" / "loop").symlink_to(lib, target_is_directory=True)
    os.mkfifo(lib / "a" / "07_09.amc")
    stems = sorted(c.stem for c in discover([lib]))
    assert stems == ["07_01", "07_02", "08_01", "09_06", "131_01"]
    # A clip linked under another name is a clip of its own (its {stem} outputs were never
    # written: it ran once, under the first name); one file by one name, given twice, runs once.
    (lib / "a" / "07_03.amc").symlink_to(lib / "a" / "07_01.amc")
    named = discover([lib / "a", lib / "a" / "07_01.amc", lib / "a" / "07_03.amc"])
    assert [c.stem for c in named] == ["07_01", "07_02", "07_03"]
    assert named[2].motion == str(lib / "a" / "07_03.amc") and named[2].skeleton == str(lib / "a" / "07.asf")


def test_a_bvh_clip_goes_to_the_one_loader(tmp_path):
    path = tmp_path / "131_01.bvh"
    path.write_text("HIERARCHY\n")
    with pytest.raises(MocapskinError, match="131_01.bvh:1: expected a MOTION section"):
        load_clip(path)
    skeleton, motion = load_clip(WALK, ASF)
    assert motion.n_frames > 100 and skeleton.n_joints == 31


# ------------------------------------------------------------------------------- planning


def _recipe(*templates, **kwargs) -> Recipe:
    sinks = tuple(SinkRecipe(export_sink, dict(fmt=fmt, path=path, resume=False, force=False, **kwargs), "path")
                  for fmt, path in templates)
    return Recipe(skin={"methods": ("lbs", "dqbs"), "normals": False, "chunk_frames": None}, sinks=sinks)


def _clips(tmp_path, *names):
    for name in names:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
        (path.parent / (path.name.split("_")[0] + ".asf")).write_text("x")
    return discover([tmp_path / n for n in names])


def test_stem_and_subject_fill_output_paths_and_patterns(tmp_path):
    clip = _clips(tmp_path, "07_05.amc")[0]
    assert expand("out/{subject}/{stem}_{method}.pc2", clip) == "out/07/07_05_{method}.pc2"
    recipe = _recipe(("ply", str(tmp_path / "o" / "{subject}")), pattern="{stem}/{method}_{frame:03d}.{ext}")
    sink = recipe.sinks[0].make(clip, resume=False, force=False)
    from skinning.batch.plan import probe_job

    assert sink.plan(probe_job(clip, recipe))[0] == str(tmp_path / "o" / "07" / "07_05" / "lbs_001.ply")
    from skinning.batch.plan import default_cache

    both = _recipe(("npz", str(tmp_path / "o" / "{stem}.npz")), ("pc2", str(tmp_path / "o" / "pc2" / "{stem}")))
    assert default_cache(both) == str(tmp_path / "o" / ".mocapskin-cache")


def test_two_clips_writing_one_file_are_refused_before_any_work(tmp_path):
    clips = _clips(tmp_path, "x/07_01.amc", "y/07_01.amc")
    with pytest.raises(MocapskinError, match="would both write .*two clips of one name: rename one"):
        plan_clips(clips, _recipe(("npz", str(tmp_path / "out" / "{stem}.npz"))), False, False)   # {stem} is there
    with pytest.raises(MocapskinError, match="would both write .*put \\{stem\\}"):
        plan_clips(_clips(tmp_path, "07_08.amc", "07_09.amc"), _recipe(("npz", str(tmp_path / "out" / "all.npz"))),
                   False, False)
    # A clip whose name holds a field is not expanded twice ('07_{subject}' gave 07_07.npz).
    (named,) = _clips(tmp_path, "07_{subject}.amc")
    from skinning.batch.plan import expand

    assert expand("o/{subject}/{stem}.npz", named) == "o/07/07_{subject}.npz"
    with pytest.raises(MocapskinError, match="would both write"):        # a pattern without {stem}
        plan_clips(_clips(tmp_path, "07_02.amc", "07_03.amc"),
                   _recipe(("ply", str(tmp_path / "out")), pattern="{method}_{frame}.{ext}"), False, False)
    plan_clips(_clips(tmp_path, "07_02.amc", "07_03.amc"), _recipe(("ply", str(tmp_path / "out"))), False, False)
    assert not (tmp_path / "out").exists()
    # The same through the command line: exit 1, one line, nothing written, no worker started.
    result = cli("batch", tmp_path / "x", tmp_path / "y", "--workers", "1", "bind", BODY, "skin", "export", "npz",
                 tmp_path / "cli" / "{stem}.npz", check=1)
    assert result.stderr.count("\n") == 1 and "would both write" in result.stderr
    assert not (tmp_path / "cli").exists()
    # Not quiet: still the error alone (the "batch: N clips on ..." line came first).
    result = subprocess.run([sys.executable, "-m", "cli.main", "--no-progress", "batch", tmp_path / "x",
                             tmp_path / "y", "--workers", "1", "bind", BODY, "skin", "export", "npz",
                             tmp_path / "cli" / "{stem}.npz"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and result.stderr.startswith("Error: ") and result.stderr.count("\n") == 1, \
        result.stderr


def test_batch_takes_the_place_of_parse_and_refuses_what_a_batch_cannot_do(tmp_path):
    from click.testing import CliRunner

    from cli.main import cli as group

    def invoke(*args):
        return CliRunner().invoke(group, ["-q", *[str(a) for a in args]])

    result = invoke("parse", ASF, WALK, "batch", WALK, "--asf", ASF)
    assert result.exit_code == 2 and "'batch' takes the place of 'parse'" in result.output
    assert invoke("batch").exit_code == 2                                   # CLIPS required
    result = invoke("batch", WALK, "--asf", ASF, "bind", BODY, "--save-weights", tmp_path / "w.npz")
    assert result.exit_code == 2 and "binding cache" in result.output and not (tmp_path / "w.npz").exists()
    result = invoke("batch", WALK, "--asf", ASF, "--summary", tmp_path / "s.txt", "export", "npz",
                    tmp_path / "{stem}.npz")
    assert result.exit_code == 2 and ".csv or .json" in result.output and not list(tmp_path.iterdir())
    for flag in ("--resume", "--force"):           # a sink's own flag: the batch's is meant
        result = invoke("batch", WALK, "--asf", ASF, "bind", BODY, "skin", "export", "npz", tmp_path / "{stem}.npz",
                        flag)
        assert result.exit_code == 2 and f"in a batch {flag} goes to batch itself" in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1 and not list(tmp_path.iterdir())
    # Found before any clip runs, in one line (they were found per clip, or after the whole batch):
    # a missing mesh, a summary whose folder is a file; a malformed scheduler address is a usage error.
    (tmp_path / "plain").write_text("x")
    for args, code, message in (
            (["bind", tmp_path / "none.obj", "skin", "export", "npz", tmp_path / "o" / "{stem}.npz"], 1,
             "none.obj: cannot read file: No such file or directory"),
            (["--summary", tmp_path / "plain" / "s.csv", "bind", BODY, "skin", "export", "npz",
              tmp_path / "o" / "{stem}.npz"], 1, f"{tmp_path / 'plain'} is not a directory"),
            (["--scheduler", "bogus", "bind", BODY, "skin", "export", "npz", tmp_path / "o" / "{stem}.npz"], 2,
             "expected 'local' or a scheduler's address"),
            (["--cache", tmp_path / "plain" / "cache", "bind", BODY, "skin", "export", "npz",
              tmp_path / "o" / "{stem}.npz"], 1, "cannot write the batch's cache")):
        result = invoke("batch", WALK, "--asf", ASF, *args)
        assert result.exit_code == code and message in result.output, result.output
        assert not (tmp_path / "o").exists()


def test_existing_outputs_are_refused_without_resume_or_force(tmp_path):
    clips = _clips(tmp_path, "07_02.amc")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "07_02.npz").write_bytes(b"old")
    recipe = _recipe(("npz", str(tmp_path / "out" / "{stem}.npz")))
    with pytest.raises(MocapskinError, match="already exists"):
        plan_clips(clips, recipe, False, False)
    plan_clips(clips, recipe, True, False)
    plan_clips(clips, recipe, False, True)


PATTERNS = {"default": (None, "07_02_dqbs_00137.ply"), "folder": ("{method}/{frame:03d}.{ext}", "lbs/941.ply"),
            "f": ("f{frame}-{method}.{ext}", "f12345-dqbs.ply"),
            "stem-digits-before": ("{stem}{frame}_{method}.{ext}", "07_02137_lbs.ply"),
            "stem-digits-after": ("{frame}{stem}_{method}.{ext}", "13707_02_lbs.ply"),
            "space-fill": ("{frame:5}_{method}.{ext}", "  137_lbs.ply"),
            "other-fill": ("{frame:_>5}_{method}.{ext}", "__137_lbs.ply"),
            "left-aligned": ("{method}_{frame:<6}.{ext}", "dqbs_137   .ply")}


@pytest.mark.parametrize("pattern, name", list(PATTERNS.values()), ids=list(PATTERNS))
def test_a_per_frame_output_under_any_frame_number_is_refused_before_any_work(tmp_path, pattern, name):
    """The clips' frames are read only by the workers, so the plan probes frames 1 and 2; a file
    of another frame (a longer earlier run) is found by listing the output folder."""
    clips = _clips(tmp_path, "07_02.amc", "07_03.amc")
    recipe = _recipe(("ply", str(tmp_path / "out" / "{stem}")), **({"pattern": pattern} if pattern else {}))
    plan_clips(clips, recipe, False, False)
    path = tmp_path / "out" / "07_02" / name
    path.parent.mkdir(parents=True)
    path.write_bytes(b"old")
    with pytest.raises(MocapskinError, match="already exist"):
        plan_clips(clips, recipe, False, False)
    plan_clips(clips, recipe, True, False)
    plan_clips(clips, recipe, False, True)
    path.unlink()
    for other in ("07_02_lbs_00137.ply.bak", "07_02_cor_00137.ply", "notes.txt", "lbs_" + "9" * 30 + ".ply",
                  "07_02_lbs_" + "9" * 30 + ".ply", "lbs/" + "9" * 30 + ".ply"):   # not names the export writes
        (path.parent / other).parent.mkdir(parents=True, exist_ok=True)
        (path.parent / other).write_bytes(b"x")
    plan_clips(clips, recipe, False, False)


def test_a_done_record_holds_while_its_outputs_and_inputs_are_unchanged(tmp_path):
    from skinning.batch.plan import is_complete, record_path, write_record

    clip = _clips(tmp_path, "07_02.amc")[0]
    recipe = _recipe(("npz", str(tmp_path / "{stem}.npz")))
    output = tmp_path / "07_02.npz"
    output.write_bytes(b"complete")
    record = record_path(str(tmp_path / "cache"), clip, recipe)
    assert not is_complete(record)
    os.makedirs(os.path.dirname(record), exist_ok=True)
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    folder, name = os.path.split(record)
    left = os.path.join(folder, f".{name}.{dead}.0a1b.part")    # a worker killed while writing it
    with open(left, "w") as handle:
        handle.write("{")
    write_record(record, [str(output)], clip.motion)
    assert is_complete(record) and record == record_path(str(tmp_path / "cache"), clip, recipe)
    assert not os.path.exists(left)
    output.write_bytes(b"cut")                                   # another size: not the file recorded
    assert not is_complete(record)
    os.utime(clip.motion, ns=(1, 1))                             # an edited clip: another record
    assert record_path(str(tmp_path / "cache"), clip, recipe) != record


def test_the_summary_reads_back_as_csv_and_json(tmp_path):
    results = [ClipResult(index=1, clip="b.amc", status="failed", error="b.amc:3: bad, \"quoted\""),
               ClipResult(index=0, clip="a.amc", skeleton="a.asf", status="done", frames=8, bytes=123,
                          binding="computed")]
    write_summary(str(tmp_path / "s.csv"), results)
    write_summary(str(tmp_path / "s.json"), results)
    with open(tmp_path / "s.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert tuple(table[0]) == COLUMNS and [r["clip"] for r in table] == ["a.amc", "b.amc"]
    assert table[1]["error"] == 'b.amc:3: bad, "quoted"' and table[0]["frames"] == "8"
    listed = json.loads((tmp_path / "s.json").read_text())
    assert listed[0]["bytes"] == 123 and listed[1]["status"] == "failed"
    with pytest.raises(MocapskinError):
        write_summary(str(tmp_path / "s.txt"), results)


# ------------------------------------------------------------------------------- binding cache


def test_clips_go_out_first_of_each_binding_group_then_the_rest_each_longest_first(tmp_path):
    from skinning.batch.discovery import Clip
    from skinning.batch.job import ClipTask
    from skinning.batch.runner import dispatch_order

    asf = tmp_path / "07.asf"
    asf.write_text("")
    (tmp_path / "link.asf").symlink_to(asf)                  # the same skeleton file by another name
    sizes = {"07_01.amc": 300, "07_05.amc": 500, "07_11.amc": 400, "09_12.amc": 900, "09_06.amc": 100,
             "a.bvh": 50, "b.bvh": 700, "07_02.amc": 600}
    skeletons = {"07_01.amc": asf, "07_05.amc": asf, "07_11.amc": tmp_path / "link.asf",
                 "09_12.amc": tmp_path / "09.asf", "09_06.amc": tmp_path / "09.asf", "07_02.amc": asf}
    tasks = [ClipTask(index=i, clip=Clip(motion=str(tmp_path / name), skeleton=(str(skeletons[name])
                                                                             if name in skeletons else None),
                                         stem=name.split(".")[0], subject=name.split("_")[0]), recipe=None)
             for i, name in enumerate(sizes)]
    order = [os.path.basename(t.clip.motion)
             for t in dispatch_order(tasks, lambda path: sizes[os.path.basename(path)])]
    # leaders: the longest clip of 09, the two BVH files (each its own skeleton), the longest of 07
    assert order == ["09_12.amc", "b.bvh", "07_02.amc", "a.bvh", "07_05.amc", "07_11.amc", "07_01.amc",
                     "09_06.amc"]
    assert sorted(t.index for t in dispatch_order(tasks, lambda path: 0)) == list(range(len(tasks)))


def test_a_batch_hands_its_clips_to_the_executor_leaders_first(tmp_path, monkeypatch):
    """The real clips of ../shared/data/cmu through run_batch: the executor receives the first
    (longest) clip of each ASF, longest first, then the others, longest first (worked out here
    from the files' sizes)."""
    from skinning.batch import executors
    from skinning.batch.runner import BatchOptions, run_batch

    cmu_path("07.asf")
    received = []

    def run(self, tasks, on_result, cancelled):
        received.extend(os.path.basename(t.clip.motion) for t in tasks)
        return True

    monkeypatch.setattr(executors.LocalPool, "run", run)
    clips = discover([str(CMU)])
    run_batch(clips, Recipe(), BatchOptions(workers=2, cache=str(tmp_path)))
    by_size = sorted((p for p in os.listdir(CMU) if p.endswith(".amc")), key=lambda p: -os.path.getsize(CMU / p))
    leaders = [p for k, p in enumerate(by_size) if p.split("_")[0] not in {q.split("_")[0] for q in by_size[:k]}]
    assert received == leaders + [p for p in by_size if p not in leaders]
    assert len(set(p.split("_")[0] for p in received[:len(leaders)])) == len(leaders) >= 2


def test_the_buffer_pool_lends_a_finished_pass_s_memory_and_never_one_buffer_twice():
    from skinning.deform import BufferPool

    pool = BufferPool(keep_bytes=10 * 4 * 100 * 3)            # room for ten 100-vertex frames
    with pool.lease() as take:
        a, b = take((4, 100, 3)), take((2, 100, 3))
        assert a.shape == (4, 100, 3) and a.dtype == np.float32 and a.flags.c_contiguous
        assert not np.shares_memory(a, b) and pool.fresh == 2
        with pool.lease() as other:                            # a lease open at the same time
            c = other((1, 100, 3))
            assert not np.shares_memory(c, a) and not np.shares_memory(c, b) and pool.fresh == 3
    with pool.lease() as take:                                  # the next pass: the same memory, no new buffer
        again = take((3, 50, 3))
        assert pool.fresh == 3 and any(np.shares_memory(again, x) for x in (a, b, c))
        big = take((40, 100, 3))                               # larger than any spare: new
        assert pool.fresh == 4
    with pool.lease() as take:
        again = take((40, 100, 3))
        assert not np.shares_memory(again, big) and pool.fresh == 5    # over keep_bytes: not kept
        assert big.nbytes > pool.keep_bytes


def test_clips_skinned_into_an_earlier_clip_s_buffers_give_the_bytes_of_fresh_buffers(tmp_path):
    """The batch worker's pool: a clip skinned into the buffers of the clip before it (all three
    methods, normals, chunks of 7 frames with a partial last one) writes the npz a pass into new
    buffers writes, and borrows no new buffer."""
    from skinning import sinks as sinkmod
    from skinning.bind import bind
    from skinning.deform import BufferPool
    from skinning.exchange.meshes import load_mesh

    skeleton, walk = load_clip(WALK, ASF)
    stress = load_clip(str(SAMPLES / "stress.amc"), ASF)[1].select(np.arange(30))
    binding = bind(skeleton, load_mesh(BODY))
    methods = ("lbs", "dqbs", "cor")

    def export(motion, path, buffers):
        job = sinkmod.Job(stem="x", methods=methods, frame_numbers=motion.frame_numbers, fps=motion.fps, normals=True)
        sink = export_sink("npz", str(path))
        sink.check()
        sink.plan(job)
        context = sinkmod.Context(job=job, skeleton=binding.rig(skeleton), motion=motion, binding=binding)
        sinkmod.run([sink], context, chunk_frames=7, buffers=buffers)

    pool = BufferPool()
    export(stress, tmp_path / "stress.npz", pool)
    borrowed = pool.fresh
    assert borrowed == 2 * 2 * len(methods)                     # two chunks per method, points and normals
    export(walk.select(np.arange(45)), tmp_path / "reused.npz", pool)
    assert pool.fresh == borrowed
    export(walk.select(np.arange(45)), tmp_path / "fresh.npz", None)
    assert (tmp_path / "reused.npz").read_bytes() == (tmp_path / "fresh.npz").read_bytes()
    with np.load(tmp_path / "reused.npz") as reused, np.load(tmp_path / "stress.npz") as first:
        assert not np.array_equal(reused["vertices_dqbs"][:30], first["vertices_dqbs"])   # (not the old frames)


def test_the_binding_cache_computes_once_reuses_and_recomputes_on_change(tmp_path, monkeypatch):
    from skinning import asfamc
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    skeleton = asfamc.load_asf(ASF)
    options = dict(mesh=BODY, align="auto", smooth=1, influences=4, weights="projection")
    monkeypatch.setattr(bcache, "_MEMORY", {})
    first, how = bcache.cached_binding(skeleton, options, str(tmp_path))
    assert how == "computed"
    assert bcache.cached_binding(skeleton, options, str(tmp_path))[1] == "memory"
    monkeypatch.setattr(bcache, "_MEMORY", {})              # another worker: the same entry from disk
    again, how = bcache.cached_binding(asfamc.load_asf(ASF), options, str(tmp_path))
    assert how == "disk"
    direct = bind(skeleton, load_mesh(BODY), smooth=1, max_influences=4)   # the binding, computed directly
    for got in (first, again):
        np.testing.assert_array_equal(got.weights.joints, direct.weights.joints)
        np.testing.assert_array_equal(got.weights.weights, direct.weights.weights)
        np.testing.assert_array_equal(got.bind_world, direct.bind_world)
        np.testing.assert_array_equal(got.mesh_from_skeleton, direct.mesh_from_skeleton)
        np.testing.assert_array_equal(got.skeleton.lengths, direct.skeleton.lengths)
        assert got.summary == direct.summary and got.scale == direct.scale
    monkeypatch.setattr(bcache, "_MEMORY", {})
    assert bcache.cached_binding(skeleton, dict(options, smooth=2), str(tmp_path))[1] == "computed"
    moved = tmp_path / "moved.obj"                          # the mesh with one vertex moved
    lines = open(BODY).read().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("v "))
    x, y, z = (float(v) for v in lines[k].split()[1:4])
    lines[k] = f"v {x + 1e-3} {y} {z}"
    moved.write_text("\n".join(lines) + "\n")
    changed, how = bcache.cached_binding(skeleton, dict(options, mesh=str(moved)), str(tmp_path))
    assert how == "computed" and changed.mesh.vertices[0, 0] == pytest.approx(x + 1e-3)
    entries = sorted(p.name for p in (tmp_path / "bindings").iterdir() if p.name.endswith(".binding.npz"))
    assert len(entries) == 3
    # A damaged entry (empty, truncated: EOFError, BadZipFile) is computed again, not a failure of
    # every clip of the subject on every later run.
    entry = tmp_path / "bindings" / entries[0]
    for damage in (b"", entry.read_bytes()[:3000]):
        entry.write_bytes(damage)
        monkeypatch.setattr(bcache, "_MEMORY", {})
        for mesh_options in (options, dict(options, smooth=2), dict(options, mesh=str(moved))):
            bcache.cached_binding(skeleton, mesh_options, str(tmp_path))
        assert entry.stat().st_size > 3000


def test_the_binding_cache_key_covers_the_joint_map_and_the_role_and_mesh_code():
    """Two batches with different --joint-map files (other roles: another alignment and binding)
    shared one cache key; so did the code of the roles and the mesh reader, which decide a binding
    too."""
    from dataclasses import replace

    from skinning import asfamc

    skeleton = asfamc.load_asf(ASF)
    mapped = replace(skeleton, joint_map=(("rhumerus", "left_upper_arm"),))
    assert bcache.skeleton_digest(mapped) != bcache.skeleton_digest(skeleton)
    assert bcache.skeleton_digest(asfamc.load_asf(ASF)) == bcache.skeleton_digest(skeleton)
    assert {"skinning.roles", "skinning.exchange.meshes", "skinning.exchange.gltf_scene"} <= set(bcache._CODE)


def test_the_binding_cache_sweeps_the_temporaries_of_a_worker_killed_while_it_wrote_the_entry(tmp_path, monkeypatch):
    """A worker killed while writing an entry leaves its temporaries (seen in CI: the killed-worker
    test found one); the next worker that takes the entry's lock removes them, and keeps a live
    writer's and other entries'."""
    from skinning import asfamc

    skeleton = asfamc.load_asf(ASF)
    options = dict(mesh=BODY, align="auto", smooth=1, influences=4, weights="projection")
    key = bcache.binding_key(skeleton, bcache.load_mesh_once(BODY)[0], options)
    folder = tmp_path / "bindings"
    folder.mkdir()
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = [folder / f".{key}.binding.npz.{dead}.0a1b.part", folder / f".{key}.weights.npz.{dead}.0a1b.part"]
        kept = [folder / f".{key}.binding.npz.{sleeper.pid}.0a1b.part", folder / f".other.binding.npz.{dead}.0a1b.part"]
        for path in stale + kept:
            path.write_bytes(b"partial")
        monkeypatch.setattr(bcache, "_MEMORY", {})
        assert bcache.cached_binding(skeleton, options, str(tmp_path))[1] == "computed"
        assert [p.name for p in stale if p.exists()] == [] and all(p.exists() for p in kept)
        assert (folder / f"{key}.binding.npz").is_file() and (folder / f"{key}.weights.npz").is_file()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_the_binding_cache_keeps_the_centres_of_rotation_with_the_weights(tmp_path, monkeypatch):
    """A CoR batch computes a subject's centres once: the entry's weight file gets them
    (``cor_centres``), and another worker reads them instead of computing them again."""
    from skinning import asfamc, cor
    from skinning.stream import centres

    skeleton = asfamc.load_asf(ASF)
    options = dict(mesh=BODY, align="auto", smooth=1, influences=4, weights="projection")
    monkeypatch.setattr(bcache, "_MEMORY", {})
    plain, how = bcache.cached_binding(skeleton, options, str(tmp_path))
    assert how == "computed" and plain.centres is None
    with_centres, how = bcache.cached_binding(skeleton, options, str(tmp_path), centres=True)
    assert how == "computed" and with_centres.centres is not None
    np.testing.assert_array_equal(with_centres.centres, centres(plain))          # computed from the binding
    monkeypatch.setattr(bcache, "_MEMORY", {})                                   # another worker
    calls = []
    monkeypatch.setattr(cor, "centres_of_rotation", lambda *a, **k: calls.append(1))
    again, how = bcache.cached_binding(skeleton, options, str(tmp_path), centres=True)
    assert how == "disk" and calls == []
    np.testing.assert_array_equal(again.centres, with_centres.centres)
    assert bcache.cached_binding(skeleton, options, str(tmp_path))[1] == "memory"


# ------------------------------------------------------------------------------- whole batches

CLIPS = ("07_01", "07_05", "09_06", "16_24")
FRAMES = ["--frames", "1:9"]


def _real_clips():
    for name in CLIPS:
        cmu_path(f"{name}.amc")
    if not os.path.exists(MH_BODY):
        pytest.skip(f"{MH_BODY} not available")
    return [str(CMU / f"{n}.amc") for n in CLIPS]


@pytest.mark.slow
def test_a_broken_clip_fails_alone_and_the_summary_names_it(tmp_path):
    clips = _real_clips()
    lib = tmp_path / "lib"
    lib.mkdir()
    shutil.copy(CMU / "07.asf", lib / "07.asf")
    text = (CMU / "07_01.amc").read_text()
    cut = text.index("\n3\n") + 40                                      # inside frame 3's root line
    (lib / "07_77.amc").write_text(text[:cut])
    (lib / "99_01.amc").write_text(text)                               # no 99.asf
    out = tmp_path / "out"
    result = cli("batch", *clips, lib, *FRAMES, "--workers", "2", "--summary", out / "s.csv", "bind", MH_BODY,
                 "skin", "export", "npz", out / "{subject}" / "{stem}.npz", check=1)
    rows = summary_rows(out / "s.csv")
    assert {k: r["status"] for k, r in rows.items()} == {**{f"{n}.amc": "done" for n in CLIPS},
                                                         "07_77.amc": "failed", "99_01.amc": "failed"}
    assert f"07_77.amc:{text[:cut].count(chr(10)) + 1}: bone 'root'" in rows["07_77.amc"]["error"]
    assert "99.asf" in rows["99_01.amc"]["error"]
    assert "07_77.amc" in result.stderr and "99_01.amc" in result.stderr and "Traceback" not in result.stderr
    for name in CLIPS:
        with np.load(out / name.split("_")[0] / f"{name}.npz", allow_pickle=False) as data:
            assert data["vertices_dqbs"].shape == (8, 13380, 3)
            assert list(data["frame_numbers"]) == list(range(1, 9))
    assert not (out / "07" / "07_77.npz").exists() and not temporaries(out)
    # One binding per subject: 07 is computed once and reused by its other clips.
    bindings = [rows[f"{n}.amc"]["binding"] for n in ("07_01", "07_05")]
    assert sorted(bindings)[0] == "computed" and sorted(bindings)[1] in ("disk", "memory")
    assert rows["09_06.amc"]["binding"] == "computed" and rows["16_24.amc"]["binding"] == "computed"
    assert int(rows["07_05.amc"]["bytes"]) == os.path.getsize(out / "07" / "07_05.npz")


def _children(pid: int) -> list:
    """Worker processes under process ``pid``: the local pool's (forked from it, so with its
    command line, or spawned) or those multiprocessing's fork server forked (a LocalCluster's),
    not the server itself."""
    import psutil

    def worker(p, batch):
        line = " ".join(p.cmdline())
        if "resource_tracker" in line:
            return False
        if p.ppid() == pid and p.cmdline() == batch:
            return True
        return "spawn_main" in line or ("forkserver" in line and "forkserver" in " ".join(p.parent().cmdline()))

    try:
        batch = psutil.Process(pid).cmdline()
        return [p for p in psutil.Process(pid).children(recursive=True) if worker(p, batch)]
    except psutil.Error:
        return []


def _kill_a_worker_mid_clip(process, out, deadline=180) -> bool:
    """Once a worker has written part of a clip (a file in out/), kill -9 one worker; True if it
    happened while the batch was still running."""
    started = time.monotonic()
    while process.poll() is None and time.monotonic() - started < deadline:
        written = [n for _, _, names in os.walk(out) for n in names if n.endswith((".ply", ".part"))]
        workers = _children(process.pid)
        if written and workers:
            workers[0].kill()
            return process.poll() is None
        time.sleep(0.05)
    return False


PLY_LINE = ["bind", MH_BODY, "skin", "export", "ply"]


def _ply_batch(out, *extra):
    return [sys.executable, "-m", "cli.main", "-q", "batch", *_real_clips(), "--frames", "1:41", *extra,
            *PLY_LINE, str(out / "{stem}"), "export", "pc2", str(out / "{stem}.pc2")]


@pytest.mark.slow
def test_local_cluster_workers_keep_glibc_s_own_mmap_threshold_and_run_quieter(monkeypatch):
    """Dask's nannies set MALLOC_TRIM_THRESHOLD_ before starting a worker, which fixes glibc's
    mmap threshold (every block over 128 KiB faults its pages in again); --scheduler local's
    workers go without it and keep Dask's other settings (OMP_NUM_THREADS=1), run without the
    profiler and with slower monitors, and are forked from a one-thread fork server. Asked of a
    real worker process."""
    pytest.importorskip("distributed")
    import psutil

    from skinning.batch.executors import LOCAL_CLUSTER_SETTINGS, DaskPool

    for name in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # (an earlier cluster
        monkeypatch.delenv(name, raising=False)                                       # here sets them)
    import dask

    with DaskPool("local", 1).session() as (client, cluster):
        preloaded = client.submit(eval, "[m in __import__('sys').modules for m in ('skinning.sinks', 'skinning.clips', "
                                        "'skinning.batch.cache', 'skinning._native')]", pure=False).result(timeout=120)
        trim = client.submit(os.getenv, "MALLOC_TRIM_THRESHOLD_", "unset", pure=False).result(timeout=120)
        omp = client.submit(os.getenv, "OMP_NUM_THREADS", "unset", pure=False).result(timeout=120)
        pid = client.submit(os.getpid, pure=False).result(timeout=120)
        settings = client.submit(_dask_settings, list(LOCAL_CLUSTER_SETTINGS), pure=False).result(timeout=120)
        logged = client.submit(_worker_logs_what, pure=False).result(timeout=120)
        parent = psutil.Process(client.submit(os.getppid, pure=False).result(timeout=120))
        server = (" ".join(parent.cmdline()), parent.num_threads())
        method = dask.config.get("distributed.worker.multiprocessing-method")   # (a restarted worker's too)
    # Leaving the session restores Dask's own configuration, distributed's defaults included.
    assert dask.config.get("distributed.worker.multiprocessing-method") == "spawn"
    assert dask.config.get("distributed.worker.profile.enabled") is True
    assert method == "forkserver"
    assert pid != os.getpid()                                      # a worker process, not this one
    assert (trim, omp) == ("unset", "1")                           # Dask's OMP_NUM_THREADS: its other setting
    # The quieter periodic work reaches the workers (Dask's defaults: True, 500ms, 20ms, 100ms).
    assert settings == [False, "5s", "1s", "1s"]
    # Forked from multiprocessing's fork server (not from this process), which runs one thread.
    assert "forkserver" in server[0] and server[1] == 1, server
    # The chain imported before the fork (not the compiled kernels: their thread pool is a worker's own).
    assert preloaded == [True, True, True, False]
    # The heartbeat's failure at the cluster's close (a traceback after Ctrl-C) stays off the
    # terminal; the worker's other errors do not.
    assert logged == {"Failed to communicate with scheduler during heartbeat.": False, "Some other error": True}


def _worker_logs_what():
    """Whether the worker's distributed.worker logger passes each message (its filters)."""
    import logging

    logger = logging.getLogger("distributed.worker")
    return {message: bool(logger.filter(logger.makeRecord(logger.name, logging.ERROR, __file__, 1, message, (), None)))
            for message in ("Failed to communicate with scheduler during heartbeat.", "Some other error")}


def _dask_settings(keys):
    import dask

    return [dask.config.get(key) for key in keys]


@pytest.mark.slow
def test_local_pool_and_dask_local_cluster_give_the_same_bytes_even_when_a_worker_dies(tmp_path):
    pytest.importorskip("distributed")
    ref = tmp_path / "local"
    subprocess.run(_ply_batch(ref, "--workers", "2"), cwd=ROOT, check=True, capture_output=True, timeout=600)
    expected = tree(ref)
    assert len(expected) == len(CLIPS) * (40 * 2 + 2)
    out = tmp_path / "dask"
    process = subprocess.Popen(_ply_batch(out, "--scheduler", "local", "--workers", "2", "--summary",
                                          str(tmp_path / "dask.json")), cwd=ROOT, stderr=subprocess.PIPE, text=True)
    killed = _kill_a_worker_mid_clip(process, out)
    _, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr
    assert killed, "the batch ended before a worker could be killed"
    assert differences(tree(out), expected) == [] and not temporaries(out)
    assert all(r["status"] == "done" for r in json.loads((tmp_path / "dask.json").read_text()))

    # A scheduler and two workers started by hand, as the README shows: --scheduler tcp://...
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    address = f"tcp://127.0.0.1:{port}"
    started = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        started.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1",
                                         "--no-dashboard"], env={**os.environ, "MOCAPSKIN_THREADS": "1"},
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "tcp"
        result = subprocess.run(_ply_batch(out, "--scheduler", address), cwd=ROOT, capture_output=True, text=True,
                                timeout=600)
        assert result.returncode == 0, result.stderr
        assert differences(tree(out), expected) == []

        # Ctrl-C of a batch on that cluster stops the clips running on its workers too (the stop
        # flag), waits for them, and leaves no temporary; the workers stay up and --resume finishes.
        out = tmp_path / "tcp-int"
        line = _ply_batch(out, "--scheduler", address, "--summary", str(tmp_path / "i.json"))
        line.insert(line.index("skin") + 1, "--chunk-frames")          # safe points every 4 frames
        line.insert(line.index("skin") + 2, "4")
        process = subprocess.Popen(line, cwd=ROOT, stderr=subprocess.PIPE, text=True)
        _wait_for_output(process, out)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=180)
        assert process.returncode == 130, stderr
        assert not temporaries(out) and "Traceback" not in stderr
        assert not (out / ".mocapskin-cache" / "stop").exists()                 # the flag is gone
        rows = json.loads((tmp_path / "i.json").read_text())
        partial = tree(out)
        assert len(partial) < len(expected) and all(expected[k] == v for k, v in partial.items())
        assert "interrupted" in {r["status"] for r in rows}, rows
        assert all(p.poll() is None for p in started), "a worker went down with the batch"
        result = subprocess.run(_ply_batch(out, "--scheduler", address, "--resume"), cwd=ROOT, capture_output=True,
                                text=True, timeout=600)
        assert result.returncode == 0, result.stderr
        assert differences(tree(out), expected) == [] and not temporaries(out)
    finally:
        for process in reversed(started):
            process.terminate()
            process.wait(timeout=60)


def _wait_for_output(process, out, deadline=180) -> None:
    """Until a clip has started writing (a PLY or a temporary outside the cache)."""
    started = time.monotonic()
    while process.poll() is None and time.monotonic() - started < deadline and not \
            [n for f, _, names in os.walk(out) if ".mocapskin-cache" not in f for n in names
             if n.endswith((".ply", ".part"))]:
        time.sleep(0.02)
    assert process.poll() is None, "the batch ended before it could be stopped"


def _signalled_cluster_batch(out, number) -> str:
    """Start a --scheduler local batch into ``out``, send ``number`` to its process group once a
    clip writes, and return its stderr (the batch exited 130)."""
    process = subprocess.Popen(_ply_batch(out, "--scheduler", "local", "--workers", "2"), cwd=ROOT,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
    _wait_for_output(process, out)
    os.killpg(process.pid, number)
    _, stderr = process.communicate(timeout=180)
    assert process.returncode == 130, stderr
    return stderr


@pytest.mark.slow
def test_ctrl_c_at_the_terminal_stops_a_local_cluster_batch_cleanly(tmp_path):
    """The terminal's Ctrl-C reaches the whole process group, LocalCluster workers included: they
    ignore it (a preload) and stop their clips at the batch's stop flag instead of dying with a
    traceback; --resume then finishes the batch."""
    pytest.importorskip("distributed")
    ref, out = tmp_path / "ref", tmp_path / "out"
    subprocess.run(_ply_batch(ref, "--workers", "2"), cwd=ROOT, check=True, capture_output=True, timeout=600)
    stderr = _signalled_cluster_batch(out, signal.SIGINT)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert not temporaries(out)
    result = subprocess.run(_ply_batch(out, "--scheduler", "local", "--workers", "2", "--resume"), cwd=ROOT,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert differences(tree(out), tree(ref)) == [] and not temporaries(out)
    # SIGTERM to the group (timeout, a job's stop) likewise: the workers ignore it too (killed
    # mid-write, they left temporaries behind while the batch said the rest was removed).
    out = tmp_path / "term"
    _signalled_cluster_batch(out, signal.SIGTERM)
    assert not temporaries(out), temporaries(out)
    expected = tree(ref)
    assert all(expected[k] == v for k, v in tree(out).items())


def _alive(process) -> bool:
    """A psutil process still running (not gone, not a zombie nobody reaped)."""
    import psutil

    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.slow
def test_interrupted_and_killed_batches_resume_to_the_uninterrupted_result(tmp_path):
    ref = tmp_path / "ref"
    subprocess.run(_ply_batch(ref, "--workers", "1"), cwd=ROOT, check=True, capture_output=True, timeout=600)
    expected = tree(ref)

    def started(out, **kwargs):
        process = subprocess.Popen(_ply_batch(out, "--workers", "1"), cwd=ROOT, stderr=subprocess.PIPE, text=True,
                                   **kwargs)
        records = out / ".mocapskin-cache" / "done"
        while process.poll() is None and not (records.is_dir() and any(records.iterdir())):
            time.sleep(0.05)
        assert process.poll() is None, "the batch ended before it could be stopped"
        return process

    # Ctrl-C: the worker stops at its next safe point; every file under a final name is complete.
    out = tmp_path / "int"
    process = started(out)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 130, stderr
    assert not temporaries(out)
    partial = tree(out)
    assert partial and len(partial) < len(expected) and all(expected[k] == v for k, v in partial.items())
    result = subprocess.run(_ply_batch(out, "--workers", "1", "--resume", "--summary", str(tmp_path / "r.csv")),
                            cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert differences(tree(out), expected) == [] and not temporaries(out)
    statuses = [r["status"] for r in summary_rows(tmp_path / "r.csv").values()]
    assert "skipped" in statuses and "done" in statuses

    # SIGTERM to the whole process group (timeout, a cluster's job stop): the workers leave it to
    # the batch, which stops them as Ctrl-C does (it hung for ever when one died holding a lock).
    out = tmp_path / "term"
    process = started(out, start_new_session=True)
    os.killpg(process.pid, signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert not temporaries(out) and all(expected[k] == v for k, v in tree(out).items())

    # kill -9 of the batch process alone: its worker sees its parent gone, stops its clip at the
    # next safe point (temporaries removed) and exits; nothing is written after that.
    out = tmp_path / "orphan"
    process = started(out, start_new_session=True)
    workers = _children(process.pid)
    assert workers
    process.kill()
    process.wait(timeout=60)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "a worker outlived its batch"
    left = tree(out)
    time.sleep(1.0)
    assert tree(out) == left and not temporaries(out)
    assert all(expected[k] == v for k, v in left.items())
    subprocess.run(_ply_batch(out, "--workers", "1", "--resume"), cwd=ROOT, check=True, capture_output=True,
                   timeout=600)
    assert differences(tree(out), expected) == [] and not temporaries(out)

    # kill -9 of the whole batch (workers too): temporaries are left, never a partial final file.
    out = tmp_path / "kill"
    process = started(out, start_new_session=True)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    assert all(expected[k] == v for k, v in tree(out).items() if ".part" not in k)
    subprocess.run(_ply_batch(out, "--workers", "1", "--resume"), cwd=ROOT, check=True, capture_output=True,
                   timeout=600)
    assert differences(tree(out), expected) == [] and not temporaries(out)


@pytest.mark.slow
def test_a_local_worker_killed_mid_clip_has_its_clip_run_again(tmp_path):
    ref = tmp_path / "ref"
    subprocess.run(_ply_batch(ref, "--workers", "2"), cwd=ROOT, check=True, capture_output=True, timeout=600)
    out = tmp_path / "out"
    process = subprocess.Popen(_ply_batch(out, "--workers", "2", "--summary", str(tmp_path / "s.csv")), cwd=ROOT,
                               stderr=subprocess.PIPE, text=True)
    killed = _kill_a_worker_mid_clip(process, out)
    _, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr
    assert killed, "the batch ended before a worker could be killed"
    rows = summary_rows(tmp_path / "s.csv")
    assert all(r["status"] == "done" for r in rows.values()) and max(int(r["attempts"]) for r in rows.values()) == 2
    assert differences(tree(out), tree(ref)) == [] and not temporaries(out)



def test_resume_after_a_changed_line_is_refused_and_long_clip_names_keep_their_records(tmp_path):
    """--resume after changing the line (here --frames) would keep the old files and call the
    clips done: refused before any work, --force rewrites, and --resume then skips. A clip of a
    200-character name gets its done record (the name is cut, the key keeps it unique): the clip
    was reported failed with 'File name too long' on every run."""
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(ASF, clips / "07.asf")
    long_name = "07_" + "a" * 197
    shutil.copy(WALK, clips / f"{long_name}.amc")
    out = tmp_path / "out"

    def line(*flags, frames="1:9"):
        return ["batch", clips, "--frames", frames, "--workers", "1", *flags, "bind", BODY, "skin", "--method", "lbs",
                "export", "npz", out / "{stem}.npz"]

    cli(*line(), check=0)
    first = (out / f"{long_name}.npz").read_bytes()
    result = cli(*line("--resume", frames="1:5"), check=1)
    assert "finished before with another line" in result.stderr and "--force" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and (out / f"{long_name}.npz").read_bytes() == first
    cli(*line("--force", frames="1:5"), check=0)
    with np.load(out / f"{long_name}.npz") as data:
        assert data["frame_numbers"].tolist() == [1, 2, 3, 4]
    summary = tmp_path / "s.csv"
    cli(*line("--resume", "--summary", summary, frames="1:5"), check=0)
    (row,) = summary_rows(summary).values()
    assert row["status"] == "skipped" and int(row["frames"]) == 4 and int(row["files"]) == 1
    assert int(row["bytes"]) == (out / f"{long_name}.npz").stat().st_size            # (was 0 for a skipped clip)
    assert len(os.listdir(out / ".mocapskin-cache" / "done")) == 1            # the older record went
    # Another line writing other files into the same folder (and cache) is not a changed run of
    # this one: its --resume runs, and this line's --resume still skips (review finding).
    other = ["batch", clips, "--frames", "1:5", "--workers", "1", "--resume", "bind", BODY, "skin", "--method",
             "lbs", "export", "pc2", out / "{stem}.pc2"]
    cli(*other, check=0)
    assert (out / f"{long_name}.pc2").exists()
    cli(*line("--resume", "--summary", summary, frames="1:5"), check=0)
    assert [r["status"] for r in summary_rows(summary).values()] == ["skipped"]


def test_the_line_s_fingerprint_ignores_how_frames_are_chunked():
    """--chunk-frames streams the same bytes: a batch interrupted with it resumes without it (the
    resume was refused as a changed line); another method is another line."""
    from dataclasses import replace

    base = _recipe(("npz", "out/{stem}.npz"))
    chunked = replace(base, skin=dict(base.skin, chunk_frames=4))
    assert chunked.fingerprint() == base.fingerprint()
    assert replace(base, skin=dict(base.skin, methods=("lbs",))).fingerprint() != base.fingerprint()


#: Run in a fresh interpreter (this test process runs other threads: the kernels' pool, Dask's):
#: prints the start method of the local pool's workers, whether a worker has the chain imported,
#: and the start method with a second thread running.
_CONTEXT_PROBE = """
import sys, threading
from skinning.batch import executors
import skinning._native as native
context = executors.worker_context()
with context.Pool(1) as pool:
    loaded = pool.apply(eval, ("all(m in __import__('sys').modules for m in %r)" % (executors.WORKER_PRELOAD,),))
print(context.get_start_method(), native._library is not None, loaded)
stop = threading.Event()
other = threading.Thread(target=stop.wait)
other.start()
print(executors.worker_context().get_start_method())
stop.set()
other.join()
"""


def test_local_workers_are_forked_ready_where_that_is_safe(tmp_path):
    """On Linux, from a process running one thread, the local pool forks its workers with the
    chain imported and the kernels loaded (each spawned worker started an interpreter and imported
    it all again); with another thread running it spawns them (a fork copies no thread, so a lock
    that thread held would stay held in the worker). A real batch's workers are forked."""
    if not sys.platform.startswith("linux"):
        pytest.skip("fork is used on Linux only")
    probe = subprocess.run([sys.executable, "-c", _CONTEXT_PROBE], cwd=ROOT, capture_output=True, text=True,
                           timeout=120, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})     # (as the CLI sets it)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["fork", "True", "True", "spawn"], probe.stdout
    # Native threads count too: OpenBLAS asked for two runs one beside the main thread.
    probe = subprocess.run([sys.executable, "-c", _CONTEXT_PROBE], cwd=ROOT, capture_output=True, text=True,
                           timeout=120, env={**os.environ, "OPENBLAS_NUM_THREADS": "2"})
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split()[0] == "spawn", probe.stdout
    # A batch from the command line: its workers carry its own command line (forked), none is a
    # spawned interpreter.
    import psutil

    command = [sys.executable, "-m", "cli.main", "-q", "batch", WALK, str(SAMPLES / "stress.amc"), "--asf", ASF,
               "--workers", "2", "bind", BODY, "skin", "export", "ply", str(tmp_path / "{stem}")]
    process = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    seen = []
    deadline = time.monotonic() + 120
    while process.poll() is None and not seen and time.monotonic() < deadline:
        try:
            seen = [p.cmdline() for p in psutil.Process(process.pid).children()
                    if "resource_tracker" not in " ".join(p.cmdline())]
        except psutil.Error:
            pass
        time.sleep(0.02)
    _, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr
    assert seen, "no worker seen while the batch ran"
    assert all(line == command for line in seen), seen


def test_a_batch_without_a_compiler_runs_the_clips_that_need_no_kernels(tmp_path):
    """The batch loads the compiled kernels before forking its workers; where they cannot be
    built (no C compiler: a CC that does not exist, whose build is not on disk), the clips that
    need no kernels (a BVH to npz) still run and a clip that needs them fails alone, named in the
    summary, instead of the whole batch stopping before any summary (found by review)."""
    bvh = tmp_path / "moved.bvh"
    cli("parse", ASF, WALK, "--frames", "1:20", "export", "bvh", bvh, check=0)
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc")}
    out = tmp_path / "out"
    command = [sys.executable, "-m", "cli.main", "-q", "batch", str(bvh), "--workers", "1", "--summary",
               str(tmp_path / "s.csv"), "export", "npz", str(out / "{stem}.npz")]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    with np.load(out / "moved.npz", allow_pickle=False) as data:
        assert data["joint_world"].shape[0] == 19
    command = [sys.executable, "-m", "cli.main", "-q", "batch", str(bvh), WALK, "--asf", ASF, "--frames", "1:20",
               "--workers", "1", "--summary", str(tmp_path / "t.csv"), "bind", BODY, "skin", "export", "npz",
               str(out / "skinned" / "{stem}.npz")]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 1, result.stderr
    rows = summary_rows(tmp_path / "t.csv")
    assert {r["status"] for r in rows.values()} == {"failed"}
    assert all("C compiler" in r["error"] for r in rows.values()), rows


_EARLY_SERVER_PROBE = """
import os
from multiprocessing import forkserver
from cli.main import _scheduler_option
from skinning.batch.executors import DaskPool

_scheduler_option(None, None, "local")            # what the command line does while parsing
server = forkserver._forkserver._forkserver_pid
with DaskPool("local", 1).session() as (client, cluster):
    env = client.submit(lambda: (os.getenv("OMP_NUM_THREADS", "unset"), os.getenv("MALLOC_TRIM_THRESHOLD_", "unset")),
                        pure=False).result(timeout=120)
    parent = client.submit(os.getppid, pure=False).result(timeout=120)
print(server is not None, parent == server, *env)
"""


@pytest.mark.slow
def test_scheduler_local_starts_its_fork_server_while_the_command_line_is_parsed():
    """--scheduler local starts the fork server when the option is read (its import of distributed
    then overlaps the command's parsing and planning); the cluster's workers are forked from that
    server and still get Dask's pre-spawn environment from their nannies (OMP_NUM_THREADS=1),
    without MALLOC_TRIM_THRESHOLD_. (In a fresh process that variable came back: distributed's
    first import, inside the cluster's settings, merged its defaults into them again; a test
    process that had imported distributed before did not show it.)"""
    pytest.importorskip("distributed")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")}
    probe = subprocess.run([sys.executable, "-c", _EARLY_SERVER_PROBE], cwd=ROOT, capture_output=True, text=True,
                           timeout=300, env=env)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["True", "True", "1", "unset"], probe.stdout


def test_a_scheduler_local_command_that_ends_early_leaves_no_process_behind(tmp_path):
    """--scheduler local starts its fork server while the command line is read; a command that then
    ends before any cluster (a mesh that cannot be read) ends that server with it. Left alone, the
    server went on importing distributed for up to 3 s after the command had exited, holding the
    caller's stdout and stderr (a ``$(...)`` waited for it)."""
    pytest.importorskip("distributed")
    import psutil

    command = [sys.executable, "-m", "cli.main", "-q", "batch", WALK, "--asf", ASF, "--scheduler", "local",
               "bind", tmp_path / "none.obj", "skin", "export", "npz", tmp_path / "{stem}.npz"]
    process = subprocess.Popen([str(a) for a in command], cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    assert process.wait(timeout=120) == 1

    def left():
        found = []
        for p in psutil.process_iter(["pid", "status"]):
            try:
                if os.getpgid(p.pid) == process.pid and p.info["status"] != psutil.STATUS_ZOMBIE:
                    found.append(" ".join(p.cmdline())[:120])
            except (OSError, psutil.Error):
                pass
        return found

    # The server is gone at once; multiprocessing's resource tracker ends by itself when the
    # server and the command have closed its pipe (a moment later).
    assert not [line for line in left() if "forkserver" in line], left()
    deadline = time.monotonic() + 5
    while left() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert left() == [], left()


@pytest.mark.parametrize("scheduler", ["local", "tcp://127.0.0.1:1"])
def test_a_dask_install_that_does_not_load_is_one_line(tmp_path, scheduler):
    """A half-upgraded or broken distributed (found, but its import fails) is the one line naming
    why, exit 1 and nothing written; it was an internal error."""
    pytest.importorskip("distributed")
    fake = tmp_path / "site" / "distributed"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('cannot import name Foo from tornado')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    command = [sys.executable, "-m", "cli.main", "-q", "batch", WALK, "--asf", ASF, "--scheduler", scheduler,
               "export", "npz", tmp_path / "out" / "{stem}.npz"]
    result = subprocess.run([str(a) for a in command], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 1, result
    assert result.stderr.startswith("Error: --scheduler needs Dask distributed, which fails to load ("), result.stderr
    assert len(result.stderr.splitlines()) == 1 and "internal error" not in result.stderr
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.npz"))



def test_a_dask_batch_stopped_while_distributed_imports_starts_no_cluster(tmp_path):
    """A Ctrl-C while distributed imports (the first second of a Dask batch): the pool returns
    stopped without starting a cluster or reaching a scheduler (it went on to start the cluster,
    then closed it: 1-1.6 s more to exit; here a scheduler that is not there would have taken the
    15 s connection timeout), and no clip is reported as run."""
    pytest.importorskip("distributed")
    from skinning.batch.executors import DaskPool
    from skinning.batch.job import ClipTask

    clip = discover([WALK], asf=ASF)[0]
    tasks = [ClipTask(index=0, clip=clip, recipe=_recipe(("npz", str(tmp_path / "{stem}.npz"))),
                      cache=str(tmp_path / "cache"))]
    seen = []
    started = time.monotonic()
    assert DaskPool("tcp://127.0.0.1:1", 1).run(tasks, seen.append, lambda: True) is False
    assert time.monotonic() - started < 10 and seen == [] and not list(tmp_path.glob("*.npz"))
