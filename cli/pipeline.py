"""How the chained stages of one command line run (plain references, no math).

Each command returns a :class:`Stage`; :func:`run` then

1. checks the order of the whole line (``parse [bind [skin]] sinks...``, or standalone
   commands alone) and every sink's options (``Sink.check``) before any work;
2. runs parse, then plans every sink for the parsed frames (names, ``--force``/``--resume``,
   colliding patterns, two sinks on one file) before bind, the slow stage;
3. runs bind and skin, and feeds all sinks from one pass of the frame stream
   (:func:`skinning.sinks.run`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import click

from skinning.errors import MocapskinError

ORDER = "parse -> bind -> skin -> export/render/metrics"
STANDALONE = ("info", "compare")


class CommandLineError(MocapskinError):
    """The command line cannot run as it is written (a usage error: exit 2, one line)."""


class StageOrderError(CommandLineError):
    """The stages of a command line are not in an order that can run (a usage error: exit 2)."""


@dataclass
class Stage:
    """One command of the chain.

    ``kind``: ``parse``, ``bind``, ``skin``, ``sink`` or a standalone command (``info``,
    ``compare``). ``run(state) -> state`` does the work of parse/bind/skin/standalone stages;
    a sink stage carries ``sink`` (a :class:`skinning.sinks.Sink`); ``options`` holds what the
    other stages need to know before the stage runs (skin's methods).
    """

    kind: str
    name: str
    run: object = None
    sink: object = None
    options: dict = field(default_factory=dict)


@dataclass
class State:
    """What the chain has so far."""

    quiet: bool = False
    progress: bool | None = None
    skeleton: object = None
    motion: object = None
    amc_path: str | None = None
    subject: str = ""
    binding: object = None
    methods: tuple = ()
    normals: bool = False
    chunk_frames: int | None = None
    extremes: object = None
    dq_signs: str = "hierarchy"


def check_order(stages) -> None:
    """Raise StageOrderError unless the stages form ``parse [bind [skin]] sink*`` (or are all
    standalone commands)."""
    kinds = [s.kind for s in stages]
    if not kinds:
        return
    if any(k in STANDALONE for k in kinds):
        mixed = [s.name for s in stages if s.kind not in STANDALONE]
        if mixed:
            other = next(s.name for s in stages if s.kind in STANDALONE)
            raise StageOrderError(f"'{other}' runs on its own: give it a command line of its own, not with "
                                  f"'{mixed[0]}'")
        return
    kinds = ["parse" if k == "batch" else k for k in kinds]      # batch: parse, per clip
    if kinds[0] != "parse":
        first = stages[0].name
        raise StageOrderError(f"'{first}' needs a motion: put 'parse ASF AMC' before it (stages run in the order "
                              f"{ORDER})")
    rank = {"parse": 0, "batch": 0, "bind": 1, "skin": 2, "sink": 3}
    seen: set = set()
    for previous, stage in zip(stages, stages[1:]):
        if stage.kind == "batch":
            raise StageOrderError("'batch' takes the place of 'parse': 'batch CLIPS... bind MESH skin export ...' "
                                  f"(stages run in the order {ORDER})")
        if stage.kind != "sink" and stage.kind in seen | {previous.kind}:
            raise StageOrderError(f"'{stage.name}' appears twice: a line has one parse (or batch), one bind and one "
                                  "skin (several methods: 'skin --method lbs --method dqbs'), and any number of "
                                  f"outputs (stages run in the order {ORDER})")
        if rank[stage.kind] < rank[previous.kind]:
            raise StageOrderError(f"'{stage.name}' cannot follow '{previous.name}' (stages run in the order {ORDER})")
        if stage.kind == "skin" and "bind" not in seen | {previous.kind}:
            raise StageOrderError(f"'skin' needs a bound mesh: put 'bind MESH' after 'parse' (stages run in the order "
                                  f"{ORDER})")
        seen.add(previous.kind)
    has_skin = "skin" in kinds
    for stage in stages:
        if stage.kind == "sink" and getattr(stage.sink, "needs_binding", False) and "bind" not in kinds:
            raise StageOrderError(f"'{stage.sink.label}' needs a bound mesh: put 'bind MESH' before it "
                                  f"(stages run in the order {ORDER})")
        if stage.kind == "sink" and stage.sink.needs_skin and not has_skin:
            missing = "'skin'" if "bind" in kinds else "'bind MESH skin'"
            raise StageOrderError(f"'{stage.sink.label}' needs skinned frames: put {missing} before it "
                                  f"(stages run in the order {ORDER})")


def run(stages, state: State) -> State:
    """Run a whole command line (see the module docstring)."""
    from skinning import sinks as sinkmod

    check_order(stages)
    if stages and stages[0].kind == "batch":
        from cli.batching import run_batch

        return run_batch(stages, state)
    sinks = [s for s in stages if s.kind == "sink"]
    for stage in sinks:
        stage.sink.check()
    for stage in (s for s in stages if s.kind != "sink"):
        sinkmod.check_cancelled()
        state = stage.run(state)
        if stage.kind == "parse" and sinks:      # check_order put parse first: plan before bind
            _plan(sinks, state, stages)
    if not sinks:
        return state
    from cli.exporting import progress_bar, show_summary
    from skinning.deform import BufferPool

    binding = state.binding
    skeleton = binding.rig(state.skeleton) if binding is not None else state.skeleton
    context = sinkmod.Context(job=_job(state, stages), skeleton=skeleton, motion=state.motion, binding=binding,
                              parsed=state.skeleton)
    label = " + ".join(dict.fromkeys(s.sink.label.split(" ")[0] for s in sinks))
    started = time.perf_counter()
    with progress_bar(state.motion.n_frames, label, state.progress) as bar:
        # (a pool: a render's framing pre-pass lends its buffers to the pass)
        summaries = sinkmod.run([s.sink for s in sinks], context, state.chunk_frames, progress=bar.update,
                                buffers=BufferPool())
    seconds = time.perf_counter() - started
    for summary in summaries:
        show_summary(summary, state.quiet)
    if not state.quiet:
        n = state.motion.n_frames
        passes = "twice (render's first pass: framing, colour scale)" if any(
            s.sink.needs_prepass for s in sinks) else "once"
        what = f"({', '.join(context.methods)}) skinned {passes}" if context.methods else "in one pass"
        click.echo(f"{n} frames {what} for {len(sinks)} output{'s' if len(sinks) > 1 else ''} in {seconds:.2f} s "
                   f"({n / max(seconds, 1e-9):.0f} frames/s)", err=True)
        if state.extremes is not None:
            from cli.summary import extremes_line

            click.echo(extremes_line(state.extremes), err=True)
    return state


def _job(state: State, stages):
    from skinning.sinks import Job

    has_skin = any(s.kind == "skin" for s in stages)
    stem = os.path.splitext(os.path.basename(state.amc_path or "motion"))[0]
    methods = state.methods if has_skin else ()
    return Job(stem=stem, methods=methods, frame_numbers=state.motion.frame_numbers, fps=state.motion.fps,
               normals=state.normals if has_skin else False, subject=state.subject,
               dq_signs=state.dq_signs)


def _plan(sinks, state: State, stages) -> None:
    from skinning import sinks as sinkmod

    skin = next((s for s in stages if s.kind == "skin"), None)
    if skin is not None:        # the methods are known from the command line before skin runs
        state.methods, state.normals = skin.options["methods"], skin.options["normals"]
        state.chunk_frames = skin.options["chunk_frames"]
        state.dq_signs = skin.options["dq_signs"]
    sinkmod.plan([s.sink for s in sinks], _job(state, stages))
