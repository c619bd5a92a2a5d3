"""The one pass: the chain's frame stream, made once, fed to every sink of a command.

A **sink** is whatever consumes the chain's frames: an export format's writer
(:mod:`skinning.exchange.formats`), the render stage (:mod:`skinning.render`), the metrics
report (:mod:`skinning.report`). Every sink has the same life cycle, driven by :func:`run`:

1. ``check()`` before any work, on the command line alone: static validation (a pattern's
   fields, a path's extension, single-file outputs that exist without ``--force``/``--resume``).
2. ``plan(job)`` after parse, before bind: the names of every output for the job's frames and
   methods, their existence rules (``--force``/``--resume``), collisions. Returns the output
   paths, so that :func:`plan` refuses two sinks writing one file. Nothing is written.
3. ``open(context)`` once the binding is known: headers, renderers, temporaries. After this,
   ``abort()`` must leave nothing behind.
4. ``wanted`` (read after ``open``): a (F,) bool mask of the frames the sink needs in the pass
   (None: all). A resumed sink skips frames whose files are complete; the pass skins the union.
5. ``prepass(chunk)`` only when ``needs_prepass``: one first pass over the skinned positions,
   shared by every sink that asks, for clip-wide figures (a fixed camera's bounds, one colour
   scale per video). It costs a second skinning, not a second write.
6. ``write(chunk)`` for every chunk of the pass, in frame order (only frames of the union).
7. ``close()`` -> :class:`Summary`: outputs appear under their final names, complete. On any
   failure (this sink's or another's, Ctrl-C) ``abort()`` instead: temporaries removed.

The rule for a sink with no ``skin`` before it is the same for all sinks: it gets the skeleton's
frames only (``context.methods`` is empty and chunks carry no points). A sink that needs skinned
positions says so (``needs_skin = True``) and :func:`check_order` refuses it with a message that
names the missing stages; the npz format writes the skeleton (and the binding, after ``bind``).

Chunks are :class:`skinning.stream.Chunk`: their arrays are reused two chunks later, so a
sink that keeps data beyond ``write`` copies it. ``write`` of chunk k overlaps the skinning of
chunk k + 1 (:func:`skinning.threads.prefetch`).
"""

from __future__ import annotations

import contextlib
import contextvars
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from skinning.deform import DEFAULT_DQ_SIGNS
from skinning.errors import MocapskinError

ORDER = "parse -> bind -> skin -> export/render/metrics"

#: Set by :func:`cancel`: a plain flag, not a threading.Event, whose set() takes a lock that a
#: signal handler re-entered by a second Ctrl-C waits on for ever (found by an outside test).
_CANCEL = [False]
_ASKED: contextvars.ContextVar = contextvars.ContextVar("mocapskin_cancel_asked", default=None)


class Interrupted(MocapskinError):
    """The run was asked to stop (Ctrl-C): raised at the next safe point, so every sink aborts
    cleanly instead of being torn down wherever the signal landed (an import, a GL call)."""


def cancel() -> None:
    """Ask the pass to stop at its next safe point (a signal handler may call this: it takes no
    lock)."""
    _CANCEL[0] = True


@contextlib.contextmanager
def cancelled_when(asked):
    """Within the block, the calling thread's run also stops when ``asked()`` is true (a batch
    clip on a Dask worker watches its batch's stop flag this way: the process-wide
    :func:`cancel` would stop the other batches that share the worker). Checked at the same
    safe points, on the thread that runs the pass."""
    token = _ASKED.set(asked)
    try:
        yield
    finally:
        _ASKED.reset(token)


def check_cancelled() -> None:
    """Raise :class:`Interrupted` when :func:`cancel` was called (or the thread's
    :func:`cancelled_when` says so); sinks call it between frames."""
    asked = _ASKED.get()
    if _CANCEL[0] or (asked is not None and asked()):
        raise Interrupted("interrupted: every output written so far is complete, the rest was removed; "
                          "rerun with --resume to finish")


def cancelled() -> bool:
    """True once :func:`cancel` was called (a batch polls it between clips)."""
    return _CANCEL[0]


def reset_cancel() -> None:
    """Forget an earlier :func:`cancel` (a new command in the same process)."""
    _CANCEL[0] = False


@dataclass(frozen=True)
class Job:
    """What every sink knows after parse.

    Attributes
    ----------
    stem : str
        The clip's name (the AMC file's, without extension): ``{stem}`` in patterns.
    methods : tuple of str
        Skinning methods of the pass (empty without ``skin``).
    frame_numbers : (F,) int64
        The frames of the pass, in order.
    fps : float
        Frames per second of the capture.
    normals : bool
        ``skin --normals``: every sink that can write normals does.
    subject : str
        The clip's skeleton (the ASF file's name, without extension): ``{subject}`` in patterns.
    dq_signs : str
        ``skin --dq-signs``: the sign rule of dqbs and cor (:data:`skinning.deform.DQ_SIGNS`).
    """

    stem: str
    methods: tuple
    frame_numbers: np.ndarray
    fps: float
    normals: bool = False
    subject: str = ""
    dq_signs: str = DEFAULT_DQ_SIGNS


def uneven_steps(frame_numbers, label: str, fmt: str) -> tuple:
    """A one-line warning (for sink ``label`` of format ``fmt``, which keeps one frame rate:
    PC2, BVH, video) when ``frame_numbers`` are not evenly spaced (an AMC with dropped frames):
    such a file plays them evenly spaced. Else ()."""
    numbers = np.asarray(frame_numbers, dtype=np.int64)
    steps = np.diff(numbers)
    if steps.size == 0 or (steps == steps[0]).all():
        return ()
    k = int(np.flatnonzero(steps != steps[0])[0])
    return (f"{label}: the frames are not evenly spaced (frame {numbers[k]} is followed by {numbers[k + 1]}, "
            f"after steps of {steps[0]}): {fmt} keeps one frame rate, so it plays them evenly spaced "
            "(npz, glTF and USD keep each frame's time)",)


@dataclass(frozen=True)
class Context:
    """What a sink gets at ``open``: the job, and the data the pass is made of.

    Attributes
    ----------
    job : Job
    skeleton : Skeleton
        The skeleton the frames are played on (the binding's, arms fitted, when bound).
    motion : Motion
    binding : Binding or None
    parsed : Skeleton or None
        The skeleton as parsed, before a binding fitted its bone lengths (``export bvh`` writes
        the motion as parsed); None: ``skeleton``.
    """

    job: Job
    skeleton: object
    motion: object
    binding: object = None
    parsed: object = None

    @property
    def methods(self) -> tuple:
        return self.job.methods


@dataclass
class Summary:
    """What a sink wrote: shown as one line by the CLI (``report`` goes to stdout)."""

    label: str = ""
    frames: int = 0
    files: int = 0
    bytes: int = 0
    skipped: int = 0
    seconds: float = 0.0
    warnings: tuple = ()
    report: str | None = None


class Sink:
    """Base class of every sink: the defaults of the life cycle (see the module docstring).

    Attributes
    ----------
    label : str
        How messages name the sink, e.g. ``"export ply out/"``.
    needs_skin : bool
        True when the sink needs skinned positions.
    needs_binding : bool
        True when the sink needs a bound mesh but not skinned positions (glTF: the player skins).
    needs_prepass : bool
        True when the sink wants :meth:`prepass` before the pass.
    concurrent : bool
        True when :meth:`write` may run on a worker thread while other sinks write the same chunk.
    normals : str or None
        Set by ``open``: which skinned normals the sink reads from the chunks, ``"vertex"``
        (per-vertex normals), ``"file"`` (an OBJ's ``vn`` list) or None.
    wanted : (F,) bool or None
        Set by ``open``: frames the sink needs (None: all).
    """

    label = "sink"
    needs_skin = True
    needs_binding = False
    needs_prepass = False
    #: True when ``write`` may run on a worker thread, beside the other sinks' (file writers:
    #: their system calls and checksums release the GIL); False keeps it on the calling thread
    #: (a GL context is current on the thread that made it).
    concurrent = False

    def __init__(self):
        self.normals = None
        self.wanted = None

    def check(self) -> None:
        """Static validation before any work (no file system changes)."""

    def plan(self, job: Job) -> list:
        """Output paths for ``job``; raises MocapskinError for existing outputs (without
        --force/--resume) or names that collide. Writes nothing."""
        return []

    def open(self, context: Context) -> None:
        """Prepare to write (the binding is known)."""

    def prepass(self, chunk) -> None:
        """See a chunk of the first pass (only when ``needs_prepass``)."""

    def write(self, chunk) -> None:
        """Consume one chunk of the pass."""

    def close(self) -> Summary:
        """Finish: every output complete under its final name."""
        return Summary(label=self.label)

    def abort(self) -> None:
        """Remove every temporary; idempotent, and safe before ``open``."""


def check_order(sinks, has_binding: bool, methods: tuple) -> None:
    """Raise MocapskinError when a sink needs a binding or skinned frames the chain does not make."""
    for sink in sinks:
        if sink.needs_binding and not has_binding:
            raise MocapskinError(f"'{sink.label}' needs a bound mesh: put 'bind MESH' before it "
                                 f"(stages run in the order {ORDER})")
        if sink.needs_skin and not methods:
            missing = "'skin'" if has_binding else "'bind MESH skin'"
            raise MocapskinError(f"'{sink.label}' needs skinned frames: put {missing} before it "
                                 f"(stages run in the order {ORDER})")


def plan(sinks, job: Job) -> None:
    """Plan every sink for ``job`` and refuse two sinks that would write the same file."""
    import os

    owner: dict = {}
    for sink in sinks:
        for path in sink.plan(job):
            key = os.path.normcase(os.path.abspath(path))
            if key in owner:
                raise MocapskinError(f"'{owner[key]}' and '{sink.label}' would both write {path}")
            owner[key] = sink.label


def run(sinks, context: Context, chunk_frames: int | None = None, progress=None, buffers=None) -> list:
    """Open every sink, feed them one pass of the frame stream, close them; returns their
    :class:`Summary` in order (``seconds``: the time spent in the sink's own calls; skinning
    overlaps them). On any failure every sink is aborted and the error re-raised.

    ``progress(n_frames)`` is called after each chunk of the pass. ``buffers``: a
    :class:`skinning.deform.BufferPool` the passes borrow their chunk buffers from (a batch
    worker's, kept from clip to clip); each pass gives them back when its sinks are done with
    them (the pre-pass after its loop, the pass after the sinks' close or abort).
    """
    from skinning import stream
    from skinning.threads import prefetch

    sinks = list(sinks)
    progress = progress or (lambda n: None)
    job, binding = context.job, context.binding
    methods = job.methods if binding is not None else ()
    busy = [0.0] * len(sinks)

    def timed(k, call, *args):           # each sink's time is its own (a sink writes on one thread at a time)
        started = time.perf_counter()
        result = call(*args)
        busy[k] += time.perf_counter() - started
        return result

    def lease():
        return buffers.lease() if buffers is not None else contextlib.nullcontext(None)

    with lease() as take, _aborted_on_error(sinks):
        for k, sink in enumerate(sinks):
            timed(k, sink.open, context)
        normal_sets = _normal_sets(sinks, binding)
        if any(s.needs_prepass for s in sinks):
            # (closing: the chunk computed ahead is finished before the buffers go back)
            with lease() as first, contextlib.closing(prefetch(stream.frames(
                    context.skeleton, context.motion, binding, methods, chunk_frames=chunk_frames,
                    dq_signs=job.dq_signs, take=first))) as chunks:
                for chunk in chunks:
                    check_cancelled()
                    for sink in sinks:
                        if sink.needs_prepass:
                            sink.prepass(chunk)
        motion = context.motion
        masks = [s.wanted for s in sinks]
        if all(m is not None for m in masks):
            union = np.logical_or.reduce([np.asarray(m, dtype=bool) for m in masks]) if masks else \
                np.ones(motion.n_frames, dtype=bool)
            if not union.all():
                motion = motion.select(np.flatnonzero(union))
        if motion.n_frames:
            with ThreadPoolExecutor(max_workers=max(1, sum(s.concurrent for s in sinks)),
                                    thread_name_prefix="sink") as pool:
                with contextlib.closing(prefetch(stream.frames(context.skeleton, motion, binding, methods,
                                                               normal_sets, chunk_frames, dq_signs=job.dq_signs,
                                                               take=take))) as chunks:
                    for chunk in chunks:
                        check_cancelled()
                        _write_all(sinks, chunk, pool, timed)
                        progress(len(chunk.frame_numbers))
        summaries = []
        for k, sink in enumerate(sinks):
            summary = timed(k, sink.close)
            summary.seconds = busy[k]
            summaries.append(summary)
    return summaries


def _write_all(sinks, chunk, pool, timed) -> None:
    """Every sink writes ``chunk``: the concurrent ones on the pool, the others here meanwhile;
    returns when all are done (the chunk's arrays are reused after that). The first error is
    raised after every write has stopped."""
    pending = [pool.submit(timed, k, sink.write, chunk) for k, sink in enumerate(sinks) if sink.concurrent]
    error = None
    try:
        for k, sink in enumerate(sinks):
            if not sink.concurrent:
                timed(k, sink.write, chunk)
    except BaseException as raised:
        error = raised
    for future in pending:
        try:
            future.result()
        except BaseException as raised:
            error = error or raised
    if error is not None:
        raise error


def _normal_sets(sinks, binding) -> dict:
    """The normal sets the sinks read, as :func:`stream.frames` takes them."""
    wanted = {s.normals for s in sinks if s.normals is not None}
    if binding is None or not wanted:
        return {}
    sets = {}
    if "vertex" in wanted:
        sets["vertex"] = True
    if "file" in wanted:
        from skinning.exchange.obj import normal_vertices

        sets["file"] = (normal_vertices(binding.mesh), binding.mesh.normals)
    return sets


@contextlib.contextmanager
def _aborted_on_error(sinks):
    try:
        yield
    except BaseException as error:
        for sink in sinks:
            with contextlib.suppress(Exception):
                sink.abort()
        if isinstance(error, OSError):        # a sink that let one through: still one line
            raise MocapskinError(f"cannot write: {error.strerror or error}") from None
        raise
