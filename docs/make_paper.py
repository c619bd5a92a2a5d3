"""Reproduce the paper's comparison with this tool on the bundled samples (`make paper`).

    python docs/make_paper.py [--methods-from docs/paper/skin_methods.json]

* ``docs/paper/fig5_walk.png``: four walking key frames, LBS | DQBS (the paper's Fig. 5);
* ``docs/paper/fig6_rotations.png``: large joint rotations, the elbow bent to 150 deg and the
  forearm twisted to 170 deg, LBS | DQBS | difference (its Fig. 6);
* ``docs/paper/fig7_cor.png``: the same two poses, LBS | DQBS | CoR with the distances of LBS
  and DQBS from CoR;
* ``docs/paper/report/``: the metrics report of the stress clip, all three methods
  (``mocapskin ... metrics``);
* ``docs/paper/skin_methods.json`` and ``.md``: LBS, DQBS with either sign rule and CoR on the
  stress clip and the shared CMU clips, on the bundled and the shared meshes
  (:mod:`docs.skin_methods`);
* the README's blocks between ``<!-- paper:start -->`` and ``<!-- paper:end -->`` (the figures
  and the measured table, generated from ``report/summary.json``) and between
  ``<!-- skin:start -->`` and ``<!-- skin:end -->`` (the methods' table), not typed.
* with ../shared/data: ``docs/paper/weights.json`` and the README's ``<!-- weights:start -->``
  block, projection against heat weights on the shared meshes and clips
  (:mod:`docs.measure_weights`, several minutes).
Everything is made by the ``mocapskin`` command itself (the methods' table by the library).
``--methods-from JSON`` takes the methods' figures from an earlier run's ``skin_methods.json``
instead of measuring them again (about half an hour on 2 cores with the shared data).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "docs"))
OUT = os.path.join(ROOT, "docs", "paper")
EXE = os.path.join(os.path.dirname(sys.executable), "mocapskin")
SAMPLE = ["parse", "samples/sample.asf"]
THREE = ["--method", "lbs", "--method", "dqbs", "--method", "cor"]
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def mocapskin(*args):
    subprocess.run([EXE, "-q", *args], check=True, cwd=ROOT)


def frames_of(directory):
    import imageio.v3 as iio

    return [iio.imread(os.path.join(directory, n)) for n in sorted(os.listdir(directory)) if n.endswith(".png")]


def main(argv=None):
    import argparse

    from skinning.exchange.video import write_png

    parser = argparse.ArgumentParser(description="make paper")
    parser.add_argument("--methods-from", default=None, help="skin_methods.json of an earlier run")
    args = parser.parse_args(argv)
    os.makedirs(OUT, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        walk = os.path.join(tmp, "walk")
        mocapskin(*SAMPLE, "samples/walk.amc", "--frames", "1:92:30", "bind", "samples/body.obj", "skin",
                  "render", walk, "--size", "320x400", "--camera", "fixed")
        write_png(os.path.join(OUT, "fig5_walk.png"), np.concatenate(frames_of(walk), axis=0))
        rows = []
        for frame, focus, view in (("121", "lradius", "side"), ("361", "lwrist", "front")):
            target = os.path.join(tmp, focus)
            mocapskin(*SAMPLE, "samples/stress.amc", "--frames", frame, "bind", "samples/body.obj", "skin",
                      "render", target, "--size", "320x240", "--focus", focus, "--view", view, "--diff")
            rows += frames_of(target)
        write_png(os.path.join(OUT, "fig6_rotations.png"), np.concatenate(rows, axis=0))
        rows = []
        for frame, focus, view in (("121", "lradius", "side"), ("361", "lwrist", "front")):
            target = os.path.join(tmp, f"cor_{focus}")
            mocapskin(*SAMPLE, "samples/stress.amc", "--frames", frame, "bind", "samples/body.obj", "skin",
                      *THREE, "render", target, "--size", "240x200", "--focus", focus, "--view", view, "--diff",
                      "--diff-ref", "cor")
            rows += frames_of(target)
        write_png(os.path.join(OUT, "fig7_cor.png"), np.concatenate(rows, axis=0))
    report = os.path.join(OUT, "report")
    mocapskin(*SAMPLE, "samples/stress.amc", "bind", "samples/body.obj", "skin", *THREE, "metrics", report)
    with open(os.path.join(report, "summary.json")) as handle:
        summary = json.load(handle)
    update_readme(table(summary))
    update_methods(args.methods_from)
    print(f"wrote {OUT}/fig5_walk.png, fig6_rotations.png, fig7_cor.png, report/, skin_methods.*; README tables "
          "updated")

    import measure_weights  # projection against heat weights on the shared data (minutes)

    if measure_weights.available():
        measure_weights.main(["--readme"])
    else:
        print(f"no {measure_weights.DATA}: the weights table (docs/paper/weights.json) is left as it was")


def update_methods(methods_from=None) -> None:
    """Measure the methods (docs/skin_methods.py), or read an earlier run's figures, and write
    its tables."""
    import skin_methods

    target = os.path.join(OUT, "skin_methods.json")
    if methods_from is None:
        summaries = skin_methods.main(["--json", target])
    else:
        with open(methods_from) as handle:
            summaries = json.load(handle)
        if os.path.abspath(methods_from) != os.path.abspath(target):
            with open(target + ".part", "w") as handle:
                json.dump(summaries, handle, indent=1)
            os.replace(target + ".part", target)
    with open(os.path.join(OUT, "skin_methods.md.part"), "w") as handle:
        handle.write(skin_methods.overview(summaries) + "\n\n" + skin_methods.markdown(summaries) + "\n")
    os.replace(os.path.join(OUT, "skin_methods.md.part"), os.path.join(OUT, "skin_methods.md"))
    replace_block("<!-- skin:start -->", "<!-- skin:end -->", methods_block(summaries))


def methods_block(summaries) -> str:
    import skin_methods

    return ("![LBS | DQBS | CoR | distances from CoR: the elbow at 150 deg, the forearm twisted 170 deg]"
            "(docs/paper/fig7_cor.png)\n\n"
            f"Measured by `make paper` ({len(summaries)} mesh x weights x clip cases; every frame; "
            "`dqbs` with the per-bone signs, `dqbs-blender` with the running sum; volumes are the local "
            "volume of the joint's region over its rest value, torn edges those stretched beyond 2x their rest "
            "length; per case in `docs/paper/skin_methods.md`):\n\n" + skin_methods.overview(summaries))


def replace_block(start: str, end: str, block: str) -> None:
    """Replace the README's text between the markers ``start`` and ``end`` with ``block``."""
    path = os.path.join(ROOT, "README.md")
    with open(path) as handle:
        text = handle.read()
    if start not in text or end not in text:
        raise SystemExit(f"README.md has no {start} ... {end} block")
    text = text[:text.index(start) + len(start)] + "\n" + block + "\n" + text[text.index(end):]
    with open(path + ".part", "w") as handle:
        handle.write(text)
    os.replace(path + ".part", path)


def _cell(entry):
    if entry and "lowest" in entry:        # volumes: the lowest and the highest ratio; the worst of them
        entry = max((e for e in (entry.get("lowest"), entry.get("highest")) if e), default=None,
                    key=lambda e: abs(e["ratio"] - 1))
    if not entry:
        return "-"
    where = f"{entry['joint']}, frame {entry['frame']}" if entry.get("joint") else f"frame {entry['frame']}"
    return f"{entry['ratio']:.3f} ({where})"


def table(summary) -> str:
    lines = ["| method | whole-mesh volume, worst frame | local volume at a joint, worst | collapse ratio, worst |",
             "|---|---|---|---|"]
    for method, entry in summary["methods"].items():
        lines.append(f"| {method.upper()} | {_cell(entry.get('volume'))} | "
                     f"{_cell(entry.get('local_volume'))} | {_cell(entry.get('collapse'))} |")
    return "\n".join(lines)


def update_readme(table_text: str) -> None:
    path = os.path.join(ROOT, "README.md")
    with open(path) as handle:
        text = handle.read()
    start, end = "<!-- paper:start -->", "<!-- paper:end -->"
    block = (f"{start}\n![Fig. 5: walking key frames, LBS | DQBS](docs/paper/fig5_walk.png)\n\n"
             f"![Fig. 6: elbow at 150 deg and forearm twisted 170 deg, LBS | DQBS | difference]"
             f"(docs/paper/fig6_rotations.png)\n\n"
             f"Measured on the stress clip by `make paper` (ratios to the rest pose; 1 is perfect):\n\n"
             f"{table_text}\n{end}")
    if start in text and end in text:
        text = text[:text.index(start)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip("\n") + "\n\n## The paper's comparison\n\n" + block + "\n"
    with open(path + ".part", "w") as handle:
        handle.write(text)
    os.replace(path + ".part", path)


if __name__ == "__main__":
    main()
