"""Reproduce the paper's comparison with this tool on the bundled samples (`make paper`).

    python docs/make_paper.py

* ``docs/paper/fig5_walk.png``: four walking key frames, LBS | DQBS (the paper's Fig. 5);
* ``docs/paper/fig6_rotations.png``: large joint rotations, the elbow bent to 150 deg and the
  forearm twisted to 170 deg, LBS | DQBS | difference (its Fig. 6);
* ``docs/paper/report/``: the metrics report of the stress clip (``mocapskin ... metrics``);
* the README's block between ``<!-- paper:start -->`` and ``<!-- paper:end -->``: the figures
  and the measured table, generated from ``report/summary.json`` (not typed);
* with ../shared/data: ``docs/paper/weights.json`` and the README's ``<!-- weights:start -->``
  block, projection against heat weights on the shared meshes and clips
  (:mod:`docs.measure_weights`, several minutes).
Everything is made by the ``mocapskin`` command itself.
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


def mocapskin(*args):
    subprocess.run([EXE, "-q", *args], check=True, cwd=ROOT)


def frames_of(directory):
    import imageio.v3 as iio

    return [iio.imread(os.path.join(directory, n)) for n in sorted(os.listdir(directory)) if n.endswith(".png")]


def main():
    from skinning.exchange.video import write_png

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
    report = os.path.join(OUT, "report")
    mocapskin(*SAMPLE, "samples/stress.amc", "bind", "samples/body.obj", "skin", "metrics", report)
    with open(os.path.join(report, "summary.json")) as handle:
        summary = json.load(handle)
    update_readme(table(summary))
    print(f"wrote {OUT}/fig5_walk.png, fig6_rotations.png, report/; README table updated")
    import measure_weights  # projection against heat weights on the shared data (minutes)

    if measure_weights.available():
        measure_weights.main(["--readme"])
    else:
        print(f"no {measure_weights.DATA}: the weights table (docs/paper/weights.json) is left as it was")


def _cell(entry):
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
