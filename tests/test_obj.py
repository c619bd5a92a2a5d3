"""OBJ reading and writing, triangulation, load_mesh through trimesh, and the real meshes."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from skinning.errors import MocapskinError, ParseError
from skinning.exchange.meshes import load_mesh
from skinning.exchange.obj import format_obj, parse_obj, read_obj, write_obj
from skinning.geometry import triangulate
from skinning.types import Mesh

from conftest import MESHES

# Every feature at once: comments, mtllib/o/g/s/usemtl, v with w and with colours, vt with w,
# vn, every corner form, a quad, a pentagon, negative indices, an inline comment, a continued line.
OBJ = """\
# a test mesh
mtllib test.mtl
o thing
v 0 0 0
v 1 0 0 1.0
v 1 1 0 0.5 0.25 0.125
v 0 1 0
v 0.5 1.5 0 # the roof
vt 0 0
vt 1 0 0
vt 1 1
vt 0 1
vn 0 0 1
vn 0 0 -1
g front
usemtl skin
s 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f 4//2 3//2 \\
  5//2
s off
g back
usemtl cloth
f -5/-4 -2/-1 -1/-2
l 1 2
f 1 2 3 5 4
"""

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def vertex_lines(text):
    return [line for line in text.splitlines() if line.split()[:1] in (["v"], ["vn"])]


def other_lines(text):
    return [line for line in text.splitlines() if line.split()[:1] not in (["v"], ["vn"])]


def test_features_of_the_test_mesh():
    mesh = parse_obj(OBJ, source="test.obj")
    assert mesh.n_vertices == 5 and mesh.source == "test.obj"
    np.testing.assert_array_equal(mesh.vertices[2], [1, 1, 0])  # colours dropped
    np.testing.assert_array_equal(mesh.vertices[4], [0.5, 1.5, 0])  # inline comment ignored
    assert mesh.face_sizes.tolist() == [4, 3, 3, 5]
    assert mesh.face_vertices.tolist() == [0, 1, 2, 3, 3, 2, 4, 0, 3, 4, 0, 1, 2, 4, 3]
    assert mesh.face_uvs.tolist() == [0, 1, 2, 3, -1, -1, -1, 0, 3, 2, -1, -1, -1, -1, -1]
    assert mesh.face_normals.tolist() == [0, 0, 0, 0, 1, 1, 1] + [-1] * 8
    np.testing.assert_array_equal(mesh.uvs, [[0, 0], [1, 0], [1, 1], [0, 1]])
    np.testing.assert_array_equal(mesh.normals, [[0, 0, 1], [0, 0, -1]])
    assert [s[0] for s in mesh.obj_segments] == ["text", "v", "text", "vn", "text"]
    assert mesh.obj_segments[1] == ("v", 0, 5) and mesh.obj_segments[3] == ("vn", 0, 2)
    assert mesh.vertices.dtype == np.float64 and mesh.face_offsets.dtype == np.int64
    assert mesh.face_vertices.dtype == np.int64


def test_segments_with_the_original_lines_recreate_the_file():
    mesh = parse_obj(OBJ)
    lines = OBJ.splitlines(keepends=True)
    v = [line for line in lines if line.startswith("v ")]
    vn = [line for line in lines if line.startswith("vn ")]
    pieces = []
    for segment in mesh.obj_segments:
        if segment[0] == "text":
            pieces.append(segment[1])
        else:
            pieces.extend((v if segment[0] == "v" else vn)[segment[1]:segment[2]])
    assert "".join(pieces) == OBJ


def test_round_trip_keeps_everything_but_number_formatting():
    first = parse_obj(OBJ)
    text = format_obj(first)
    second = parse_obj(text)
    assert second.n_vertices == first.n_vertices
    np.testing.assert_array_equal(second.face_sizes, first.face_sizes)
    for name in ("face_vertices", "face_uvs", "face_normals", "uvs"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name), err_msg=name)
    np.testing.assert_allclose(second.vertices, first.vertices, atol=5e-7)
    np.testing.assert_allclose(second.normals, first.normals, atol=5e-7)
    assert other_lines(text) == other_lines(OBJ)
    assert [line for line in text.splitlines() if line.split()[0] in ("g", "usemtl", "o", "s", "mtllib")] == [
        "mtllib test.mtl", "o thing", "g front", "usemtl skin", "s 1", "s off", "g back", "usemtl cloth"]
    assert vertex_lines(text)[:3] == ["v 0.000000 0.000000 0.000000", "v 1.000000 0.000000 0.000000",
                                      "v 1.000000 1.000000 0.000000"]
    assert second.obj_segments == first.obj_segments  # the same text pieces and v / vn runs


def test_new_vertices_and_normals_replace_only_the_numbers():
    mesh = parse_obj(OBJ)
    moved = mesh.vertices * 2 + [0.1234567, 0, -1]
    flipped = -mesh.normals
    text = format_obj(mesh, moved, flipped)
    again = parse_obj(text)
    np.testing.assert_allclose(again.vertices, moved, atol=5e-7)
    np.testing.assert_allclose(again.normals, flipped, atol=5e-7)
    assert "v 0.123457 0.000000 -1.000000" in text.splitlines()
    assert other_lines(text) == other_lines(OBJ)
    with pytest.raises(MocapskinError, match=r"\(5, 3\)"):
        format_obj(mesh, moved[:4])
    with pytest.raises(MocapskinError, match="not finite"):
        format_obj(mesh, np.full((5, 3), np.nan))


NO_NORMALS = """# made by hand
mtllib body.mtl
o body
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
g front
usemtl skin
s 1
f 1/1 2/2 3/3 4/3  # a quad with UVs
o tail
v 0 0 1
v 1 0 1
f -1 -2 3\t
l 1 2
"""


def test_an_obj_without_normals_gains_them_and_keeps_everything_else():
    """Frames with skinned normals of an OBJ that has no vn: a vn run after each v run, f
    corners naming the normal of their vertex (relative indices included, a trailing comment
    kept), every other line as it was."""
    from skinning.exchange.obj import ObjFrames

    mesh = parse_obj(NO_NORMALS)
    assert mesh.normals is None
    normals = np.tile([0.0, 0.0, 1.0], (mesh.n_vertices, 1))
    text = b"".join(ObjFrames(mesh, with_normals=True).frame(mesh.vertices + 1.0, normals)).decode()
    out = parse_obj(text)
    assert out.n_vertices == mesh.n_vertices and out.normals.shape == (mesh.n_vertices, 3)
    np.testing.assert_array_equal(out.face_normals, out.face_vertices)
    np.testing.assert_array_equal(out.face_vertices, mesh.face_vertices)
    np.testing.assert_array_equal(out.face_uvs, mesh.face_uvs)
    np.testing.assert_allclose(out.vertices, mesh.vertices + 1.0)
    kept = [line for line in NO_NORMALS.splitlines() if line.split()[0] not in ("v", "vn", "f")]
    assert [line for line in text.splitlines() if line.split()[0] not in ("v", "vn", "f")] == kept
    assert "f 1/1/1 2/2/2 3/3/3 4/3/4  # a quad with UVs" in text and "f -1//-1 -2//-2 3//3\t" in text
    # Without normals asked, the file is as it was but the coordinates.
    plain = b"".join(ObjFrames(mesh).frame(mesh.vertices)).decode()
    assert parse_obj(plain).normals is None
    assert [line for line in plain.splitlines() if not line.startswith("v ")] == \
        [line for line in NO_NORMALS.splitlines() if not line.startswith("v ")]


def test_write_obj_is_atomic_and_reads_back(tmp_path):
    mesh = parse_obj(OBJ)
    path = tmp_path / "out" / "moved.obj"
    write_obj(path, mesh, mesh.vertices + 1)
    assert [p.name for p in path.parent.iterdir()] == ["moved.obj"]
    np.testing.assert_allclose(read_obj(path).vertices, mesh.vertices + 1, atol=5e-7)


def test_negative_indices_count_back_from_the_face():
    text = SQUARE + "f -4 -3 -2\nv 2 2 0\nf -1 -2 -3\nf 5 -5 -4\n"
    mesh = parse_obj(text)
    assert mesh.face_vertices.tolist() == [0, 1, 2, 4, 3, 2, 4, 0, 1]


def test_ngons_and_their_triangles():
    text = "".join(f"v {np.cos(a)} {np.sin(a)} 0\n" for a in np.linspace(0, 6, 7)) + "f 1 2 3 4 5 6 7\nf 1 2 3\n"
    mesh = parse_obj(text)
    assert mesh.face_sizes.tolist() == [7, 3]
    triangles = triangulate(mesh.face_offsets, mesh.face_vertices)
    assert triangles.dtype == np.int64
    assert triangles.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 6], [0, 1, 2]]


def test_vertex_double_slash_normal_corners():
    mesh = parse_obj(SQUARE + "vn 0 0 1\nf 1//1 2//1 3//1 4//1\n")
    assert mesh.uvs is None and mesh.face_uvs is None
    assert mesh.face_normals.tolist() == [0, 0, 0, 0]
    assert "f 1//1 2//1 3//1 4//1" in format_obj(mesh)


def test_crlf_equals_lf():
    crlf = parse_obj(OBJ.replace("\n", "\r\n"))
    lf = parse_obj(OBJ)
    np.testing.assert_array_equal(crlf.vertices, lf.vertices)
    np.testing.assert_array_equal(crlf.face_vertices, lf.face_vertices)
    assert crlf.obj_segments == lf.obj_segments


def test_continued_lines_and_degenerate_input_are_fine():
    text = "v 0 \\\n  0 0\nv 1 0 0\nv 0 1 0\nv 9 9 9\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 1 2 3\nf 1 1 2\nf 5 6 7\n"
    mesh = parse_obj(text)  # continued v, a degenerate face, an unused vertex, two components
    assert mesh.n_vertices == 7 and mesh.n_faces == 3
    np.testing.assert_array_equal(mesh.vertices[0], [0, 0, 0])
    assert mesh.obj_segments[0] == ("v", 0, 7)


def _line_of(text, fragment):
    return next(i for i, line in enumerate(text.splitlines(), 1) if fragment in line)


OBJ_ERRORS = [
    # (case, text, fragment on the offending line or None, message)
    ("word for a number", SQUARE.replace("1 1 0", "1 one 0") + "f 1 2 3\n", "one",
     "expected a number for vertex coordinate, got 'one'"),
    ("NaN coordinate", SQUARE.replace("1 1 0", "1 nan 0") + "f 1 2 3\n", "nan",
     "expected a finite vertex coordinate"),
    ("inf coordinate", SQUARE.replace("0 1 0", "0 1 inf") + "f 1 2 3\n", "inf",
     "expected a finite vertex coordinate"),
    ("two numbers", SQUARE.replace("1 1 0", "1 1") + "f 1 2 3\n", "v 1 1", "expected 'v x y z' with 3 numbers, got 2"),
    ("bad uv", SQUARE + "vt 0 x\nf 1/1 2/1 3/1\n", "vt 0 x", "expected a number for texture coordinate, got 'x'"),
    ("short normal", SQUARE + "vn 0 1\nf 1//1 2//1 3//1\n", "vn 0 1", "expected 'vn x y z' with 3 numbers, got 2"),
    ("index zero", SQUARE + "f 1 2 3\nf 0 1 2\n", "f 0", "vertex index 0 out of range (OBJ indices start at 1)"),
    ("index past the end", SQUARE + "f 1 2 5\n", "f 1 2 5", "vertex index 5 out of range in face corner '5': "
     "expected 1..4 or -4..-1"),
    ("relative index too far back", SQUARE + "f -1 -2 -5\n", "f -1", "vertex index -5 out of range"),
    ("uv index past the end", SQUARE + "vt 0 0\nf 1/1 2/2 3/1\n", "f 1/1", "texture index 2 out of range in face "
     "corner '2/2': expected 1..1"),
    ("uv index without vt", SQUARE + "f 1/1 2/1 3/1\n", "f 1/1", "the file has no 'vt' lines"),
    ("normal index past the end", SQUARE + "vn 0 0 1\nf 1//1 2//1 3//9\n", "f 1//", "normal index 9 out of range"),
    ("index beyond int64", SQUARE + "f 1 2 -99999999999999999999\n", "f 1 2", "vertex index -99999999999999999999 out "
     "of range in face corner '-99999999999999999999': expected 1..4 or -4..-1"),
    ("non-integer index", SQUARE + "f 1 2 3.0\n", "f 1 2 3.0", "expected an integer vertex index in face corner '3.0'"),
    ("empty vertex index", SQUARE + "f 1 2 /3\n", "f 1 2", "expected an integer vertex index in face corner '/3'"),
    ("too many slashes", SQUARE + "f 1 2 3/1/1/1\n", "f 1 2", "expected a face corner v, v/vt, v//vn or v/vt/vn"),
    ("two corners", SQUARE + "f 1 2 3\nf 1 2\n", "f 1 2\n", "expected a face with at least 3 corners, got 2"),
    ("error after a continued line", "v 0 0 \\\n 0\n" + SQUARE + "f 1 2 x\n", "f 1 2 x",
     "expected an integer vertex index"),
    ("no vertices", "# nothing\nf 1 2 3\n", None, "expected vertices ('v' lines), found none"),
    ("no faces", SQUARE, None, "expected faces ('f' lines), found none"),
    ("empty file", "", None, "expected vertices"),
]


@pytest.mark.parametrize("case,text,fragment,message", OBJ_ERRORS, ids=[c[0] for c in OBJ_ERRORS])
def test_obj_errors_name_file_line_and_expectation(case, text, fragment, message):
    with pytest.raises(ParseError) as info:
        parse_obj(text, source="bad.obj")
    error = info.value
    assert error.source == "bad.obj"
    assert message in error.message, str(error)
    if fragment is None:
        assert error.line is None
    elif fragment.endswith("\n"):
        assert error.line == text.splitlines().index(fragment[:-1]) + 1, str(error)
    else:
        assert error.line == _line_of(text, fragment), str(error)
    assert str(error).startswith("bad.obj") and "\n" not in str(error)


def test_missing_file_is_a_parse_error(tmp_path):
    with pytest.raises(ParseError, match="cannot read file"):
        read_obj(tmp_path / "absent.obj")


@st.composite
def meshes(draw):
    n_vertices = draw(st.integers(3, 12))
    sizes = draw(st.lists(st.integers(3, 6), min_size=1, max_size=6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vertices = rng.uniform(-10, 10, (n_vertices, 3))
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    corners = int(offsets[-1])
    face_vertices = rng.integers(0, n_vertices, corners)
    uvs = rng.uniform(0, 1, (5, 2)) if draw(st.booleans()) else None
    normals = rng.normal(size=(4, 3)) if draw(st.booleans()) else None
    # some corners without a uv / normal, as OBJ allows
    face_uvs = None if uvs is None else np.where(rng.random(corners) < 0.2, -1, rng.integers(0, 5, corners))
    face_normals = None if normals is None else np.where(rng.random(corners) < 0.2, -1, rng.integers(0, 4, corners))
    return Mesh(vertices=vertices, face_offsets=offsets, face_vertices=face_vertices, uvs=uvs, face_uvs=face_uvs,
                normals=normals, face_normals=face_normals)


@settings(max_examples=60, deadline=None)
@given(meshes())
def test_a_mesh_without_segments_survives_format_and_parse(mesh):
    again = parse_obj(format_obj(mesh))
    np.testing.assert_allclose(again.vertices, mesh.vertices, atol=5e-7)
    np.testing.assert_array_equal(again.face_offsets, mesh.face_offsets)
    np.testing.assert_array_equal(again.face_vertices, mesh.face_vertices)
    for values, index in (("uvs", "face_uvs"), ("normals", "face_normals")):
        if getattr(mesh, values) is None:
            assert getattr(again, values) is None and getattr(again, index) is None
        else:
            np.testing.assert_allclose(getattr(again, values), getattr(mesh, values), atol=5e-7)
            np.testing.assert_array_equal(getattr(again, index), getattr(mesh, index))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 7), min_size=0, max_size=10), st.integers(0, 2**32 - 1))
def test_fan_triangulation_gives_n_minus_2_triangles_on_the_same_vertices(sizes, seed):
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    face_vertices = np.random.default_rng(seed).permutation(int(offsets[-1]))  # distinct: corners traceable
    triangles = triangulate(offsets, face_vertices)
    assert triangles.shape == (sum(max(n - 2, 0) for n in sizes), 3)
    row = 0
    for start, stop in zip(offsets[:-1], offsets[1:]):
        n = stop - start
        if n < 3:
            continue
        fan = triangles[row:row + n - 2]
        assert set(fan.ravel().tolist()) == set(face_vertices[start:stop].tolist())
        assert (fan[:, 0] == face_vertices[start]).all()
        row += n - 2


# --------------------------------------------------------------------------------------- load_mesh


def test_load_mesh_ply_keeps_order_duplicates_and_unused_vertices(tmp_path):
    rng = np.random.default_rng(7)
    vertices = rng.uniform(-1, 1, (30, 3))
    vertices[10] = vertices[3]  # a duplicate trimesh would merge when processing
    faces = rng.permutation(25)[:24].reshape(8, 3)  # vertices 25..29 unused
    path = tmp_path / "shuffled.ply"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    mesh = load_mesh(path)
    assert mesh.n_vertices == 30 and mesh.source == str(path)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-6)  # float32 in the file
    np.testing.assert_array_equal(mesh.face_vertices, faces.ravel())
    np.testing.assert_array_equal(mesh.face_sizes, 3)
    again = parse_obj(format_obj(mesh))  # a mesh without segments writes plain OBJ
    np.testing.assert_array_equal(again.face_vertices, faces.ravel())


def test_load_mesh_errors_name_the_file(tmp_path):
    for name, content in (("a.fbx", b"x"), ("noext", b"x"), ("broken.ply", b"ply\nnonsense\n")):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(MocapskinError) as info:
            load_mesh(path)
        assert str(path) in str(info.value) and "\n" not in str(info.value)
    ply = tmp_path / "no_y.ply"                        # a header without y: trimesh said "'y'"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float z\n"
                   "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0\n1 0\n0 1\n3 0 1 2\n")
    with pytest.raises(MocapskinError, match="expected a field 'y' that the file does not have"):
        load_mesh(ply)
    with pytest.raises(MocapskinError, match="cannot read file: No such file"):
        load_mesh(tmp_path / "absent.stl")
    vertices = np.eye(3)
    vertices[1, 1] = np.nan
    trimesh.Trimesh(vertices, [[0, 1, 2]], process=False).export(tmp_path / "nan.ply")
    with pytest.raises(MocapskinError, match="not all finite"):
        load_mesh(tmp_path / "nan.ply")
    (tmp_path / "nan.obj").write_text("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ParseError, match=r"nan\.obj:1: expected a finite"):
        load_mesh(tmp_path / "nan.obj")


# --------------------------------------------------------------------------------------- real meshes


def mesh_path(name):
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"{path} not available (../shared is absent)")
    return path


@pytest.mark.parametrize("name,vertices,faces,size,uvs,normals", [
    ("makehuman_body.obj", 13380, 13378, 4, 14517, None),
    ("quaternius_superhero_male_body.obj", 6285, 12566, 3, 7281, 7281),
])
def test_real_obj_meshes(name, vertices, faces, size, uvs, normals):
    path = mesh_path(name)
    mesh = load_mesh(path)
    assert mesh.n_vertices == vertices and mesh.n_faces == faces
    assert (mesh.face_sizes == size).all()
    assert mesh.uvs.shape == (uvs, 2) and (mesh.face_uvs >= 0).all()
    assert (mesh.normals is None) if normals is None else mesh.normals.shape == (normals, 3)
    assert np.isfinite(mesh.vertices).all()
    text = path.read_text()
    again = format_obj(mesh)
    assert other_lines(again) == other_lines(text)
    np.testing.assert_allclose(parse_obj(again).vertices, mesh.vertices, atol=5e-7)
    assert len(triangulate(mesh.face_offsets, mesh.face_vertices)) == faces * (size - 2)


def test_real_glb_loads_as_one_mesh():
    mesh = load_mesh(mesh_path("quaternius_superhero_male.glb"))
    assert mesh.n_vertices > 0 and mesh.n_faces > 0 and np.isfinite(mesh.vertices).all()
    assert (mesh.face_sizes == 3).all() and mesh.face_vertices.max() < mesh.n_vertices
    height = np.ptp(mesh.vertices[:, 1])
    assert 1.7 < height < 1.9
    assert mesh.uvs.shape == (mesh.n_vertices, 2) and mesh.normals.shape == (mesh.n_vertices, 3)
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1, atol=1e-5)


# ------------------------------------------------------- bad input found by fuzzing: clean errors


def _ply(vertices, faces: list[str]) -> bytes:
    header = (f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    return (header + "".join(f"{x} {y} {z}\n" for x, y, z in vertices) + "".join(f + "\n" for f in faces)).encode()


@pytest.mark.parametrize("face,index", [("3 0 1 -7", "-7"), ("3 0 1 99", "99"), ("4 0 1 2 -1", "-1")])
def test_ply_face_indices_outside_the_vertices_are_refused(tmp_path, face, index):
    """trimesh lets a negative or too large index through (a negative one wrapped around, or the
    mesh gained a vertex); the loader refuses it, naming the file, whatever the reader."""
    path = tmp_path / "bad.ply"
    path.write_bytes(_ply(np.eye(3).tolist() + [[1, 1, 1]], ["3 0 1 2", face]))
    with pytest.raises(MocapskinError, match=rf"bad\.ply: .*vertex index {index}, expected 0\.\.3") as info:
        load_mesh(path)
    assert "\n" not in str(info.value)


def test_glb_face_index_out_of_range_is_refused(tmp_path):
    """A GLB whose index buffer names a vertex past the end (an IndexError in weight smoothing before)."""
    import json
    import struct

    data = bytearray(trimesh.Trimesh(np.eye(3), [[0, 1, 2]], process=False).export(file_type="glb"))
    (length,) = struct.unpack("<I", data[12:16])
    document = json.loads(data[20:20 + length])
    accessor = document["accessors"][document["meshes"][0]["primitives"][0]["indices"]]
    view = document["bufferViews"][accessor["bufferView"]]
    assert accessor["componentType"] == 5125                       # uint32 indices
    start = 20 + length + 8 + view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    data[start + 4:start + 8] = struct.pack("<I", 7)
    path = tmp_path / "bad.glb"
    path.write_bytes(bytes(data))
    with pytest.raises(MocapskinError, match=r"bad\.glb: .*vertex index 7, expected 0\.\.2"):
        load_mesh(path)


def test_trimesh_warnings_do_not_leak(tmp_path, recwarn):
    """A PLY with a NaN face index made trimesh warn ("invalid value encountered in cast"): now the
    loader refuses it in one line and nothing is printed."""
    path = tmp_path / "nanface.ply"
    path.write_bytes(_ply(np.eye(3).tolist(), ["3 0 1 2", "3 0 1 nan"]))
    with pytest.raises(MocapskinError, match="nanface.ply"):
        load_mesh(path)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


@pytest.mark.parametrize("text,line,message", [
    ("v 1_000 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, "expected a number for vertex coordinate, got '1_000'"),
    ("v \uff11 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, "expected a number for vertex coordinate"),
    ("v Infinity 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, "expected a finite vertex coordinate"),
    (TRIANGLE + "f 1 2 1_0\n", 4, "expected an integer vertex index in face corner '1_0'"),
    (TRIANGLE + "f 1 2 \uff13\n", 4, "expected an integer vertex index"),
    (TRIANGLE + "f 1 2 " + "9" * 5000 + "\n", 4, "vertex index 9999"),
    (TRIANGLE + "f 1 2 3\nv " + "1 " * 600_000 + "\n", 5, "line longer than 1,000,000"),
])
def test_obj_numbers_are_plain_decimals(text, line, message):
    """Python's int/float syntax (1_000, full-width digits, Infinity) is not OBJ's; nor is a 5000-digit
    index (int() refuses it: a ValueError before) or a line of over a million characters."""
    with pytest.raises(ParseError) as info:
        parse_obj(text, source="bad.obj")
    assert message in info.value.message, str(info.value)
    assert info.value.line == line and len(str(info.value)) < 300


def test_obj_continued_lines_are_bounded():
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 0 \\\n" + "1 \\\n" * 400_000 + "0\n"
    with pytest.raises(ParseError, match=r"bad\.obj:5: line continued"):
        parse_obj(text, source="bad.obj")


def test_rigged_glb_says_it_has_its_own_skin():
    mesh = load_mesh(mesh_path("quaternius_superhero_male.glb"))
    assert mesh.skin_joints == 65
    assert load_mesh(mesh_path("quaternius_superhero_male_body.obj")).skin_joints == 0


# --------------------------------------------------------------------------------------- the fast path


def _assert_same_mesh(a: Mesh, b: Mesh):
    for name in ("vertices", "face_offsets", "face_vertices", "uvs", "face_uvs", "normals", "face_normals",
                 "vertex_extras"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    assert a.obj_segments == b.obj_segments


@pytest.mark.parametrize("corner", ["{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}"])
@pytest.mark.parametrize("final_newline", [True, False])
def test_plain_obj_is_read_without_the_line_loop_and_gives_the_same_mesh(corner, final_newline):
    from skinning.exchange.obj import _parse_lines, _parse_plain

    lines = ["# plain", "o thing", *(f"v {x} {y} {0.5 * x - 1e-3}" for x, y in ((0, 0), (1, 0), (1, 1), (0, 1))),
             "vt 0 0", "vt 1 0 0", "vt 1 1", "vt 0 1", "vn 0 0 1", "vn 0\t0  -1", "g g1", "usemtl m",
             "f " + " ".join(corner.format(v=v, t=v, n=1 + v % 2) for v in (1, 2, 3, 4)),
             "", "s off", "v 0.5 1.5 0",
             "f " + " ".join(corner.format(v=v, t=v % 4 + 1, n=1) for v in (4, 3, 5))]
    text = "\n".join(lines) + ("\n" if final_newline else "")
    fast = _parse_plain(text, "plain.obj")
    assert fast is not None
    _assert_same_mesh(fast, _parse_lines(text, "plain.obj"))
    assert fast.face_sizes.tolist() == [4, 3] and fast.n_vertices == 5
    assert [kind for kind, *_ in fast.obj_segments] == ["text", "v", "text", "vn", "text", "v", "text"]


_TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"


def test_non_ascii_comments_and_names_keep_the_fast_path():
    from skinning.exchange.obj import _parse_lines, _parse_plain

    text = "# Créé par Ærø\no Körper\n" + _TRIANGLE + "g Ärmel\nf 1 2 3\n"
    fast = _parse_plain(text, "t.obj")
    assert fast is not None
    _assert_same_mesh(fast, _parse_lines(text, "t.obj"))
    assert fast.obj_segments[0] == ("text", "# Créé par Ærø\no Körper\n")


@pytest.mark.parametrize("text", [
    _TRIANGLE + "f 1/1 2 3/1/1\n",                 # forms mixed, the field count as if all were v/vt
    _TRIANGLE + "f 1 2 3 # a comment\n",
    _TRIANGLE + "  f 1 2 3\n",
    _TRIANGLE + "f\t1 2 3\n",
    _TRIANGLE + "f 1 2 \\\n 3\n",
    _TRIANGLE + "f -3 -2 -1\n",
    _TRIANGLE + "f 1 2 +3\n",
    _TRIANGLE.replace("v 0 1 0", "v\u00a00 1 0") + "f 1 2 3\n",
    _TRIANGLE + "\u00a0f 1 2 3\n",
    _TRIANGLE + "f 1 2 3 # caf\u00e9\n",
    _TRIANGLE + "\x0cf 1 2 3\n",
    "v\r1 2 3\n" + _TRIANGLE + "f 2 3 4\n",
], ids=["mixed-forms", "comment-after-data", "indented", "tab-after-key", "continued", "negative", "plus",
        "no-break-space-after-key", "no-break-space-before-key", "non-ascii-on-a-face", "form-feed",
        "carriage-return"])
def test_what_the_fast_path_leaves_to_the_line_loop(text):
    from skinning.exchange.obj import _parse_lines, _parse_plain

    assert _parse_plain(text, "t.obj") is None
    mesh = _parse_lines(text, "t.obj")
    if "\r" not in text:                               # parse_obj reads CR as a line break first
        _assert_same_mesh(parse_obj(text, "t.obj"), mesh)
    assert mesh.face_vertices.tolist()[-3:] in ([0, 1, 2], [1, 2, 3])


@pytest.mark.parametrize("text,message", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1f 2 3\n", "expected an integer vertex index in face corner '1f'"),
    ("v 0v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "expected a number for vertex coordinate, got '0v'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.5vt 1\nf 1/1 2/1 3/1\n", "got '0.5vt'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0vn 0 1\nf 1//1 2//1 3//1\n", "got '0vn'"),
])
def test_a_key_inside_a_token_is_an_error_not_a_separator(text, message):
    """Found by review: the fast path blanked "f " wherever it stood, so "1f 2" read as "1 2"."""
    from skinning.exchange.obj import _parse_plain

    assert _parse_plain(text, "t.obj") is None
    with pytest.raises(ParseError, match=re.escape(message)):
        parse_obj(text, "t.obj")


@pytest.mark.parametrize("name", ["makehuman_body.obj", "quaternius_superhero_male_body.obj", "makehuman_base.obj"])
def test_real_obj_meshes_take_the_fast_path_to_the_same_mesh(name):
    from skinning.exchange.obj import _parse_lines, _parse_plain
    from skinning.exchange.text import read_text

    text = read_text(mesh_path(name))
    fast = _parse_plain(text, name)
    assert fast is not None
    _assert_same_mesh(fast, _parse_lines(text, name))


_NUMBER = st.one_of(st.floats(-1e3, 1e3, allow_nan=False).map(repr), st.integers(-50, 50).map(str),
                    st.sampled_from(["1e-3", ".5", "5.", "+2", "-0", "1E2", "-.25e+1"]))
_SEP = st.sampled_from([" ", " ", " ", "  ", "\t", " \t"])


def _mostly(draw, usual, rare, one_in=10):
    """One of ``rare`` about once in ``one_in`` draws, else one of ``usual`` (a strategy)."""
    return draw(st.sampled_from(rare)) if draw(st.sampled_from(range(one_in))) == one_in - 1 else draw(usual)


@st.composite
def _obj_texts(draw):
    """OBJ texts mixing what the fast path reads with what only the line loop reads, or refuses."""
    n_v, n_t, n_n = draw(st.integers(1, 6)), draw(st.integers(0, 4)), draw(st.integers(0, 3))
    lines = []

    def numbers(k):
        sep = draw(_SEP)
        return sep.join(_mostly(draw, _NUMBER, ["nan", "1e", "1_0", "0x1", "--1", "inf"], 40) for _ in range(k))

    for key, n, usual, rare in (("v", n_v, 3, [4, 6, 2]), ("vt", n_t, 2, [1, 3, 0]), ("vn", n_n, 3, [2, 4])):
        for _ in range(n):
            lines.append(f"{key} {numbers(_mostly(draw, st.just(usual), rare))}")
    forms = ["{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}"]
    form = draw(st.sampled_from(forms))
    for _ in range(draw(st.integers(1, 4))):
        corners = []
        for _ in range(_mostly(draw, st.integers(3, 5), [2, 1])):
            corner = _mostly(draw, st.just(form), forms + ["{v}/", "{v}//", "/{v}"])
            corners.append(corner.format(v=_mostly(draw, st.integers(1, n_v), [0, -1, -n_v, n_v + 1, "x"], 30),
                                         t=_mostly(draw, st.integers(1, max(n_t, 1)), [0, -1, n_t + 1], 30),
                                         n=_mostly(draw, st.integers(1, max(n_n, 1)), [0, -1, n_n + 1], 30)))
        lines.append("f " + draw(_SEP).join(corners))
    extras = ["# comment", "o obj", "g a b", "s 1", "usemtl m", "", "vp 1 2", "l 1 2", " v 1 2 3", "v\t1 2 3",
              "f\t1 2 3", "v", "f", "v 1 2 3 # after", "vt", "fo 1 2", "vtx 1", "v 1 2 3 \\", "\x0c", "# é",
              "f 1 2 3 # after", "vn 0 0 1"]
    for _ in range(draw(st.integers(0, 3))):
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(extras)))
    return "\n".join(lines) + draw(st.sampled_from(["\n", "", "\n\n"]))


@settings(max_examples=400, deadline=None, derandomize=True)
@given(_obj_texts())
def test_the_fast_path_gives_the_line_loops_mesh_or_leaves_the_file_to_it(text):
    from skinning.exchange.obj import _parse_lines, _parse_plain

    try:
        expected = _parse_lines(text, "t.obj")
    except ParseError as error:
        assert _parse_plain(text, "t.obj") is None       # the loop names the line
        with pytest.raises(ParseError) as raised:
            parse_obj(text, "t.obj")
        assert str(raised.value) == str(error)
        return
    fast = _parse_plain(text, "t.obj")
    if fast is not None:
        _assert_same_mesh(fast, expected)
    _assert_same_mesh(parse_obj(text, "t.obj"), expected)


# --------------------------------------------------------------------------------------- vertex colours


COLOURED = """\
# a scan with vertex colours
v 0 0 0 1 0 0
v 1 0 0 0 1 0
v 1 1 0 0 0 1
v 0 1 0 0.5 0.25 0.125
f 1 2 3 4
"""


@pytest.mark.parametrize("reader", ["plain", "lines"])
def test_vertex_colours_are_kept_and_written_back_after_the_new_positions(reader, tmp_path):
    from skinning.exchange.obj import ObjFrames, _parse_lines, _parse_plain

    mesh = (_parse_plain if reader == "plain" else _parse_lines)(COLOURED, "c.obj")
    colours = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.25, 0.125]])
    np.testing.assert_array_equal(mesh.vertex_extras, colours)
    moved = mesh.vertices * 2 + np.array([0.25, -1, 3])
    for text in (format_obj(mesh, moved), b"".join(ObjFrames(mesh).frame(moved)).decode()):
        again = parse_obj(text)
        np.testing.assert_allclose(again.vertices, moved, atol=5e-7)
        np.testing.assert_array_equal(again.vertex_extras, colours)
        path = tmp_path / "frame.obj"
        path.write_text(text)
        # trimesh, an independent reader, sees the same colours (as 8-bit RGBA)
        seen = trimesh.load(path, process=False, maintain_order=True)
        np.testing.assert_allclose(seen.vertices, moved, atol=5e-7)
        np.testing.assert_allclose(seen.visual.vertex_colors[:, :3], np.round(colours * 255), atol=1)


def test_vertex_extras_only_when_every_v_line_gives_them():
    assert parse_obj(SQUARE + "f 1 2 3 4\n").vertex_extras is None
    mixed = parse_obj("v 0 0 0 1\nv 1 0 0\nv 1 1 0 0.5\nf 1 2 3\n")
    assert mixed.vertex_extras is None
    assert [line for line in format_obj(mixed).splitlines() if line.startswith("v ")] == [
        "v 0.000000 0.000000 0.000000", "v 1.000000 0.000000 0.000000", "v 1.000000 1.000000 0.000000"]
    w = parse_obj("v 0 0 0 1\nv 1 0 0 2\nv 1 1 0 0.5\nf 1 2 3\n")
    np.testing.assert_array_equal(w.vertex_extras, [[1], [2], [0.5]])


def test_a_vertex_extra_the_writers_cannot_write_is_refused(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0 1e999\nv 1 0 0 1\nv 1 1 0 1\nf 1 2 3\n")
    with pytest.raises(MocapskinError, match=r"bad.obj: vertex 0 gives a value after x y z that is not finite"):
        load_mesh(path)


def test_a_hash_inside_a_coordinate_is_no_comment():
    """Microsoft's C library's NaN and infinity (-1.#IND, 1.#INF) were cut at their '#' and read
    as -1 and 1, the alignment moved by the stray vertex without a word; a '#' after white space
    is still a comment."""
    good = parse_obj("v 0 0 0   # first\nv 1 0 0\nv 0 1 0 #\nf 1 2 3 # face\n", "c.obj")
    np.testing.assert_array_equal(good.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    for value in ("-1.#IND00", "1.#INF", "1.#QNAN"):
        with pytest.raises(ParseError, match=re.escape(f"c.obj:2: expected a number for vertex coordinate, got "
                                                       f"'{value}'")):
            parse_obj(f"v 0 0 0\nv 1 {value} 0\nv 0 1 0\nf 1 2 3\n", "c.obj")
    with pytest.raises(ParseError, match=re.escape("got '0#c' (a '#' starts a comment only at a line's start or "
                                                   "after white space)")):
        parse_obj("v 0 0 0\nv 1 0 0#c\nv 0 1 0\nf 1 2 3\n", "c.obj")


def test_a_truncated_stl_says_so(tmp_path):
    """A binary STL cut short or miscounted, an ASCII one without 'endsolid': one line saying
    so. trimesh then read the binary as text ("No module named 'charset_normalizer'") and the
    ASCII as no triangles. A binary STL whose header starts with 'solid' still reads."""
    box = trimesh.creation.box()
    binary = tmp_path / "box.stl"
    box.export(binary)
    data = binary.read_bytes()
    assert load_mesh(binary).n_faces == 12
    (tmp_path / "solid.stl").write_bytes(b"solid box" + data[9:])
    assert load_mesh(tmp_path / "solid.stl").n_faces == 12
    (tmp_path / "solid_cut.stl").write_bytes((b"solid box" + data[9:])[:300])       # binary, header 'solid'
    with pytest.raises(MocapskinError, match="solid_cut.stl: cannot read mesh: a binary STL whose header counts 12"):
        load_mesh(tmp_path / "solid_cut.stl")
    (tmp_path / "cut.stl").write_bytes(data[:300])
    with pytest.raises(MocapskinError, match=r"cut.stl: cannot read mesh: a binary STL whose header counts 12 "
                                             r"triangles \(684 bytes\), in a file of 300 bytes \(truncated\?\)"):
        load_mesh(tmp_path / "cut.stl")
    text = trimesh.exchange.stl.export_stl_ascii(box)
    (tmp_path / "half.stl").write_text(text[: len(text) // 2])
    with pytest.raises(MocapskinError, match="half.stl: cannot read mesh: an ASCII STL without its closing 'endsolid'"):
        load_mesh(tmp_path / "half.stl")
    (tmp_path / "whole.stl").write_text(text)
    assert load_mesh(tmp_path / "whole.stl").n_faces == 12


def test_a_gltf_that_is_not_json_or_misses_its_buffer_says_so(tmp_path):
    """trimesh said "model.gltf" (a FileNotFoundError) for JSON it could not read, and only the
    buffer's name for a missing one."""
    path = tmp_path / "m.gltf"
    path.write_text('{"asset": {"version": "2.0"},\n "meshes": [\n')
    with pytest.raises(ParseError, match=r"m.gltf:3: cannot read mesh: not glTF JSON: Expecting value"):
        load_mesh(path)
    path.write_text('{"asset": {"version": "2.0"}, "buffers": [{"uri": "gone.bin", "byteLength": 36}], '
                    '"bufferViews": [{"buffer": 0, "byteLength": 36}], "accessors": [{"bufferView": 0, '
                    '"componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}], '
                    '"meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}], "nodes": [{"mesh": 0}], '
                    '"scenes": [{"nodes": [0]}], "scene": 0}')
    with pytest.raises(MocapskinError, match="m.gltf: cannot read mesh: a file it refers to is not there: gone.bin"):
        load_mesh(path)


def test_a_nul_after_the_last_line_or_in_a_comment_is_read_as_before(tmp_path):
    """NUL padding or a NUL in a comment: the OBJ reads (a NUL anywhere refused every text file for
    a while); UTF-16 is refused by name."""
    path = tmp_path / "pad.obj"
    path.write_bytes(b"# made \0 here\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\0\0\0\0")
    assert load_mesh(path).n_vertices == 3
    path.write_bytes("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode("utf-16"))
    with pytest.raises(ParseError, match="pad.obj:1: UTF-16 text"):
        load_mesh(path)


def _gltf_triangle(path, positions, component, normalized, scale=None, extensions=()):
    """A one-triangle glTF of ``positions`` (3x3) stored as ``component`` (5126 float, 5122 int16)."""
    import base64
    import json

    fmt = {5126: "<9f", 5122: "<9h"}[component]
    values = np.ravel(positions)
    data = struct.pack(fmt, *(values if component == 5126 else values.astype(int).tolist()))
    data += b"\0" * (-len(data) % 4)
    node = {"mesh": 0, **({"scale": list(scale)} if scale else {})}
    accessor = {"bufferView": 0, "count": 3, "componentType": component, "type": "VEC3",
                "min": np.min(positions, axis=0).tolist(), "max": np.max(positions, axis=0).tolist()}
    if normalized:
        accessor["normalized"] = True
    primitive = {"attributes": {"POSITION": 0}}
    if extensions:
        primitive["extensions"] = {e: {"bufferView": 0, "attributes": {"POSITION": 0}} for e in extensions}
    document = {"asset": {"version": "2.0"}, "extensionsUsed": list(extensions), "extensionsRequired": list(extensions),
                "buffers": [{"byteLength": len(data),
                             "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}],
                "bufferViews": [{"buffer": 0, "byteLength": len(data)}], "accessors": [accessor],
                "meshes": [{"primitives": [primitive]}], "nodes": [node], "scenes": [{"nodes": [0]}], "scene": 0}
    path.write_text(json.dumps(document))
    return path


def test_compressed_or_normalized_gltf_geometry_is_refused_by_name(tmp_path, capfd):
    """trimesh read a Draco-compressed glTF as zeros (printing two log lines of its own on stderr),
    and normalized integer positions as the integers (32,767 times too large): both are refused
    in one line. Integer positions that are not normalized, scaled by their node as
    KHR_mesh_quantization does, read right."""
    draco = _gltf_triangle(tmp_path / "draco.gltf", np.eye(3), 5126, False, extensions=("KHR_draco_mesh_compression",))
    with pytest.raises(MocapskinError, match=r"draco\.gltf: cannot read mesh: its geometry is Draco-compressed"):
        load_mesh(draco)
    meshopt = _gltf_triangle(tmp_path / "mo.gltf", np.eye(3), 5126, False, extensions=("EXT_meshopt_compression",))
    with pytest.raises(MocapskinError, match=r"mo\.gltf: .*meshoptimizer-compressed"):
        load_mesh(meshopt)
    quantized = _gltf_triangle(tmp_path / "q.gltf", np.eye(3) * 32767, 5122, True)
    with pytest.raises(MocapskinError, match=r"q\.gltf: cannot read mesh: its POSITION are normalized integers"):
        load_mesh(quantized)
    scaled = _gltf_triangle(tmp_path / "s.gltf", np.eye(3) * 1000, 5122, False, scale=(0.001, 0.002, 0.001))
    np.testing.assert_allclose(load_mesh(scaled).vertices, np.diag([1.0, 2.0, 1.0]), atol=1e-12)
    assert capfd.readouterr().err == ""


def test_a_skinned_glb_nodes_transform_is_ignored_and_a_static_ones_applied(tmp_path):
    """glTF 2.0 ("Skins"): the transform of a node that instances a skinned mesh MUST be ignored;
    a viewer shows the stored positions (moved by the joints only). The loader applied it: the
    quaternius body read 0.91 m tall at x = 2 with a translation (2, 0, 0) and scale 0.5 on its
    node. A node without a skin keeps its transform. Checked against the POSITION accessor read
    by pygltflib."""
    import pygltflib

    source = mesh_path("quaternius_superhero_male.glb")
    original = load_mesh(source)

    def variant(name, skinned):
        gltf = pygltflib.GLTF2().load(str(source))
        node = next(n for n in gltf.nodes if n.mesh is not None)
        assert node.skin is not None
        node.translation, node.scale = [2.0, 0.0, 0.0], [0.5, 0.5, 0.5]
        if not skinned:
            node.skin = None
            gltf.skins = []
            for primitive in gltf.meshes[node.mesh].primitives:
                primitive.attributes.JOINTS_0 = primitive.attributes.WEIGHTS_0 = None
        path = tmp_path / name
        gltf.save(str(path))
        return gltf, path

    gltf, path = variant("skinned.glb", skinned=True)
    accessor = gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION]
    view = gltf.bufferViews[accessor.bufferView]
    stored = np.frombuffer(gltf.binary_blob(), np.float32, accessor.count * 3,
                           (view.byteOffset or 0) + (accessor.byteOffset or 0)).reshape(-1, 3)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.vertices, stored, atol=1e-6)
    np.testing.assert_allclose(mesh.vertices, original.vertices, atol=1e-6)
    _, path = variant("static.glb", skinned=False)
    np.testing.assert_allclose(load_mesh(path).vertices, 0.5 * original.vertices + [2.0, 0.0, 0.0], atol=1e-6)
    # What moves a skinned mesh is its joints: their world transform times their inverse bind
    # matrix (the identity in the shared file: it reads as stored). The joints' root scaled by
    # 0.01, its inverse bind matrices left as they were, shows the figure at 0.01.
    gltf = pygltflib.GLTF2().load(str(source))
    parent = {c: k for k, n in enumerate(gltf.nodes) for c in (n.children or [])}
    top = gltf.skins[0].joints[0]
    while top in parent:
        top = parent[top]
    gltf.nodes[top].scale = [0.01, 0.01, 0.01]
    gltf.save(str(tmp_path / "armature.glb"))
    np.testing.assert_allclose(load_mesh(tmp_path / "armature.glb").vertices, 0.01 * original.vertices, atol=1e-7)


@pytest.mark.parametrize("document", [
    {"meshes": [{"primitives": [{"attributes": [0]}]}]},
    {"accessors": {"0": {}}, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]},
    {"meshes": {"primitives": []}, "nodes": {"0": {}}, "skins": {"joints": 1}, "extensionsRequired": "x"},
    {"skins": [{"joints": 5}], "nodes": [None, 3, {"skin": 0}], "meshes": [None, {"primitives": None}]},
])
def test_malformed_gltf_json_is_left_to_the_reader_not_an_internal_error(document):
    """The glTF checks met JSON of the wrong shapes (a list of attributes, accessors as an object):
    'internal error' (AttributeError, KeyError). They now pass such a document on, and the reader
    refuses it in one line."""
    from skinning.exchange.gltf_scene import check_gltf, gltf_skin_joints, gltf_skinned_frames

    check_gltf("bad.gltf", document)
    assert gltf_skin_joints(document) == 0
    assert not gltf_skinned_frames(document)


def test_a_gltf_whose_buffer_is_cut_short_says_so(tmp_path):
    """A .gltf whose .bin is half its declared length, or a GLB cut off in its BIN chunk: trimesh
    raised a bare AssertionError ("cannot read mesh: AssertionError")."""
    body = trimesh.Trimesh(np.eye(3) * [1.0, 2.0, 3.0], [[0, 1, 2]], process=False)
    folder = tmp_path / "split"
    folder.mkdir()
    body.export(folder / "body.gltf")
    bins = sorted(folder.glob("*.bin"))
    data = bins[0].read_bytes()
    bins[0].write_bytes(data[: len(data) // 2])
    with pytest.raises(MocapskinError, match=rf"body\.gltf: cannot read mesh: buffer \d \({bins[0].name}\) holds "
                                             rf"{len(data) // 2} bytes, the file declares {len(data)} \(truncated\?\)"):
        load_mesh(folder / "body.gltf")
    glb = bytes(body.export(file_type="glb"))
    (tmp_path / "cut.glb").write_bytes(glb[:-8])
    with pytest.raises(MocapskinError, match=r"cut\.glb: cannot read mesh: buffer 0 \(its BIN chunk\) holds"):
        load_mesh(tmp_path / "cut.glb")


def test_a_skinned_gltf_whose_buffer_ends_off_a_float_reads(tmp_path):
    """A data URI that ends with a byte index after the inverse bind matrices (valid glTF: the
    validator says nothing) made the matrices' reader raise "buffer size must be a multiple of
    element size": an internal error. Its joint at the origin, its inverse bind the identity: the
    stored positions."""
    import base64
    import json

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]], dtype="<f4")
    matrices = np.eye(4, dtype="<f4").T.reshape(1, 16)
    indices = np.array([0, 1, 2, 0, 2, 3, 0, 3, 1], dtype=np.uint8)
    data = positions.tobytes() + matrices.tobytes() + indices.tobytes()        # 48 + 64 + 9: not a multiple of 4
    document = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
                "nodes": [{"mesh": 0, "skin": 0}, {"name": "joint"}],
                "skins": [{"joints": [1], "inverseBindMatrices": 1}],
                "buffers": [{"byteLength": len(data),
                             "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}],
                "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                                {"buffer": 0, "byteOffset": 48, "byteLength": 64},
                                {"buffer": 0, "byteOffset": 112, "byteLength": 9}],
                "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                               "min": [0, 0, 0], "max": [1, 2, 3]},
                              {"bufferView": 1, "componentType": 5126, "count": 1, "type": "MAT4"},
                              {"bufferView": 2, "componentType": 5121, "count": 9, "type": "SCALAR"}],
                "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 2}]}]}
    (tmp_path / "odd.gltf").write_text(json.dumps(document))
    np.testing.assert_allclose(load_mesh(tmp_path / "odd.gltf").vertices, positions, atol=1e-7)
