"""export gltf: the Khronos glTF Validator's report (0 errors), the file read back with pygltflib and its
own joints, inverse bind matrices, weights and animation samples skinned in numpy (node transforms
composed by hand, quaternions turned into matrices by a written-out formula) against the project's LBS
of an npz of the same chain, and trimesh loading it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import cli

from conftest import MESHES, ROOT, SAMPLES, cmu_path, coloured_body, matrix_of_quat

pygltflib = pytest.importorskip("pygltflib")

ASF, WALK, BODY = str(SAMPLES / "sample.asf"), str(SAMPLES / "walk.amc"), str(SAMPLES / "body.obj")
METRES_TOLERANCE = 1e-5
VALIDATOR = ROOT / "tools" / "validate_gltf.js"
COMPONENTS = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def ok(*args):
    result = CliRunner().invoke(cli, ["-q"] + [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def validator_missing() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed (make gltf-validator, or apt-get install nodejs)"
    if not (ROOT / ".node" / "node_modules" / "gltf-validator").is_dir():
        found = subprocess.run(["node", "-e", "require('gltf-validator')"], capture_output=True, timeout=60)
        if found.returncode:
            return "the npm package gltf-validator is not installed (make gltf-validator)"
    return None


def validate(path) -> dict:
    """The validator's report; skips without node/the package, except in CI
    (MOCAPSKIN_REQUIRE_GLTF_VALIDATOR=1, set by .ci/run), where that is a failure."""
    missing = validator_missing()
    if missing:
        if os.environ.get("MOCAPSKIN_REQUIRE_GLTF_VALIDATOR"):
            raise RuntimeError(f"MOCAPSKIN_REQUIRE_GLTF_VALIDATOR is set but {missing}")
        pytest.skip(missing)
    run = subprocess.run(["node", str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def accessor(gltf, index) -> np.ndarray:
    """An accessor's data as a numpy array, read from the file's buffer."""
    a = gltf.accessors[index]
    view = gltf.bufferViews[a.bufferView]
    dtype = np.dtype(COMPONENTS[a.componentType])
    width = WIDTH[a.type]
    start = (view.byteOffset or 0) + (a.byteOffset or 0)
    data = np.frombuffer(gltf.binary_blob(), dtype=dtype, count=a.count * width, offset=start)
    return data.reshape(a.count, width) if width > 1 else data


def trs(translation, rotation, scale):
    M = np.eye(4)
    x, y, z, w = rotation or [0, 0, 0, 1]          # glTF stores x, y, z, w
    M[:3, :3] = matrix_of_quat(w, x, y, z) * np.asarray(scale or [1, 1, 1])[None, :]
    M[:3, 3] = translation or [0, 0, 0]
    return M


def gltf_lbs(gltf, frame):
    """Skin the file's mesh at sample ``frame`` of its animation from the file's own data.

    Returns (skinned positions (V', 3), rest positions (V', 3))."""
    animated = {}
    for channel in gltf.animations[0].channels:
        sampler = gltf.animations[0].samplers[channel.sampler]
        animated[(channel.target.node, channel.target.path)] = accessor(gltf, sampler.output)[frame]
    parent = {c: n for n, node in enumerate(gltf.nodes) for c in (node.children or [])}

    def world(n):
        node = gltf.nodes[n]
        t = animated.get((n, "translation"), node.translation)
        r = animated.get((n, "rotation"), node.rotation)
        local = trs(list(t) if t is not None else None, list(r) if r is not None else None, node.scale)
        return local if n not in parent else world(parent[n]) @ local

    skin = gltf.skins[0]
    ibm = accessor(gltf, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)   # column-major
    joint_matrices = np.stack([world(n) for n in skin.joints]) @ ibm
    primitive = gltf.meshes[0].primitives[0]
    positions = accessor(gltf, primitive.attributes.POSITION).astype(np.float64)
    groups = [g for g in range(4) if getattr(primitive.attributes, f"JOINTS_{g}", None) is not None]
    joints = np.concatenate([accessor(gltf, getattr(primitive.attributes, f"JOINTS_{g}")) for g in groups], axis=1)
    weights = np.concatenate([accessor(gltf, getattr(primitive.attributes, f"WEIGHTS_{g}")) for g in groups],
                             axis=1).astype(np.float64)
    homogeneous = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
    out = np.zeros_like(positions)
    for k in range(joints.shape[1]):
        out += weights[:, k, None] * np.einsum("vij,vj->vi", joint_matrices[joints[:, k]], homogeneous)[:, :3]
    return out, positions


def units_node(gltf):
    """The transform the file puts above the joints (mesh units to metres, Y up)."""
    node = next(n for n in gltf.nodes if n.name == "mocapskin_units")
    return trs(node.translation, node.rotation, node.scale)


def check_gltf(path, npz_path, frames_to_check):
    data = np.load(npz_path, allow_pickle=False)
    report = validate(path)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    gltf = pygltflib.GLTF2().load(str(path))
    if gltf.buffers[0].uri:                       # .gltf with an embedded buffer
        gltf.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
    times = accessor(gltf, gltf.animations[0].samplers[0].input)
    numbers = data["frame_numbers"]
    assert np.allclose(times, (numbers - numbers[0]) / float(data["fps"]), atol=1e-6)
    assert [gltf.nodes[n].name for n in gltf.skins[0].joints] == list(data["joint_names"])
    for sampler in gltf.animations[0].samplers:        # q and -q alike, but players interpolate: no sign flips
        q = accessor(gltf, sampler.output)
        if q.shape[1] == 4:
            assert (np.einsum("fi,fi->f", q[1:], q[:-1]) > 0).all()
    rest = data["rest_vertices"]
    C = units_node(gltf)
    metres = np.cbrt(np.linalg.det(C[:3, :3]))
    assert metres == pytest.approx(float(data["metres_per_unit"]))
    for f in frames_to_check:
        skinned, positions = gltf_lbs(gltf, f)
        # the glTF vertex of each input vertex: the same rest position (a split vertex at a UV seam
        # appears once per UV, every copy skinned alike)
        lookup = {tuple(p): i for i, p in enumerate(np.asarray(rest, dtype=np.float32))}
        source = np.array([lookup[tuple(p)] for p in positions.astype(np.float32)])
        expected = (C[:3, :3] @ data["vertices_lbs"][f][source].astype(np.float64).T).T + C[:3, 3]
        assert np.abs(skinned - expected).max() < METRES_TOLERANCE, numbers[f]
    return gltf, report


def test_sample_gltf_validates_and_skins_as_the_project(tmp_path):
    ok("parse", ASF, WALK, "--frames", "1:360:7", "bind", BODY, "skin", "--method", "lbs", "--chunk-frames", "5",
       "export", "gltf", tmp_path / "walk.glb", "export", "gltf", tmp_path / "walk.gltf",
       "export", "npz", tmp_path / "walk.npz")
    check_gltf(tmp_path / "walk.glb", tmp_path / "walk.npz", [0, 25, 51])
    check_gltf(tmp_path / "walk.gltf", tmp_path / "walk.npz", [40])
    import trimesh

    scene = trimesh.load(tmp_path / "walk.glb")
    geometry = list(scene.geometry.values())
    assert len(geometry) == 1 and len(geometry[0].faces) == 32952


def test_gltf_needs_a_binding_not_skin(tmp_path):
    ok("parse", ASF, WALK, "--frames", "1:30", "bind", BODY, "export", "gltf", tmp_path / "a.glb")
    assert (tmp_path / "a.glb").stat().st_size > 0
    result = CliRunner().invoke(cli, ["-q", "parse", ASF, WALK, "--frames", "1:3", "bind", BODY, "skin", "--method",
                                      "dqbs", "export", "gltf", str(tmp_path / "c.glb")])
    assert result.exit_code == 0 and "warning: " in result.output and "LBS" in result.output
    result = CliRunner().invoke(cli, ["-q", "parse", ASF, WALK, "export", "gltf", str(tmp_path / "b.glb")])
    assert result.exit_code == 2 and "bind MESH" in result.output
    assert not (tmp_path / "b.glb").exists()


@pytest.mark.slow
def test_real_clip_and_mesh_gltf(tmp_path):
    mesh = MESHES / "makehuman_body.obj"
    if not mesh.exists():
        pytest.skip(f"{mesh} not available")
    ok("parse", cmu_path("09.asf"), cmu_path("09_12.amc"), "--frames", "1:1918:30", "bind", mesh, "skin",
       "--method", "lbs", "export", "gltf", tmp_path / "run.glb", "export", "npz", tmp_path / "run.npz")
    gltf, _ = check_gltf(tmp_path / "run.glb", tmp_path / "run.npz", [0, 33, 63])
    primitive = gltf.meshes[0].primitives[0]
    assert primitive.attributes.TEXCOORD_0 is not None
    assert gltf.accessors[primitive.attributes.POSITION].count > 13380    # split at the UV seams
    import trimesh

    assert len(trimesh.load(tmp_path / "run.glb").geometry) == 1


def test_a_gltf_mesh_keeps_its_metres_and_an_obj_takes_the_captures(tmp_path):
    """glTF states its unit (metres): the quaternius GLB, 1.82 m tall, was declared at 0.82 m per
    unit (the capture's 1.49 m subject over the mesh), so USD and glTF importers showed it 1.49 m
    tall. The same body as OBJ (no unit) still takes the capture's size. Read back with pxr and
    pygltflib."""
    pxr = pytest.importorskip("pxr")
    glb, obj = MESHES / "quaternius_superhero_male.glb", MESHES / "quaternius_superhero_male_body.obj"
    if not (glb.exists() and obj.exists()):
        pytest.skip("../shared is absent")
    declared = {}
    for name, mesh in (("glb", glb), ("obj", obj)):
        ok("parse", cmu_path("09.asf"), cmu_path("09_06.amc"), "--frames", "1:20", "bind", mesh, "skin",
           "--method", "lbs", "export", "usd", tmp_path / f"{name}.usda", "export", "gltf", tmp_path / f"{name}.glb",
           "export", "npz", tmp_path / f"{name}.npz")
        stage = pxr.Usd.Stage.Open(str(tmp_path / f"{name}.usda"))
        gltf = pygltflib.GLTF2().load(str(tmp_path / f"{name}.glb"))
        units = next(n for n in gltf.nodes if n.name == "mocapskin_units")
        with np.load(tmp_path / f"{name}.npz") as archive:
            declared[name] = (pxr.UsdGeom.GetStageMetersPerUnit(stage), (units.scale or [1.0])[0],
                              float(archive["metres_per_unit"]))
    assert declared["glb"] == (1.0, 1.0, 1.0)
    usd, scale, npz = declared["obj"]
    assert usd == pytest.approx(npz) and scale == pytest.approx(npz) and not 0.95 < npz < 1.05


def test_a_z_up_mesh_plays_y_up(tmp_path):
    """The sample body turned Z up (x, y, z) -> (x, -z, y): its glTF shows the same as the Y-up one
    (with 6 influences: JOINTS_1 / WEIGHTS_1 too)."""
    with open(BODY) as source, open(tmp_path / "bodyz.obj", "w") as turned:
        for line in source:
            if line.startswith(("v ", "vn ")):
                tag, x, y, z = line.split()
                line = f"{tag} {x} {-float(z)!r} {y}\n"
            turned.write(line)
    shown = {}
    for name, mesh in (("y", BODY), ("z", tmp_path / "bodyz.obj")):
        ok("parse", ASF, WALK, "--frames", "1:100:9", "bind", mesh, "--influences", "6", "skin", "--method", "lbs",
           "export", "gltf", tmp_path / f"{name}.glb", "export", "npz", tmp_path / f"{name}.npz")
        gltf, _ = check_gltf(tmp_path / f"{name}.glb", tmp_path / f"{name}.npz", [7])
        shown[name] = gltf_lbs(gltf, 7)[0]
        assert gltf.meshes[0].primitives[0].attributes.JOINTS_1 is not None
    assert np.abs(shown["z"] - shown["y"]).max() < METRES_TOLERANCE


@pytest.mark.slow
def test_bvh_clip_gltf(tmp_path):
    """A BVH skeleton (other joint names, another hierarchy) through the same checks."""
    mesh, bvh = MESHES / "makehuman_body.obj", MESHES.parent / "bvh" / "131_01.bvh"
    if not (mesh.exists() and bvh.exists()):
        pytest.skip("../shared/data absent")
    ok("parse", bvh, "--frames", "1:400:20", "bind", mesh, "skin", "--method", "lbs",
       "export", "gltf", tmp_path / "bvh.glb", "export", "npz", tmp_path / "bvh.npz")
    check_gltf(tmp_path / "bvh.glb", tmp_path / "bvh.npz", [0, 19])


def test_the_library_order_check_asks_gltf_for_a_binding_only():
    from skinning import sinks
    from skinning.errors import MocapskinError
    from skinning.exchange.formats import ExportOptions
    from skinning.exchange.gltf import GltfSink

    sink = GltfSink("gltf", ExportOptions(path="a.glb"))
    with pytest.raises(MocapskinError, match="bind MESH"):
        sinks.check_order([sink], has_binding=False, methods=())
    sinks.check_order([sink], has_binding=True, methods=())


def test_an_objs_vertex_colours_become_color_0(tmp_path):
    """COLOR_0 (float RGB) follows each glTF vertex's input vertex; the validator accepts it."""
    from skinning.exchange.gltf import split_vertices
    from skinning.exchange.obj import read_obj

    coloured, colours = coloured_body(tmp_path)
    ok("parse", ASF, WALK, "--frames", "1:30:7", "bind", coloured, "skin", "--method", "lbs",
       "export", "gltf", tmp_path / "c.glb", "export", "npz", tmp_path / "c.npz")
    check_gltf(tmp_path / "c.glb", tmp_path / "c.npz", [0, 3])
    gltf = pygltflib.GLTF2().load(str(tmp_path / "c.glb"))
    attributes = gltf.meshes[0].primitives[0].attributes
    source, _, _ = split_vertices(read_obj(coloured))
    np.testing.assert_array_equal(accessor(gltf, attributes.COLOR_0), colours.astype(np.float32)[source])
    np.testing.assert_array_equal(accessor(gltf, attributes.POSITION),
                                  read_obj(coloured).vertices.astype(np.float32)[source])
    plain = tmp_path / "plain.glb"
    ok("parse", ASF, WALK, "--frames", "1:3", "bind", BODY, "export", "gltf", plain)
    assert pygltflib.GLTF2().load(str(plain)).meshes[0].primitives[0].attributes.COLOR_0 is None


@pytest.mark.parametrize("scale", [[-1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
def test_a_mirroring_node_turns_the_winding(tmp_path, scale):
    """glTF 2.0: a node transform with a negative determinant reverses the winding; baked into
    the vertices, the faces are turned too, so the surface stays outward (positive volume)."""
    import trimesh

    from skinning.exchange.meshes import load_mesh
    from skinning.geometry import signed_volume, triangulate

    body = load_mesh(SAMPLES / "body.obj")
    triangles = triangulate(body.face_offsets, body.face_vertices)
    assert signed_volume(body.vertices, triangles) > 0
    trimesh.Trimesh(body.vertices, triangles, process=False).export(tmp_path / "plain.glb")
    gltf = pygltflib.GLTF2().load(str(tmp_path / "plain.glb"))
    node = gltf.nodes[gltf.scenes[0].nodes[0]]
    node.matrix, node.scale = None, scale
    gltf.save(str(tmp_path / "mirrored.glb"))
    mirrored = load_mesh(tmp_path / "mirrored.glb")
    np.testing.assert_allclose(mirrored.vertices, body.vertices * scale, atol=1e-5)
    volume = signed_volume(mirrored.vertices, triangulate(mirrored.face_offsets, mirrored.face_vertices))
    assert volume == pytest.approx(signed_volume(body.vertices, triangles), rel=1e-4)
