"""The bind and skin stages on the command line: the npz they export, checked against an
independent LBS, options (methods, normals, weight files, chunking) and one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from skinning.exchange.meshes import load_mesh

from conftest import SAMPLES

ASF, WALK, BODY = str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"), str(SAMPLES / "body.obj")
FRAMES = list(range(1, 40, 3))  # --frames 1:40:3
PARSE = ["parse", ASF, WALK, "--frames", "1:40:3"]


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def export(path, bind=(), skin=()):
    """Run ``parse ... bind BODY [bind] skin [skin] export npz path``; the archive's arrays."""
    result = run(*PARSE, "bind", BODY, *bind, "skin", *skin, "export", "npz", path)
    assert result.exit_code == 0, result.output
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def default(tmp_path_factory):
    """The default chain's arrays."""
    return export(tmp_path_factory.mktemp("default") / "out.npz")


def test_bind_skin_export_writes_the_mesh_arrays(default):
    mesh = load_mesh(BODY)
    V, F, J = mesh.n_vertices, len(FRAMES), 31
    np.testing.assert_array_equal(default["rest_vertices"], mesh.vertices)
    faces = default["faces"]
    assert faces.ndim == 2 and faces.shape[1] == 3 and faces.dtype.kind == "i"
    assert faces.min() == 0 and faces.max() == V - 1
    joints, weights = default["influence_joints"], default["influence_weights"]
    assert joints.shape == weights.shape and joints.shape[0] == V and joints.shape[1] == 4
    assert joints.dtype.kind == "i" and weights.dtype.kind == "f"
    assert joints.min() >= 0 and joints.max() < J
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=0, atol=1e-9)
    for method in ("lbs", "dqbs"):
        points = default[f"vertices_{method}"]
        assert points.shape == (F, V, 3) and points.dtype == np.float32 and np.isfinite(points).all()
    assert not any(key.startswith("normals_") for key in default)
    assert default["frame_numbers"].tolist() == FRAMES
    assert default["joint_world"].shape == (F, J, 4, 4) and default["bind_world"].shape == (J, 4, 4)
    assert default["joint_names"].tolist()[0] == "root"


def test_frames_play_on_the_fitted_bone_lengths(default, tmp_path):
    """With a mesh the frames use the bone lengths fitted to it (exported as bone_lengths): every
    joint starts where its parent's bone of that length ends, the joint angles are the parse
    stage's, and only the arm bones differ from the ASF's."""
    from skinning.asfamc import load_asf

    sk = load_asf(ASF)
    lengths, world = default["bone_lengths"], default["joint_world"]
    scale = np.linalg.norm(world[0, 0, :3, 0])                       # the alignment's uniform scale
    parents = default["parents"]
    for j in range(1, 31):
        p = parents[j]
        if p > 0:
            np.testing.assert_allclose(np.linalg.norm(world[:, j, :3, 3] - world[:, p, :3, 3], axis=1),
                                       lengths[p], rtol=1e-9)      # with a mesh every length is in mesh units
    assert str(default["length_unit"]) == "mesh"
    np.testing.assert_allclose(float(default["metres_per_unit"]), sk.metres_per_unit / scale, rtol=1e-12)
    changed = {sk.names[j] for j in np.flatnonzero(np.abs(lengths / scale - sk.lengths) > 1e-9)}
    assert changed and all(n[1:] in ("humerus", "radius", "wrist", "hand", "fingers", "thumb") for n in changed)
    plain = export(tmp_path / "keep.npz", bind=("--limbs", "keep"))
    plain_scale = np.linalg.norm(plain["joint_world"][0, 0, :3, 0])
    np.testing.assert_allclose(plain["bone_lengths"], plain_scale * sk.lengths, rtol=1e-12)
    # Relative rotations parent -> child are the motion's, whatever the lengths.
    relative = np.linalg.inv(world[:, parents[1:], :3, :3]) @ world[:, 1:, :3, :3]
    plain_relative = np.linalg.inv(plain["joint_world"][:, parents[1:], :3, :3]) @ plain["joint_world"][:, 1:, :3, :3]
    np.testing.assert_allclose(relative, plain_relative, atol=1e-9)


def reference_lbs(rest, joints, weights, joint_world, bind_world):
    """v' = sum_k w_k T_k v per vertex, T_j = joint_world_j @ inv(bind_world_j): (F, V, 3) float64."""
    transforms = joint_world @ np.linalg.inv(bind_world)[None]             # F x J x 4 x 4
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)   # V x 4
    out = np.zeros((len(joint_world), len(rest), 3))
    for k in range(joints.shape[1]):
        T = transforms[:, joints[:, k]]                                    # F x V x 4 x 4
        out += weights[None, :, k, None] * np.einsum("fvij,vj->fvi", T, homogeneous)[..., :3]
    return out


def test_exported_lbs_matches_an_independent_lbs(default):
    expected = reference_lbs(default["rest_vertices"], default["influence_joints"], default["influence_weights"],
                             default["joint_world"], default["bind_world"])
    np.testing.assert_allclose(default["vertices_lbs"], expected, rtol=0, atol=1e-4)
    # The mesh moves: the walk is not the bind pose.
    assert np.abs(expected - default["rest_vertices"]).max() > 0.05


def test_rigidly_bound_vertices_agree_between_lbs_and_dqbs(default):
    """A vertex with one influence moves rigidly with its bone, whatever the blending."""
    rigid = default["influence_weights"][:, 0] == 1.0
    assert rigid.sum() > 1000
    np.testing.assert_allclose(default["vertices_dqbs"][:, rigid], default["vertices_lbs"][:, rigid],
                               rtol=0, atol=1e-4)


def test_skin_one_method_writes_only_that_method(tmp_path):
    data = export(tmp_path / "dq.npz", skin=("--method", "dqbs"))
    assert "vertices_dqbs" in data and "vertices_lbs" not in data
    assert not any(key.startswith("normals_") for key in data)


def check_unit_normals(data):
    V = len(data["rest_vertices"])
    for method in ("lbs", "dqbs"):
        normals = data[f"normals_{method}"]
        assert normals.shape == (len(FRAMES), V, 3) and normals.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, rtol=0, atol=1e-5)


def test_skin_normals_are_unit_length(tmp_path):
    check_unit_normals(export(tmp_path / "n.npz", skin=("--normals",)))


def test_export_normals_are_unit_length(tmp_path):
    result = run(*PARSE, "bind", BODY, "skin", "export", "npz", tmp_path / "n.npz", "--normals")
    assert result.exit_code == 0, result.output
    with np.load(tmp_path / "n.npz", allow_pickle=False) as data:
        check_unit_normals({key: data[key] for key in data.files})


def test_saved_weights_reproduce_the_skinning(tmp_path, default):
    weights = tmp_path / "W.npz"
    first = export(tmp_path / "a.npz", bind=("--save-weights", weights))
    assert weights.exists()
    second = export(tmp_path / "b.npz", bind=("--weights", weights))
    np.testing.assert_array_equal(second["vertices_lbs"], first["vertices_lbs"])
    np.testing.assert_array_equal(first["vertices_lbs"], default["vertices_lbs"])
    np.testing.assert_allclose(second["influence_weights"], first["influence_weights"], rtol=0, atol=1e-15)


def test_weights_saved_for_other_bone_lengths_are_refused(tmp_path):
    """Weights saved with the ASF's arm lengths (--limbs keep) do not fit the default binding's
    fitted arms: a one-line error naming the bones and --limbs, exit 1, nothing written. The same
    file loads with --limbs keep and with the lengths in ASF units (they are recorded in metres);
    a file that does not record them (another tool's, an older mocapskin's) loads with a warning
    and is saved again without them (nothing is vouched for that was not known)."""
    weights = tmp_path / "keep.npz"
    export(tmp_path / "a.npz", bind=("--limbs", "keep", "--save-weights", weights))
    with np.load(weights, allow_pickle=False) as data:
        assert data["bone_metres"].shape == (31,)
        unrecorded = {key: data[key] for key in ("joint_names", "influence_joints", "influence_weights")}
    result = CliRunner().invoke(cli, [*PARSE, "bind", BODY, "--weights", str(weights), "skin", "export", "npz",
                                      str(tmp_path / "x.npz")])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "weights made for other bone lengths" in lines[0] and "humerus" in lines[0]
    assert "--limbs" in lines[0]
    assert not (tmp_path / "x.npz").exists()
    export(tmp_path / "b.npz", bind=("--limbs", "keep", "--weights", weights))
    in_asf_units = run("parse", ASF, WALK, "--frames", "1:40:3", "--units", "asf", "bind", BODY, "--limbs", "keep",
                       "--weights", weights)
    assert in_asf_units.exit_code == 0, in_asf_units.output
    np.savez(tmp_path / "other.npz", **unrecorded)
    again = tmp_path / "again.npz"
    result = run(*PARSE, "bind", BODY, "--weights", tmp_path / "other.npz", "--save-weights", again)
    assert result.exit_code == 0 and "warning:" in result.output and "--limbs keep" in result.output
    with np.load(again, allow_pickle=False) as data:
        assert "bone_metres" not in data.files


def test_long_smoothing_shows_a_progress_bar():
    result = CliRunner().invoke(cli, ["--progress", *PARSE, "bind", BODY, "--smooth", "50"])
    assert result.exit_code == 0, result.output
    assert "bind: smoothing" in result.output          # (click draws only the label off a terminal)
    quiet = CliRunner().invoke(cli, ["--progress", *PARSE, "bind", BODY])           # 2 rounds: no bar
    assert quiet.exit_code == 0 and "smoothing" not in quiet.output


def test_limbs_fit_needs_auto_alignment():
    result = CliRunner().invoke(cli, [*PARSE, "bind", BODY, "--align", "none", "--limbs", "fit"])
    assert result.exit_code == 1 and "--limbs fit needs --align auto" in result.output


def test_chunking_does_not_change_the_results(tmp_path, default):
    chunked = export(tmp_path / "c.npz", skin=("--chunk-frames", "4"))
    assert set(chunked) == set(default)
    for key in default:
        if default[key].dtype == np.float64:   # forward kinematics batched differently: last-bit differences
            np.testing.assert_allclose(chunked[key], default[key], rtol=0, atol=1e-12, err_msg=key)
        else:
            np.testing.assert_array_equal(chunked[key], default[key], err_msg=key)


ORDER_ERRORS = [
    ([*PARSE, "skin", "export", "npz", "{tmp}/x.npz"], "'skin' needs a bound mesh: put 'bind MESH' after 'parse'"),
    (["bind", BODY, "skin", "export", "npz", "{tmp}/x.npz"], "'bind' needs a motion: put 'parse ASF AMC' before it"),
    ([*PARSE, "export", "npz", "{tmp}/x.npz", "bind", BODY], "'bind' cannot follow 'export npz'"),
    ([*PARSE, "bind", BODY, "bind", BODY], "'bind' appears twice"),
    ([*PARSE, "bind", BODY, "render", "{tmp}/x.mp4"], "'render {tmp}/x.mp4' needs skinned frames: put 'skin'"),
    ([*PARSE, "metrics", "{tmp}/m"], "needs skinned frames: put 'bind MESH skin' before it"),
    (["info", ASF, *PARSE], "'info' runs on its own"),
]


@pytest.mark.parametrize("args,message", ORDER_ERRORS)
def test_stage_order_is_a_usage_error_found_before_any_work(tmp_path, args, message):
    """Exit 2 with one line, before parse (a missing ASF would be found by parse: it is not)."""
    args = [a.format(tmp=tmp_path) for a in args]
    args = [str(tmp_path / "missing.asf") if a == str(ASF) else a for a in args]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert message.format(tmp=tmp_path) in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    assert not list(tmp_path.iterdir())


ERRORS = [
    ([*PARSE, "bind", "{tmp}/missing.obj", "skin", "export", "npz", "{tmp}/x.npz"], "missing.obj: cannot read file"),
    ([*PARSE, "bind", "{tmp}/empty.glb", "skin", "export", "npz", "{tmp}/x.npz"],
     "empty.glb: empty file (expected a mesh in GLB format)"),
    ([*PARSE, "bind", BODY, "--weights", "{tmp}/small.npz", "skin", "export", "npz", "{tmp}/x.npz"],
     "weights for 100 vertices, the mesh has 16478"),
    ([*PARSE, "bind", BODY, "--scale", "1e-200", "skin", "export", "npz", "{tmp}/x.npz"],
     "no bone of the bind pose has a length"),
    ([*PARSE, "bind", BODY, "--scale", "1e160", "skin", "export", "npz", "{tmp}/x.npz"], "not finite"),
]


@pytest.mark.parametrize("args,message", ERRORS)
def test_errors_are_one_line_with_exit_1(tmp_path, args, message):
    names = np.array(["root", "lfemur"])
    np.savez(tmp_path / "small.npz", joint_names=names, influence_joints=np.ones((100, 1), dtype=np.int64),
             influence_weights=np.ones((100, 1)))
    (tmp_path / "empty.glb").write_bytes(b"")
    result = CliRunner().invoke(cli, [a.format(tmp=tmp_path) for a in args])
    assert result.exit_code == 1, result.output
    assert message in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    assert not (tmp_path / "x.npz").exists()


def test_bad_offset_is_a_usage_error():
    result = CliRunner().invoke(cli, [*PARSE, "bind", BODY, "--offset", "1,2"])
    assert result.exit_code == 2 and "--offset" in result.output and "X,Y,Z" in result.output


def test_bind_and_skin_help_have_examples():
    for stage in ("bind", "skin"):
        result = run(stage, "--help")
        assert result.exit_code == 0 and "Example" in result.output
