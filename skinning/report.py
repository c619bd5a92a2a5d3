"""A report directory of :class:`skinning.metrics.Metrics`: the table, a summary, plots, one page;
and :class:`MetricsSink`, the ``metrics DIR`` stage of the one pass (:mod:`skinning.sinks`).

``write_report(metrics, directory)`` writes, each file through a temporary file, all renamed
once every one is complete (a failure leaves the directory as it was):

==================  ==========================================================================
metrics.csv         the table, columns :data:`skinning.metrics.COLUMNS` (distances in metres,
                    ``*_m``); a cell a row's kind does not have is empty (never ``nan``)
summary.json        :func:`summarize`: per method the lowest and the highest whole-mesh and
                    local volume ratio and where (joint, frame), the worst collapse and where,
                    the worst edge distortion; per method pair the largest distance (metres);
                    whether the mesh is closed (volumes exact)
volume.png          whole-mesh and local volume ratio over the frames, per method
collapse_bend.png   collapse ratio against bend angle for elbows, knees and forearms; a group
                    whose angle does not vary (a twist joint's bend) says so instead of a plot
collapse_twist.png  the same against twist angle
worst_frames.png    a table of the worst joints per method, each at its worst frame
worst_M_C.png       per method M, a rendered close-up of its worst frame by each criterion C of
                    :data:`skinning.thumbnails.CRITERIA` (largest edge stretch, lowest collapse,
                    local volume farthest from rest); without GL, none, and the page says why
index.html          one page showing the above with the key numbers
==================  ==========================================================================

Plots are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend switch).
"""

from __future__ import annotations

import contextlib
import csv
import html
import io
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import atomic_open, sweep_stale
from skinning.metrics import ALL, COLUMNS, Accumulator, Metrics, prepare
from skinning.sinks import Sink, Summary
from skinning.thumbnails import CRITERIA, WorstFrames, render_thumbnails, thumbnail_name, thumbnail_names

#: Joint groups of the angle plots: title and the joints (child bone names) they pool.
#: The joint groups of a CMU skeleton (metrics made without groups); others come with the metrics
#: (:func:`skinning.metrics.joint_groups`, by role).
GROUPS = (("elbows", ("lradius", "rradius")), ("knees", ("ltibia", "rtibia")), ("forearms", ("lwrist", "rwrist")))
#: Joint rows per method in the worst-frames table.
WORST_ROWS = 5
#: An angle whose range over the clip is below this (degrees) has no variation: its panel is not plotted.
MIN_SPAN_DEG = 1.0
#: The report page's title.
TITLE = "mocapskin skinning metrics"

FILES = ("metrics.csv", "summary.json", "volume.png", "collapse_bend.png", "collapse_twist.png",
         "worst_frames.png", "index.html")


def report_paths(directory: str | os.PathLike) -> dict:
    """``{name: path}`` of the report files (:data:`FILES`) in ``directory``."""
    directory = os.fspath(directory)
    return {name: os.path.join(directory, name) for name in FILES}


# ------------------------------------------------------------------------------------- summary


def _number(x) -> float | None:
    """A JSON-safe float: None for NaN / inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def _extreme(rows: np.ndarray, column: str, highest: bool = False) -> np.ndarray | None:
    """The row with the smallest (``highest``: largest) finite ``column``, the first of ties; or None."""
    values = rows[column]
    finite = np.flatnonzero(np.isfinite(values))
    if not len(finite):
        return None
    pick = np.argmax if highest else np.argmin
    return rows[finite[pick(values[finite])]]


def _lowest(rows: np.ndarray, column: str) -> np.ndarray | None:
    return _extreme(rows, column)


def _highest(rows: np.ndarray, column: str) -> np.ndarray | None:
    return _extreme(rows, column, highest=True)


def _ratio_entry(row, column: str, joint: bool) -> dict | None:
    """``{"ratio", "change", ("joint",) "frame"}`` of one row's ratio; ``change = ratio - 1``."""
    if row is None:
        return None
    entry = {"ratio": _number(row[column]), "change": _number(row[column] - 1.0)}
    if joint:
        entry["joint"] = str(row["joint"])
    entry["frame"] = int(row["frame"])
    return entry


def summarize(metrics: Metrics) -> dict:
    """The key numbers of ``metrics`` as a JSON-ready dict.

    ``methods[m]``: ``volume`` and ``local_volume``, each ``{"lowest": ..., "highest": ...}``:
    the row with the smallest ratio (the largest loss) and the one with the largest (the largest
    gain), each ``{"ratio", "change" (ratio - 1), "frame"}`` (local volumes also ``"joint"``);
    ``collapse`` (smallest collapse ratio, joint, frame, and the bend and twist there),
    ``edge_p99`` (largest, frame); ``tear``: the most torn edges (``fraction``, ``frame``), the
    frames with a torn edge (``torn_frames``), the largest stretch (``stretch``,
    ``stretch_frame``): see :data:`skinning.metrics.TEAR_STRETCH`; ``fold``: the joint row with
    the most turned-over triangles (``fraction``, ``joint``, ``frame``).
    ``pairs[a-b]``: ``max_distance_m`` (largest, metres, frame) and ``mean_distance_m`` (mean over
    frames, metres). ``metres_per_mesh_unit``: the factor the distances were converted with.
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
        "distance_unit": "m",
        "metres_per_mesh_unit": _number(metrics.metres_per_mesh_unit),
        "methods": {},
        "pairs": {},
    }
    for method in metrics.methods:
        mesh = metrics.select(method, ALL)
        joint_rows = rows[(rows["method"] == method) & (rows["joint"] != ALL)]
        entry: dict = {
            "volume": {"lowest": _ratio_entry(_lowest(mesh, "volume_ratio"), "volume_ratio", False),
                       "highest": _ratio_entry(_highest(mesh, "volume_ratio"), "volume_ratio", False)},
            "local_volume": {
                "lowest": _ratio_entry(_lowest(joint_rows, "local_volume_ratio"), "local_volume_ratio", True),
                "highest": _ratio_entry(_highest(joint_rows, "local_volume_ratio"), "local_volume_ratio", True)},
        }
        worst = _lowest(joint_rows, "collapse_ratio")
        entry["collapse"] = None if worst is None else {
            "ratio": _number(worst["collapse_ratio"]), "joint": str(worst["joint"]), "frame": int(worst["frame"]),
            "bend_deg": _number(worst["bend_deg"]), "twist_deg": _number(worst["twist_deg"])}
        worst = _highest(mesh, "edge_p99")
        entry["edge_p99"] = None if worst is None else {"value": _number(worst["edge_p99"]),
                                                        "frame": int(worst["frame"])}
        folded = _highest(joint_rows, "folded_fraction")
        entry["fold"] = None if folded is None else {
            "fraction": _number(folded["folded_fraction"]), "joint": str(folded["joint"]),
            "frame": int(folded["frame"])}
        torn, stretched = _highest(mesh, "tear_fraction"), _highest(mesh, "max_stretch")
        tear = mesh["tear_fraction"]
        entry["tear"] = None if torn is None or stretched is None else {
            "fraction": _number(torn["tear_fraction"]), "frame": int(torn["frame"]),
            "torn_frames": int((tear[np.isfinite(tear)] > 0).sum()),
            "stretch": _number(stretched["max_stretch"]), "stretch_frame": int(stretched["frame"])}
        out["methods"][method] = entry
    for pair in metrics.pairs:
        pair_rows = metrics.select(pair, ALL)
        worst = _highest(pair_rows, "max_distance_m")
        means = pair_rows["mean_distance_m"]
        out["pairs"][pair] = {
            "max_distance_m": None if worst is None else {"value": _number(worst["max_distance_m"]),
                                                          "frame": int(worst["frame"])},
            "mean_distance_m": _number(np.mean(means[np.isfinite(means)])) if np.isfinite(means).any() else None,
        }
    return out


def _change_text(entry: dict | None) -> str:
    """``-8.8% lradius @121``: an entry of :func:`_ratio_entry` as the change from rest and where."""
    if entry is None or entry.get("change") is None:
        return "-"
    joint = f"{entry['joint']} " if "joint" in entry else ""
    return f"{100 * entry['change']:+.1f}% {joint}@{entry['frame']}"


def _collapse_text(collapse: dict | None, angles: bool = False) -> str:
    if collapse is None or collapse["ratio"] is None:
        return "-"
    text = f"{collapse['ratio']:.3f} {collapse['joint']} @{collapse['frame']}"
    if angles and collapse["bend_deg"] is not None and collapse["twist_deg"] is not None:
        text += f" (bend {collapse['bend_deg']:.0f}, twist {collapse['twist_deg']:.0f} deg)"
    return text


#: Columns of the summary table (printed and on the page), after the method.
SUMMARY_HEADER = ("volume lowest", "volume highest", "local volume lowest", "local volume highest",
                  "worst collapse ratio", "most torn edges", "largest stretch")
SUMMARY_NOTE = ("volumes: change from rest at the lowest and the highest ratio, with joint and frame; torn: "
                "edges longer than twice their rest length (frames with any); stretch: length / rest length")


def _tear_cells(tear: dict | None) -> tuple:
    if tear is None or tear["fraction"] is None or tear["stretch"] is None:
        return "-", "-"
    return (f"{100 * tear['fraction']:.2f}% @{tear['frame']} ({tear['torn_frames']} fr)",
            f"x{tear['stretch']:.2f} @{tear['stretch_frame']}")


def _summary_cells(entry: dict, angles: bool = False) -> tuple:
    volume, local = entry.get("volume") or {}, entry.get("local_volume") or {}
    return (_change_text(volume.get("lowest")), _change_text(volume.get("highest")),
            _change_text(local.get("lowest")), _change_text(local.get("highest")),
            _collapse_text(entry.get("collapse"), angles)) + _tear_cells(entry.get("tear"))


def _pair_text(pair: str, entry: dict) -> str | None:
    largest = entry.get("max_distance_m")
    if largest is None:
        return None
    mean = entry.get("mean_distance_m")
    return (f"{pair}: largest vertex distance {largest['value']:.4g} m @{largest['frame']}, "
            f"mean {'-' if mean is None else format(mean, '.4g')} m")


def summary_table(summary: dict) -> str:
    """Plain-text table of :func:`summarize`'s output: per method the lowest and the highest
    whole-mesh and local volume (change from rest, joint, frame) and the worst collapse ratio;
    then the distances between methods, in metres."""
    header = ("method",) + SUMMARY_HEADER
    lines = [(method,) + _summary_cells(entry) for method, entry in summary["methods"].items()]
    widths = [max(len(row[k]) for row in [header] + lines) for k in range(len(header))]
    text = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in [header] + lines]
    text.append(SUMMARY_NOTE)
    for pair, entry in summary.get("pairs", {}).items():
        line = _pair_text(pair, entry)
        if line:
            text.append(line)
    if not summary["closed"]:
        text.append("volumes are approximate: the mesh is not closed")
    return "\n".join(text)


# ------------------------------------------------------------------------------------- files


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return format(float(value), ".10g") if math.isfinite(value) else ""
    return str(value)


def _write_rows(rows, handle) -> None:
    blocks = [rows] if isinstance(rows, np.ndarray) else rows
    writer = csv.writer(handle, lineterminator="\n")
    writer.writerow(COLUMNS)
    for block in blocks:
        for row in block.tolist():
            writer.writerow([_cell(v) for v in row])


def write_csv(rows, path: str | os.PathLike) -> None:
    """Write structured rows (an array or an iterable of arrays, e.g. :func:`metrics.iter_rows`)
    as CSV with the :data:`COLUMNS` header; NaN cells are left empty."""
    with atomic_open(path, "w") as handle:
        _write_rows(rows, handle)


def _new_figure(width: float, height: float):
    """A figure on an Agg canvas (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _png(figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _save(figure, path: str) -> None:
    data = _png(figure)
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def _colors(methods: tuple) -> dict:
    palette = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple")
    return {m: palette[k % len(palette)] for k, m in enumerate(methods)}


def farthest_from_one(ratios: np.ndarray) -> np.ndarray:
    """Per column of (k, F) ratios the one farthest from 1 (a loss or a gain, whichever is larger),
    ignoring NaN: (F,) float64, NaN where a column has none."""
    ratios = np.asarray(ratios, dtype=np.float64).reshape(-1, np.shape(ratios)[-1])
    deviation = np.where(np.isfinite(ratios), np.abs(ratios - 1.0), -1.0)
    return ratios[np.argmax(deviation, axis=0), np.arange(ratios.shape[1])]


def volume_figure(metrics: Metrics):
    """Whole-mesh volume ratio per method over the frames, and each group's local volume ratio
    (of its left and right joint the one farther from 1, so bulges show as well as losses)."""
    figure = _new_figure(9, 6)
    top, bottom = figure.subplots(2, 1, sharex=True)
    colors = _colors(metrics.methods)
    for method in metrics.methods:
        mesh = metrics.select(method, ALL)
        marker = "o" if len(mesh) == 1 else None
        top.plot(mesh["frame"], mesh["volume_ratio"], color=colors[method], marker=marker, label=method)
        for (group, names), style in zip(metrics.groups or GROUPS, ("-", "--", ":")):
            rows = [metrics.select(method, n) for n in names if n in metrics.joints]
            if not rows:
                continue
            local = farthest_from_one([r["local_volume_ratio"] for r in rows])
            bottom.plot(rows[0]["frame"], local, color=colors[method], linestyle=style, marker=marker,
                        label=f"{method} {group}")
    top.axhline(1.0, color="grey", linewidth=0.8)
    bottom.axhline(1.0, color="grey", linewidth=0.8)
    top.set_ylabel("volume / rest (whole mesh)")
    bottom.set_ylabel("local volume / rest\n(of L, R the farther from 1)")
    bottom.set_xlabel("frame")
    note = "" if metrics.closed else " (approximate: mesh not closed)"
    top.set_title("Volume over time" + note)
    top.legend(loc="best")
    if bottom.get_legend_handles_labels()[0]:
        bottom.legend(loc="best", fontsize="small", ncol=2)
    return figure


def plot_volume(metrics: Metrics, path: str) -> None:
    """Write :func:`volume_figure` as a PNG."""
    _save(volume_figure(metrics), path)


@dataclass(frozen=True)
class Panel:
    """One joint group of a collapse plot.

    Attributes
    ----------
    group : str
    joints : tuple of str
        The group's joints that were measured.
    low, high : float
        The range of the angle (degrees) over the group's finite rows (NaN when none).
    """

    group: str
    joints: tuple
    low: float
    high: float

    @property
    def varies(self) -> bool:
        """The angle moves by at least :data:`MIN_SPAN_DEG`: worth a plot."""
        return bool(self.high - self.low >= MIN_SPAN_DEG)

    def note(self, against: str) -> str:
        angle = _ANGLE_NAMES[against]
        if not math.isfinite(self.low):
            return f"no {angle} measured"
        return (f"no variation: {angle} {0.5 * (self.low + self.high):.1f} deg in every frame "
                f"(range {self.high - self.low:.2g} deg)")


_ANGLE_NAMES = {"bend_deg": "bend", "twist_deg": "twist"}


def collapse_panels(metrics: Metrics, against: str) -> list:
    """The :class:`Panel` of each joint group of :data:`GROUPS` with a measured joint, for the
    angle column ``against`` (``"bend_deg"`` or ``"twist_deg"``), over every method's rows."""
    panels = []
    rows = metrics.rows
    for group, names in metrics.groups or GROUPS:
        names = tuple(n for n in names if n in metrics.joints)
        if not names:
            continue
        values = rows[against][np.isin(rows["joint"], names) & np.isin(rows["method"], metrics.methods)]
        values = values[np.isfinite(values)]
        low, high = (float(values.min()), float(values.max())) if len(values) else (math.nan, math.nan)
        panels.append(Panel(group=group, joints=names, low=low, high=high))
    return panels


def collapse_figure(metrics: Metrics, against: str):
    """Collapse ratio against ``against`` (``"bend_deg"`` or ``"twist_deg"``) per joint group; a
    group whose angle does not vary (:attr:`Panel.varies`) says so instead of a plot."""
    panels = collapse_panels(metrics, against)
    figure = _new_figure(4 * max(1, len(panels)), 3.6)
    if not panels:
        figure.text(0.5, 0.5, "no elbow, knee or forearm joints measured", ha="center")
        return figure
    axes = np.atleast_1d(figure.subplots(1, len(panels), sharey=True))
    colors = _colors(metrics.methods)
    label = f"{_ANGLE_NAMES[against]} (deg)"
    for ax, panel in zip(axes, panels):
        ax.set_title(f"{panel.group} ({', '.join(panel.joints)})")
        if not panel.varies:
            ax.text(0.5, 0.5, panel.note(against).replace(": ", ":\n", 1), transform=ax.transAxes,
                    ha="center", va="center")
            ax.set_xticks([])
            continue
        for method in metrics.methods:
            rows = np.concatenate([metrics.select(method, n) for n in panel.joints])
            ax.scatter(rows[against], rows["collapse_ratio"], s=8, color=colors[method], alpha=0.6, label=method)
        ax.axhline(1.0, color="grey", linewidth=0.8)
        lo, hi = ax.get_xlim()
        if hi - lo < 10:                     # a joint that moves little this way: show 10 deg around it
            middle = 0.5 * (lo + hi)
            ax.set_xlim(middle - 5, middle + 5)
        ax.set_xlabel(label)
        ax.legend(loc="best")
    axes[0].set_ylabel("collapse ratio (min cross-section radius / rest)")
    return figure


def plot_collapse(metrics: Metrics, path: str, against: str) -> None:
    """Write :func:`collapse_figure` as a PNG."""
    _save(collapse_figure(metrics, against), path)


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


def worst_table_figure(metrics: Metrics):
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
    return figure


def plot_worst_table(metrics: Metrics, path: str) -> None:
    """Write :func:`worst_table_figure` as a PNG."""
    _save(worst_table_figure(metrics), path)


def _thumbnails_html(thumbnails: dict | None) -> str:
    """The rendered worst frames: ``thumbnails`` is ``{"images": {name: caption}, "note": str or None}``."""
    e = html.escape
    if not thumbnails:
        return ""
    parts = ["<h2>Worst frames, rendered</h2>"]
    if thumbnails.get("note"):
        parts.append(f"<p>{e(thumbnails['note'])}</p>")
    cells = "".join(f'<figure style="display:inline-block;margin:4px"><img src="{e(name)}" alt="{e(caption)}">'
                    f"<figcaption>{e(caption)}</figcaption></figure>"
                    for name, caption in thumbnails.get("images", {}).items())
    if cells:
        parts.append("<p>Close-ups of each method's worst frame by each measure, centred on the most stretched "
                     "edge or on the joint.</p>" + cells)
    return "\n".join(parts)


def _html(summary: dict, worst: list, title: str, notes: dict | None = None, thumbnails: dict | None = None) -> str:
    """The page; ``notes[png name]``: lines said under that plot (e.g. its panels without variation);
    ``thumbnails``: see :func:`_thumbnails_html`."""
    e = html.escape
    notes = notes or {}
    rows = []
    for method, entry in summary["methods"].items():
        edge, fold = entry.get("edge_p99"), entry.get("fold")
        cells = (method,) + _summary_cells(entry, angles=True) + (
            "-" if edge is None or edge["value"] is None else f"{edge['value']:.3f} @{edge['frame']}",
            "-" if fold is None or fold["fraction"] is None else
            f"{100 * fold['fraction']:.2f}% {fold['joint']} @{fold['frame']}")
        rows.append("<tr>" + "".join(f"<td>{e(c)}</td>" for c in cells) + "</tr>")
    header = "".join(f"<th>{e(h)}</th>" for h in ("method",) + SUMMARY_HEADER + ("worst edge p99", "most folded"))
    pairs = "".join(f"<li>{e(line)}</li>" for line in
                    (_pair_text(p, v) for p, v in summary["pairs"].items()) if line)
    worst_rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in worst)

    def said(name):
        return "".join(f"<p>{e(line)}</p>" for line in notes.get(name, ()))

    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:1em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:left}}img{{max-width:100%}}</style></head>
<body><h1>{e(title)}</h1>
<p>{summary['frames']} frames ({summary['first_frame']}&ndash;{summary['last_frame']});
joints: {e(', '.join(summary['joints']))}. Volumes are {e(summary['volume_note'])}.</p>
<table><tr>{header}</tr>{''.join(rows)}</table>
<p>{e(SUMMARY_NOTE)}; collapse: the smallest cross-section radius over its rest value; edge p99: the
99th percentile of |length / rest length - 1| over the edges; folded: the joint region's triangles
turned over (posed normal against the rest normal turned by their bone), at the worst joint.</p>
<ul>{pairs}</ul>
<p>Data: <a href="metrics.csv">metrics.csv</a> (distances in metres), <a href="summary.json">summary.json</a>.</p>
<h2>Volume over time</h2><img src="volume.png" alt="volume ratio over time per method">
{said('volume.png')}
<h2>Collapse against bend</h2><img src="collapse_bend.png" alt="collapse ratio against bend angle">
{said('collapse_bend.png')}
<h2>Collapse against twist</h2><img src="collapse_twist.png" alt="collapse ratio against twist angle">
{said('collapse_twist.png')}
<h2>Worst frames</h2><img src="worst_frames.png" alt="table of the worst frames">
<table><tr>{''.join(f'<th>{e(h)}</th>' for h in WORST_HEADER)}</tr>{worst_rows}</table>
{_thumbnails_html(thumbnails)}
</body></html>
"""


def write_report(metrics: Metrics, directory: str | os.PathLike, title: str = TITLE, images: dict | None = None,
                 captions: dict | None = None, note: str | None = None) -> dict:
    """Write the report files (:data:`FILES`) into ``directory`` (created if needed), replacing
    earlier ones: every file goes to a temporary first, and all are renamed once all are written,
    so a failure (or Ctrl-C) leaves no file, partial or new, behind.

    ``images``: extra PNG files ``{name: bytes}`` (the rendered worst frames) shown on the page
    with ``captions[name]``; ``note``: said in their place (why there are none).

    Returns ``{"summary": summarize(metrics), "files": {name: path}}``.
    """
    paths = report_paths(directory)
    images = images or {}
    paths.update({name: os.path.join(os.fspath(directory), name) for name in images})
    thumbnails = None if not images and note is None else {
        "images": {name: (captions or {}).get(name, name) for name in images}, "note": note}
    summary = summarize(metrics)
    notes = {f"collapse_{against[:-4]}.png": [f"{p.group}: {p.note(against)}; not plotted"
                                              for p in collapse_panels(metrics, against) if not p.varies]
             for against in ("bend_deg", "twist_deg")}
    with contextlib.ExitStack() as staged:            # renamed when the stack closes without an error

        def create(name: str, mode: str = "w"):
            return staged.enter_context(atomic_open(paths[name], mode))

        _write_rows(metrics.rows, create("metrics.csv"))
        create("summary.json").write(json.dumps(summary, indent=2) + "\n")
        create("volume.png", "wb").write(_png(volume_figure(metrics)))
        create("collapse_bend.png", "wb").write(_png(collapse_figure(metrics, "bend_deg")))
        create("collapse_twist.png", "wb").write(_png(collapse_figure(metrics, "twist_deg")))
        create("worst_frames.png", "wb").write(_png(worst_table_figure(metrics)))
        for name, data in images.items():
            create(name, "wb").write(data)
        create("index.html").write(_html(summary, _worst_rows(metrics), title, notes, thumbnails))
    _remove_stale_thumbnails(os.fspath(directory), set(images))
    return {"summary": summary, "files": paths}


def _remove_stale_thumbnails(directory: str, kept: set) -> None:
    """Remove the close-ups an earlier report left in ``directory`` (another method, or with
    ``--no-thumbnails`` now): ``worst_METHOD_CRITERION.png`` names this run did not write."""
    import re

    own = re.compile(r"worst_[A-Za-z0-9_-]+_(?:" + "|".join(CRITERIA) + r")\.png")
    for name in os.listdir(directory):
        if name not in kept and own.fullmatch(name) and not os.path.islink(os.path.join(directory, name)):
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(directory, name))


# --------------------------------------------------------------------------------- the sink


class MetricsSink(Sink):
    """``metrics DIR``: measures every chunk of the pass (:class:`skinning.metrics.Accumulator`:
    rows only, never vertices across chunks) and writes the report at ``close``.

    Parameters
    ----------
    directory : str or PathLike
        The report directory (created if needed; its report files are overwritten).
    joints : sequence of str, optional
        Child bone names or roles of the joints to measure (default: :func:`skinning.metrics.default_joints`
        the skeleton has).
    title : str
        The page's title.
    thumbnails : bool
        Render each method's worst frames (:mod:`skinning.thumbnails`) for the page; without a
        GL context the page says why there are none.
    gl : str
        The offscreen GL platform of the thumbnails (``"osmesa"`` or ``"egl"``).
    """

    needs_skin = True
    concurrent = True      # numpy on rows of the chunk: may run beside the file writers

    def __init__(self, directory: str | os.PathLike, joints=None, title: str = TITLE, thumbnails: bool = True,
                 gl: str = "osmesa"):
        super().__init__()
        self.directory = os.fspath(directory)
        self.joints = None if joints is None else tuple(joints)
        self.title = title
        self.thumbnails, self.gl = bool(thumbnails), gl
        self.label = f"metrics {self.directory}"
        self._accumulator = None
        self._worst = None
        self._context = None

    def check(self) -> None:
        if not self.directory:
            raise MocapskinError("metrics needs a directory for its report, got an empty path")
        if os.path.exists(self.directory) and not os.path.isdir(self.directory):
            raise MocapskinError(f"{self.label}: {self.directory} exists and is not a directory")

    def plan(self, job) -> list:
        extra = thumbnail_names(job.methods) if self.thumbnails else []
        return list(report_paths(self.directory).values()) + [os.path.join(self.directory, n) for n in extra]

    def open(self, context) -> None:
        measurement = prepare(context.skeleton, context.binding, context.methods, self.joints)
        self._accumulator = Accumulator(measurement)
        self._context = context
        self._worst = WorstFrames(measurement.methods, {r.name: r.child for r in measurement.regions}) \
            if self.thumbnails else None
        sweep_stale(self.plan(context.job))         # an interrupted report's temporaries (dead writers only)

    def write(self, chunk) -> None:
        rows = self._accumulator.add(chunk)
        if self._worst is not None:
            self._worst.update(rows, chunk)

    def close(self) -> Summary:
        if self._accumulator is None:
            raise MocapskinError(f"'{self.label}' was closed without being opened")
        accumulator, self._accumulator = self._accumulator, None
        worst, self._worst = self._worst, None
        images, captions, note = {}, {}, None
        if worst is not None:
            m = accumulator.measurement
            images, note = render_thumbnails(worst, m.reference.triangles, self._context.binding, m.reference,
                                             self._context.job.fps, self.gl)
            captions = {thumbnail_name(method, c): worst.caption(method, c) for method in worst.methods
                        for c in CRITERIA}
        written = write_report(accumulator.metrics(), self.directory, self.title, images, captions, note)
        files = list(written["files"].values())
        return Summary(label=self.label, frames=accumulator.frames, files=len(files),
                       bytes=sum(os.path.getsize(p) for p in files), report=summary_table(written["summary"]))

    def abort(self) -> None:
        # Nothing is on disk before close, and close writes through temporaries it removes itself.
        self._accumulator = self._worst = None
