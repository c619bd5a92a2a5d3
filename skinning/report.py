"""A report directory of :class:`skinning.metrics.Metrics`: the table, a summary, plots, one page.

``write_report(metrics, directory)`` writes, each file through a temporary file and a rename:

==================  ==========================================================================
metrics.csv         the table, columns :data:`skinning.metrics.COLUMNS`; a cell a row's kind does
                    not have is empty (never ``nan``)
summary.json        :func:`summarize`: per method the worst whole-mesh and local volume, the worst
                    collapse and where (joint, frame), the worst edge distortion; per method pair
                    the largest distance; whether the mesh is closed (volumes exact)
volume.png          whole-mesh and local volume ratio over the frames, per method
collapse_bend.png   collapse ratio against bend angle for elbows, knees and forearms
collapse_twist.png  the same against twist angle
worst_frames.png    a table of the worst joints per method, each at its worst frame
index.html          one page showing the above with the key numbers
==================  ==========================================================================

Plots are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend switch).
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os

import numpy as np

from skinning.exchange.atomic import atomic_open
from skinning.metrics import ALL, COLUMNS, Metrics

#: Joint groups of the angle plots: title and the joints (child bone names) they pool.
GROUPS = (("elbows", ("lradius", "rradius")), ("knees", ("ltibia", "rtibia")), ("forearms", ("lwrist", "rwrist")))
#: Joint rows per method in the worst-frames table.
WORST_ROWS = 5

FILES = ("metrics.csv", "summary.json", "volume.png", "collapse_bend.png", "collapse_twist.png",
         "worst_frames.png", "index.html")


# ------------------------------------------------------------------------------------- summary


def _number(x) -> float | None:
    """A JSON-safe float: None for NaN / inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def _lowest(rows: np.ndarray, column: str) -> np.ndarray | None:
    """The row with the smallest finite ``column``, or None."""
    values = rows[column]
    finite = np.isfinite(values)
    if not finite.any():
        return None
    return rows[np.flatnonzero(finite)[np.argmin(values[finite])]]


def _highest(rows: np.ndarray, column: str) -> np.ndarray | None:
    values = rows[column]
    finite = np.isfinite(values)
    if not finite.any():
        return None
    return rows[np.flatnonzero(finite)[np.argmax(values[finite])]]


def summarize(metrics: Metrics) -> dict:
    """The key numbers of ``metrics`` as a JSON-ready dict.

    ``methods[m]``: ``volume`` (smallest whole-mesh ratio, its loss ``1 - ratio`` and frame),
    ``local_volume`` (smallest local ratio, loss, joint, frame), ``collapse`` (smallest collapse
    ratio, joint, frame, and the bend and twist there), ``edge_p99`` (largest, frame).
    ``pairs[a-b]``: ``max_distance`` (largest, frame) and ``mean_distance`` (mean over frames).
    Figures that were never finite are None.
    """
    rows = metrics.rows
    frames = np.unique(rows["frame"])
    out = {
        "closed": bool(metrics.closed),
        "volume_note": ("exact: the mesh is a closed manifold" if metrics.closed else
                        "approximate: the mesh is not closed (some edge is not shared by exactly two triangles)"),
        "frames": int(len(frames)),
        "first_frame": int(frames[0]) if len(frames) else None,
        "last_frame": int(frames[-1]) if len(frames) else None,
        "joints": list(metrics.joints),
        "methods": {},
        "pairs": {},
    }
    for method in metrics.methods:
        mesh = metrics.select(method, ALL)
        joint_rows = metrics.rows[(rows["method"] == method) & (rows["joint"] != ALL)]
        entry: dict = {}
        worst = _lowest(mesh, "volume_ratio")
        entry["volume"] = None if worst is None else {
            "ratio": _number(worst["volume_ratio"]), "loss": _number(1.0 - worst["volume_ratio"]),
            "frame": int(worst["frame"])}
        worst = _lowest(joint_rows, "local_volume_ratio")
        entry["local_volume"] = None if worst is None else {
            "ratio": _number(worst["local_volume_ratio"]), "loss": _number(1.0 - worst["local_volume_ratio"]),
            "joint": str(worst["joint"]), "frame": int(worst["frame"])}
        worst = _lowest(joint_rows, "collapse_ratio")
        entry["collapse"] = None if worst is None else {
            "ratio": _number(worst["collapse_ratio"]), "joint": str(worst["joint"]), "frame": int(worst["frame"]),
            "bend_deg": _number(worst["bend_deg"]), "twist_deg": _number(worst["twist_deg"])}
        worst = _highest(mesh, "edge_p99")
        entry["edge_p99"] = None if worst is None else {"value": _number(worst["edge_p99"]),
                                                        "frame": int(worst["frame"])}
        out["methods"][method] = entry
    for pair in metrics.pairs:
        pair_rows = metrics.select(pair, ALL)
        worst = _highest(pair_rows, "max_distance")
        out["pairs"][pair] = {
            "max_distance": None if worst is None else {"value": _number(worst["max_distance"]),
                                                        "frame": int(worst["frame"])},
            "mean_distance": _number(np.nanmean(pair_rows["mean_distance"])) if len(pair_rows) else None,
        }
    return out


def _ratio_text(entry: dict | None, where: bool) -> str:
    if entry is None or entry.get("ratio") is None:
        return "-"
    text = f"{entry['ratio']:.3f} ({-100 * (1 - entry['ratio']):+.1f}%)"
    if where:
        joint = f"{entry['joint']} " if "joint" in entry else ""
        text += f" {joint}@{entry['frame']}"
    return text


def summary_table(summary: dict) -> str:
    """Plain-text table of :func:`summarize`'s output: per method the worst whole-mesh volume,
    the worst local volume and the worst collapse ratio, with joint and frame."""
    header = ("method", "worst volume", "worst local volume", "worst collapse ratio")
    lines = []
    for method, entry in summary["methods"].items():
        collapse = entry.get("collapse")
        collapse_text = "-" if collapse is None or collapse["ratio"] is None else (
            f"{collapse['ratio']:.3f} {collapse['joint']} @{collapse['frame']}")
        lines.append((method, _ratio_text(entry.get("volume"), True), _ratio_text(entry.get("local_volume"), True),
                      collapse_text))
    widths = [max(len(row[k]) for row in [header] + lines) for k in range(len(header))]
    text = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in [header] + lines]
    for pair, entry in summary.get("pairs", {}).items():
        if entry["max_distance"] is not None:
            text.append(f"{pair}: largest vertex distance {entry['max_distance']['value']:.4g} "
                        f"@{entry['max_distance']['frame']}, mean {entry['mean_distance']:.4g}")
    if not summary["closed"]:
        text.append("volumes are approximate: the mesh is not closed")
    return "\n".join(text)


# ------------------------------------------------------------------------------------- files


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return format(float(value), ".10g") if math.isfinite(value) else ""
    return str(value)


def write_csv(rows, path: str | os.PathLike) -> None:
    """Write structured rows (an array or an iterable of arrays, e.g. :func:`metrics.iter_rows`)
    as CSV with the :data:`COLUMNS` header; NaN cells are left empty."""
    blocks = [rows] if isinstance(rows, np.ndarray) else rows
    with atomic_open(path, "w") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for block in blocks:
            for row in block.tolist():
                writer.writerow([_cell(v) for v in row])


def _write_text(path: str, text: str) -> None:
    with atomic_open(path, "w") as handle:
        handle.write(text)


def _new_figure(width: float, height: float):
    """A figure on an Agg canvas (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure, path: str) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    with atomic_open(path, "wb") as handle:
        handle.write(buffer.getvalue())


def _colors(methods: tuple) -> dict:
    palette = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple")
    return {m: palette[k % len(palette)] for k, m in enumerate(methods)}


def plot_volume(metrics: Metrics, path: str) -> None:
    """Whole-mesh volume ratio per method over the frames, and each group's local volume ratio."""
    figure = _new_figure(9, 6)
    top, bottom = figure.subplots(2, 1, sharex=True)
    colors = _colors(metrics.methods)
    for method in metrics.methods:
        mesh = metrics.select(method, ALL)
        top.plot(mesh["frame"], mesh["volume_ratio"], color=colors[method], label=method)
        for (group, names), style in zip(GROUPS, ("-", "--", ":")):
            rows = [metrics.select(method, n) for n in names if n in metrics.joints]
            if not rows:
                continue
            local = np.fmin.reduce([r["local_volume_ratio"] for r in rows])
            bottom.plot(rows[0]["frame"], local, color=colors[method], linestyle=style, label=f"{method} {group}")
    top.axhline(1.0, color="grey", linewidth=0.8)
    bottom.axhline(1.0, color="grey", linewidth=0.8)
    top.set_ylabel("volume / rest (whole mesh)")
    bottom.set_ylabel("local volume / rest (min of L, R)")
    bottom.set_xlabel("frame")
    note = "" if metrics.closed else " (approximate: mesh not closed)"
    top.set_title("Volume over time" + note)
    top.legend(loc="best")
    if bottom.lines:
        bottom.legend(loc="best", fontsize="small", ncol=2)
    _save(figure, path)


def plot_collapse(metrics: Metrics, path: str, against: str) -> None:
    """Collapse ratio against ``against`` (``"bend_deg"`` or ``"twist_deg"``) per joint group."""
    groups = [(g, [n for n in names if n in metrics.joints]) for g, names in GROUPS]
    groups = [(g, names) for g, names in groups if names]
    figure = _new_figure(4 * max(1, len(groups)), 3.6)
    if not groups:
        figure.text(0.5, 0.5, "no elbow, knee or forearm joints measured", ha="center")
        _save(figure, path)
        return
    axes = np.atleast_1d(figure.subplots(1, len(groups), sharey=True))
    colors = _colors(metrics.methods)
    label = "bend (deg)" if against == "bend_deg" else "twist (deg)"
    for ax, (group, names) in zip(axes, groups):
        for method in metrics.methods:
            rows = np.concatenate([metrics.select(method, n) for n in names])
            ax.scatter(rows[against], rows["collapse_ratio"], s=8, color=colors[method], alpha=0.6, label=method)
        ax.axhline(1.0, color="grey", linewidth=0.8)
        lo, hi = ax.get_xlim()
        if hi - lo < 10:                     # a joint that never moves this way: show 10 deg, not rounding noise
            middle = 0.5 * (lo + hi) if abs(lo + hi) > 1e-6 else 0.0
            ax.set_xlim(middle - 5, middle + 5)
        ax.set_title(f"{group} ({', '.join(names)})")
        ax.set_xlabel(label)
    axes[0].set_ylabel("collapse ratio (min cross-section radius / rest)")
    axes[0].legend(loc="best")
    _save(figure, path)


def _worst_rows(metrics: Metrics, n: int = WORST_ROWS) -> list:
    """Per method the n joints with the lowest collapse ratio, each at its worst frame (first of ties)."""
    out = []
    for method in metrics.methods:
        worst = [_lowest(metrics.select(method, joint), "collapse_ratio") for joint in metrics.joints]
        worst = [row for row in worst if row is not None]
        worst.sort(key=lambda row: row["collapse_ratio"])
        for row in worst[:n]:
            out.append((method, str(row["joint"]), str(row["frame"]), f"{row['bend_deg']:.1f}",
                        f"{row['twist_deg']:.1f}", f"{row['local_volume_ratio']:.3f}", f"{row['collapse_ratio']:.3f}"))
    return out


WORST_HEADER = ("method", "joint", "frame", "bend deg", "twist deg", "local volume", "collapse")


def plot_worst_table(metrics: Metrics, path: str) -> None:
    """A small table image of the joint rows with the lowest collapse ratio, per method."""
    rows = _worst_rows(metrics)
    figure = _new_figure(8, 0.6 + 0.28 * (len(rows) + 1))
    ax = figure.subplots()
    ax.axis("off")
    if rows:
        table = ax.table(cellText=rows, colLabels=WORST_HEADER, loc="center", cellLoc="center")
        table.auto_set_font_size(False)
        table.set_fontsize(9)
        table.scale(1.0, 1.2)
    else:
        ax.text(0.5, 0.5, "no joint rows", ha="center", va="center")
    ax.set_title(f"Lowest collapse ratios: the worst {WORST_ROWS} joints per method, at their worst frame")
    _save(figure, path)


def _html(summary: dict, worst: list, title: str) -> str:
    e = html.escape
    rows = []
    for method, entry in summary["methods"].items():
        collapse = entry.get("collapse")
        edge = entry.get("edge_p99")
        rows.append("<tr>" + "".join(f"<td>{e(c)}</td>" for c in (
            method, _ratio_text(entry.get("volume"), True), _ratio_text(entry.get("local_volume"), True),
            "-" if collapse is None else f"{collapse['ratio']:.3f} {collapse['joint']} @{collapse['frame']} "
                                         f"(bend {collapse['bend_deg']:.0f}, twist {collapse['twist_deg']:.0f} deg)",
            "-" if edge is None else f"{edge['value']:.3f} @{edge['frame']}")) + "</tr>")
    pairs = "".join(
        f"<li>{e(p)}: largest vertex distance {v['max_distance']['value']:.4g} at frame {v['max_distance']['frame']},"
        f" mean {v['mean_distance']:.4g}</li>" for p, v in summary["pairs"].items() if v["max_distance"])
    worst_rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in worst)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:1em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:left}}img{{max-width:100%}}</style></head>
<body><h1>{e(title)}</h1>
<p>{summary['frames']} frames ({summary['first_frame']}&ndash;{summary['last_frame']});
joints: {e(', '.join(summary['joints']))}. Volumes are {e(summary['volume_note'])}.</p>
<table><tr><th>method</th><th>worst volume</th><th>worst local volume</th><th>worst collapse ratio</th>
<th>worst edge p99</th></tr>{''.join(rows)}</table>
<ul>{pairs}</ul>
<p>Data: <a href="metrics.csv">metrics.csv</a>, <a href="summary.json">summary.json</a>.</p>
<h2>Volume over time</h2><img src="volume.png" alt="volume ratio over time per method">
<h2>Collapse against bend</h2><img src="collapse_bend.png" alt="collapse ratio against bend angle">
<h2>Collapse against twist</h2><img src="collapse_twist.png" alt="collapse ratio against twist angle">
<h2>Worst frames</h2><img src="worst_frames.png" alt="table of the worst frames">
<table><tr>{''.join(f'<th>{e(h)}</th>' for h in WORST_HEADER)}</tr>{worst_rows}</table>
</body></html>
"""


def write_report(metrics: Metrics, directory: str | os.PathLike, title: str = "mocapskin skinning metrics") -> dict:
    """Write the report files (:data:`FILES`) into ``directory`` (created if needed).

    Returns ``{"summary": summarize(metrics), "files": {name: path}}``.
    """
    directory = os.fspath(directory)
    paths = {name: os.path.join(directory, name) for name in FILES}
    summary = summarize(metrics)
    write_csv(metrics.rows, paths["metrics.csv"])
    _write_text(paths["summary.json"], json.dumps(summary, indent=2) + "\n")
    plot_volume(metrics, paths["volume.png"])
    plot_collapse(metrics, paths["collapse_bend.png"], "bend_deg")
    plot_collapse(metrics, paths["collapse_twist.png"], "twist_deg")
    plot_worst_table(metrics, paths["worst_frames.png"])
    _write_text(paths["index.html"], _html(summary, _worst_rows(metrics), title))
    return {"summary": summary, "files": paths}
