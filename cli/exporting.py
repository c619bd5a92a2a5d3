"""Messages and progress bars of the chain's sinks (the work is skinning.sinks.run)."""

from __future__ import annotations

import sys

import click


class _Silent:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n, current_item=None):
        pass


def progress_bar(length: int, label: str, show: bool | None):
    """A bar on stderr: shown when stderr is a terminal (or ``show`` is True), never when False."""
    if show is False or (show is None and not sys.stderr.isatty()):
        return _Silent()
    return click.progressbar(length=length, label=label, file=sys.stderr, show_pos=True, show_eta=True)


def show_summary(summary, quiet: bool) -> None:
    """A sink's warnings and one-line summary on stderr (unless quiet); its report on stdout."""
    for warning in summary.warnings:
        click.echo(f"warning: {warning}", err=True)
    if summary.report:
        click.echo(summary.report)
    if quiet:
        return
    skipped = f", {summary.skipped} already complete" if summary.skipped else ""
    click.echo(f"{summary.label}: {summary.frames} frames, {summary.files} files{skipped}, {summary.bytes:,} bytes, "
               f"{summary.seconds:.2f} s writing", err=True)
