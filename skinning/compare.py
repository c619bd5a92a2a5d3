"""Rendered frames against golden images: per-frame numbers, a pass/fail verdict, diff images, JUnit XML.

Images are ``(H, W, 3) uint8`` RGB; an alpha channel is dropped on both sides (never composited),
grey PNGs are repeated into three channels and 16-bit PNGs are rounded to 8 bits.

Glossary (per frame, on the 0..255 scale):

``d``         the residual per pixel and channel: how far a value of one image lies outside the
              range of values in the ``(2 s + 1)²`` neighbourhood of the same pixel in the other image,
              taken both ways (``s = Tolerance.shift_px``). An edge that moved by up to ``s`` pixels,
              or whose anti-aliased coverage changed, leaves ``d = 0``; with ``s = 0``, ``d = |E - A|``.
``rms``       root mean square of ``d`` over all pixels and channels.
``max_diff``  the largest ``d``.
``fraction``  the fraction of pixels whose largest channel ``d`` exceeds ``threshold`` (:data:`THRESHOLD`).
``ssim``      the structural similarity of the two images' luma (Rec. 601), ``data_range=255``.

A frame passes when ``rms <= max_rms``, ``fraction <= max_fraction`` and ``ssim >= min_ssim``.

Why the defaults (measured on the synthetic 320 x 240 shaded figure of ``tests/test_compare.py``,
about 200 px tall, i.e. a 1.8 m body, on its dark background; "+ noise" is seeded uniform integer
noise of +-2 grey levels on every channel of every pixel; ``s = 1``, threshold 16)::

    case                                   rms    fraction    ssim     verdict
    +-2 noise only                         1.32   0           0.987    pass
    other anti-aliasing pattern + noise    1.32   0           0.987    pass
    0.5 px sub-pixel shift + noise         1.33   0           0.979    pass
    1 px shift in x and y + noise          1.36   0           0.957    pass
    silhouette grown by 1 px + noise       1.36   0.00007     0.965    pass
    elbow 1.5 px thinner + noise           1.37   0.00010     0.986    pass  (below the detection limit)
    elbow 2 px thinner + noise             1.65   0.00047     0.985    FAIL  (LBS collapse vs DQBS)
    elbow 3 px thicker + noise             2.73   0.00138     0.983    FAIL
    moved 1.25 px + noise                  1.82   0.0026      0.956    FAIL
    moved 2 px + noise                     6.29   0.024       0.932    FAIL
    moved 3 px in y + noise                5.94   0.017       0.946    FAIL
    all pixels 3 grey levels brighter      2.83   0           0.998    FAIL

``max_fraction`` 0.0002 (15 pixels of 320 x 240) sits 3x above the worst absorbed case and 2.3x
below the smallest caught one, and is what tells a mesh change from a rasterisation change;
``max_rms`` 2.0 is 1.5x the noise floor and catches a widespread sub-threshold change (a shading
or exposure shift) that no single pixel shows; ``min_ssim`` 0.90 is only a backstop (SSIM does not
forgive shifted edges: a 1 px shift takes it to 0.96). The same numbers without the shift
allowance (``s = 0``): a 1 px shift has fraction 0.033 and rms 7.8, more than the elbow collapse
(0.0015, 2.7), so no plain per-pixel tolerance can absorb the one and catch the other.
At this scale 1 px is about 9 mm: a rigid move of 1 px is forgiven by design, one of 1.25 px is caught.
Against the renderer's light background (skinning/render/camera.py) (0.94, 0.95, 0.97) the same cases give: sub-pixel
shift fraction 0.00012 (rms 1.43), 1 px shift 0 (ssim 0.941), elbow collapse 0.00053 (rms 2.09),
and the silhouette grown by 1 px 0.00033, which fails: growing every limb closes the 1-2 px gaps
between arm and torso, which no shift of one edge explains.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import struct
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import atomic_open

#: A pixel differs when its largest channel residual exceeds this many grey levels.
THRESHOLD = 16
#: Edges may move this many pixels (in any direction) before the move counts as a difference.
SHIFT_PX = 1
#: The heat map of :func:`diff_image` spans residuals 0..HEAT_RANGE grey levels; larger ones saturate.
HEAT_RANGE = 64
HEAT_COLORMAP = "inferno"
#: Rec. 601 luma weights, for SSIM on the greyscale.
LUMA = (0.299, 0.587, 0.114)
#: Name of the JUnit test suite and class of every test case.
JUNIT_SUITE = "mocapskin.compare"
#: Largest image read (pixels): 8192 x 8192, three panels of 4096 x 5461; below Pillow's
#: decompression-bomb warning (89.5 M). A PNG whose header claims more is refused before decoding
#: (it would take 3 bytes per pixel per image, and several times that to compare).
MAX_PIXELS = 8192 * 8192
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class UnusableInput(MocapskinError):
    """The inputs cannot be compared at all (unreadable file, sizes differ, no frames): not a regression."""


@dataclasses.dataclass(frozen=True)
class Tolerance:
    """What a frame may differ by and still pass; the defaults are justified in the module docstring."""

    max_rms: float = 2.0
    max_fraction: float = 0.0002
    min_ssim: float = 0.90
    shift_px: int = SHIFT_PX

    def __post_init__(self):
        for name in ("max_rms", "max_fraction", "min_ssim"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise UnusableInput(f"Tolerance.{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(self.shift_px, int) or not 0 <= self.shift_px <= 64:
            raise UnusableInput(f"Tolerance.shift_px must be an int in 0..64, got {self.shift_px!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_TOLERANCE = Tolerance()


@dataclasses.dataclass(frozen=True)
class FrameResult:
    """The numbers of one frame (see the module glossary) and the verdict under a tolerance.

    ``reasons`` says which limits were broken, e.g. ``("fraction 0.00074 > 0.0002",)``; empty when it passed.
    """

    name: str
    rms: float
    max_diff: int
    fraction: float
    ssim: float
    passed: bool
    reasons: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {"name": self.name, "rms": self.rms, "max_diff": self.max_diff, "fraction": self.fraction,
                "ssim": self.ssim, "passed": self.passed, "reasons": list(self.reasons)}


@dataclasses.dataclass(frozen=True)
class Report:
    """Every frame of a comparison, in name order, and the names found on one side only.

    ``missing_expected``: actual frames with no golden image; ``missing_actual``: golden images
    with no actual frame. Both fail the comparison.
    """

    expected_path: str
    actual_path: str
    tolerance: Tolerance
    threshold: int
    frames: tuple[FrameResult, ...]
    missing_expected: tuple[str, ...] = ()
    missing_actual: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        """All frames pass and none is missing on either side."""
        return all(f.passed for f in self.frames) and not self.missing_expected and not self.missing_actual

    @property
    def failed(self) -> tuple[FrameResult, ...]:
        return tuple(f for f in self.frames if not f.passed)

    def paths(self, name: str) -> tuple[str, str]:
        """The (expected, actual) files of frame ``name``."""
        return _frame_file(self.expected_path, name), _frame_file(self.actual_path, name)

    def table(self) -> str:
        """A plain-text table, one row per frame (missing ones included), and a summary line."""
        rows = [(f.name, f"{f.rms:.3f}", str(f.max_diff), f"{f.fraction:.6f}", f"{f.ssim:.4f}",
                 "PASS" if f.passed else "FAIL") for f in self.frames]
        rows += [(name, "-", "-", "-", "-", "FAIL (no actual frame)") for name in self.missing_actual]
        rows += [(name, "-", "-", "-", "-", "FAIL (no expected frame)") for name in self.missing_expected]
        rows.sort(key=lambda row: row[0])
        header = ("frame", "rms", "max", "fraction", "ssim", "result")
        widths = [max(len(row[i]) for row in [header, *rows]) for i in range(5)]
        lines = ["  ".join([row[0].ljust(widths[0]), *(c.rjust(w) for c, w in zip(row[1:5], widths[1:])), row[5]])
                 for row in [header, *rows]]
        missing = len(self.missing_expected) + len(self.missing_actual)
        t = self.tolerance
        lines.append(f"{len(self.frames)} compared, {len(self.failed)} failed, {missing} missing: "
                     f"{'PASS' if self.passed else 'FAIL'} (rms <= {t.max_rms:g}, fraction <= {t.max_fraction:g}, "
                     f"ssim >= {t.min_ssim:g}; threshold {self.threshold}, shift {t.shift_px} px)")
        return "\n".join(lines)

    def to_json(self) -> dict:
        """Everything in the report as json-serialisable plain types."""
        return {"expected": self.expected_path, "actual": self.actual_path, "tolerance": self.tolerance.to_json(),
                "threshold": self.threshold, "frames": [f.to_json() for f in self.frames],
                "missing_expected": list(self.missing_expected), "missing_actual": list(self.missing_actual),
                "passed": self.passed}


# ---------------------------------------------------------------------------------------------- images


def _rgb(image, what: str = "image") -> np.ndarray:
    """``image`` as ``(H, W, 3) uint8``: alpha dropped, grey repeated, 16 bits rounded to 8."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] not in (1, 2, 3, 4) or 0 in image.shape:
        raise UnusableInput(f"{what}: expected an (H, W, 3|4) image, got shape {image.shape}")
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    elif image.dtype == bool:
        image = image.astype(np.uint8) * 255
    elif image.dtype != np.uint8:
        raise UnusableInput(f"{what}: expected 8-bit pixels, got {image.dtype}")
    colour = image[..., :3] if image.shape[2] >= 3 else np.repeat(image[..., :1], 3, axis=2)
    return np.ascontiguousarray(colour)


def png_size(path: str) -> tuple[int, int] | None:
    """(width, height) from a PNG's header, None when the file is not a PNG (or too short to say)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(24)
    except OSError as error:
        raise UnusableInput(f"{path}: cannot read image: {error.strerror or error}") from None
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def read_frame(path: str | os.PathLike) -> np.ndarray:
    """The first image of the file at ``path`` as ``(H, W, 3) uint8``; UnusableInput when it cannot be
    read or holds more than :data:`MAX_PIXELS` pixels (a PNG is refused from its header, before decoding)."""
    import imageio.v3 as iio
    from PIL import Image

    path = os.fspath(path)
    size = png_size(path)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise UnusableInput(f"{path}: image of {size[0]}x{size[1]} pixels, more than the {MAX_PIXELS:,} "
                            "compare reads")
    try:
        with warnings.catch_warnings():
            # What Pillow warns about while decoding a damaged file is not for the user; a
            # decompression bomb (another format than PNG) is refused.
            warnings.simplefilter("ignore")
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = iio.imread(path, index=0)
    except Exception as error:  # imageio/Pillow raise OSError, ValueError, SyntaxError ... on bad files
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise UnusableInput(f"{path}: cannot read image: {reason}") from None
    return _rgb(image, path)


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}"


def _check_sizes(expected: np.ndarray, actual: np.ndarray, expected_name="expected", actual_name="actual"):
    if expected.shape[:2] != actual.shape[:2]:
        raise UnusableInput(f"image sizes differ: {expected_name} is {_size(expected)}, "
                            f"{actual_name} is {_size(actual)}")


def _neighbourhood_range(image: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel min and max over each pixel's (2 s + 1)² neighbourhood, edges repeated.

    image : (H, W, C) uint8 -> two (H, W, C) uint8
    """
    h, w = image.shape[:2]
    padded = np.pad(image, ((s, s), (s, s), (0, 0)), mode="edge")
    rows = [padded[i:i + h] for i in range(2 * s + 1)]  # separable: rows first, then columns
    lo_rows, hi_rows = np.minimum.reduce(rows), np.maximum.reduce(rows)
    lo = np.minimum.reduce([lo_rows[:, j:j + w] for j in range(2 * s + 1)])
    hi = np.maximum.reduce([hi_rows[:, j:j + w] for j in range(2 * s + 1)])
    return lo, hi


def residual(expected: np.ndarray, actual: np.ndarray, shift_px: int = SHIFT_PX) -> np.ndarray:
    """The per-channel residual ``d`` of the module glossary.

    expected, actual : (H, W, 3) uint8
    returns          : (H, W, 3) uint8
    """
    if shift_px == 0:
        return np.maximum(expected, actual) - np.minimum(expected, actual)

    def outside(x, y):  # how far y lies outside the range of x's neighbourhood, in uint8 without wrapping
        lo, hi = _neighbourhood_range(x, shift_px)
        return np.maximum(np.maximum(lo, y) - y, y - np.minimum(y, hi))

    return np.maximum(outside(expected, actual), outside(actual, expected))


def _ssim(expected: np.ndarray, actual: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    luma = np.asarray(LUMA, np.float32)
    e, a = (np.dot(x.reshape(-1, 3).astype(np.float32), luma).reshape(x.shape[:2]) for x in (expected, actual))
    win = min(7, *e.shape)
    win -= 1 - win % 2  # odd, as skimage wants
    if win < 3:  # too small for any window: all or nothing
        return 1.0 if np.array_equal(expected, actual) else 0.0
    return float(structural_similarity(e, a, win_size=win, data_range=255))


def compare_images(expected, actual, tolerance: Tolerance = DEFAULT_TOLERANCE, threshold: int = THRESHOLD,
                   name: str = "") -> FrameResult:
    """Compare one frame with its golden image.

    expected, actual : (H, W, 3|4) uint8 (alpha is ignored), the same H and W
    threshold        : grey levels a pixel's residual must exceed to count in ``fraction``
    Raises UnusableInput when the sizes differ.
    """
    expected, actual = _rgb(expected, "expected"), _rgb(actual, "actual")
    _check_sizes(expected, actual)
    d = residual(expected, actual, tolerance.shift_px)
    rms = float(np.sqrt(np.mean(np.square(d, dtype=np.float64))))
    max_diff = int(d.max())
    fraction = float(np.mean(d.max(axis=2) > threshold))
    ssim = _ssim(expected, actual)
    reasons = []
    if rms > tolerance.max_rms:
        reasons.append(f"rms {rms:.3g} > {tolerance.max_rms:g}")
    if fraction > tolerance.max_fraction:
        reasons.append(f"fraction {fraction:.3g} > {tolerance.max_fraction:g}")
    if ssim < tolerance.min_ssim:
        reasons.append(f"ssim {ssim:.4g} < {tolerance.min_ssim:g}")
    return FrameResult(name, rms, max_diff, fraction, ssim, not reasons, tuple(reasons))


# ---------------------------------------------------------------------------------------------- directories


def _frame_file(path: str, name: str) -> str:
    return os.path.join(path, name) if os.path.isdir(path) else path


def _png_names(directory: str) -> set[str]:
    try:
        entries = os.listdir(directory)
    except OSError as error:
        raise UnusableInput(f"{directory}: cannot list: {error.strerror or error}") from None
    return {n for n in entries if n.lower().endswith(".png") and not n.startswith(".")
            and os.path.isfile(os.path.join(directory, n))}


def compare_dirs(expected_path: str | os.PathLike, actual_path: str | os.PathLike,
                 tolerance: Tolerance = DEFAULT_TOLERANCE, threshold: int = THRESHOLD,
                 on_frame: Callable[[FrameResult], None] | None = None) -> Report:
    """Compare two directories of PNG frames, paired by file name (not recursive), or two image files.

    A frame on one side only is named in the report and fails it. ``on_frame`` is called with each
    result as it is made (for progress). Raises UnusableInput for a missing path, a directory
    against a file, no PNG frames on either side, an unreadable image or images whose sizes differ.
    """
    expected_path, actual_path = os.fspath(expected_path), os.fspath(actual_path)
    for path in (expected_path, actual_path):
        if not os.path.exists(path):
            raise UnusableInput(f"{path}: no such file or directory")
    if os.path.isdir(expected_path) != os.path.isdir(actual_path):
        kind = {True: "a directory", False: "a file"}
        raise UnusableInput(f"cannot compare {kind[os.path.isdir(expected_path)]} ({expected_path}) with "
                            f"{kind[os.path.isdir(actual_path)]} ({actual_path})")
    if os.path.isdir(expected_path):
        expected_names, actual_names = _png_names(expected_path), _png_names(actual_path)
        if not expected_names and not actual_names:
            raise UnusableInput(f"no PNG frames in {expected_path} or {actual_path}")
        names = sorted(expected_names & actual_names)
        missing_expected = tuple(sorted(actual_names - expected_names))
        missing_actual = tuple(sorted(expected_names - actual_names))
    else:
        names, missing_expected, missing_actual = [os.path.basename(expected_path)], (), ()

    frames = []
    for name in names:
        expected_file, actual_file = _frame_file(expected_path, name), _frame_file(actual_path, name)
        expected, actual = read_frame(expected_file), read_frame(actual_file)
        _check_sizes(expected, actual, expected_file, actual_file)
        frames.append(compare_images(expected, actual, tolerance, threshold, name))
        if on_frame is not None:
            on_frame(frames[-1])
    return Report(expected_path, actual_path, tolerance, threshold, tuple(frames), missing_expected, missing_actual)


# ---------------------------------------------------------------------------------------------- outputs


@functools.lru_cache(maxsize=1)
def _heat_lut() -> np.ndarray:
    """(256, 3) uint8: the colormap sampled at 256 levels."""
    import matplotlib

    rgba = matplotlib.colormaps[HEAT_COLORMAP](np.linspace(0.0, 1.0, 256))
    return np.rint(rgba[:, :3] * 255).astype(np.uint8)


def diff_image(expected, actual) -> np.ndarray:
    """Expected, actual and a heat map of their difference side by side.

    expected, actual : (H, W, 3|4) uint8, the same H and W
    returns          : (H, 3 W, 3) uint8; the heat map shows the largest channel ``|E - A|`` of each
                       pixel (no shift allowance), 0..HEAT_RANGE grey levels over the colormap, so it is
                       the colormap's minimum exactly where the images agree.
    """
    expected, actual = _rgb(expected, "expected"), _rgb(actual, "actual")
    _check_sizes(expected, actual)
    d = np.abs(expected.astype(np.int16) - actual.astype(np.int16)).max(axis=2)  # H x W
    level = np.rint(np.minimum(d, HEAT_RANGE) * (255 / HEAT_RANGE)).astype(np.intp)
    return np.concatenate([expected, actual, _heat_lut()[level]], axis=1)


def write_diffs(report: Report, out_dir: str | os.PathLike) -> list[str]:
    """Write ``<stem>_diff.png`` (see :func:`diff_image`) for each failing frame into ``out_dir``,
    each atomically; frames missing on one side get none. Returns the paths written."""
    from skinning.exchange.video import write_png

    written = []
    for frame in report.failed:
        expected_file, actual_file = report.paths(frame.name)
        path = os.path.join(os.fspath(out_dir), os.path.splitext(frame.name)[0] + "_diff.png")
        write_png(path, diff_image(read_frame(expected_file), read_frame(actual_file)))
        written.append(path)
    return written


def write_junit(report: Report, path: str | os.PathLike) -> None:
    """Write ``report`` as JUnit XML: one test suite, one test case per frame (missing ones included),
    a ``failure`` element with the numbers for each failing frame. Written atomically."""
    cases = [(f.name, f) for f in report.frames] + [(n, "actual") for n in report.missing_actual] + \
            [(n, "expected") for n in report.missing_expected]
    cases.sort(key=lambda case: case[0])
    failures = sum(1 for _, c in cases if not isinstance(c, FrameResult) or not c.passed)
    counts = {"tests": str(len(cases)), "failures": str(failures), "errors": "0", "skipped": "0"}
    root = ET.Element("testsuites", name=JUNIT_SUITE, **counts)
    suite = ET.SubElement(root, "testsuite", name=JUNIT_SUITE, **counts)
    properties = ET.SubElement(suite, "properties")
    settings = {"expected": report.expected_path, "actual": report.actual_path, "threshold": report.threshold,
                **report.tolerance.to_json()}
    for key, value in settings.items():
        ET.SubElement(properties, "property", name=key, value=str(value))
    for name, case in cases:
        element = ET.SubElement(suite, "testcase", classname=JUNIT_SUITE, name=name)
        if isinstance(case, str):
            where = report.expected_path if case == "actual" else report.actual_path
            ET.SubElement(element, "failure", type="MissingFrame",
                          message=f"no {case} frame {name} (only in {where})")
        elif not case.passed:
            failure = ET.SubElement(element, "failure", type="ImageMismatch", message="; ".join(case.reasons))
            failure.text = (f"rms={case.rms:.6g} max_diff={case.max_diff} fraction={case.fraction:.6g} "
                            f"ssim={case.ssim:.6g}")
    ET.indent(root)
    with atomic_open(path, "wb") as handle:
        ET.ElementTree(root).write(handle, encoding="utf-8", xml_declaration=True)
