"""The compiled kernels' build and loading (skinning/_native): built once per machine, a missing
compiler is a one-line error, a one-frame run loads neither numba nor scipy (the fixed cost)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from skinning import _native
from skinning.errors import MocapskinError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXE = os.path.join(os.path.dirname(sys.executable), "mocapskin")


def test_the_python_side_s_layout_constants_are_the_c_file_s():
    """BLOCK (the vertex blocks the threads split on) and GROUP (frames per group of the joint
    tables, deform._frames_last) must be the kernels' own."""
    import re

    from skinning import _kernels

    with open(_native.SOURCE) as handle:
        defines = dict(re.findall(r"^#define (BLOCK|GROUP) (\d+)", handle.read(), re.M))
    assert defines == {"BLOCK": str(_kernels.BLOCK), "GROUP": str(_kernels.GROUP)}


def test_the_library_is_keyed_by_source_flags_and_cpu(monkeypatch):
    path = _native.library_path()
    assert os.path.basename(path).startswith("kernels-") and path.endswith(".so")
    monkeypatch.setenv("CC", "some-other-cc")
    assert _native.library_path() != path          # another compiler: another build


def test_no_c_compiler_is_one_line_from_the_cli(tmp_path):
    """A machine without the compiler (and without a build for it) gets one line, exit 1."""
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc"), "XDG_CACHE_HOME": str(tmp_path)}
    process = subprocess.run([EXE, "parse", os.path.join(ROOT, "samples", "sample.asf"),
                              os.path.join(ROOT, "samples", "walk.amc"), "--frames", "1"],
                             capture_output=True, text=True, env=env)
    assert process.returncode == 1, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and "C compiler" in lines[0] and "Traceback" not in process.stderr


def test_a_build_is_complete_under_its_final_name(tmp_path, monkeypatch):
    """Built into a temporary and renamed: the final name holds a loadable library and no
    temporary is left."""
    target = tmp_path / "kernels-test.so"
    _native._build(str(target))
    assert target.exists() and [p.name for p in tmp_path.iterdir()] == ["kernels-test.so"]
    import ctypes

    assert ctypes.CDLL(str(target)).lbs


def test_a_failed_compile_is_one_line_even_when_the_linker_removed_its_output(tmp_path, monkeypatch):
    """A source the compiler cannot build is a MocapskinError naming the failure, and no temporary
    is left; here a file the compiler takes for a linker script, so the linker fails and deletes
    the output file itself."""
    bad = tmp_path / "broken.src"
    bad.write_text("this is not C\n")
    monkeypatch.setattr(_native, "SOURCE", str(bad))
    with pytest.raises(MocapskinError, match="compiling .*broken.src failed"):
        _native._build(str(tmp_path / "kernels-x-y.so"))
    assert [p.name for p in tmp_path.iterdir()] == ["broken.src"]


def test_a_build_removes_the_builds_of_other_sources_in_its_own_folder(tmp_path, monkeypatch):
    """Each edit of kernels.c leaves a build behind: a new build in the package's folder removes
    those of other sources (and the old single-key names), keeps other machines' builds of this
    source, and leaves any other folder (the shared cache) alone."""
    monkeypatch.setattr(_native, "PYCACHE", str(tmp_path))
    source_key = os.path.basename(_native.library_path()).split("-")[1]
    names = {"stale": "kernels-000000000000-111111111111.so", "old": "kernels-0123456789abcdef.so",
             "other cpu": f"kernels-{source_key}-222222222222.so", "unrelated": "notes.txt"}
    for name in names.values():
        (tmp_path / name).write_bytes(b"x")
    target = tmp_path / f"kernels-{source_key}-333333333333.so"
    _native._build(str(target))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target.name, names["other cpu"], "notes.txt"])
    elsewhere = tmp_path / "cache"
    elsewhere.mkdir()
    (elsewhere / names["stale"]).write_bytes(b"x")
    _native._build(str(elsewhere / target.name))
    assert sorted(p.name for p in elsewhere.iterdir()) == sorted([names["stale"], target.name])


def test_a_damaged_library_is_built_again(tmp_path):
    """A library file that does not load (truncated by a full disk, say) is rebuilt, not a
    traceback: a fresh process finds the damaged file under its key and still skins."""
    env = {**os.environ, "CC": "cc -DMOCAPSKIN_TEST_KEY", "XDG_CACHE_HOME": str(tmp_path)}
    code = "from skinning import _native; print(_native.library_path())"
    path = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          check=True).stdout.strip()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as handle:
        handle.write(b"not a shared library")
    code = ("import numpy as np; from skinning.deform import skin; "
            "p, _ = skin('lbs', np.zeros((2, 3)), np.zeros((2, 1), int), np.ones((2, 1)), np.eye(4)[None, None]); "
            "print(p.shape)")
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert process.returncode == 0, process.stderr
    assert process.stdout.strip() == "(1, 2, 3)"
    with open(path, "rb") as handle:
        assert handle.read(4) == b"\x7fELF"
    os.unlink(path)


def test_format_rows_matches_printf():
    """The C formatter writes what '%.6f' writes (values away from rounding ties)."""
    from skinning.exchange.text import format_rows

    rng = np.random.default_rng(3)
    values = np.concatenate([rng.normal(scale=10.0 ** rng.integers(-8, 8, size=(500, 1)), size=(500, 3)),
                             [[0.0, -0.0, -1e-9], [1.0, -2.0, 1e11]]])
    expected = "".join("v " + " ".join(f"{x:.6f}" for x in row) + "\n" for row in values)
    assert format_rows(values).decode() == expected


def test_a_one_frame_run_loads_neither_numba_nor_scipy(tmp_path):
    """What the fixed cost rests on: the one-frame chain to PLY imports no numba (gone) and no
    scipy (~0.15 s of imports; the projection weights and their smoothing need neither)."""
    code = ("import sys; from cli.main import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'numba', 'scipy'}))")
    args = ["-q", "parse", "samples/sample.asf", "samples/walk.amc", "--frames", "1", "bind", "samples/body.obj",
            "skin", "export", "ply", "PLACEHOLDER", "--force"]
    out = str(tmp_path / "ply")
    args[args.index("PLACEHOLDER")] = out
    process = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)
    assert process.returncode == 0, process.stderr
    assert process.stdout.strip().splitlines()[-1] == "[]"
    assert len(os.listdir(out)) == 2                  # one frame, two methods


@pytest.mark.parametrize("threads", ["0", "x"])
def test_a_bad_thread_setting_is_one_line(threads, monkeypatch):
    monkeypatch.setenv("MOCAPSKIN_THREADS", threads)
    if threads == "0":
        assert _native.thread_count() == 1
    else:
        with pytest.raises(_native.MocapskinError, match="MOCAPSKIN_THREADS"):
            _native.thread_count()


def test_empty_ranges_call_nothing():
    """No frames (or no vertices) is an empty result, not an error of the range split."""
    from skinning.deform import skin
    from skinning.geometry import frame_bounds

    points, _ = skin("dqbs", np.zeros((5, 3)), np.zeros((5, 1), int), np.ones((5, 1)), np.zeros((0, 2, 4, 4)))
    assert points.shape == (0, 5, 3)
    assert frame_bounds(np.zeros((0, 5, 3), np.float32)).shape == (0, 2, 3)


def test_out_of_memory_in_the_kernels_is_one_line_and_leaves_no_file(tmp_path, monkeypatch):
    """A kernel that cannot allocate its buffers raises MemoryError (what :func:`parallel` does
    on a non-zero code); the CLI says so in one line, exit 1, and no output file is left."""
    from click.testing import CliRunner

    from cli.main import cli
    from skinning import _kernels

    def no_memory(*args, **kwargs):
        raise MemoryError("the compiled kernels could not allocate their buffers")

    monkeypatch.setattr(_kernels, "parallel", no_memory)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["-q", "parse", os.path.join(ROOT, "samples", "sample.asf"),
                                      os.path.join(ROOT, "samples", "walk.amc"), "--frames", "1:20", "bind",
                                      os.path.join(ROOT, "samples", "body.obj"), "skin", "export", "ply", str(out),
                                      "export", "npz", str(tmp_path / "all.npz")])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "out of memory" in lines[0] and "Traceback" not in result.output
    leftovers = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert leftovers == []
