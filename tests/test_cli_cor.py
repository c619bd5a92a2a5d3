"""``skin --method cor`` and ``skin --dq-signs`` on the command line: the npz against the library,
centres kept in weight files, the three-method render with diff panels against a reference,
and one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from skinning.deform import DQ_SIGNS, METHODS

from conftest import SAMPLES, needs_gl

ASF, STRESS, BODY = str(SAMPLES / "sample.asf"), str(SAMPLES / "stress.amc"), str(SAMPLES / "body.obj")
PARSE = ["parse", ASF, STRESS, "--frames", "100:400:60"]


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def arrays(path):
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    """The stress clip skinned by all three methods (default signs), and its weight file."""
    folder = tmp_path_factory.mktemp("three")
    result = run(*PARSE, "bind", BODY, "--save-weights", folder / "w.npz", "skin", "--method", "lbs", "--method",
                 "dqbs", "--method", "cor", "export", "npz", folder / "out.npz")
    assert result.exit_code == 0, result.output
    return arrays(folder / "out.npz"), folder / "w.npz"


def test_the_cli_offers_the_library_s_methods_and_sign_rules():
    """The CLI names them without importing numpy; they must agree with skinning.deform."""
    from skinning.deform import DEFAULT_DQ_SIGNS

    params = {p.name: p for p in cli.commands["skin"].params}
    assert tuple(params["methods"].type.choices) == METHODS
    assert tuple(params["dq_signs"].type.choices) == DQ_SIGNS
    assert params["dq_signs"].default == DEFAULT_DQ_SIGNS
    assert tuple(p.type.choices for p in cli.commands["render"].params if p.name == "diff_ref")[0] == METHODS
    help_text = run("skin", "--help").output
    assert "cor" in help_text and "blender" in help_text


def test_cor_export_equals_the_library(three):
    """The npz's CoR frames are skin('cor') of the npz's own transforms with centres from the
    saved weight file (which bind wrote because cor was asked for)."""
    from skinning.cor import centres_of_rotation
    from skinning.deform import skin, skinning_transforms
    from skinning.exchange.meshes import load_mesh
    from skinning.geometry import triangulate

    data, weight_file = three
    with np.load(weight_file) as saved:
        centres = saved["cor_centres"]
    mesh = load_mesh(BODY)
    joints, weights = data["influence_joints"], data["influence_weights"]
    recomputed = centres_of_rotation(mesh.vertices, triangulate(mesh.face_offsets, mesh.face_vertices), joints,
                                     weights)
    np.testing.assert_array_equal(centres, recomputed)
    np.testing.assert_array_equal(data["cor_centres"], recomputed)          # the npz carries them too
    T = skinning_transforms(data["joint_world"], data["bind_world"])
    expected = skin("cor", data["rest_vertices"], joints, weights, T, centres=centres, dq_signs="hierarchy",
                    parents=data["parents"])[0]
    np.testing.assert_allclose(data["vertices_cor"], expected, atol=1e-6)
    lbs, dqbs, cor = (data[f"vertices_{m}"] for m in ("lbs", "dqbs", "cor"))
    assert not np.allclose(cor, lbs) and not np.allclose(cor, dqbs)


def test_centres_from_a_weight_file_are_used(three, tmp_path):
    """Loading the weight file gives the same CoR frames as computing the centres afresh."""
    data, weight_file = three
    result = run(*PARSE, "bind", BODY, "--weights", weight_file, "skin", "--method", "cor", "export", "npz",
                 tmp_path / "again.npz")
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(arrays(tmp_path / "again.npz")["vertices_cor"], data["vertices_cor"])


def test_centres_are_taken_from_a_weight_file_for_their_own_mesh_only(three, tmp_path, monkeypatch):
    """Centres are positions: the file's serve the mesh they were computed at (not computed again:
    that would fail here), and a mesh moved 1000 units gets its own, so its CoR frames equal its own
    binding's (the file's gave frames 42 units off, with exit 0)."""
    import skinning.cor

    data, weight_file = three

    def refuse(*args, **kwargs):
        raise AssertionError("centres computed again")

    monkeypatch.setattr(skinning.cor, "centres_of_rotation", refuse)
    result = run(*PARSE, "bind", BODY, "--weights", weight_file, "skin", "--method", "cor", "export", "npz",
                 tmp_path / "same.npz")
    assert result.exit_code == 0, result.output
    monkeypatch.undo()
    moved = tmp_path / "far.obj"
    moved.write_text("".join(
        (f"v {float(x) + 1000:.6f} {y} {z}\n" if line.startswith("v ") else line + "\n")
        for line in (SAMPLES / "body.obj").read_text().splitlines()
        for x, y, z in [line.split()[1:4] if line.startswith("v ") else (0, 0, 0)]))
    for name, bind in (("loaded.npz", ["--weights", weight_file]), ("own.npz", [])):
        result = run(*PARSE, "bind", moved, *bind, "skin", "--method", "cor", "export", "npz", tmp_path / name)
        assert result.exit_code == 0, result.output
    loaded, own = arrays(tmp_path / "loaded.npz"), arrays(tmp_path / "own.npz")
    np.testing.assert_allclose(loaded["influence_weights"], own["influence_weights"], atol=1e-6)  # (text: 6 decimals)
    np.testing.assert_allclose(loaded["vertices_cor"], own["vertices_cor"], atol=1e-3)


def test_a_weight_file_is_refused_for_a_mesh_with_other_faces(three, tmp_path):
    """The same count of vertices in another order (the same surface, faces renumbered): the file
    records its mesh's faces, so it is refused in one line instead of skinning the wrong vertices."""
    _, weight_file = three
    lines = (SAMPLES / "body.obj").read_text().splitlines()
    points = [line for line in lines if line.startswith("v ")]
    order = np.random.default_rng(0).permutation(len(points))          # new vertex k is old order[k]
    new_index = np.argsort(order) + 1
    out = [points[k] for k in order]
    for line in lines:
        if line.startswith("f "):
            out.append("f " + " ".join(str(new_index[int(c.split("/")[0]) - 1]) for c in line.split()[1:]))
    (tmp_path / "shuffled.obj").write_text("\n".join(out) + "\n")
    result = run(*PARSE, "bind", tmp_path / "shuffled.obj", "--weights", weight_file, "skin", "export", "npz",
                 tmp_path / "x.npz")
    assert result.exit_code == 1 and "saved for a mesh with other faces and positions" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "x.npz").exists()


def test_dq_signs_blender_is_the_library_s_running_sum(three, tmp_path):
    from skinning.deform import skin, skinning_transforms

    data, _ = three
    result = run(*PARSE, "bind", BODY, "skin", "--method", "dqbs", "--dq-signs", "blender", "export", "npz",
                 tmp_path / "b.npz")
    assert result.exit_code == 0, result.output
    got = arrays(tmp_path / "b.npz")
    T = skinning_transforms(got["joint_world"], got["bind_world"])
    expected = skin("dqbs", got["rest_vertices"], got["influence_joints"], got["influence_weights"], T)[0]
    np.testing.assert_array_equal(got["vertices_dqbs"], expected)


def test_a_weight_file_with_misshapen_centres_is_one_line(three, tmp_path):
    _, weight_file = three
    with np.load(weight_file) as saved:
        broken = {key: saved[key] for key in saved.files}
    broken["cor_centres"] = broken["cor_centres"][:10]
    np.savez(tmp_path / "bad.npz", **broken)
    result = run(*PARSE, "bind", BODY, "--weights", tmp_path / "bad.npz", "skin", "--method", "cor", "export", "npz",
                 tmp_path / "x.npz")
    assert result.exit_code == 1
    assert "cor_centres" in result.output and "Traceback" not in result.output


def test_diff_ref_must_be_a_method_of_skin(tmp_path):
    result = run(*PARSE, "bind", BODY, "skin", "render", tmp_path / "r", "--diff", "--diff-ref", "cor")
    assert result.exit_code == 1
    assert "--diff-ref cor" in result.output and "skin --method cor" in result.output
    result = run(*PARSE, "bind", BODY, "skin", "render", tmp_path / "r", "--diff-ref", "lbs")
    assert result.exit_code == 1 and "add --diff" in result.output


@needs_gl()
def test_three_panels_and_a_diff_panel_per_other_method(tmp_path):
    import imageio.v3 as iio

    result = run(*PARSE[:3], "--frames", "121", "bind", BODY, "skin", "--method", "lbs", "--method", "dqbs",
                 "--method", "cor", "render", tmp_path / "r", "--size", "96x80", "--diff", "--diff-ref", "cor")
    assert result.exit_code == 0, result.output
    image = iio.imread(tmp_path / "r" / "frame_00121.png")
    assert image.shape[:2] == (80, 5 * 96)                 # LBS | DQBS | CoR | |LBS-CoR| | |DQBS-CoR|
    # the two diff panels differ (LBS and DQBS differ from CoR differently), the skin panels differ
    assert np.abs(image[:, 3 * 96:4 * 96].astype(int) - image[:, 4 * 96:].astype(int)).sum() > 0
