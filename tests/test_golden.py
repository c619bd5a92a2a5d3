"""CI regression of rendered frames: fresh renders of the bundled samples against tests/golden/.

The tolerance (skinning.compare's defaults) is proven both ways here: a re-render passes, and
so do the golden frames with +-2 grey levels of noise (another Mesa version's rasterisation);
the frames with DQBS and LBS swapped fail, and the mesh moved by 1 cm fails (checked on the
close-up sets, where 1 cm is about 4 pixels; on the full-body walk frames it is about 1 pixel,
which the tolerance deliberately forgives as rasterisation jitter).
Regenerate the golden frames with `make golden`.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from conftest import ROOT, needs_gl

pytestmark = needs_gl()

GOLDEN = ROOT / "tests" / "golden"
spec = importlib.util.spec_from_file_location("make_golden", GOLDEN / "make_golden.py")
make_golden = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_golden)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("regress")
    make_golden.render_all(str(out))
    return out


def test_golden_set_is_complete():
    names = {p.name for p in GOLDEN.glob("*.png")}
    expected = {f"{name}_{f:05d}.png" for name, _, frames, _ in make_golden.SETS for f in frames}
    assert names == expected and len(names) == 8


def test_a_fresh_render_matches_the_golden_frames(fresh):
    from skinning.compare import compare_dirs

    report = compare_dirs(GOLDEN, fresh)
    print(report.table())
    assert report.passed


def test_noise_of_two_grey_levels_passes(tmp_path):
    import imageio.v3 as iio

    from skinning.compare import compare_dirs
    from skinning.exchange.video import write_png

    rng = np.random.default_rng(0)
    for path in GOLDEN.glob("*.png"):
        image = iio.imread(path).astype(np.int16)
        noisy = np.clip(image + rng.integers(-2, 3, image.shape), 0, 255).astype(np.uint8)
        write_png(tmp_path / path.name, noisy)
    report = compare_dirs(GOLDEN, tmp_path)
    print(report.table())
    assert report.passed


@pytest.mark.parametrize("name", ["elbow", "twist"])
def test_swapping_dqbs_for_lbs_fails(tmp_path, name):
    from skinning.compare import compare_dirs

    _, clip, frames, options = next(s for s in make_golden.SETS if s[0] == name)
    make_golden.render_set(name, clip, frames, options, str(tmp_path), swap=True)
    report = compare_dirs(GOLDEN / f"{name}_{frames[-1]:05d}.png", tmp_path / f"{name}_{frames[-1]:05d}.png")
    print(report.table())
    assert not report.passed


@pytest.mark.parametrize("name", ["elbow", "twist"])
def test_the_mesh_moved_by_one_centimetre_fails(tmp_path, name):
    from skinning.compare import compare_dirs

    _, clip, frames, options = next(s for s in make_golden.SETS if s[0] == name)
    make_golden.render_set(name, clip, frames, options, str(tmp_path), offset=(0.01, 0.0, 0.0))
    report = compare_dirs(GOLDEN / f"{name}_{frames[0]:05d}.png", tmp_path / f"{name}_{frames[0]:05d}.png")
    print(report.table())
    assert not report.passed
