"""The compare command: its table, reports and exit status (the metrics report is a sink: skinning.report)."""

from __future__ import annotations

import json

import click

from skinning.errors import MocapskinError


def compare_report(expected, actual, max_rms, max_fraction, min_ssim, threshold, out_dir, json_path, junit_path):
    """Run the comparison, print the table, write the reports; exit 1 on a regression, 2 on unusable input
    or a report that cannot be written."""
    from skinning import compare
    from skinning.exchange.atomic import atomic_open

    given = {k: v for k, v in (("max_rms", max_rms), ("max_fraction", max_fraction), ("min_ssim", min_ssim))
             if v is not None}
    tolerance = compare.Tolerance(**given)
    try:
        report = compare.compare_dirs(expected, actual, tolerance,
                                      compare.THRESHOLD if threshold is None else threshold)
    except compare.UnusableInput as error:
        click.echo(f"Error: {error}", err=True)
        raise click.exceptions.Exit(2) from None
    click.echo(report.table())
    try:
        if out_dir and not report.passed:
            for path in compare.write_diffs(report, out_dir):
                click.echo(f"diff: {path}", err=True)
        if json_path:
            with atomic_open(json_path, "w") as handle:
                json.dump(report.to_json(), handle, indent=2)
        if junit_path:
            compare.write_junit(report, junit_path)
    except MocapskinError as error:       # not a regression (1): CI must not read it as one
        click.echo(f"Error: {error}", err=True)
        raise click.exceptions.Exit(2) from None
    if not report.passed:
        raise click.exceptions.Exit(1)
