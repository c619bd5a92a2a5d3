"""CLI tests of render, metrics and compare (exit codes, one-line errors, files)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli

from conftest import ROOT, SAMPLES, needs_gl

STRESS = ["parse", str(SAMPLES / "sample.asf"), str(SAMPLES / "stress.amc")]
BIND = ["bind", str(SAMPLES / "body.obj"), "skin"]
GOLDEN = ROOT / "tests" / "golden"


def run(*args):
    return CliRunner().invoke(cli, ["-q", *[str(a) for a in args]])


def one_line_error(result, code=1):
    assert result.exit_code == code, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:"), result.output


@needs_gl()
def test_render_png_frames_are_deterministic(tmp_path):
    for out in ("a", "b"):
        result = run(*STRESS, "--frames", "361", *BIND, "render", tmp_path / out, "--size", "96x72", "--diff")
        assert result.exit_code == 0, result.output
    a, b = (tmp_path / d / "frame_00361.png" for d in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()
    import imageio.v3 as iio

    assert iio.imread(a).shape == (72, 3 * 96, 3)        # LBS | DQBS | difference


@needs_gl()
def test_render_mp4_has_every_frame(tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "clip.mp4"
    result = run(*STRESS, "--frames", "1:40:4", *BIND, "render", out, "--size", "63x47", "--every", "2")
    assert result.exit_code == 0, result.output
    frames = list(iio.imiter(out))
    assert len(frames) == 5                                # frames 1, 9, 17, 25, 33
    assert frames[0].shape[0] % 2 == 0 and frames[0].shape[1] % 2 == 0
    again = run(*STRESS, "--frames", "1:40:4", *BIND, "render", out)
    one_line_error(again)                                  # exists: needs --force


@needs_gl()
def test_a_gif_faster_than_gif_allows_warns_and_plays_at_50_fps(tmp_path):
    """GIF delays are whole centiseconds and players show < 2 cs as 10 cs: a 120 fps clip
    becomes 20 ms frames (2.4x slow), with a warning naming --every 3; --every 3 (40 fps, 25 ms
    a frame) alternates 30 and 20 ms so that the clip keeps its length, and does not warn."""
    from PIL import Image, ImageSequence

    for every, frames, total, warned in ((1, 12, 240, True), (3, 4, 100, False)):
        out = tmp_path / f"e{every}.gif"
        result = run(*STRESS, "--frames", "1:13", *BIND, "render", out, "--size", "48x36", "--every", every)
        assert result.exit_code == 0, result.output
        assert ("warning:" in result.output and "--every 3" in result.output) == warned, result.output
        with Image.open(out) as gif:
            delays = [frame.info["duration"] for frame in ImageSequence.Iterator(gif)]
        assert len(delays) == frames and sum(delays) == total and min(delays) >= 20, delays


@pytest.mark.parametrize("size", ["8x8", "99999x99999", "640", "axb"])
def test_render_size_out_of_range_is_a_usage_error(tmp_path, size):
    result = run(*STRESS, "--frames", "1", *BIND, "render", tmp_path / "x", "--size", size)
    assert result.exit_code == 2 and "--size" in result.output, result.output
    assert not (tmp_path / "x").exists()


def test_render_needs_skinned_frames(tmp_path):
    one_line_error(run(*STRESS, "render", tmp_path / "x.mp4"), code=2)       # a usage error: the stage order
    one_line_error(run(*STRESS, "bind", SAMPLES / "body.obj", "render", tmp_path / "x.mp4"), code=2)
    one_line_error(run(*STRESS, *BIND, "render", tmp_path / "x.mp4", "--focus", "nosuchjoint"))


def test_metrics_writes_the_report(tmp_path):
    result = CliRunner().invoke(cli, [*STRESS, "--frames", "1:481:60", *BIND, "metrics", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert "worst collapse ratio" in result.output and "lbs" in result.output
    for name in ("metrics.csv", "summary.json", "volume.png", "collapse_bend.png", "collapse_twist.png",
                 "worst_frames.png", "index.html"):
        assert (tmp_path / "r" / name).stat().st_size > 0, name
    header = (tmp_path / "r" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["frame", "method", "joint"]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["closed"] is True
    assert summary["methods"]["lbs"]["collapse"]["ratio"] < summary["methods"]["dqbs"]["collapse"]["ratio"]


def test_metrics_needs_a_binding(tmp_path):
    one_line_error(run(*STRESS, "metrics", tmp_path / "r"), code=2)


def test_compare_exit_codes_and_reports(tmp_path):
    import imageio.v3 as iio

    from skinning.exchange.video import write_png

    same = CliRunner().invoke(cli, ["compare", str(GOLDEN), str(GOLDEN)])
    assert same.exit_code == 0 and "PASS" in same.output
    changed = tmp_path / "changed"
    changed.mkdir()
    for path in GOLDEN.glob("*.png"):
        image = iio.imread(path)
        if path.name.startswith("twist"):
            image = np.roll(image, 6, axis=1)
        write_png(changed / path.name, image)
    (changed / "walk_00001.png").unlink()
    result = CliRunner().invoke(cli, ["compare", str(GOLDEN), str(changed), "--out", str(tmp_path / "d"),
                                      "--json", str(tmp_path / "r.json"), "--junit", str(tmp_path / "r.xml")])
    assert result.exit_code == 1 and "FAIL" in result.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["passed"] is False and report["missing_actual"] == ["walk_00001.png"]
    suite = ET.parse(tmp_path / "r.xml").getroot()
    assert len(suite.findall(".//testcase")) == 8 and len(suite.findall(".//failure")) == 3
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["twist_00301_diff.png", "twist_00361_diff.png"]
    small = tmp_path / "small"
    small.mkdir()
    write_png(small / "walk_00001.png", np.zeros((10, 10, 3), np.uint8))
    mismatch = CliRunner().invoke(cli, ["compare", str(GOLDEN / "walk_00001.png"), str(small / "walk_00001.png")])
    assert mismatch.exit_code == 2 and "10x10" in mismatch.output
    # A report that cannot be written is not a regression (1): 2, naming what is in the way.
    (tmp_path / "plain").write_text("x")
    blocked = CliRunner().invoke(cli, ["compare", str(GOLDEN), str(GOLDEN), "--junit",
                                       str(tmp_path / "plain" / "r.xml")])
    assert blocked.exit_code == 2 and f"{tmp_path / 'plain'} is not a directory" in blocked.output, blocked.output


@pytest.mark.parametrize("stage", ["render", "metrics", "compare"])
def test_help_has_examples(stage):
    assert "Example" in CliRunner().invoke(cli, [stage, "--help"]).output


@needs_gl()
@pytest.mark.parametrize("frame,focus,view", [("361", "lwrist", "front"), ("121", "lradius", "side")])
def test_panels_differ_most_near_the_focused_joint(tmp_path, frame, focus, view):
    """Stress clip, close-up of the joint: where LBS and DQBS differ is around the joint the
    camera centres on (the twisted forearm, the bent elbow), not elsewhere in the picture."""
    import imageio.v3 as iio

    result = run(*STRESS, "--frames", frame, *BIND, "render", tmp_path, "--size", "160x120", "--focus", focus,
                 "--view", view)
    assert result.exit_code == 0, result.output
    image = iio.imread(tmp_path / f"frame_{int(frame):05d}.png").astype(int)
    lbs, dqbs = image[:, :160], image[:, 160:]
    differs = np.abs(lbs - dqbs).max(axis=2) > 24
    differs[:20, :] = False                        # the method labels differ by design
    ys, xs = np.nonzero(differs)
    assert len(ys) > 30, "the methods should differ visibly at this pose"
    centre = np.array([60.0, 80.0])
    distance = np.hypot(ys - centre[0], xs - centre[1])
    print(f"{focus} frame {frame}: {len(ys)} differing pixels, median distance from the focus "
          f"{np.median(distance):.1f} px")
    assert np.median(distance) < 35                 # within a third of the panel around the joint


def test_review_findings_are_one_line_errors(tmp_path):
    walk = ["parse", str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"), "--frames", "1:5"]
    # One clip per command line: a second parse is a usage error.
    one_line_error(run(*walk, *BIND, *walk, "export", "obj", tmp_path / "o"), code=2)
    one_line_error(run(*walk, "bind", SAMPLES / "body.obj", "skin", "--method", "dqbs", "render",
                       tmp_path / "x.mp4", "--diff"))
    (tmp_path / "file").write_text("x")
    one_line_error(run(*walk, *BIND, "export", "npz", tmp_path / "file" / "x.npz"))
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    one_line_error(run(*walk, "bind", SAMPLES / "body.obj", "--weights", tmp_path / "bad.npz"))
    one_line_error(run(*walk, *BIND, "metrics", ""))            # (it wrote the report into the working folder)
    for option in (["--fps", "inf"], ["--fps", "nan"], ["--fps", "1e-50"], ["--fps", "1e308"]):
        assert run(*walk, *option).exit_code == 2      # (1e-50: glTF times overflowed JSON; 1e308: all 0)
    assert run(*walk, "--fps", "0.001", "export", "npz", tmp_path / "slow.npz").exit_code == 0
    for option in (["--scale", "nan"], ["--offset", "inf,0,0"], ["--arm-angle", "nan"]):
        assert run(*walk, "bind", SAMPLES / "body.obj", *option).exit_code == 2


def test_pc2_into_a_directory_and_units_in_metres(tmp_path):
    from skinning.asfamc import load_asf

    walk = ["parse", str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"), "--frames", "1:5"]
    result = run(*walk, *BIND, "export", "pc2", f"{tmp_path}/caches/")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "caches").iterdir()) == ["walk_dqbs.pc2", "walk_lbs.pc2"]
    assert load_asf(SAMPLES / "sample.asf", length_unit="asf").metres_per_unit == pytest.approx(0.0254 / 0.45)
    assert load_asf(SAMPLES / "sample.asf").metres_per_unit == 1.0
