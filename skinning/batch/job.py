"""The per-clip job: the one function every executor runs (a local worker process, a Dask worker).

:func:`run_clip` reads the clip (:func:`skinning.clips.load_clip`), plans its sinks for its real
frames, takes the binding from the cache (:mod:`.cache`), runs the one pass
(:func:`skinning.sinks.run`) and records the clip as done. It never raises for a clip's own
failure: a bad file, a failed write or an unexpected error comes back as a failed
:class:`ClipResult` with its one-line error, so the other clips go on.

Outputs are planned with ``resume`` unless ``force``: whatever a clip finds under a final name
was written complete by this batch (a worker that died after finishing some of the clip's files,
or an earlier run that ``--resume`` continues; files that existed before a batch without
``--resume`` were refused by :func:`.plan.plan_clips`), and the temporaries of dead writers are
swept.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass, field

from skinning.errors import MocapskinError


@dataclass(frozen=True)
class ClipTask:
    """One clip to run.

    Attributes
    ----------
    index : int
        The clip's position in the batch.
    clip : Clip
    recipe : Recipe
    cache : str or None
        The cache directory (bindings, done records); None: no disk cache.
    force : bool
        Overwrite outputs (else complete ones are kept).
    threads : int or None
        Compiled kernel threads of the worker process (None: the process's default).
    stop_flag : str or None
        A file whose existence asks the clip to stop at its next safe point (a Dask batch's
        Ctrl-C: workers elsewhere see it on the shared filesystem).
    """

    index: int
    clip: object
    recipe: object
    cache: str | None = None
    force: bool = False
    threads: int | None = None
    stop_flag: str | None = None


@dataclass
class ClipResult:
    """What became of one clip: a row of the batch summary."""

    index: int
    clip: str
    skeleton: str = ""
    status: str = "failed"           # done, failed, skipped (complete already), interrupted
    frames: int = 0
    seconds: float = 0.0
    outputs: str = ""
    files: int = 0
    bytes: int = 0
    error: str = ""
    binding: str = ""                # computed, disk, memory ("" without bind)
    bind_seconds: float = 0.0
    worker: str = ""
    attempts: int = 1
    rss_mb: float = 0.0              # the worker's peak resident memory when the clip ended
    warnings: list = field(default_factory=list)


def set_threads(threads: int | None) -> None:
    """Make the compiled kernels of this process use ``threads`` threads (None or 0: leave the
    process's setting, ``$MOCAPSKIN_THREADS`` or its CPUs)."""
    if not threads:
        return
    from skinning._native import set_threads as set_kernel_threads

    set_kernel_threads(int(threads))


_BUFFERS: list = []


def worker_buffers():
    """This worker process's :class:`skinning.deform.BufferPool`: each clip skins into the
    chunk buffers the clip before it used (fresh ones cost their pages' zeroing every clip)."""
    if not _BUFFERS:
        from skinning.deform import BufferPool

        _BUFFERS.append(BufferPool())
    return _BUFFERS[0]


def one_line(error: BaseException) -> str:
    """An error as one line (the CLI's form of a MocapskinError; a class name for others)."""
    text = " ".join(str(error).split())
    if isinstance(error, MocapskinError):
        return text
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def run_clip(task: ClipTask) -> ClipResult:
    """Run one clip of the batch (see the module docstring); never raises for the clip's failure."""
    set_threads(task.threads)
    from skinning import sinks as sinkmod

    clip = task.clip
    result = ClipResult(index=task.index, clip=clip.motion, skeleton=clip.skeleton or "",
                        worker=f"{socket.gethostname()}:{os.getpid()}")
    started = time.perf_counter()
    flag = task.stop_flag
    try:
        with sinkmod.cancelled_when((lambda: os.path.exists(flag)) if flag else (lambda: False)):
            sinkmod.check_cancelled()
            _run(task, result)
        result.status = "done"
    except sinkmod.Interrupted:
        result.status, result.error = "interrupted", "interrupted"
    except Exception as error:  # noqa: BLE001  one clip's failure, whatever it is, is that clip's row
        result.status, result.error = "failed", one_line(error)
    result.seconds = time.perf_counter() - started
    result.rss_mb = _peak_rss_mb()
    return result


def _peak_rss_mb() -> float:
    try:
        import resource
    except ImportError:          # pragma: no cover  (not POSIX)
        return 0.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _run(task: ClipTask, result: ClipResult) -> None:
    from skinning import sinks as sinkmod
    from skinning.batch.cache import cached_binding
    from skinning.batch.plan import record_path, targets, write_record
    from skinning.clips import floor_warnings, load_clip

    clip, recipe = task.clip, task.recipe
    if clip.problem:
        raise MocapskinError(clip.problem)
    skeleton, motion = load_clip(clip.motion, clip.skeleton, recipe.clip_options)
    sinkmod.check_cancelled()
    result.frames = motion.n_frames
    result.warnings += list(floor_warnings(skeleton, motion, clip.motion))
    sinks = [s.make(clip, resume=not task.force, force=task.force) for s in recipe.sinks]
    for sink in sinks:
        sink.check()
    skin = recipe.skin or {}
    job = sinkmod.Job(stem=clip.stem, methods=recipe.methods, frame_numbers=motion.frame_numbers, fps=motion.fps,
                      normals=bool(skin.get("normals")), subject=clip.subject)
    outputs = {sink.label: sink.plan(job) for sink in sinks}   # (collisions: refused for the whole batch)
    binding = None
    if recipe.bind is not None:
        started = time.perf_counter()
        binding, result.binding = cached_binding(skeleton, recipe.bind, task.cache, centres="cor" in recipe.methods)
        result.bind_seconds = time.perf_counter() - started
        sinkmod.check_cancelled()
        result.warnings += list(binding.warnings)
    result.outputs = "; ".join(outputs)
    if not sinks:
        return
    rig = binding.rig(skeleton) if binding is not None else skeleton
    context = sinkmod.Context(job=job, skeleton=rig, motion=motion, binding=binding, parsed=skeleton)
    summaries = sinkmod.run(sinks, context, skin.get("chunk_frames"), buffers=worker_buffers())
    for summary in summaries:
        result.warnings += list(summary.warnings)
    paths = [p for listed in outputs.values() for p in listed]
    # The clip's outputs as they are on disk, those a resume kept included (the sinks count only
    # the files they wrote).
    result.files, result.bytes = output_sizes(paths)
    if task.cache is not None:
        write_record(record_path(task.cache, clip, recipe), paths, clip.motion, frames=result.frames,
                     labels=tuple(outputs), named=targets(clip, recipe))


def output_sizes(paths) -> tuple:
    """(files, bytes) of the ``paths`` that exist."""
    sizes = [os.path.getsize(p) for p in paths if os.path.isfile(p)]
    return len(sizes), sum(sizes)
