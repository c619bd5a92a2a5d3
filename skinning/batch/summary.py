"""The batch summary: one row per clip, as CSV or JSON (by the file's extension), written atomically."""

from __future__ import annotations

import csv
import io
import json
import os

from skinning.errors import MocapskinError

#: Columns, in order.
COLUMNS = ("clip", "skeleton", "status", "frames", "seconds", "outputs", "files", "bytes", "error", "binding",
           "bind_seconds", "worker", "attempts", "rss_mb")


def check_summary_path(path: str) -> None:
    """Raise MocapskinError unless ``path`` ends in .csv or .json (before any work)."""
    if os.path.splitext(path)[1].lower() not in (".csv", ".json"):
        raise MocapskinError(f"--summary {path}: expected a .csv or .json file name")


def rows(results) -> list:
    """The summary's rows (dicts of :data:`COLUMNS`) of ClipResults, in the batch's order."""
    out = []
    for r in sorted(results, key=lambda r: r.index):
        out.append({"clip": r.clip, "skeleton": r.skeleton, "status": r.status, "frames": r.frames,
                    "seconds": round(r.seconds, 3), "outputs": r.outputs, "files": r.files, "bytes": r.bytes,
                    "error": r.error, "binding": r.binding, "bind_seconds": round(r.bind_seconds, 3),
                    "worker": r.worker, "attempts": r.attempts, "rss_mb": round(r.rss_mb, 1)})
    return out


def write_summary(path: str, results) -> None:
    """Write the summary of ``results`` to ``path`` (.csv or .json)."""
    from skinning.exchange.atomic import atomic_open

    check_summary_path(path)
    table = rows(results)
    if path.lower().endswith(".json"):
        text = json.dumps(table, indent=1) + "\n"
    else:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
        text = buffer.getvalue()
    with atomic_open(path, "w") as handle:
        handle.write(text)
