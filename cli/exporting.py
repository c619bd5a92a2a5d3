"""The export stage's messages and progress bar; the work is skinning.export.run."""

from __future__ import annotations

import os
import sys

import click

from cli.pipeline import Pipeline


class _Silent:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n):
        pass


def progress_bar(length: int, label: str, show: bool | None):
    """A bar on stderr: shown when stderr is a terminal (or ``show`` is True), never when False."""
    if show is False or (show is None and not sys.stderr.isatty()):
        return _Silent()
    return click.progressbar(length=length, label=label, file=sys.stderr, show_pos=True, show_eta=True)


def export(state: Pipeline, fmt: str, path: str, pattern=None, resume=False, force=False, normals=None) -> None:
    """Run one export and print its one-line summary on stderr (unless quiet)."""
    from skinning.export import Request, run

    state.require_motion(f"export {fmt}")
    stem = os.path.splitext(os.path.basename(state.amc_path or "motion"))[0]
    if normals is None and state.normals:
        normals = True                       # 'skin --normals' asks every export for normals
    request = Request(fmt=fmt, path=path, stem=stem, pattern=pattern, resume=resume, force=force, normals=normals,
                      chunk_frames=state.chunk_frames)
    methods = state.methods if state.binding is not None else ()
    with progress_bar(state.motion.n_frames, f"export {fmt}", state.progress) as bar:
        summary = run(request, state.skeleton, state.motion, state.binding if methods else None, methods,
                      progress=bar.update)
    if not state.quiet:
        skipped = f", {summary.skipped} already complete" if summary.skipped else ""
        rate = summary.frames / summary.seconds if summary.seconds > 0 else float("inf")
        click.echo(f"export {fmt} {path}: {summary.frames} frames, {summary.files} files{skipped}, "
                   f"{summary.bytes:,} bytes, {summary.seconds:.2f} s ({rate:.0f} frames/s)", err=True)


def render(state: Pipeline, path: str, **options) -> None:
    """Run the render stage and print its one-line summary on stderr (unless quiet)."""
    from skinning.export import RenderRequest, render_frames

    state.require_binding("render")
    request = RenderRequest(path=path, chunk_frames=state.chunk_frames, **options)
    frames = -(-state.motion.n_frames // request.every)
    with progress_bar(frames, "render", state.progress) as bar:
        summary = render_frames(request, state.skeleton, state.motion, state.binding, state.methods or ("lbs", "dqbs"),
                                progress=bar.update)
    for warning in summary.warnings:
        click.echo(f"warning: {warning}", err=True)
    if not state.quiet:
        rate = summary.frames / summary.seconds if summary.seconds > 0 else float("inf")
        click.echo(f"render {path}: {summary.frames} frames, {summary.files} files, {summary.bytes:,} bytes, "
                   f"{summary.seconds:.2f} s ({rate:.1f} frames/s)", err=True)
