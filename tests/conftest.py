"""Shared fixtures: the project root, the bundled samples, and ../shared/data when present."""

from __future__ import annotations

import os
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
