"""Projection against heat weights on the shared meshes and clips: the tear measure, the largest
edge stretch, volumes and collapse, per skinning method (``make paper`` runs it when
../shared/data is there; also on its own).

    python docs/measure_weights.py [--out docs/paper/weights.json] [--frames START:STOP:STEP]

Every figure comes from :func:`skinning.metrics.measure` (the ``metrics`` stage's table) of
:func:`skinning.bind.bind` with default options but ``weights``; the clips are the longest
shared one (09_12), the shared clip with the largest angles (131_04: elbow 139 deg, knee 136
deg) and the bundled stress clip (elbows bent to 150 deg, forearms twisted to 170 deg).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
SHARED = os.environ.get("MOCAPSKIN_SHARED", os.path.join(os.path.dirname(ROOT), "shared"))
DATA = os.path.join(SHARED, "data")
MESHES = ("makehuman_body.obj", "quaternius_superhero_male_body.obj")
#: (label, asf, amc): paths relative to the data folder, or to the repository for samples.
CLIPS = (("09_12", "cmu/09.asf", "cmu/09_12.amc"), ("131_04", "cmu/131.asf", "cmu/131_04.amc"),
         ("stress", "samples/sample.asf", "samples/stress.amc"))
WEIGHTS = ("projection", "heat")


def _path(relative: str) -> str:
    return os.path.join(ROOT, relative) if relative.startswith("samples/") else os.path.join(DATA, relative)


def available() -> bool:
    """The shared meshes and clips are there."""
    return all(os.path.exists(os.path.join(DATA, "meshes", m)) for m in MESHES) and all(
        os.path.exists(_path(a)) and os.path.exists(_path(b)) for _, a, b in CLIPS)


def figures(metrics) -> dict:
    """Per method: the tear measure (largest fraction of torn edges and where, frames with a torn
    edge), the largest stretch and where, the summary's volumes and collapse."""
    from skinning.metrics import ALL
    from skinning.report import summarize

    summary = summarize(metrics)
    out = {}
    for method in metrics.methods:
        rows = metrics.select(method, ALL)
        tear, stretch = rows["tear_fraction"], rows["max_stretch"]
        k, s = int(np.nanargmax(tear)), int(np.nanargmax(stretch))
        entry = summary["methods"][method]
        out[method] = {
            "tear_max": float(tear[k]), "tear_frame": int(rows["frame"][k]),
            "tear_mean": float(np.nanmean(tear)), "torn_frames": int((tear > 0).sum()),
            "stretch_max": float(stretch[s]), "stretch_frame": int(rows["frame"][s]),
            "local_volume_lowest": entry["local_volume"]["lowest"],
            "local_volume_highest": entry["local_volume"]["highest"],
            "collapse": entry["collapse"],
            "fold": entry["fold"],
        }
    return out


def measure_all(frames=None, log=print) -> dict:
    """``{mesh: {clip: {weights: {"bind_s", "frames", "methods": figures}}}}``."""
    from skinning import asfamc
    from skinning.bind import bind
    from skinning.deform import METHODS
    from skinning.exchange.meshes import load_mesh
    from skinning.metrics import measure

    results: dict = {}
    for mesh_name in MESHES:
        mesh = load_mesh(os.path.join(DATA, "meshes", mesh_name))
        for clip, asf, amc in CLIPS:
            skeleton = asfamc.load_asf(_path(asf))
            motion = asfamc.load_amc(_path(amc), skeleton)
            if frames is not None:
                motion = motion.frames_between(*frames)
            for weights in WEIGHTS:
                started = time.perf_counter()
                binding = bind(skeleton, mesh, weights=weights)
                bind_s = time.perf_counter() - started
                metrics = measure(skeleton, motion, binding, METHODS)
                entry = {"bind_s": bind_s, "frames": motion.n_frames, "methods": figures(metrics)}
                results.setdefault(mesh_name, {}).setdefault(clip, {})[weights] = entry
                log(f"{mesh_name} {clip} {weights}: bind {bind_s:.2f} s; " + "; ".join(
                    f"{m} tear {100 * f['tear_max']:.3f}% @{f['tear_frame']} stretch x{f['stretch_max']:.2f}"
                    for m, f in entry["methods"].items()))
    return results


def table(results: dict) -> str:
    """A markdown table: per mesh, clip and method, projection against heat."""
    lines = ["| mesh | clip | method | most torn edges in a frame (projection → heat) | mean torn edges per frame | "
             "largest edge stretch | local volume at a joint, largest loss / gain | most folded triangles at a joint |",
             "|---|---|---|---|---|---|---|---|"]

    def fold(f):
        entry = f.get("fold")
        return "-" if not entry or entry["fraction"] is None else f"{100 * entry['fraction']:.1f} % {entry['joint']}"


    def volume(f):
        low, high = f["local_volume_lowest"], f["local_volume_highest"]
        return f"{100 * low['change']:+.0f} / {100 * high['change']:+.0f} %"

    for mesh, clips in results.items():
        for clip, by_weights in clips.items():
            proj, heat = by_weights["projection"], by_weights["heat"]
            for method in proj["methods"]:
                a, b = proj["methods"][method], heat["methods"][method]
                lines.append(f"| {mesh.split('_')[0]} | {clip} ({proj['frames']} frames) | {method} | "
                             f"{100 * a['tear_max']:.2f} % → {100 * b['tear_max']:.2f} % | "
                             f"{100 * a['tear_mean']:.3f} % → {100 * b['tear_mean']:.3f} % | "
                             f"×{a['stretch_max']:.1f} → ×{b['stretch_max']:.1f} | {volume(a)} → {volume(b)} | "
                             f"{fold(a)} → {fold(b)} |")
    return "\n".join(lines)


def bind_seconds(results: dict) -> str:
    """``"makehuman_body.obj: projection 0.36 s, heat 0.78 s; ..."`` (the first clip's binds)."""
    parts = []
    for mesh, clips in results.items():
        first = next(iter(clips.values()))
        parts.append(f"{mesh}: " + ", ".join(f"{w} {e['bind_s']:.2f} s" for w, e in first.items()))
    return "; ".join(parts)


def update_readme(results: dict, readme: str = os.path.join(ROOT, "README.md")) -> None:
    """Replace the README's block between ``<!-- weights:start -->`` and ``<!-- weights:end -->``
    with :func:`table` (the block must exist)."""
    start, end = "<!-- weights:start -->", "<!-- weights:end -->"
    with open(readme) as handle:
        text = handle.read()
    if start not in text or end not in text:
        raise SystemExit(f"{readme} has no {start} ... {end} block")
    block = f"{start}\n{table(results)}\n{end}"
    text = text[:text.index(start)] + block + text[text.index(end) + len(end):]
    with open(readme + ".part", "w") as handle:
        handle.write(text)
    os.replace(readme + ".part", readme)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "docs", "paper", "weights.json"))
    parser.add_argument("--frames", default=None, help="START:STOP:STEP of every clip (default: all)")
    parser.add_argument("--from-json", action="store_true", help="measure nothing: print the table of --out")
    parser.add_argument("--readme", action="store_true", help="also write the table into README.md")
    args = parser.parse_args(argv)
    if args.from_json:
        with open(args.out) as handle:
            results = json.load(handle)
    else:
        if not available():
            print(f"the shared data is not in {DATA}: nothing measured", file=sys.stderr)
            return 1
        frames = None
        if args.frames:
            parts = [int(p) if p else None for p in args.frames.split(":")] + [None, None]
            frames = (parts[0], parts[1], parts[2] or 1)
        results = measure_all(frames, log=lambda line: print(line, file=sys.stderr, flush=True))
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out + ".part", "w") as handle:
            json.dump(results, handle, indent=1)
        os.replace(args.out + ".part", args.out)
    if args.readme:
        update_readme(results)
    print(table(results))
    print(f"bind times: {bind_seconds(results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
