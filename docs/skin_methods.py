"""Measure LBS, DQBS (both sign rules) and CoR on the bundled stress clip and the shared CMU clips.

    python docs/skin_methods.py [--quick] [--weights projection,heat] [--json OUT.json]

Per mesh x weights (``projection``, the paper's and the default; ``heat``) x clip x method
(``lbs``, ``dqbs`` with per-bone signs, ``dqbs-blender`` with the
per-vertex running-sum rule, ``cor``):

* volume change at bent elbows and knees (``lradius rradius ltibia rtibia``): the largest loss and
  the largest gain of the local volume ratio over the frames where the joint bends 120 degrees or
  more, and over all frames (:mod:`skinning.metrics` measures them);
* the twist collapse ratio: the lowest collapse ratio at the forearm twists (``lwrist rwrist``);
* torn edges: per frame, the edges stretched beyond 2x their rest length (:func:`torn_edges`, a
  count of its own here: the metrics module's tear measure is another issue's; the edges are
  the metrics' edge-distortion edges, none shorter than ``EDGE_SKIP`` x the median), the worst
  frame, and the frames where DQBS tears more edges than LBS in the same frame.

``make paper`` (docs/make_paper.py) runs it and writes the README's block between
``<!-- skin:start -->`` and ``<!-- skin:end -->``. The shared clips are skipped when
``../shared/data`` is absent.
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

#: Stretch beyond which an edge counts as torn.
TEAR_STRETCH = 2.0
#: The bend above which a joint counts as strongly bent (the issue's +-3 % target).
STRONG_BEND_DEG = 120.0
#: The twist above which a forearm counts as strongly twisted (the candy wrapper's range).
STRONG_TWIST_DEG = 90.0
BENDS = ("lradius", "rradius", "ltibia", "rtibia")
#: Bones of the hands: CMU captures' hand, finger and thumb channels flip by about 180 degrees
#: between frames (SOURCES.md), so torn edges are also counted without the edges they dominate.
HANDS = ("lhand", "lfingers", "lthumb", "rhand", "rfingers", "rthumb")
TWISTS = ("lwrist", "rwrist")
#: (label, skinning method, sign rule) measured.
VARIANTS = (("lbs", "lbs", "hierarchy"), ("dqbs", "dqbs", "hierarchy"), ("dqbs-blender", "dqbs", "blender"),
            ("cor", "cor", "hierarchy"))


def torn_edges(points: np.ndarray, edges: np.ndarray, rest_lengths: np.ndarray, stretch: float = TEAR_STRETCH):
    """(F,) int: per frame the edges of (F, V, 3) ``points`` longer than ``stretch`` x their
    (E,) rest length; (E, 2) ``edges``."""
    d = np.linalg.norm(points[:, edges[:, 0]] - points[:, edges[:, 1]], axis=-1)
    return (d > stretch * rest_lengths[None]).sum(axis=1)


def cases(quick: bool):
    """(mesh path, asf, amc, frame step) to measure."""
    sample = (os.path.join(ROOT, "samples", "sample.asf"), os.path.join(ROOT, "samples", "stress.amc"))
    meshes = [os.path.join(ROOT, "samples", "body.obj")]
    shared_meshes = [os.path.join(SHARED, "data", "meshes", n)
                     for n in ("makehuman_body.obj", "quaternius_superhero_male_body.obj")]
    meshes += [m for m in shared_meshes if os.path.exists(m)]
    clips = [sample]
    cmu = os.path.join(SHARED, "data", "cmu")
    names = (("09", "09_06"), ("131", "131_04")) if quick else (
        ("07", "07_01"), ("07", "07_05"), ("07", "07_11"), ("09", "09_06"), ("09", "09_12"), ("16", "16_24"),
        ("16", "16_25"), ("131", "131_04"))
    clips += [(os.path.join(cmu, f"{s}.asf"), os.path.join(cmu, f"{c}.amc")) for s, c in names
              if os.path.exists(os.path.join(cmu, f"{c}.amc"))]
    return [(mesh, asf, amc) for mesh in meshes for asf, amc in clips]


def measure_case(mesh_path: str, asf: str, amc: str, weights: str = "projection") -> dict:
    from skinning import metrics, stream
    from skinning.asfamc import load_amc, load_asf
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    skeleton = load_asf(asf)
    motion = load_amc(amc, skeleton)
    binding = bind(skeleton, load_mesh(mesh_path), weights=weights, centres=True)
    # the edges the metrics' distortion uses: welded, none shorter than EDGE_SKIP x the median
    # (a pole's sliver edge stretches tenfold in any pose)
    reference = metrics.mesh_reference(binding.mesh.vertices, metrics.welded_triangles(binding.mesh))
    edges, rest_lengths = reference.edges, reference.rest_lengths
    hand = np.isin(np.asarray(skeleton.names)[binding.weights.joints[:, 0]], HANDS)
    body = ~(hand[edges[:, 0]] | hand[edges[:, 1]])
    joints = [j for j in BENDS + TWISTS if j in skeleton.names]
    out = {}
    for label, method, signs in VARIANTS:
        measurement = metrics.prepare(skeleton, binding, (method,), joints)
        blocks, torn, torn_body = [], [], []
        for chunk in stream.frames(skeleton, motion, binding, (method,), chunk_frames=100, dq_signs=signs):
            blocks.append(metrics.rows_of_chunk(measurement, chunk))
            torn.append(torn_edges(chunk.points[method], edges, rest_lengths))
            torn_body.append(torn_edges(chunk.points[method], edges[body], rest_lengths[body]))
        out[label] = {"rows": np.concatenate(blocks), "torn": np.concatenate(torn),
                      "torn_body": np.concatenate(torn_body)}
    return {"mesh": os.path.basename(mesh_path), "clip": os.path.splitext(os.path.basename(amc))[0],
            "weights": weights, "frames": int(motion.n_frames), "frame_numbers": motion.frame_numbers,
            "edges": int(len(edges)),
            "variants": out}


def _extreme(rows, joints, column, lowest, min_bend=None, min_twist=None):
    """(value, joint, frame, bend) of the lowest (or highest) ``column`` among joint rows (with
    a bend of at least ``min_bend``, a twist of at least ``min_twist`` either way)."""
    pick = np.isin(rows["joint"], joints) & np.isfinite(rows[column])
    if min_bend is not None:
        pick &= rows["bend_deg"] >= min_bend
    if min_twist is not None:
        pick &= np.abs(rows["twist_deg"]) >= min_twist
    if not pick.any():
        return None
    chosen = rows[pick]
    k = int(np.argmin(chosen[column]) if lowest else np.argmax(chosen[column]))
    row = chosen[k]
    return {"value": float(row[column]), "joint": str(row["joint"]), "frame": int(row["frame"]),
            "bend_deg": float(row["bend_deg"]), "twist_deg": float(row["twist_deg"])}


def summarise(case: dict) -> dict:
    """The figures of one case (JSON-ready)."""
    summary = {"mesh": case["mesh"], "clip": case["clip"], "weights": case["weights"], "frames": case["frames"],
               "edges": case["edges"], "methods": {}}
    lbs_torn, lbs_body = case["variants"]["lbs"]["torn"], case["variants"]["lbs"]["torn_body"]
    for label, data in case["variants"].items():
        rows, torn, body = data["rows"], data["torn"], data["torn_body"]
        worst = int(np.argmax(torn))
        entry = {
            "bend_loss": _extreme(rows, BENDS, "local_volume_ratio", True, STRONG_BEND_DEG),
            "bend_gain": _extreme(rows, BENDS, "local_volume_ratio", False, STRONG_BEND_DEG),
            "loss_any_bend": _extreme(rows, BENDS, "local_volume_ratio", True),
            "gain_any_bend": _extreme(rows, BENDS, "local_volume_ratio", False),
            "twist_collapse": _extreme(rows, TWISTS, "collapse_ratio", True),
            "strong_twist_collapse": _extreme(rows, TWISTS, "collapse_ratio", True, min_twist=STRONG_TWIST_DEG),
            "torn_max": int(torn[worst]), "torn_max_frame": int(case["frame_numbers"][worst]),
            "torn_frames": int((torn > 0).sum()), "torn_total": int(torn.sum()),
            "torn_body_max": int(body.max(initial=0)), "torn_body_frames": int((body > 0).sum()),
        }
        if label.startswith("dqbs"):
            more = torn > lbs_torn
            entry["frames_more_torn_than_lbs"] = int(more.sum())
            entry["frames_more_torn_than_lbs_body"] = int((body > lbs_body).sum())
            entry["first_frame_more_torn_than_lbs"] = (int(case["frame_numbers"][np.argmax(more)]) if more.any()
                                                       else None)
        summary["methods"][label] = entry
    return summary


def _weights(summary) -> str:
    """The weights a summary was measured with (an earlier run's JSON has only projection)."""
    return summary.get("weights", "projection")


def _pct(entry) -> str:
    if entry is None:
        return "-"
    return f"{100 * (entry['value'] - 1):+.1f} % ({entry['joint']} {entry['bend_deg']:.0f}°, f{entry['frame']})"


def markdown(summaries) -> str:
    """The README's tables of the measurements."""
    lines = ["| mesh | weights | clip | method | elbow/knee volume at ≥ 120°: loss / gain | any bend: loss / gain | "
             "twist collapse, lowest | torn edges (> 2× rest): worst frame, frames with any | DQBS frames with more "
             "torn edges than LBS |", "|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        for label, e in s["methods"].items():
            collapse = e["twist_collapse"]
            twist = "-" if collapse is None else (f"{collapse['value']:.3f} ({collapse['joint']} "
                                                 f"{collapse['twist_deg']:.0f}°, f{collapse['frame']})")
            more = e.get("frames_more_torn_than_lbs")
            lines.append(f"| {s['mesh']} | {_weights(s)} | {s['clip']} | {label} | "
                         f"{_pct(e['bend_loss'])} / {_pct(e['bend_gain'])} | "
                         f"{_pct(e['loss_any_bend'])} / {_pct(e['gain_any_bend'])} | {twist} | "
                         f"{e['torn_max']} (f{e['torn_max_frame']}), {e['torn_frames']} | "
                         f"{'-' if more is None else more} |")
    return "\n".join(lines)


def _worst(entries, key, lowest):
    found = [(e[key], clip) for e, clip in entries if e[key] is not None]
    if not found:
        return None
    entry, clip = (min if lowest else max)(found, key=lambda pair: pair[0]["value"])
    return dict(entry, clip=clip)


def overview(summaries) -> str:
    """One row per mesh x method over every clip: the README's table."""
    lines = ["| mesh | weights | method | elbow/knee at ≥ 120°: largest loss | largest gain | "
             "forearm collapse at twists ≥ 90°, lowest | forearm collapse, any frame | "
             "torn edges, worst frame | DQBS frames with more torn edges than LBS (of all frames) | "
             "the same without the hands' edges |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    groups = list(dict.fromkeys((s["mesh"], _weights(s)) for s in summaries))

    def cell(entry, percent=True):
        if entry is None:
            return "-"
        value = f"{100 * (entry['value'] - 1):+.1f} %" if percent else f"{entry['value']:.3f}"
        angle = entry["bend_deg"] if percent else entry["twist_deg"]
        return f"{value} ({entry['clip']} f{entry['frame']}, {entry['joint']} {angle:.0f}°)"

    for mesh, weights in groups:
        cases = [s for s in summaries if s["mesh"] == mesh and _weights(s) == weights]
        frames = sum(s["frames"] for s in cases)
        for label in cases[0]["methods"]:
            entries = [(s["methods"][label], s["clip"]) for s in cases]
            torn = max(entries, key=lambda pair: pair[0]["torn_max"])
            more = sum(e.get("frames_more_torn_than_lbs", 0) for e, _ in entries)
            more = f"{more} of {frames}" if label.startswith("dqbs") else "-"
            worst_body = max(e["torn_body_max"] for e, _ in entries)
            body = sum(e.get("frames_more_torn_than_lbs_body", 0) for e, _ in entries)
            body = (f"{body} (worst frame {worst_body} edges)" if label.startswith("dqbs")
                    else f"- (worst frame {worst_body} edges)")
            lines.append(f"| {mesh} | {weights} | {label} | {cell(_worst(entries, 'bend_loss', True))} | "
                         f"{cell(_worst(entries, 'bend_gain', False))} | "
                         f"{cell(_worst(entries, 'strong_twist_collapse', True), percent=False)} | "
                         f"{cell(_worst(entries, 'twist_collapse', True), percent=False)} | "
                         f"{torn[0]['torn_max']} ({torn[1]} f{torn[0]['torn_max_frame']}) | "
                         f"{more} | {body} |")
    return "\n".join(lines)


def main(argv=None) -> list:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the stress clip, 09_06 and 131_04 only")
    parser.add_argument("--json", default=None, help="write the figures here")
    parser.add_argument("--mesh", default=None, help="only meshes whose file name contains this")
    parser.add_argument("--weights", default="projection,heat",
                        help="comma-separated weights to bind with (default: projection,heat)")
    args = parser.parse_args(argv)
    summaries = []
    for weights in args.weights.split(","):
        for mesh, asf, amc in cases(args.quick):
            if args.mesh and args.mesh not in os.path.basename(mesh):
                continue
            started = time.perf_counter()
            summaries.append(summarise(measure_case(mesh, asf, amc, weights)))
            print(f"{os.path.basename(mesh)} {weights} {os.path.basename(amc)}: "
                  f"{time.perf_counter() - started:.1f} s", file=sys.stderr)
    if args.json:
        with open(args.json + ".part", "w") as handle:
            json.dump(summaries, handle, indent=1)
        os.replace(args.json + ".part", args.json)
    print(overview(summaries))
    print()
    print(markdown(summaries))
    return summaries


if __name__ == "__main__":
    main()
