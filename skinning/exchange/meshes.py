"""Mesh files for the bind stage -> :class:`Mesh`, one entry per extension in :data:`READERS`.

OBJ goes through the project's own reader (:mod:`skinning.exchange.obj`), which keeps vertex
order and count and faces of any size. PLY, OFF, STL, GLB and glTF go through trimesh with
``process=False, maintain_order=True``, so vertices are neither merged nor reordered. A scene
(GLB / glTF) becomes one mesh: every mesh instance moved by its scene-graph transform, in the
graph's node order, with its texture coordinates and vertex normals when every instance has
them. A glTF's own skin (``skins``) is not read; ``Mesh.skin_joints`` says it was there.

Whatever the reader, :func:`load_mesh` checks the result (:func:`check_mesh`): finite vertices
below :data:`MAX_COORDINATE`, faces of at least 3 corners whose indices name vertices of the file (a reader that let a
negative or too large index through would otherwise fail later, or quietly add a vertex).
"""

from __future__ import annotations

import contextlib
import os
import warnings

import numpy as np

from skinning.errors import MocapskinError, ParseError
from skinning.exchange.gltf_scene import (
    check_gltf,
    gltf_document,
    gltf_skin_joints,
    gltf_skinned_frames,
    skin_transforms,
)
from skinning.exchange.obj import read_obj
from skinning.types import Mesh

#: Vertex coordinates at or above this are refused: the OBJ writer's fixed point cannot write them,
#: and skinned frames (float32) of a mesh that size overflow once moved and scaled.
MAX_COORDINATE = 1e12


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read the mesh file at ``path``, chosen by its extension (see :data:`READERS`).

    Raises MocapskinError naming the file for an unknown extension, an unreadable file, a
    file without triangles or one with NaN / inf coordinates.
    """
    path = os.fspath(path)
    extension = os.path.splitext(path)[1].lower()
    reader = READERS.get(extension)
    if reader is None:
        raise MocapskinError(f"{path}: unknown mesh format {extension or '(no extension)'!r}; "
                             f"expected one of {' '.join(READERS)}")
    try:
        empty = os.path.getsize(path) == 0
    except OSError as error:
        raise MocapskinError(f"{path}: cannot read file: {error.strerror or error}") from None
    if empty:                       # (the libraries' messages about it: "index 0 is out of bounds")
        raise MocapskinError(f"{path}: empty file (expected a mesh in {extension[1:].upper()} format)")
    mesh = reader(path)
    check_mesh(mesh)
    return mesh


def check_mesh(mesh: Mesh) -> None:
    """Raise MocapskinError naming ``mesh.source`` unless the mesh is well formed: (V, 3) finite
    vertices below MAX_COORDINATE, V >= 1, CSR faces of at least 3 corners each, every corner index in 0..V-1 (and
    the uv / normal indices in range or -1)."""
    where = mesh.source
    v = np.asarray(mesh.vertices)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise MocapskinError(f"{where}: expected (V, 3) vertices, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise MocapskinError(f"{where}: vertex coordinates are not all finite (NaN or inf)")
    if not (np.abs(v) < MAX_COORDINATE).all():
        row = int(np.flatnonzero(~(np.abs(v) < MAX_COORDINATE).all(axis=1))[0])
        raise MocapskinError(f"{where}: vertex {row} has a coordinate of {MAX_COORDINATE:g} or more "
                             f"({np.abs(v[row]).max():.3g}): not a mesh mocapskin can skin")
    extras = mesh.vertex_extras
    if extras is not None:
        if extras.ndim != 2 or extras.shape[0] != v.shape[0]:
            raise MocapskinError(f"{where}: expected (V, k) values after the vertices' x y z, got shape "
                                 f"{extras.shape}")
        small = np.abs(extras) < MAX_COORDINATE                        # False for NaN and inf too
        if not small.all():
            row = int(np.flatnonzero(~small.all(axis=1))[0])
            raise MocapskinError(f"{where}: vertex {row} gives a value after x y z that is not finite or "
                                 f"{MAX_COORDINATE:g} or more ({extras[row].tolist()})")
    offsets, corners = np.asarray(mesh.face_offsets), np.asarray(mesh.face_vertices)
    if (offsets.ndim != 1 or offsets.shape[0] < 2 or offsets[0] != 0 or offsets[-1] != corners.shape[0]
            or corners.ndim != 1):
        raise MocapskinError(f"{where}: malformed face table")
    sizes = np.diff(offsets)
    if (sizes < 3).any():
        face = int(np.flatnonzero(sizes < 3)[0])
        raise MocapskinError(f"{where}: face {face} has {int(sizes[face])} corners, expected at least 3")
    n = v.shape[0]
    bad = (corners < 0) | (corners >= n)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        face = int(np.searchsorted(offsets, k, side="right") - 1)
        raise MocapskinError(f"{where}: face {face} names vertex index {int(corners[k])}, "
                             f"expected 0..{n - 1} (the file has {n} vertices)")
    for what, values, index in (("texture coordinate", mesh.uvs, mesh.face_uvs),
                                ("normal", mesh.normals, mesh.face_normals)):
        if values is None or index is None:
            continue
        index = np.asarray(index)
        if index.shape != corners.shape or ((index < -1) | (index >= len(values))).any():
            raise MocapskinError(f"{where}: {what} indices out of range (the file has {len(values)})")
        if not np.isfinite(values).all():
            raise MocapskinError(f"{where}: {what}s are not all finite (NaN or inf)")


def vertex_colours(mesh: Mesh) -> np.ndarray | None:
    """(V, 3) float64 colours in [0, 1] of a mesh whose ``vertex_extras`` are three values per
    vertex (an OBJ's ``v x y z r g b``): in [0, 1] as the file gives them, or integers 0..255
    (as some point-cloud and scanning tools write them; any above 1) divided by 255; else None
    (a ``w``, or values of another range). The PLY, glTF and USD writers carry them."""
    extras = mesh.vertex_extras
    if extras is None or extras.shape[1] != 3 or not ((extras >= 0) & (extras <= 255)).all():
        return None
    if (extras <= 1).all():
        return np.asarray(extras, dtype=np.float64)
    if (extras == np.round(extras)).all():
        return np.asarray(extras, dtype=np.float64) / 255.0
    return None


def colour_warnings(mesh: Mesh, fmt: str) -> tuple:
    """A one-line warning, for a writer of format ``fmt`` that carries colours, when the mesh's
    ``v`` lines give three or more values after x y z that are not colours (in 0..1, or integers
    0..255): ``r g b a``, or values of another range stay in OBJ exports only. Else ()."""
    extras = mesh.vertex_extras
    if extras is None or extras.shape[1] < 3 or vertex_colours(mesh) is not None:
        return ()
    low, high = float(extras.min()), float(extras.max())
    return (f"{mesh.source}: the {extras.shape[1]} values after each vertex's x y z (from {low:g} to {high:g}) "
            f"are not colours r g b (0..1, or integers 0..255): export {fmt} leaves them out "
            "(export obj keeps them)",)


def _check_json(path: str) -> None:
    """A .gltf is JSON: a file that is not says where (trimesh said "FileNotFoundError: model.gltf")."""
    import json

    try:
        with open(path, "rb") as handle:
            json.loads(handle.read().decode("utf-8-sig"))
    except (UnicodeDecodeError, RecursionError) as error:
        raise MocapskinError(f"{path}: cannot read mesh: not glTF JSON ({type(error).__name__})") from None
    except json.JSONDecodeError as error:
        raise ParseError(path, error.lineno, f"cannot read mesh: not glTF JSON: {error.msg}") from None
    except OSError as error:
        raise MocapskinError(f"{path}: cannot read mesh: {error.strerror or error}") from None


def check_stl(path: str) -> None:
    """Raise MocapskinError for an STL whose size or end says it is cut short: a binary one (an
    84-byte header whose last 4 bytes count the 50-byte triangles) of another size, an ASCII one
    (``solid ...``) without its ``endsolid``. trimesh read the first as ASCII text, which failed
    with "No module named 'charset_normalizer'", and the second as no triangles."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as handle:
            head = handle.read(84)
            handle.seek(max(0, size - 4096))
            tail = handle.read()
    except OSError as error:
        raise MocapskinError(f"{path}: cannot read mesh: {error.strerror or error}") from None
    count = int.from_bytes(head[80:84], "little") if len(head) == 84 else None
    if count is not None and size == 84 + 50 * count:
        return                                             # binary (even with "solid" in its header)
    if head.lstrip().lower().startswith(b"solid") and b"\0" not in head:    # (a binary header has NULs)
        if b"endsolid" not in tail.lower():
            raise MocapskinError(f"{path}: cannot read mesh: an ASCII STL without its closing 'endsolid' "
                                 "(truncated?)")
        return
    if count is None:
        raise MocapskinError(f"{path}: cannot read mesh: {size} bytes, too short for an STL (a binary one has an "
                             "84-byte header)")
    raise MocapskinError(f"{path}: cannot read mesh: a binary STL whose header counts {count:,} triangles "
                         f"({84 + 50 * count:,} bytes), in a file of {size:,} bytes (truncated?)")


@contextlib.contextmanager
def _quiet(logger: str):
    """A library's log records held back (trimesh logs what it cannot decode on stderr, where a
    user read it beside the tool's own one-line error)."""
    import logging

    log = logging.getLogger(logger)
    disabled, log.disabled = log.disabled, True
    try:
        yield
    finally:
        log.disabled = disabled


def read_trimesh(path: str) -> Mesh:
    """A PLY / OFF / STL / GLB / glTF file through trimesh, vertex order kept."""
    import trimesh  # imported here: the CLI should not pay for it unless a mesh is loaded

    if not os.path.isfile(path):
        raise MocapskinError(f"{path}: cannot read mesh: no such file")
    if path.lower().endswith(".stl"):
        check_stl(path)
    if path.lower().endswith(".gltf"):
        _check_json(path)
    document = gltf_document(path) if path.lower().endswith((".glb", ".gltf")) else None
    check_gltf(path, document)
    try:
        # trimesh's readers cast and divide whatever the file holds (NaN face indices, zero-length
        # normals): their numpy warnings are not the user's business, the checks below are.
        with np.errstate(all="ignore"), warnings.catch_warnings(), _quiet("trimesh"):
            warnings.simplefilter("ignore")
            scene = trimesh.load_scene(path, process=False, maintain_order=True)
    except Exception as error:  # trimesh raises many types (ValueError, KeyError, struct.error, ...)
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0][:200]
        if isinstance(error, KeyError) and error.args:     # trimesh's lookup of a field the file lacks: "'y'"
            reason = f"expected a field {str(error.args[0])[:80]!r} that the file does not have"
        elif isinstance(error, FileNotFoundError):        # a glTF's buffer or image: trimesh names only it
            reason = f"a file it refers to is not there: {reason}"
        raise MocapskinError(f"{path}: cannot read mesh: {reason}") from None

    parts = []
    skinned = gltf_skinned_frames(document)
    shown = skin_transforms(path, document, sorted(set(skinned.values()))) if skinned else {}
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        frame = node if node in skinned else scene.graph.transforms.parents.get(node)   # (a primitive's frame)
        if frame in skinned:
            transform = shown[skinned[frame]]
        geometry = scene.geometry[name]
        if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces):
            parts.append((np.asarray(transform, dtype=np.float64), geometry))
    if not parts:
        raise MocapskinError(f"{path}: cannot read mesh: it holds no triangles")

    vertices, faces, uvs, normals = [], [], [], []
    offset = 0
    for transform, geometry in parts:
        rest = np.asarray(geometry.vertices, dtype=np.float64)
        if not np.isfinite(transform).all():
            raise MocapskinError(f"{path}: a scene node's transform is not finite")
        with np.errstate(all="ignore"):
            vertices.append(rest @ transform[:3, :3].T + transform[:3, 3])
        own = np.asarray(geometry.faces, dtype=np.int64)
        if own.size and (own.min() < 0 or own.max() >= rest.shape[0]):
            bad = int(own[(own < 0) | (own >= rest.shape[0])][0])
            raise MocapskinError(f"{path}: a face names vertex index {bad}, expected 0..{rest.shape[0] - 1}")
        if np.linalg.det(transform[:3, :3]) < 0:
            own = own[:, ::-1]          # a mirroring node turns the winding (glTF 2.0, "Transformations")
        faces.append(own + offset)
        offset += rest.shape[0]
        uv = getattr(geometry.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != rest.shape[0] else np.asarray(uv, dtype=np.float64))
        # Only normals the file stored: reading geometry.vertex_normals would compute them.
        stored = geometry._cache.cache.get("vertex_normals")
        if stored is not None and len(stored) == rest.shape[0]:
            with np.errstate(all="ignore"):
                try:
                    normal_from_rest = np.linalg.inv(transform[:3, :3]).T
                except np.linalg.LinAlgError:            # a singular node transform: no normals
                    normal_from_rest = np.full((3, 3), np.nan)
                moved = np.asarray(stored, dtype=np.float64) @ normal_from_rest.T
                length = np.linalg.norm(moved, axis=1, keepdims=True)
                normals.append(np.divide(moved, length, out=np.zeros_like(moved), where=length > 0))
        else:
            normals.append(None)

    vertices = np.concatenate(vertices)
    if not np.isfinite(vertices).all():
        raise MocapskinError(f"{path}: vertex coordinates are not all finite (NaN or inf)")
    face_vertices = np.concatenate(faces).ravel()
    uvs = np.concatenate(uvs) if all(u is not None for u in uvs) else None
    normals = np.concatenate(normals) if all(n is not None for n in normals) else None
    if normals is not None and not np.isfinite(normals).all():
        normals = None
    return Mesh(
        vertices=vertices,
        face_offsets=np.arange(0, face_vertices.shape[0] + 1, 3, dtype=np.int64),
        face_vertices=face_vertices,
        uvs=uvs,
        face_uvs=None if uvs is None else face_vertices.copy(),
        normals=normals,
        face_normals=None if normals is None else face_vertices.copy(),
        source=path,
        skin_joints=gltf_skin_joints(document),
        metres_per_unit=1.0 if document is not None else None,           # (glTF 2.0: "units ... are meters")
    )


#: extension -> reader(path) -> Mesh
READERS = {
    ".obj": read_obj,
    ".ply": read_trimesh,
    ".off": read_trimesh,
    ".stl": read_trimesh,
    ".glb": read_trimesh,
    ".gltf": read_trimesh,
}
