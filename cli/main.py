"""The ``mocapskin`` command: a click group whose stages chain on one command line.

Each command only parses its options and returns a :class:`cli.pipeline.Stage`; the group's
result callback checks the whole line, then runs it (the model is click's ``imagepipe``
example): parse, bind and skin once, and every export, render and metrics stage as a sink of
one pass over the frames. Library errors become one line on stderr and exit status 1; usage
errors (options, stage order) exit with 2.
"""

from __future__ import annotations

import os
import sys

import click

from cli.pipeline import CommandLineError, Stage, State
from skinning.errors import MocapskinError
from skinning.rates import FPS_RANGE


class Finite(click.FloatRange):
    """A float option that must be finite (click's FloatRange lets nan and inf through)."""

    name = "finite float"

    def convert(self, value, param, ctx):
        import math

        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


EXAMPLES = """
\b
Examples (from the repository root, on the bundled samples):
  mocapskin info samples/sample.asf samples/walk.amc
  mocapskin parse samples/sample.asf samples/walk.amc --frames 1:300:4 export npz out/walk.npz
  mocapskin parse samples/sample.asf samples/walk.amc bind samples/body.obj skin \\
      export ply out/ply/ export pc2 out/walk.pc2 render out/walk.mp4 --diff
\b
Commands run on their own: info, compare. The others chain in the order
parse -> bind -> skin -> export / render / metrics; everything after skin is fed
from one pass over the frames. 'batch CLIPS...' in place of parse runs the line per clip.
"""


class StageCommand(click.Command):
    """A chained stage whose options may follow its arguments.

    click parses chained sub-commands without interspersed options, so
    ``parse A.asf A.amc --frames 1:300:4`` would fail. A stage's own arguments end at the first
    word that names another stage (words after an option that takes a value excepted); the
    rest goes back to the group.
    """

    def parse_args(self, ctx, args):
        stages = set(ctx.parent.command.commands) if ctx.parent is not None else set()
        takes_value = {
            opt
            for param in self.params
            if isinstance(param, click.Option) and not param.is_flag and not param.count
            for opt in param.opts
        }
        cut, i = len(args), 0
        while i < len(args):
            if args[i] in takes_value:
                i += 2
                continue
            if args[i] in stages:
                cut = i
                break
            i += 1
        ctx.allow_interspersed_args = True
        super().parse_args(ctx, list(args[:cut]))
        ctx.args = list(ctx.args) + list(args[cut:])
        return ctx.args


class StageGroup(click.Group):
    command_class = StageCommand


@click.group(cls=StageGroup, chain=True, epilog=EXAMPLES, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mocapskin")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or summaries (errors still go to stderr).")
@click.option("--progress/--no-progress", default=None,
              help="Force progress bars on or off (default: on when stderr is a terminal).")
def cli(quiet, progress):
    """Skin motion capture onto a mesh, in batch.

    Stages chain on one command line, in the order parse -> bind -> skin -> export
    (and render, metrics): the frames are skinned once and every stage after skin
    writes from the same pass. Run 'mocapskin STAGE --help' for each stage.
    """


@cli.result_callback()
def run_stages(stages, quiet, progress):
    import warnings

    from cli.pipeline import run
    from skinning.sinks import Interrupted

    state = State(quiet=quiet, progress=False if quiet else progress)
    try:
        with warnings.catch_warnings(), _CleanInterrupt():
            # Library warnings (numpy, trimesh, Pillow) are not messages for the user: every
            # condition that matters is checked and reported by mocapskin itself.
            warnings.simplefilter("ignore")
            run(list(stages), state)
    except CommandLineError as error:
        click.echo(f"Error: {error}", err=True)
        raise click.exceptions.Exit(2) from None
    except Interrupted as error:
        click.echo(f"Error: {error}", err=True)
        raise click.exceptions.Exit(130) from None
    except MocapskinError as error:
        raise click.ClickException(str(error)) from None
    except KeyboardInterrupt:
        click.echo("Error: interrupted; no partial file is left under a final name", err=True)
        raise click.exceptions.Exit(130) from None
    except MemoryError:
        click.echo("Error: out of memory (skin --chunk-frames N with a smaller N holds fewer frames at once); "
                   "no partial file is left under a final name", err=True)
        raise click.exceptions.Exit(1) from None
    except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
        raise
    except Exception as error:  # noqa: BLE001  a fault of mocapskin's own: one line, not a traceback
        import errno

        if isinstance(error, OSError) and error.errno == errno.EPIPE:
            raise                    # stdout closed by the reader (| head): click ends quietly
        if os.environ.get("MOCAPSKIN_TRACEBACK", "").strip() not in ("", "0"):
            raise
        text = " ".join(str(error).split())
        click.echo(f"Error: internal error, please report it: {_where(error)}: {type(error).__name__}: {text} "
                   "(MOCAPSKIN_TRACEBACK=1 shows the traceback); no partial file is left under a final name",
                   err=True)
        raise click.exceptions.Exit(1) from None


def _where(error: BaseException) -> str:
    """file:line of the innermost frame of ``error``'s traceback, relative to the working folder."""
    import traceback

    frames = traceback.extract_tb(error.__traceback__)
    if not frames:
        return "?"
    last = frames[-1]
    try:
        name = os.path.relpath(last.filename)
    except ValueError:          # pragma: no cover  (another drive)
        name = last.filename
    return f"{name}:{last.lineno}"


class _CleanInterrupt:
    """Ctrl-C (SIGINT, SIGTERM) asks the run to stop at its next safe point (between frames:
    :func:`skinning.sinks.check_cancelled`); a second Ctrl-C interrupts at once."""

    def __enter__(self):
        import signal
        import threading

        from skinning import sinks

        self.saved = {}
        sinks.reset_cancel()
        if threading.current_thread() is not threading.main_thread():
            return self

        def handler(signum, frame):
            for number, previous in self.saved.items():     # the next one is not so patient
                signal.signal(number, previous)
            sinks.cancel()

        for number in (signal.SIGINT, signal.SIGTERM):
            self.saved[number] = signal.signal(number, handler)
        return self

    def __exit__(self, *exc):
        import signal

        for number, previous in self.saved.items():
            # From the console entry (main), the run is over: a Ctrl-C now ends the process as the
            # signal does, without Python code in which a KeyboardInterrupt could print a traceback.
            signal.signal(number, signal.SIG_DFL if _ENTRY[0] else previous)
        return False


#: True when the process runs :func:`main` (the console entry), not the CLI from a library or test.
_ENTRY = [False]


def _first_interrupt(signum, frame):
    """SIGINT outside a run's own handler (while starting): KeyboardInterrupt, which click turns
    into Abort (exit 130 in :func:`main`); a second one ends the process at once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    raise KeyboardInterrupt


def _resume_or_force(resume: bool, force: bool) -> None:
    """--resume keeps complete output and --force rewrites it: both at once is a usage error (one
    of them silently won before)."""
    if resume and force:
        raise click.UsageError("--resume keeps complete output and --force rewrites it: give one of them")


def _frames_option(ctx, param, text: str | None):
    """click callback: 'START:STOP:STEP' -> (start, stop, step) with None for empty parts."""
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) > 3:
        raise click.BadParameter(f"expected START:STOP:STEP, got {text!r}")
    try:
        values = [int(p) if p.strip() else None for p in parts] + [None] * (3 - len(parts))
    except ValueError:
        raise click.BadParameter(f"expected integers in START:STOP:STEP, got {text!r}") from None
    start, stop, step = values
    if len(parts) == 1 and start is not None:
        stop = start + 1 if start + 1 != 0 else None  # a single frame number selects that frame (-1: the last)
    if step is not None and step < 1:
        raise click.BadParameter(f"STEP must be at least 1, got {step}")
    return start, stop, step or 1


def _scheduler_option(ctx, param, text):
    """click callback: ``local``, or a Dask address [tcp|tls|ucx|ws|wss://]HOST:PORT (a malformed
    one was an internal error from distributed's parser)."""
    import re

    if text is None:
        return text
    if text == "local":
        from skinning.batch.executors import start_forkserver_early

        start_forkserver_early()
        return text
    host = r"(\[[0-9A-Fa-f:.]+\]|[^\s/:\[\]]+)"
    if not re.fullmatch(rf"((tcp|tls|ucx|ws|wss)://)?{host}:\d{{1,5}}", text) \
            or not 0 < int(text.rsplit(":", 1)[1]) < 65536:
        raise click.BadParameter(f"expected 'local' or a scheduler's address, tcp://HOST:PORT; got {text!r}")
    return text


def _units_option(ctx, param, text):
    """click callback: ``--units`` is a unit name or metres per unit (checked as it is read: a bad
    one is a usage error before any file is opened, not a failure of every clip)."""
    from skinning.bvh import unit_scale

    if text is not None:
        try:
            unit_scale(text)
        except MocapskinError as error:
            raise click.BadParameter(str(error).removeprefix("--units ")) from None
    return text


def _check_pair(command: str, files, units: str | None = None) -> None:
    """The files are one BVH, or an ASF and (for ``info``: or) its AMC, in that order: anything
    else is a usage error (exit 2, one line: a stage's first step, before it reads anything).
    A BVH among two files was read as an ASF or an AMC ("expected a section keyword such as
    :version"), an ASF alone in parse asked for the ASF, an AMC alone or first in info was read
    as an ASF ("unknown section ':FULLY-SPECIFIED'")."""
    from skinning.bvh import is_bvh

    def kind(path):
        ext = os.path.splitext(os.fspath(path))[1].lower()
        return "bvh" if is_bvh(path) else ext[1:] if ext in (".asf", ".amc") else ""

    kinds = [kind(f) for f in files]
    if len(files) == 2 and "bvh" in kinds:
        raise CommandLineError(f"{files[kinds.index('bvh')]} is a BVH file, which holds its skeleton and its "
                               f"motion: give it alone ('{command} FILE.bvh'); two files are an ASF and its AMC")
    if kinds[0] == "amc" and (len(files) == 1 or kinds[1] == "asf"):
        raise CommandLineError(f"{files[0]} is an AMC motion: give its ASF skeleton first ('{command} SKELETON.asf "
                               f"{os.path.basename(files[0])}')")
    if command == "parse" and len(files) == 1 and kinds[0] == "asf":
        raise CommandLineError(f"{files[0]} is an ASF skeleton: parse needs its AMC motion too ('parse "
                               f"{os.path.basename(files[0])} MOTION.amc'; 'info' describes a skeleton alone)")
    if kinds[0] != "bvh" and units is not None:          # an ASF takes m or asf only: a usage error too
        from skinning.clips import ClipOptions, asf_units

        try:
            asf_units(ClipOptions(units=units))
        except MocapskinError as error:
            raise CommandLineError(f"{files[0]}: {error}") from None


def _clip_options(units, fps, frames=None, rest=None, joint_map=None):
    from skinning.clips import ClipOptions

    words = tuple(w for w in (rest or "").split(",") if w.strip())
    return ClipOptions(units=units, fps=fps, frames=frames, rest=words, joint_map=joint_map)


_UNITS_HELP = ("ASF/AMC: m (default) converts to metres, asf keeps the ASF's units. BVH (which has no "
               "units): the file's unit, m|cm|mm|in|asf (the CMU ASF unit, 0.0254/0.45 m) or metres per unit; "
               "default: guessed from the skeleton's height. After parse everything is in metres.")
_JOINT_MAP_HELP = ("JSON or TOML file of joint name -> role (e.g. {\"Bip01_L_Forearm\": \"left_forearm\"}) for "
                   "skeletons whose roles the naming tables do not find; see 'info'.")


@cli.command("parse", epilog="""\b
Examples:
  mocapskin parse 07.asf 07_01.amc --frames 1:300:4 export npz walk.npz
  mocapskin parse 131_01.bvh --rest hands export bvh out/131_01_metres.bvh
  mocapskin parse 09.asf 09_12.amc export bvh out/09_12.bvh""")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False), metavar="ASF AMC | BVH")
@click.option("--frames", metavar="START:STOP:STEP", default=None, callback=_frames_option,
              help="Frame numbers to keep (AMC numbers; BVH frames are numbered 1..N), Python-slice style "
                   "(STOP excluded; negative numbers count from the end: -120: is the last second). Default: all.")
@click.option("--fps", type=Finite(min=FPS_RANGE[0], max=FPS_RANGE[1]), default=None,
              help="Frame rate of the capture. Default: 120 for AMC (the files do not store it; CMU is 120), "
                   "the file's Frame Time for BVH.")
@click.option("--units", default=None, metavar="UNIT", callback=_units_option, help=_UNITS_HELP)
@click.option("--rest", metavar="JOINT[,JOINT...]", default=None,
              help="Hold these joints at their rest rotation in every frame: joint names, roles (left_hand) or "
                   "groups (hands, fingers, thumbs, feet, toes), e.g. --rest hands for CMU's glitchy hands.")
@click.option("--joint-map", type=click.Path(dir_okay=False), default=None, metavar="FILE", help=_JOINT_MAP_HELP)
@click.option("--extreme-deg", type=click.FloatRange(0, 180), default=150.0, show_default=True, metavar="DEG",
              help="Joints rotated more than this relative to their parent (or outside the ASF's limits) are "
                   "counted, by frame, in the summary at the end.")
def parse_cmd(files, frames, fps, units, rest, joint_map, extreme_deg):
    """Read a skeleton and its motion (an ASF and an AMC file, or one BVH file); compute per-frame
    joint transforms."""
    if len(files) > 2:
        raise click.UsageError(f"parse takes an ASF and an AMC file, or one BVH file; got {len(files)} files")
    options = _clip_options(units, fps, frames, rest, joint_map)

    def stage(state: State) -> State:
        from skinning.clips import clip_subject, load_clip

        _check_pair("parse", files, units)

        asf, motion_file = (files[0], files[1]) if len(files) == 2 else (None, files[0])
        state.skeleton, state.motion = load_clip(motion_file, asf, options)
        state.amc_path, state.subject = motion_file, clip_subject(motion_file, asf)
        sk, motion = state.skeleton, state.motion
        if sk.unit_note and not state.quiet:        # BVH: say which unit its lengths were read in
            click.echo(f"parsed {files[0]}: {sk.n_joints} joints, {motion.n_frames} frames at {motion.fps:g} fps, "
                       f"length unit {sk.unit_note}", err=True)
        from skinning.clips import floor_warnings

        for warning in floor_warnings(sk, motion, motion_file):
            click.echo(f"warning: {warning}", err=True)
        if not state.quiet:
            from skinning.extremes import find_extremes

            state.extremes = find_extremes(sk, motion, extreme_deg)
        return state

    return Stage("parse", "parse", stage)


@cli.command("batch", epilog="""\b
Examples:
  mocapskin batch ../shared/data/cmu/ --workers 2 bind body.obj skin export npz 'out/{stem}.npz'
  mocapskin batch clips/ --scheduler local --summary out/batch.csv bind body.obj skin \\
      export pc2 'out/{subject}/{stem}.pc2' render 'out/{stem}.mp4' --diff
  mocapskin batch clips/ --scheduler tcp://head:8786 bind body.obj skin export npz 'out/{stem}.npz'
\b
Exit status: 0 every clip done (or complete already), 1 a clip failed (see its line and the
summary) or the plan was refused, 2 usage, 130 interrupted (--resume finishes).""")
@click.argument("clips", nargs=-1, required=True, type=click.Path())
@click.option("--asf", type=click.Path(dir_okay=False), default=None,
              help="The skeleton of every AMC (default: SS.asf beside SS_TT.amc, CMU naming).")
@click.option("--frames", metavar="START:STOP:STEP", default=None, callback=_frames_option,
              help="Frame numbers to keep in every clip, as for parse. Default: all.")
@click.option("--fps", type=Finite(min=FPS_RANGE[0], max=FPS_RANGE[1]), default=None,
              help="Frame rate of the captures. Default: 120 for AMC (CMU), each BVH file's Frame Time.")
@click.option("--units", default=None, metavar="UNIT", callback=_units_option, help=_UNITS_HELP)
@click.option("--rest", metavar="JOINT[,JOINT...]", default=None,
              help="Hold these joints (names, roles, groups such as hands) at their rest rotation, as for parse.")
@click.option("--joint-map", type=click.Path(dir_okay=False), default=None, metavar="FILE", help=_JOINT_MAP_HELP)
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes (local pool or --scheduler local) [default: the number of cores].")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="Compiled kernel threads per worker [default: cores / workers, at least 1].")
@click.option("--scheduler", metavar="ADDRESS|local", default=None, callback=_scheduler_option,
              help="Run on Dask distributed: a scheduler's address (tcp://host:8786; workers need the same "
                   "paths) or 'local' (a LocalCluster of --workers processes). Default: a local process pool.")
@click.option("--summary", type=click.Path(dir_okay=False), default=None,
              help="Write one row per clip (skeleton, frames, seconds, outputs, bytes, status, error) to a .csv "
                   "or .json file.")
@click.option("--cache", type=click.Path(file_okay=False), default=None,
              help="Binding cache and done records [default: .mocapskin-cache in the outputs' folder].")
@click.option("--resume", is_flag=True, help="Skip clips that are complete; finish the partial ones.")
@click.option("--force", is_flag=True, help="Overwrite every output.")
def batch_cmd(clips, asf, frames, fps, units, rest, joint_map, workers, threads, scheduler, summary, cache, resume,
              force):
    """Run the stages after it (bind, skin, export, render, metrics) on every clip: AMC files, BVH
    files, or directories searched for them. Output paths take {stem} (the clip's name) and
    {subject} (its skeleton's); clips run on long-lived workers that share one binding per subject."""
    _resume_or_force(resume, force)
    options = dict(clips=clips, asf=asf, clip_options=_clip_options(units, fps, frames, rest, joint_map),
                   workers=workers, threads=threads, scheduler=scheduler, summary=summary, cache=cache,
                   resume=resume, force=force)
    return Stage("batch", "batch", options=options)


@cli.command("info", epilog="\b\nExamples:\n  mocapskin info 09.asf 09_12.amc\n  mocapskin info 131_01.bvh")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False), metavar="ASF [AMC] | BVH")
@click.option("--fps", type=Finite(min=FPS_RANGE[0], max=FPS_RANGE[1]), default=None,
              help="Frame rate used for the duration (default: 120 for AMC, the file's for BVH).")
@click.option("--units", default=None, metavar="UNIT", callback=_units_option, help=_UNITS_HELP)
@click.option("--joint-map", type=click.Path(dir_okay=False), default=None, metavar="FILE", help=_JOINT_MAP_HELP)
@click.option("--extreme-deg", type=click.FloatRange(0, 180), default=150.0, show_default=True, metavar="DEG",
              help="List joints rotated more than this relative to their parent, or outside the ASF's limits.")
def info_cmd(files, fps, units, joint_map, extreme_deg):
    """Print a summary of a skeleton (and a motion): joints, roles, dofs, units, height, frames, and
    the joints past a rotation threshold or the ASF's limits, with their frame ranges."""
    if len(files) > 2:
        raise click.UsageError(f"info takes an ASF (and an AMC) file, or one BVH file; got {len(files)} files")
    options = _clip_options(units, fps, joint_map=joint_map)

    def stage(state: State) -> State:
        from cli.summary import describe
        from skinning.bvh import is_bvh
        from skinning.clips import load_clip, skeleton_only

        _check_pair("info", files, units)

        if len(files) == 2 or is_bvh(files[0]):     # (a BVH rig without motion: described, no frames)
            skeleton, motion = load_clip(files[-1], files[0] if len(files) == 2 else None, options,
                                         frames_required=False)
        else:
            skeleton, motion = skeleton_only(files[0], options), None
        click.echo(describe(skeleton, files[0], motion, files[-1] if motion is not None else None, extreme_deg))
        return state

    return Stage("info", "info", stage)


def _offset_option(ctx, param, text):
    if text is None:
        return None
    import math

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"expected X,Y,Z finite numbers, got {text!r}")
    return values


@cli.command("bind", epilog="""\b
Examples:
  mocapskin parse 07.asf 07_01.amc bind body.obj skin export npz walk.npz
  mocapskin parse 07.asf 07_01.amc bind body.obj --save-weights w.npz
  mocapskin parse 07.asf 07_05.amc bind body.obj --weights w.npz skin export npz b.npz
  mocapskin parse 09.asf 09_12.amc bind body.obj --weights heat skin --method dqbs metrics report/""")
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--align", type=click.Choice(["auto", "none"]), default="auto", show_default=True,
              help="auto: find up axis, facing, scale, offset, arm and leg angles; none: use the skeleton's "
                   "rest pose with only --up/--scale/--offset (and --arm-angle/--leg-angle) applied.")
@click.option("--up", type=click.Choice(["y", "z"]), default=None, help="The mesh's up axis (default: measured).")
@click.option("--scale", type=Finite(min=0, min_open=True), default=None,
              help="Mesh units per skeleton unit (default: mesh height against skeleton height).")
@click.option("--offset", metavar="X,Y,Z", default=None, callback=_offset_option,
              help="Where the skeleton's origin lands, in mesh coordinates: with --align auto the motion's "
                   "floor under its root, the bind pose standing on it (default: measured: on the mesh's floor); "
                   "with --align none the rest pose's own origin (default 0,0,0).")
@click.option("--arm-angle", type=Finite(min=-90, max=90), default=None, metavar="DEG",
              help="Arms in the bind pose, degrees below horizontal (default: measured; T-pose 0).")
@click.option("--leg-angle", type=Finite(min=-45, max=90), default=None, metavar="DEG",
              help="Legs in the bind pose, degrees outward from vertical (default: measured; CMU rest 20).")
@click.option("--limbs", type=click.Choice(["fit", "keep"]), default=None,
              help="fit (default with --align auto): scale the arm bones to the mesh's elbows, wrists and "
                   "fingertips (and shorten toes to its feet) and play the motion on those lengths; keep (default "
                   "with --align none): the ASF's.")
@click.option("--weights", "weights", default="projection", show_default=True,
              metavar="projection|heat|nearest|FILE.npz",
              help="projection: the paper's linear gradient of bone projection; heat: heat diffusion over the "
                   "surface from each vertex's nearest visible bone (Baran & Popovic 2007, Blender's automatic "
                   "weights: smoother across joints); nearest: rigid nearest bone; or a weight file written by "
                   "--save-weights.")
@click.option("--smooth", type=click.IntRange(min=0), default=2, show_default=True,
              help="Rounds of weight smoothing over mesh edges.")
@click.option("--influences", type=click.IntRange(1, 8), default=4, show_default=True,
              help="Most influences (bones) per vertex.")
@click.option("--save-weights", type=click.Path(dir_okay=False), default=None, help="Write the weights to an npz.")
def bind_cmd(mesh, align, up, scale, offset, arm_angle, leg_angle, limbs, weights, smooth, influences,
             save_weights):
    """Load a skin mesh (OBJ, PLY, OFF, STL, GLB/GLTF), align it to the skeleton, weight it."""

    def stage(state: State) -> State:
        from cli.exporting import progress_bar
        from skinning.bind import WEIGHT_METHODS, bind
        from skinning.exchange.meshes import load_mesh
        from skinning.exchange.weights import save_weights as write_weights

        loaded = load_mesh(mesh)
        method, weights_file = (weights, None) if weights in WEIGHT_METHODS else ("projection", weights)
        rounds = smooth if weights_file is None else 0
        with progress_bar(rounds, "bind: smoothing", state.progress if rounds >= 50 else False) as bar:
            binding = bind(state.skeleton, loaded, align=align, up=up, scale=scale, offset=offset,
                           arm_angle=arm_angle, leg_angle=leg_angle, weights=method, smooth=smooth,
                           max_influences=influences, weights_file=weights_file, limbs=limbs, progress=bar.update,
                           centres="cor" in state.methods)
        if not state.quiet:
            click.echo(f"bound {mesh}: {loaded.n_vertices} vertices, {loaded.n_faces} faces; {binding.summary}",
                       err=True)
        for warning in binding.warnings:
            click.echo(f"warning: {warning}", err=True)
        if save_weights:
            write_weights(save_weights, binding.weights, centres=binding.centres, mesh=binding.mesh)
        state.binding = binding
        return state

    options = dict(mesh=mesh, align=align, up=up, scale=scale, offset=offset, arm_angle=arm_angle,
                   leg_angle=leg_angle, limbs=limbs, weights=weights, smooth=smooth, influences=influences,
                   save_weights=save_weights)
    return Stage("bind", "bind", stage, options=options)


@cli.command("skin", epilog="""\b
Examples:
  ... bind body.obj skin export npz out.npz                 (LBS and DQBS)
  ... bind body.obj skin --method dqbs --normals export npz out.npz
  ... bind body.obj skin --method lbs --method dqbs --method cor render out/cmp.mp4 --diff
  ... bind body.obj skin --method dqbs --dq-signs blender export pc2 out/b.pc2   (as Blender)""")
@click.option("--method", "methods", type=click.Choice(["lbs", "dqbs", "cor"]), multiple=True,
              help="Skinning method; repeat for several (default: lbs and dqbs). cor: centre-of-rotation "
                   "skinning (Le & Hodgins 2016): no LBS collapse, no DQBS bulge; its centres are computed "
                   "once per binding (a few seconds for 50,000 vertices) and kept by 'bind --save-weights'.")
@click.option("--dq-signs", type=click.Choice(["hierarchy", "blender"]), default="hierarchy", show_default=True,
              help="Sign of each influence's (dual) quaternion in dqbs and cor: hierarchy: each bone in the "
                   "hemisphere of its parent's, once per frame (neighbouring vertices agree: no tears past "
                   "180 degrees); blender: per vertex against the running sum (Blender's Preserve Volume, "
                   "byte for byte the earlier output).")
@click.option("--normals/--no-normals", default=False, show_default=True, help="Also skin vertex normals.")
@click.option("--chunk-frames", type=click.IntRange(min=1), default=None,
              help="Frames per chunk of the stream (default: about 16 MB of vertices per method, at least "
                   "64 frames within 64 MB).")
def skin_cmd(methods, dq_signs, normals, chunk_frames):
    """Deform the bound mesh for every frame: linear blend (lbs), dual quaternion (dqbs) and
    centre-of-rotation (cor) skinning."""

    options = {"methods": tuple(dict.fromkeys(methods or ("lbs", "dqbs"))), "normals": normals,
               "chunk_frames": chunk_frames, "dq_signs": dq_signs}

    def stage(state: State) -> State:
        state.methods, state.normals, state.chunk_frames = options["methods"], normals, chunk_frames
        state.dq_signs = dq_signs
        return state

    return Stage("skin", "skin", stage, options=options)


class FormatChoice(click.ParamType):
    """FORMAT of 'export': a name in the format table (:mod:`skinning.exchange.formats`), loaded
    only when a command line or its help needs it (the CLI starts without numpy)."""

    name = "format"

    def convert(self, value, param, ctx):
        from skinning.exchange.formats import formats

        table = formats()
        if value not in table:
            self.fail(f"{value!r} is not one of {', '.join(table)}", param, ctx)
        return value

    def get_metavar(self, param, *args) -> str:
        from skinning.exchange.formats import formats

        return "[" + "|".join(formats()) + "]"


class ExportCommand(StageCommand):
    """'export', whose help lists the format table."""

    def format_help_text(self, ctx, formatter):
        from skinning.exchange.formats import formats

        super().format_help_text(ctx, formatter)
        with formatter.section("Formats"):
            formatter.write_dl([(f"{f.name} {f.target}", f"{f.summary}. Opens in: {f.opens_in}.")
                                for f in formats().values()])


@cli.command("export", cls=ExportCommand, epilog="""\b
Examples:
  ... skin export obj out/frames/            one OBJ per frame and method
  ... skin export ply out/frames/ --pattern "{method}/{frame:04d}.{ext}"
  ... skin export pc2 out/walk.pc2           out/walk_lbs.pc2, out/walk_dqbs.pc2
  ... skin export npz out/walk.npz export ply out/ply/     (one pass, two outputs)
  ... skin export usd out/walk.usdc --skel   baked LBS and DQBS meshes + a UsdSkel rig
  ... bind body.obj export gltf out/walk.glb  skinned glTF: LBS, played by the viewer
  mocapskin parse samples/sample.asf samples/walk.amc export npz out/skeleton.npz
  mocapskin parse samples/sample.asf samples/walk.amc export bvh out/walk.bvh   (ASF/AMC -> BVH)""")
@click.argument("fmt", metavar="FORMAT", type=FormatChoice())
@click.argument("path", type=click.Path())
@click.option("--pattern", default=None,
              help="File names of per-frame formats; fields {stem} {subject} {method} {frame} {ext} with plain format "
                   "specs. Default: {stem}_{method}_{frame:05d}.{ext}")
@click.option("--resume", is_flag=True, help="Keep files that are already complete; write the rest.")
@click.option("--force", is_flag=True, help="Overwrite existing output.")
@click.option("--normals/--no-normals", default=None,
              help="Write skinned normals (obj: always when the input OBJ has vn lines; default: as 'skin "
                   "--normals').")
@click.option("--units", default=None, metavar="UNIT",
              help="bvh: the length unit written, m (default), cm, mm, in, asf (CMU's 0.0254/0.45 m) or metres "
                   "per unit.")
@click.option("--skel", is_flag=True,
              help="usd only: also write a UsdSkel rig (skeleton, per-frame joint rotations and translations, "
                   "joint weights) beside the baked meshes, so a DCC can re-skin the mesh itself (LBS).")
def export_cmd(fmt, path, pattern, resume, force, normals, units, skel):
    """Write the chain's frames in FORMAT to PATH (a DIRECTORY or a FILE, see below). Output is
    written atomically; existing output needs --force or --resume. Formats that need skinned
    frames (all but npz, bvh and gltf) need 'bind MESH skin' before them; npz without skin writes
    the skeleton's frames (and the binding after bind); bvh writes the parsed motion; gltf needs
    'bind MESH' and is LBS only (the only skinning glTF has: the viewer skins the mesh with the
    file's joints and weights)."""
    from skinning.exchange.formats import export_sink, formats

    _resume_or_force(resume, force)
    if fmt not in formats():       # a FORMAT given as an option default in a test
        raise click.BadParameter(f"unknown format {fmt!r}")
    if units is not None and fmt != "bvh":
        raise click.BadParameter(f"--units sets the lengths of bvh output; {fmt} writes the mesh's or metres",
                                 param_hint="'--units'")
    if skel and fmt != "usd":
        raise click.BadParameter(f"--skel writes a UsdSkel rig: it applies to usd, not {fmt}", param_hint="'--skel'")
    recipe = dict(fmt=fmt, path=path, pattern=pattern, resume=resume, force=force, normals=normals, units=units,
                  skel=skel)
    sink = export_sink(**recipe)
    if pattern is not None and not formats()[fmt].per_frame:
        raise click.BadParameter(f"--pattern names the files of per-frame formats; {fmt} writes one file per "
                                 "method", param_hint="'--pattern'")
    return Stage("sink", f"export {fmt}", sink=sink, options={"recipe": (export_sink, recipe, "path")})


#: Largest panel side: software OpenGL (OSMesa) renders up to 16384, and three panels of 8192
#: pixels make a 24576-pixel-wide frame.
MAX_PANEL = 8192


def _size_option(ctx, param, text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}") from None
    if w < 16 or h < 16:
        raise click.BadParameter(f"a panel must be at least 16x16 pixels, got {text!r}")
    if w > MAX_PANEL or h > MAX_PANEL:
        raise click.BadParameter(f"a panel may be at most {MAX_PANEL}x{MAX_PANEL} pixels, got {text!r}")
    return w, h


@cli.command("render", epilog="""\b
Examples:
  mocapskin parse samples/sample.asf samples/stress.amc bind samples/body.obj skin render out/stress.mp4 --diff
  ... skin render out/elbow/ --focus lradius --view side --diff     (PNG frames)
  ... skin render out/walk.gif --size 320x240 --every 4
  ... skin --method lbs --method dqbs --method cor render out/three/ --diff --diff-ref cor""")
@click.argument("path", type=click.Path())
@click.option("--size", default="640x480", show_default=True, callback=_size_option, metavar="WxH",
              help="Size of one panel (made even), 16x16 to 8192x8192.")
@click.option("--view", type=click.Choice(["front", "side", "three-quarter", "top"]), default="front",
              show_default=True, help="Camera direction relative to the character's facing in the bind pose; "
                                      "it does not turn with the character.")
@click.option("--camera", type=click.Choice(["follow", "fixed"]), default="follow", show_default=True,
              help="follow: the framing tracks the character's position and size, smoothed (the direction stays "
                   "--view's); fixed: one framing, the box of every rendered frame (with --focus: of the joint's "
                   "track).")
@click.option("--focus", metavar="JOINT", default=None,
              help="Close-up of one joint, by name or role: lradius or left_forearm (the elbow starts the forearm), "
                   "lwrist or left_forearm_twist, left_shin (knee); 'info' lists the roles.")
@click.option("--diff", is_flag=True, help="Add a panel colouring each vertex by its distance (mm) from the reference "
                                         "method (--diff-ref), one per other method (default: the LBS-DQBS one).")
@click.option("--diff-ref", type=click.Choice(["lbs", "dqbs", "cor"]), default=None,
              help="The method the diff panels measure from [default: the first of 'skin'].")
@click.option("--diff-max", type=Finite(min=0, min_open=True), default=None, metavar="MM",
              help="Top of the diff panel's colour bar in mm [default: the largest distance of the clip, "
                   "rounded up to 1, 2, 2.5 or 5 x 10^k; one scale for the whole video].")
@click.option("--skeleton", "skeleton_overlay", is_flag=True, help="Draw the bones over the mesh.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Render every N-th frame (the follow camera still sees every frame).")
@click.option("--fps", type=Finite(min=0.1, max=1000), default=None,
              help="Playback rate [default: the motion's fps over the frame step].")
@click.option("--gl", type=click.Choice(["osmesa", "egl"]), default="osmesa", show_default=True,
              help="Offscreen OpenGL: osmesa (software, libosmesa6) or egl (a GPU, or Mesa's EGL).")
@click.option("--resume", is_flag=True, help="Keep complete output: PNG frames render only the missing ones, "
                                           "identical to an uninterrupted run; a complete .mp4/.gif is kept.")
@click.option("--force", is_flag=True, help="Overwrite existing output.")
def render_cmd(path, size, view, camera, focus, diff, diff_ref, diff_max, skeleton_overlay, every, fps, gl, resume,
               force):
    """Render the skinned frames, one panel per method side by side (LBS | DQBS [| CoR] [| differences]),
    offscreen, to PATH: .mp4 (H.264) or .gif, or a directory of lossless PNG frames."""

    from skinning.render.sink import RenderSink

    _resume_or_force(resume, force)
    recipe = dict(path=path, size=size, view=view, camera=camera, focus=focus, diff=diff, skeleton=skeleton_overlay,
                  every=every, fps=fps, gl=gl, resume=resume, force=force, diff_max=diff_max,
                  diff_ref=diff_ref)
    return Stage("sink", "render", sink=RenderSink(**recipe), options={"recipe": (RenderSink, recipe, "path")})


@cli.command("metrics", epilog="""\b
Example:
  mocapskin parse 09.asf 09_06.amc bind body.obj skin metrics report/
\b
Writes report/metrics.csv (one row per frame x method x joint), summary.json, PNG plots,
close-ups of each method's worst frames and index.html; prints per method the worst volume
loss, collapse ratio and torn edges (stretched beyond twice their rest length) and where.""")
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("--joint", "joints", multiple=True,
              help="Joint (child bone) to measure, by name or role (left_forearm: the elbow; elbows, knees); "
                   "repeat. Default: elbows, knees, forearm twists, shoulders, hips, found by role.")
@click.option("--thumbnails/--no-thumbnails", default=True, show_default=True,
              help="Render each method's worst frames (largest edge stretch, lowest collapse, local volume) as "
                   "close-ups on the page (needs offscreen GL; without it the page says why).")
def metrics_cmd(directory, joints, thumbnails):
    """Measure the artefacts of each skinning method: volume, local volume and collapse per joint, edge
    distortion and tears (edges beyond twice their rest length), distance between methods, against the
    joints' bend and twist angles."""

    from skinning.report import MetricsSink

    recipe = dict(directory=directory, joints=joints or None, thumbnails=thumbnails)
    return Stage("sink", "metrics", sink=MetricsSink(**recipe), options={"recipe": (MetricsSink, recipe, "directory")})


@cli.command("compare", epilog="""\b
Examples:
  mocapskin compare tests/golden/ out/regress/ --out out/diffs --junit out/compare.xml
  mocapskin compare expected.png actual.png --max-rms 1.5
\b
Exit status: 0 every frame within tolerance, 1 a frame differs or is missing, 2 unusable input
(or a report that cannot be written).""")
@click.argument("expected", type=click.Path())
@click.argument("actual", type=click.Path())
@click.option("--max-rms", type=Finite(min=0), default=None,
              help="Largest RMS difference (0-255 scale) that passes [default: 2.0].")
@click.option("--max-fraction", type=click.FloatRange(min=0, max=1), default=None,
              help="Largest fraction of pixels differing by more than --threshold [default: 0.0002].")
@click.option("--min-ssim", type=click.FloatRange(min=0, max=1), default=None,
              help="Smallest structural similarity that passes [default: 0.90].")
@click.option("--threshold", type=click.IntRange(0, 255), default=None,
              help="Grey levels a pixel may differ by before it counts as different [default: 16].")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Write expected | actual | heat map images of failing frames here.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None, help="Write the report as JSON.")
@click.option("--junit", "junit_path", type=click.Path(dir_okay=False), default=None,
              help="Write the report as JUnit XML for a CI system.")
def compare_cmd(expected, actual, max_rms, max_fraction, min_ssim, threshold, out_dir, json_path, junit_path):
    """Compare rendered PNG frames with golden ones: two directories (paired by file name) or two PNGs."""

    def stage(state: State) -> State:
        from cli.reports import compare_report

        compare_report(expected, actual, max_rms, max_fraction, min_ssim, threshold, out_dir, json_path,
                       junit_path)
        return state

    return Stage("compare", "compare", stage)


def main(argv=None):
    """Console entry point: click's handling of errors, but Ctrl-C while starting exits 130 with
    the one line (not click's "Aborted!" and 1), a second Ctrl-C ends the process at once, and one
    after the run ends it as the signal does (no "Exception ignored" traceback while the
    interpreter shuts down)."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _first_interrupt)
        _ENTRY[0] = True
    try:
        code = cli.main(args=argv, prog_name="mocapskin", standalone_mode=False)
    except (click.exceptions.Abort, KeyboardInterrupt):
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        click.echo("Error: interrupted; no partial file is left under a final name", err=True)
        code = 130
    except click.ClickException as error:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        error.show()
        code = error.exit_code
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
