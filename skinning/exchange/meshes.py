"""Mesh files for the bind stage -> :class:`Mesh`, one entry per extension in :data:`READERS`.

OBJ goes through the project's own reader (:mod:`skinning.exchange.obj`), which keeps vertex
order and count and faces of any size. PLY, OFF, STL, GLB and glTF go through trimesh with
``process=False, maintain_order=True``, so vertices are neither merged nor reordered. A scene
(GLB / glTF) becomes one mesh: every mesh instance moved by its scene-graph transform, in the
graph's node order, with its texture coordinates and vertex normals when every instance has
them.
"""

from __future__ import annotations

import os

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.obj import read_obj
from skinning.types import Mesh


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read the mesh file at ``path``, chosen by its extension (see :data:`READERS`).

    Raises MocapskinError naming the file for an unknown extension, an unreadable file, a
    file without triangles or one with NaN / inf coordinates.
    """
    path = os.fspath(path)
    extension = os.path.splitext(path)[1].lower()
    reader = READERS.get(extension)
    if reader is None:
        raise MocapskinError(f"{path}: unknown mesh format {extension or '(no extension)'!s}; "
                             f"expected one of {' '.join(READERS)}")
    return reader(path)


def read_trimesh(path: str) -> Mesh:
    """A PLY / OFF / STL / GLB / glTF file through trimesh, vertex order kept."""
    import trimesh  # imported here: the CLI should not pay for it unless a mesh is loaded

    if not os.path.isfile(path):
        raise MocapskinError(f"{path}: cannot read mesh: no such file")
    try:
        scene = trimesh.load_scene(path, process=False, maintain_order=True)
    except Exception as error:  # trimesh raises many types (ValueError, KeyError, struct.error, ...)
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise MocapskinError(f"{path}: cannot read mesh: {reason}") from None

    parts = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces):
            parts.append((np.asarray(transform, dtype=np.float64), geometry))
    if not parts:
        raise MocapskinError(f"{path}: cannot read mesh: it holds no triangles")

    vertices, faces, uvs, normals = [], [], [], []
    offset = 0
    for transform, geometry in parts:
        rest = np.asarray(geometry.vertices, dtype=np.float64)
        vertices.append(rest @ transform[:3, :3].T + transform[:3, 3])
        faces.append(np.asarray(geometry.faces, dtype=np.int64) + offset)
        offset += rest.shape[0]
        uv = getattr(geometry.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != rest.shape[0] else np.asarray(uv, dtype=np.float64))
        # Only normals the file stored: reading geometry.vertex_normals would compute them.
        stored = geometry._cache.cache.get("vertex_normals")
        if stored is not None and len(stored) == rest.shape[0]:
            normal_from_rest = np.linalg.inv(transform[:3, :3]).T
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
