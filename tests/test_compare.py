"""Golden-image comparison: the default tolerance absorbs rasterisation noise and moved edges, but
catches a moved body or a changed elbow; directories, missing frames, unusable inputs, JSON, JUnit, diffs.

The renders are synthetic: a shaded, anti-aliased stick figure of capsules at 320 x 240, about
200 px tall (a 1.8 m body). The module docstring of skinning/compare.py tabulates these cases.
"""

from __future__ import annotations

import functools
import json
import xml.etree.ElementTree as ET

import imageio.v3 as iio
import numpy as np
import pytest

from skinning import compare
from skinning.compare import (
    DEFAULT_TOLERANCE,
    THRESHOLD,
    Tolerance,
    UnusableInput,
    compare_dirs,
    compare_images,
    diff_image,
    write_diffs,
    write_junit,
)
from skinning.errors import MocapskinError

H, W = 240, 320
SS = 4  # supersamples per pixel side: anti-aliased edges, as a multisampled render has
LIGHT = np.array([-0.4, -0.5, 0.77]) / np.linalg.norm([-0.4, -0.5, 0.77])
SKIN = np.array([220.0, 180.0, 150.0])
#: Grey of a dark backdrop, and the renderer's light one (skinning/render/camera.py) (0.94, 0.95, 0.97).
BACKGROUNDS = {"dark": (40, 40, 40), "light": (240, 242, 247)}
#: name: ((x, y) start, (x, y) end, radius) in pixels; the left elbow is bent.
BONES = {
    "torso": ((160, 70), (160, 125), 22), "pelvis": ((160, 125), (160, 140), 18), "neck": ((160, 55), (160, 70), 7),
    "l_upper_arm": ((140, 65), (118, 100), 7), "l_forearm": ((118, 100), (140, 120), 6),
    "r_upper_arm": ((180, 65), (200, 100), 7), "r_forearm": ((200, 100), (206, 135), 6),
    "l_thigh": ((150, 140), (146, 180), 10), "l_shin": ((146, 180), (144, 218), 8),
    "r_thigh": ((170, 140), (176, 180), 10), "r_shin": ((176, 180), (180, 218), 8),
    "head": ((160, 38), (160, 38), 14),
}


@functools.cache
def figure(dx: float = 0.0, dy: float = 0.0, grow: float = 0.0, elbow: float = 0.0, ss: int = SS,
           background: str = "dark") -> np.ndarray:
    """(H, W, 3) uint8: the figure moved by (dx, dy) px, its silhouette grown by ``grow`` px, and the
    left arm's radius changed by up to ``elbow`` px towards the elbow (an LBS collapse or bulge), in front
    of ``BACKGROUNDS[background]``."""
    sub = (np.arange(ss) + 0.5) / ss
    ys = (np.arange(H)[:, None] + sub).ravel() - dy  # sample positions, H*ss
    xs = (np.arange(W)[:, None] + sub).ravel() - dx
    depth = np.full((H * ss, W * ss), -np.inf)
    shade = np.zeros_like(depth)
    for name, (a, b, radius) in BONES.items():
        a, b = np.asarray(a, float), np.asarray(b, float)
        reach = radius + abs(elbow) + grow + 2
        rows = np.flatnonzero((ys > min(a[1], b[1]) - reach) & (ys < max(a[1], b[1]) + reach))
        cols = np.flatnonzero((xs > min(a[0], b[0]) - reach) & (xs < max(a[0], b[0]) + reach))
        y, x = np.meshgrid(ys[rows], xs[cols], indexing="ij")
        ab = b - a
        t = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / max(ab @ ab, 1e-9), 0, 1)
        px, py = x - (a[0] + t * ab[0]), y - (a[1] + t * ab[1])
        dist = np.hypot(px, py)
        r = np.full_like(dist, radius + grow)
        if name in ("l_upper_arm", "l_forearm"):
            towards_elbow = t if name == "l_upper_arm" else 1 - t
            r += elbow * np.clip((towards_elbow - 0.6) / 0.4, 0, 1)
        nz = np.sqrt(np.clip(1 - (dist / r) ** 2, 0, 1))
        normal = np.stack([px / (dist + 1e-9) * np.sqrt(1 - nz**2), py / (dist + 1e-9) * np.sqrt(1 - nz**2), nz], -1)
        z = nz * r + (5.0 if "arm" in name else 0.0)
        block = np.ix_(rows, cols)
        take = (dist < r) & (z > depth[block])
        depth[block] = np.where(take, z, depth[block])
        shade[block] = np.where(take, 0.15 + 0.85 * np.clip(normal @ LIGHT, 0, 1), shade[block])
    image = np.where(np.isfinite(depth)[..., None], shade[..., None] * SKIN, np.asarray(BACKGROUNDS[background], float))
    image = image.reshape(H, ss, W, ss, 3).mean(axis=(1, 3))
    image = np.rint(image).astype(np.uint8)
    image.setflags(write=False)  # cached: shared between tests
    return image


def noisy(image: np.ndarray, seed: int = 7, amplitude: int = 2) -> np.ndarray:
    """``image`` plus seeded uniform integer noise in [-amplitude, amplitude] on every channel."""
    noise = np.random.default_rng(seed).integers(-amplitude, amplitude + 1, image.shape)
    return np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)


#: Differences between Mesa versions: these must pass. Each makes an image from a background name.
ABSORBED = {
    "identical": lambda bg: figure(background=bg),
    "noise": lambda bg: noisy(figure(background=bg)),
    "aa_pattern": lambda bg: noisy(figure(ss=3, background=bg)),        # another multisample pattern
    "subpixel_shift": lambda bg: noisy(figure(dx=0.5, background=bg)),  # edge coverage changes everywhere
    "shift_1px": lambda bg: noisy(figure(dx=1, dy=1, background=bg)),   # every silhouette edge 1 px away
    "grown_1px": lambda bg: noisy(figure(grow=1, background=bg)),       # silhouette 1 px fatter all round
}
#: Real changes of the mesh: these must fail.
CAUGHT = {
    "moved_2px": lambda bg: noisy(figure(dx=2, background=bg)),         # ~2 cm at 9 mm per pixel
    "moved_3px_x": lambda bg: noisy(figure(dx=3, background=bg)),
    "moved_3px_y": lambda bg: noisy(figure(dy=3, background=bg)),
    "elbow_collapse": lambda bg: noisy(figure(elbow=-2, background=bg)),  # LBS instead of DQBS at the bent elbow
    "elbow_bulge": lambda bg: noisy(figure(elbow=3, background=bg)),
}
#: Growing every limb by 1 px also closes the 1-2 px gaps between arm and torso; against the light
#: background those pixels count (fraction 0.00033): not a shift of edges any more.
TOO_MUCH_ON_LIGHT = {"grown_1px"}


@pytest.mark.parametrize("background", BACKGROUNDS)
@pytest.mark.parametrize("case", ABSORBED)
def test_default_tolerance_absorbs_rasterisation_differences(case, background):
    result = compare_images(figure(background=background), ABSORBED[case](background))
    if background == "light" and case in TOO_MUCH_ON_LIGHT:
        assert not result.passed
        return
    assert result.passed, result
    assert result.reasons == ()
    # with room to spare, so that the defaults are not tuned to the last decimal
    assert result.fraction <= DEFAULT_TOLERANCE.max_fraction / 1.5
    assert result.rms <= DEFAULT_TOLERANCE.max_rms / 1.3


@pytest.mark.parametrize("background", BACKGROUNDS)
@pytest.mark.parametrize("case", CAUGHT)
def test_default_tolerance_catches_mesh_changes(case, background):
    result = compare_images(figure(background=background), CAUGHT[case](background))
    assert not result.passed
    assert any(r.startswith("fraction") for r in result.reasons), result.reasons
    assert result.fraction >= 2 * DEFAULT_TOLERANCE.max_fraction


def test_identical_images_have_zero_difference():
    result = compare_images(figure(), figure().copy())
    assert (result.rms, result.max_diff, result.fraction, result.ssim, result.passed) == (0.0, 0, 0.0, 1.0, True)


def test_without_shift_allowance_the_metrics_are_plain_differences():
    expected, actual = figure(), noisy(figure(dx=1))
    d = np.abs(expected.astype(int) - actual.astype(int))
    result = compare_images(expected, actual, Tolerance(shift_px=0))
    assert result.rms == pytest.approx(np.sqrt(np.mean(d.astype(float) ** 2)))
    assert result.max_diff == d.max()
    assert result.fraction == pytest.approx(np.mean(d.max(axis=2) > THRESHOLD))
    assert not result.passed  # a 1 px shift is only forgiven by the shift allowance


def test_a_widespread_sub_threshold_change_fails_on_rms():
    brighter = np.clip(figure().astype(int) + 3, 0, 255).astype(np.uint8)
    result = compare_images(figure(), brighter)
    assert result.fraction == 0 and not result.passed
    assert [r.split()[0] for r in result.reasons] == ["rms"]


def test_alpha_is_dropped():
    alpha = np.full((H, W, 1), 7, np.uint8)
    result = compare_images(np.concatenate([figure(), alpha], 2), figure())
    assert result.rms == 0 and result.passed


def test_compare_images_with_different_sizes_raises():
    with pytest.raises(UnusableInput, match="320x240.*321x240"):
        compare_images(figure(), np.zeros((240, 321, 3), np.uint8))


def test_tolerance_rejects_nonsense():
    with pytest.raises(MocapskinError, match="max_rms"):
        Tolerance(max_rms=-1)
    with pytest.raises(MocapskinError, match="shift_px"):
        Tolerance(shift_px=0.5)


# ---------------------------------------------------------------------------------------------- directories


def write_frames(directory, frames: dict) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, image in frames.items():
        iio.imwrite(directory / name, image)


@pytest.fixture
def golden_run(tmp_path):
    """expected/ and actual/ of 5 frames: 0001 equal, 0002 noisy, 0003 elbow changed, 0004 only in
    expected, 0005 only in actual."""
    write_frames(tmp_path / "expected", {"f_0001.png": figure(), "f_0002.png": figure(), "f_0003.png": figure(),
                                         "f_0004.png": figure()})
    write_frames(tmp_path / "actual", {"f_0001.png": figure(), "f_0002.png": noisy(figure()),
                                       "f_0003.png": CAUGHT["elbow_collapse"]("dark"), "f_0005.png": figure()})
    (tmp_path / "actual" / "notes.txt").write_text("not a frame")
    return tmp_path


def test_compare_dirs_pairs_frames_and_names_the_missing(golden_run):
    seen = []
    report = compare_dirs(golden_run / "expected", golden_run / "actual", on_frame=seen.append)
    assert [f.name for f in report.frames] == ["f_0001.png", "f_0002.png", "f_0003.png"] == [f.name for f in seen]
    assert [f.passed for f in report.frames] == [True, True, False]
    assert report.missing_actual == ("f_0004.png",) and report.missing_expected == ("f_0005.png",)
    assert not report.passed and [f.name for f in report.failed] == ["f_0003.png"]
    table = report.table()
    assert len(table.splitlines()) == 1 + 5 + 1
    for name, verdict in [("f_0001.png", "PASS"), ("f_0003.png", "FAIL"), ("f_0004.png", "FAIL (no actual"),
                          ("f_0005.png", "FAIL (no expected")]:
        assert any(line.startswith(name) and verdict in line for line in table.splitlines()), table
    assert table.splitlines()[-1].startswith("3 compared, 1 failed, 2 missing: FAIL")


@pytest.mark.parametrize("side", ["expected", "actual"])
def test_a_missing_frame_alone_fails(tmp_path, side):
    write_frames(tmp_path / "expected", {"a.png": figure()})
    write_frames(tmp_path / "actual", {"a.png": figure()})
    write_frames(tmp_path / ("actual" if side == "expected" else "expected"), {"b.png": figure()})
    report = compare_dirs(tmp_path / "expected", tmp_path / "actual")
    assert [f.passed for f in report.frames] == [True]
    assert getattr(report, f"missing_{side}") == ("b.png",)
    assert not report.passed


def test_two_files(tmp_path):
    write_frames(tmp_path, {"golden.png": figure(), "out.png": noisy(figure())})
    report = compare_dirs(tmp_path / "golden.png", tmp_path / "out.png")
    assert [f.name for f in report.frames] == ["golden.png"] and report.passed
    assert report.paths("golden.png") == (str(tmp_path / "golden.png"), str(tmp_path / "out.png"))


def test_differing_sizes_raise_naming_file_and_sizes(tmp_path):
    write_frames(tmp_path / "expected", {"a.png": figure()})
    write_frames(tmp_path / "actual", {"a.png": figure()[:200, :300]})
    with pytest.raises(UnusableInput) as caught:
        compare_dirs(tmp_path / "expected", tmp_path / "actual")
    message = str(caught.value)
    assert "320x240" in message and "300x200" in message and str(tmp_path / "actual" / "a.png") in message


def test_unreadable_file_raises_naming_it(tmp_path):
    write_frames(tmp_path / "expected", {"a.png": figure()})
    (tmp_path / "actual").mkdir()
    (tmp_path / "actual" / "a.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(UnusableInput, match=r"actual/a\.png: cannot read image"):
        compare_dirs(tmp_path / "expected", tmp_path / "actual")


def _with_size(png: bytes, width: int, height: int) -> bytes:
    """The PNG with its IHDR width and height replaced (the chunk's CRC recomputed)."""
    import struct
    import zlib

    body = struct.pack(">II", width, height) + png[24:29]
    chunk = struct.pack(">I", 13) + b"IHDR" + body + struct.pack(">I", zlib.crc32(b"IHDR" + body) & 0xFFFFFFFF)
    return png[:8] + chunk + png[33:]


@pytest.mark.parametrize("width,height", [(100_000, 100_000), (2 ** 31 - 1, 2), (8193, 8192)])
def test_an_image_claiming_too_many_pixels_is_refused_before_decoding(tmp_path, recwarn, width, height):
    """A PNG header claiming 10^10 pixels is refused from its 24 first bytes, in one line (Pillow
    warned DecompressionBombWarning on stderr, or decoded gigabytes)."""
    write_frames(tmp_path / "expected", {"a.png": figure()})
    (tmp_path / "actual").mkdir()
    (tmp_path / "actual" / "a.png").write_bytes(_with_size((tmp_path / "expected" / "a.png").read_bytes(), width,
                                                           height))
    with pytest.raises(UnusableInput, match=rf"actual/a\.png: image of {width}x{height} pixels, more than") as info:
        compare_dirs(tmp_path / "expected", tmp_path / "actual")
    assert "\n" not in str(info.value)
    assert not recwarn.list


def test_a_decompression_bomb_in_another_format_is_refused(tmp_path, monkeypatch, recwarn):
    """Other formats are opened by Pillow, whose decompression-bomb warning becomes the refusal
    (here provoked by lowering Pillow's limit below a 12 x 12 BMP)."""
    from PIL import Image

    image = np.zeros((12, 12, 3), np.uint8)
    iio.imwrite(tmp_path / "a.bmp", image)
    iio.imwrite(tmp_path / "b.bmp", image)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)
    with pytest.raises(UnusableInput, match=r"a\.bmp: cannot read image: .*decompression bomb"):
        compare_dirs(tmp_path / "a.bmp", tmp_path / "b.bmp")
    assert not recwarn.list


def test_unusable_paths(tmp_path):
    write_frames(tmp_path / "frames", {"a.png": figure()})
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty2").mkdir()
    with pytest.raises(UnusableInput, match="no such file"):
        compare_dirs(tmp_path / "frames", tmp_path / "nowhere")
    with pytest.raises(UnusableInput, match="a directory .* a file"):
        compare_dirs(tmp_path / "frames", tmp_path / "frames" / "a.png")
    with pytest.raises(UnusableInput, match="no PNG frames"):
        compare_dirs(tmp_path / "empty", tmp_path / "empty2")
    assert issubclass(UnusableInput, compare.MocapskinError)


def test_grey_and_16_bit_pngs_read_as_rgb(tmp_path):
    grey = figure()[..., 1]
    iio.imwrite(tmp_path / "grey.png", grey)
    iio.imwrite(tmp_path / "grey16.png", grey.astype(np.uint16) * 257)
    for name in ("grey.png", "grey16.png"):
        image = compare.read_frame(tmp_path / name)
        assert image.shape == (H, W, 3) and image.dtype == np.uint8
        np.testing.assert_array_equal(image, np.repeat(grey[..., None], 3, 2))


# ---------------------------------------------------------------------------------------------- outputs


def test_json_round_trips(golden_run):
    report = compare_dirs(golden_run / "expected", golden_run / "actual", Tolerance(max_rms=3.0), threshold=20)
    data = report.to_json()
    assert json.loads(json.dumps(data)) == data
    assert data["passed"] is False and data["threshold"] == 20 and data["tolerance"]["max_rms"] == 3.0
    assert [f["name"] for f in data["frames"]] == ["f_0001.png", "f_0002.png", "f_0003.png"]
    assert data["frames"][2]["passed"] is False and data["frames"][2]["reasons"]
    assert data["missing_actual"] == ["f_0004.png"] and data["missing_expected"] == ["f_0005.png"]


def test_junit_xml(golden_run, tmp_path):
    report = compare_dirs(golden_run / "expected", golden_run / "actual")
    path = tmp_path / "reports" / "compare.xml"
    write_junit(report, path)
    root = ET.parse(path).getroot()
    suites = list(root.iter("testsuite"))
    assert len(suites) == 1 and suites[0].get("name") == "mocapskin.compare"
    cases = suites[0].findall("testcase")
    assert [c.get("name") for c in cases] == ["f_0001.png", "f_0002.png", "f_0003.png", "f_0004.png", "f_0005.png"]
    failed = {c.get("name"): c.find("failure") for c in cases if c.find("failure") is not None}
    assert sorted(failed) == ["f_0003.png", "f_0004.png", "f_0005.png"]
    assert suites[0].get("tests") == "5" and suites[0].get("failures") == "3"
    assert failed["f_0003.png"].get("type") == "ImageMismatch" and "fraction" in failed["f_0003.png"].get("message")
    assert "rms=" in failed["f_0003.png"].text and "ssim=" in failed["f_0003.png"].text
    assert {failed[n].get("type") for n in ("f_0004.png", "f_0005.png")} == {"MissingFrame"}
    assert [p.name for p in path.parent.iterdir()] == ["compare.xml"]  # no temporary left behind


def test_diff_image_layout_and_heat_map():
    expected, actual = figure(), CAUGHT["elbow_collapse"]("dark")
    diff = diff_image(expected, actual)
    assert diff.shape == (H, 3 * W, 3) and diff.dtype == np.uint8
    np.testing.assert_array_equal(diff[:, :W], expected)
    np.testing.assert_array_equal(diff[:, W:2 * W], actual)
    heat = diff[:, 2 * W:]
    agree = (expected == actual).all(axis=2)
    coldest = compare._heat_lut()[0]
    assert agree.any() and (~agree).any()
    assert (heat[agree] == coldest).all()
    assert not (heat[~agree] == coldest).all(axis=1).any()
    assert (diff_image(expected, expected)[:, 2 * W:] == coldest).all()
    assert tuple(coldest) == (0, 0, 4)  # inferno's minimum: black


def test_write_diffs_only_for_failing_frames(golden_run, tmp_path):
    report = compare_dirs(golden_run / "expected", golden_run / "actual")
    written = write_diffs(report, tmp_path / "diffs")
    assert written == [str(tmp_path / "diffs" / "f_0003_diff.png")]
    assert [p.name for p in (tmp_path / "diffs").iterdir()] == ["f_0003_diff.png"]
    np.testing.assert_array_equal(iio.imread(written[0]), diff_image(figure(), CAUGHT["elbow_collapse"]("dark")))
