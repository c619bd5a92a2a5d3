"""The benchmarks (make bench) stay runnable: every module imports against the current library."""

from __future__ import annotations

import importlib
import sys

import pytest

from conftest import SAMPLES

BENCH = SAMPLES.parent / "bench"


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCH.glob("bench_*.py")))
def test_a_benchmark_module_imports_and_has_a_main(name, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    module = importlib.import_module(name)
    assert callable(module.main)
    sys.modules.pop(name, None)
