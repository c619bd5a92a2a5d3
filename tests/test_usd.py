"""export usd: the stage read back with pxr.Usd against the input's faces (a plain parse of the OBJ's f
lines), the skinned vertices of an npz of the same chain, the clip's time codes and fps, the skeleton's
hierarchy; with --skel, the USD's own joints, weights and animation skinned in numpy (a plain loop of
the LBS formula, quaternions turned into matrices by hand) against the project's LBS."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli
from skinning.exchange import rigs

from conftest import MESHES, SAMPLES, cmu_path, coloured_body, matrix_of_quat

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, UsdSkel  # noqa: E402

ASF, WALK, BODY = str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"), str(SAMPLES / "body.obj")
SAMPLE_FRAMES = "1:40:3"           # 13 frames: AMC numbers 1, 4, ..., 37
METRES_TOLERANCE = 1e-5


def ok(*args):
    result = CliRunner().invoke(cli, ["-q"] + [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def obj_faces(path):
    """(counts, vertex indices, uv indices or None) of an OBJ's f lines, 0-based: a plain parse."""
    counts, vertices, uvs = [], [], []
    with open(path) as handle:
        for line in handle:
            if line.startswith("f "):
                corners = line.split()[1:]
                counts.append(len(corners))
                for corner in corners:
                    parts = corner.split("/")
                    vertices.append(int(parts[0]) - 1)
                    uvs.append(int(parts[1]) - 1 if len(parts) > 1 and parts[1] else -1)
    uvs = np.array(uvs)
    return np.array(counts), np.array(vertices), None if (uvs < 0).all() else uvs


def obj_uvs(path):
    with open(path) as handle:
        return np.array([[float(v) for v in line.split()[1:3]] for line in handle if line.startswith("vt ")])


def usd_lbs(stage, rig_path, time):
    """Skin the rig mesh at ``time`` from the file's own data: joints (parents from the paths),
    bindTransforms, the animation's translations and rotations, the mesh's jointIndices/Weights."""
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(f"{rig_path}/skeleton"))
    animation = UsdSkel.Animation(stage.GetPrimAtPath(f"{rig_path}/motion"))
    joints = [str(j) for j in skeleton.GetJointsAttr().Get()]
    assert [str(j) for j in animation.GetJointsAttr().Get()] == joints
    parents = [joints.index(j.rsplit("/", 1)[0]) if "/" in j else -1 for j in joints]
    bind = np.array(skeleton.GetBindTransformsAttr().Get(), dtype=np.float64).transpose(0, 2, 1)   # row -> column
    translations = np.array(animation.GetTranslationsAttr().Get(time), dtype=np.float64)
    rotations = animation.GetRotationsAttr().Get(time)
    world = np.zeros((len(joints), 4, 4))
    for j, parent in enumerate(parents):
        local = np.eye(4)
        q = rotations[j]
        local[:3, :3] = matrix_of_quat(q.GetReal(), *q.GetImaginary())
        local[:3, 3] = translations[j]
        world[j] = local if parent < 0 else world[parent] @ local
    skinning = world @ np.linalg.inv(bind)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"{rig_path}/mesh"))
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    K = binding.GetJointIndicesPrimvar().GetElementSize()
    index = np.array(binding.GetJointIndicesPrimvar().Get()).reshape(-1, K)
    weight = np.array(binding.GetJointWeightsPrimvar().Get(), dtype=np.float64).reshape(-1, K)
    assert np.allclose(np.array(binding.GetGeomBindTransformAttr().Get()), np.eye(4))
    rest = np.array(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)
    out = np.zeros_like(rest)
    for k in range(K):
        out += weight[:, k, None] * np.einsum("vij,vj->vi", skinning[index[:, k]], homogeneous)[:, :3]
    return out, joints, parents


def usdskel_lbs(stage, rig_path, time):
    """The rig mesh at ``time`` as USD's own UsdSkel skins it (what a DCC's importer computes)."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(rig_path))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    (binding,) = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(binding.GetSkeleton())
    (target,) = binding.GetSkinningTargets()
    points = UsdGeom.Mesh(target.GetPrim()).GetPointsAttr().Get()
    assert target.ComputeSkinnedPoints(query.ComputeSkinningTransforms(time), points, time)
    return np.array(points, dtype=np.float64)


def check_stage(path, npz_path, mesh_path, methods, skel, frames_to_check):
    """Everything the issue asks of a USD file, against the npz of the same chain."""
    data = np.load(npz_path, allow_pickle=False)
    numbers = data["frame_numbers"]
    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim().GetPath()
    assert stage.GetTimeCodesPerSecond() == pytest.approx(float(data["fps"]))
    assert stage.GetFramesPerSecond() == pytest.approx(float(data["fps"]))
    assert stage.GetStartTimeCode() == numbers[0] and stage.GetEndTimeCode() == numbers[-1]
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(float(data["metres_per_unit"]))
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    counts, vertices, uv_index = obj_faces(mesh_path)
    for k, method in enumerate(methods):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(root.AppendChild(method)))
        assert np.array_equal(np.array(mesh.GetFaceVertexCountsAttr().Get()), counts)
        assert np.array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get()), vertices)
        assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
        points = mesh.GetPointsAttr()
        assert points.GetTimeSamples() == [float(n) for n in numbers]
        for f in frames_to_check:
            got = np.array(points.Get(float(numbers[f])), dtype=np.float32)
            assert np.array_equal(got, data[f"vertices_{method}"][f]), (method, numbers[f])
        f = frames_to_check[-1]
        extent = np.array(mesh.GetExtentAttr().Get(float(numbers[f])))
        skinned = data[f"vertices_{method}"][f]
        assert np.array_equal(extent, np.stack([skinned.min(axis=0), skinned.max(axis=0)]))
        visible = UsdGeom.Imageable(mesh).ComputeVisibility(float(numbers[len(numbers) // 2]))
        assert visible == ("inherited" if k == 0 and not skel else "invisible")      # one prim shows
        if uv_index is not None:
            st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
            assert st.GetInterpolation() == "faceVarying"
            assert np.array_equal(np.array(st.GetIndices()), uv_index)
            assert np.allclose(np.array(st.Get()), obj_uvs(mesh_path), atol=1e-6)
    if not skel:
        return stage
    rig = root.AppendChild("rig")
    tolerance = METRES_TOLERANCE / float(data["metres_per_unit"])
    for f in frames_to_check:
        skinned, joints, parents = usd_lbs(stage, rig, float(numbers[f]))
        assert np.abs(skinned - data["vertices_lbs"][f]).max() < tolerance, numbers[f]
        assert np.abs(usdskel_lbs(stage, rig, float(numbers[f])) - data["vertices_lbs"][f]).max() < tolerance
    assert len(joints) == len(data["joint_names"])
    assert parents == list(data["parents"])
    names = UsdSkel.Skeleton(stage.GetPrimAtPath(rig.AppendChild("skeleton"))).GetJointNamesAttr().Get()
    assert list(names) == list(data["joint_names"])
    assert [j.rsplit("/", 1)[-1] for j in joints] == list(data["joint_names"])    # CMU names are identifiers
    return stage


def test_sample_usd_with_skel_reads_back(tmp_path):
    ok("parse", ASF, WALK, "--frames", SAMPLE_FRAMES, "bind", BODY, "skin", "--normals",
       "export", "usd", tmp_path / "walk.usdc", "--skel", "export", "npz", tmp_path / "walk.npz",
       "export", "usd", tmp_path / "walk.usda")
    stage = check_stage(tmp_path / "walk.usdc", tmp_path / "walk.npz", BODY, ("lbs", "dqbs"), True, [0, 6, 12])
    data = np.load(tmp_path / "walk.npz")
    normals = UsdGeom.Mesh(stage.GetPrimAtPath("/walk/dqbs")).GetNormalsAttr()
    assert np.array_equal(np.array(normals.Get(float(data["frame_numbers"][5])), dtype=np.float32),
                          data["normals_dqbs"][5])
    # with --skel the rig shows, the baked meshes are hidden
    assert UsdGeom.Imageable(stage.GetPrimAtPath("/walk/rig/mesh")).ComputeVisibility(1.0) == "inherited"
    with open(tmp_path / "walk.usdc", "rb") as handle:
        assert handle.read(8) == b"PXR-USDC"
    with open(tmp_path / "walk.usda") as handle:
        assert handle.readline().startswith("#usda")
    check_stage(tmp_path / "walk.usda", tmp_path / "walk.npz", BODY, ("lbs", "dqbs"), False, [3])
    assert sorted(os.listdir(tmp_path)) == ["walk.npz", "walk.usda", "walk.usdc"]     # no temporaries left


@pytest.mark.slow
def test_real_clip_and_mesh_usd_with_skel(tmp_path):
    mesh = MESHES / "makehuman_body.obj"
    if not mesh.exists():
        pytest.skip(f"{mesh} not available")
    ok("parse", cmu_path("09.asf"), cmu_path("09_12.amc"), "--frames", "1:1918:60", "bind", mesh, "skin",
       "export", "usd", tmp_path / "run.usd", "--skel", "export", "npz", tmp_path / "run.npz")
    check_stage(tmp_path / "run.usd", tmp_path / "run.npz", mesh, ("lbs", "dqbs"), True, [0, 16, 31])


@pytest.mark.slow
def test_bvh_clip_usd_with_skel(tmp_path):
    """A BVH skeleton (other joint names, another hierarchy) through the same checks."""
    mesh, bvh = MESHES / "makehuman_body.obj", MESHES.parent / "bvh" / "131_01.bvh"
    if not (mesh.exists() and bvh.exists()):
        pytest.skip("../shared/data absent")
    ok("parse", bvh, "--frames", "1:400:20", "bind", mesh, "skin",
       "export", "usd", tmp_path / "bvh.usdc", "--skel", "export", "npz", tmp_path / "bvh.npz")
    check_stage(tmp_path / "bvh.usdc", tmp_path / "bvh.npz", mesh, ("lbs", "dqbs"), True, [0, 19])


def test_usd_joint_paths_are_sanitised_deterministically():
    names = ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine", "1st bone", "mixamorig:Spine"]
    parents = [-1, 0, 0, 1, 0]
    assert rigs.usd_joint_paths(names, parents) == [
        "mixamorig_Hips", "mixamorig_Hips/mixamorig_Spine", "mixamorig_Hips/mixamorig_Spine_2",
        "mixamorig_Hips/mixamorig_Spine/_1st_bone", "mixamorig_Hips/mixamorig_Spine_3"]
    for path in rigs.usd_joint_paths(names, parents):
        assert pxr.Sdf.Path.IsValidPathString(path)


def test_usd_errors_are_one_line(tmp_path):
    skin = ["parse", ASF, WALK, "--frames", "1:4", "bind", BODY, "skin"]
    result = CliRunner().invoke(cli, ["-q", *skin, "export", "usd", str(tmp_path / "a.usdz")])
    assert result.exit_code == 1 and result.output.startswith("Error: ") and ".usdz" in result.output
    result = CliRunner().invoke(cli, ["-q", *skin, "export", "pc2", str(tmp_path / "a.pc2"), "--skel"])
    assert result.exit_code == 2 and "--skel" in result.output
    (tmp_path / "b.usdc").write_bytes(b"old")
    result = CliRunner().invoke(cli, ["-q", *skin, "export", "usd", str(tmp_path / "b.usdc")])
    assert result.exit_code == 1 and "already exists" in result.output
    assert (tmp_path / "b.usdc").read_bytes() == b"old"


def test_a_failed_usd_export_leaves_nothing(tmp_path, monkeypatch):
    from skinning.exchange.usd import UsdSink

    calls = []

    def failing(self, chunk):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return original(self, chunk)

    original = UsdSink.write
    monkeypatch.setattr(UsdSink, "write", failing)
    result = CliRunner().invoke(cli, ["-q", "parse", ASF, WALK, "--frames", "1:20", "bind", BODY, "skin",
                                      "--chunk-frames", "4", "export", "usd", str(tmp_path / "c.usdc")])
    assert result.exit_code == 1 and "No space left" in result.output and len(calls) == 2
    assert os.listdir(tmp_path) == []


@pytest.fixture
def full_disk(tmp_path):
    """A 2 MB tmpfs (mounting needs root and a kernel that lets this process mount: else skip)."""
    folder = tmp_path / "full"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(folder)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


@pytest.mark.parametrize("name", ["a.usdc", "a.usda"])
def test_a_full_disk_is_named_as_such(full_disk, name):
    """pxr's own message on a full disk names an internal function ("Corrupt asset", "Could not
    close"); the error says what happened, and nothing is left."""
    result = CliRunner().invoke(cli, ["-q", "parse", ASF, WALK, "--frames", "1:40", "bind", BODY, "skin",
                                      "export", "usd", str(full_disk / name)])
    errors = [line for line in result.output.splitlines() if line.startswith("Error")]
    assert result.exit_code == 1 and len(errors) == 1 and "No space left on device" in errors[0], result.output
    assert os.listdir(full_disk) == []


@pytest.mark.parametrize("V", [1, 7, 1024, 2500])
def test_frame_bounds_compiled_and_numpy_equal_a_plain_min_max(V):
    from skinning.geometry import frame_bounds

    points = np.random.default_rng(V).normal(size=(5, V, 3)).astype(np.float32)
    expected = np.stack([points.min(axis=1), points.max(axis=1)], axis=1)
    assert np.array_equal(frame_bounds(points), expected)
    assert np.array_equal(frame_bounds(points, backend="numpy"), expected)


def test_an_objs_vertex_colours_become_display_colours(tmp_path):
    coloured, colours = coloured_body(tmp_path)
    ok("parse", ASF, WALK, "--frames", "1:9:4", "bind", coloured, "skin", "export", "usd", tmp_path / "c.usda",
       "--skel")
    stage = Usd.Stage.Open(str(tmp_path / "c.usda"))
    for path in ("/walk/lbs", "/walk/dqbs", "/walk/rig/mesh"):
        primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar("displayColor")
        assert primvar.GetInterpolation() == UsdGeom.Tokens.vertex, path
        np.testing.assert_array_equal(np.array(primvar.Get(), dtype=np.float32), colours.astype(np.float32))
