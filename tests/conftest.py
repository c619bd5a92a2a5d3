"""Shared fixtures: the project root, the bundled samples, and ../shared/data when present."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
SHARED = Path(os.environ.get("MOCAPSKIN_SHARED", ROOT.parent / "shared"))
CMU = SHARED / "data" / "cmu"
MESHES = SHARED / "data" / "meshes"

#: (asf, amc, frames) for every CMU pair in ../shared/data/cmu, from its SOURCES.md.
CMU_CLIPS = [
    ("07", "07_01", 316), ("07", "07_05", 517), ("07", "07_11", 315),
    ("09", "09_06", 141), ("09", "09_12", 1918),
    ("16", "16_24", 297), ("16", "16_25", 284),
    ("131", "131_04", 1086),
]


def cmu_path(name: str) -> Path:
    """Path of a CMU file in ../shared/data/cmu; skips the test when it is not there."""
    path = CMU / name
    if not path.exists():
        pytest.skip(f"{path} not available (../shared is absent)")
    return path


def osmesa_missing() -> str | None:
    """Why offscreen rendering cannot be tested here, or None when libOSMesa is installed."""
    try:
        listing = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        listing = ""
    if "libOSMesa" in listing:
        return None
    import ctypes.util

    if ctypes.util.find_library("OSMesa"):
        return None
    return "libOSMesa is not installed (make osmesa, or apt-get install libosmesa6): rendering cannot be tested"


def needs_gl():
    """A pytest mark for rendering tests: skipped without libOSMesa, except in CI
    (MOCAPSKIN_REQUIRE_GL=1, set by .ci/run), where a missing GL is a failure, not a skip."""
    missing = osmesa_missing()
    if missing and os.environ.get("MOCAPSKIN_REQUIRE_GL"):
        raise RuntimeError(f"MOCAPSKIN_REQUIRE_GL is set but {missing}")
    return pytest.mark.skipif(missing is not None, reason=str(missing))


def differences(actual: dict, expected: dict) -> list:
    """What two :func:`tree` results disagree on, briefly (a failing dict of file bytes would
    print megabytes): missing, extra and differing paths, the first few of each."""
    missing, extra = sorted(expected.keys() - actual.keys()), sorted(actual.keys() - expected.keys())
    differ = sorted(k for k in actual.keys() & expected.keys() if actual[k] != expected[k])
    return [f"{what} ({len(names)}): {names[:4]}" for what, names in
            (("missing", missing), ("extra", extra), ("differ", differ)) if names]


def matrix_of_quat(w, x, y, z):
    """3x3 rotation of a quaternion (normalised here), written out (column vectors): the tests'
    own reading of the rotations USD and glTF files store, independent of skinning.rotations."""
    import numpy as np

    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def coloured_body(folder: Path, seed: int = 7):
    """samples/body.obj with a colour in [0, 1] (3 decimals) after every ``v`` line's x y z,
    written to ``folder``: (path, (V, 3) colours)."""
    import numpy as np

    lines = (SAMPLES / "body.obj").read_text().splitlines()
    rows = [i for i, line in enumerate(lines) if line.startswith("v ")]
    colours = np.round(np.random.default_rng(seed).random((len(rows), 3)), 3)
    for k, i in enumerate(rows):
        lines[i] += " " + " ".join(f"{c:g}" for c in colours[k])
    path = folder / "coloured.obj"
    path.write_text("\n".join(lines) + "\n")
    return path, colours
