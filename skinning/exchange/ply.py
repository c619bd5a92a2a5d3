"""Binary little-endian PLY frames: vertices (+ normals, + colours) and the mesh's original faces.

The header and the face block are built once per mesh; a frame only packs its vertex block, so
writing runs at disk speed. A mesh whose OBJ gives every vertex a colour (``v x y z r g b``,
:func:`vertex_colours`) gets ``red green blue`` (uchar) properties after the others.
"""

from __future__ import annotations

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.formats import Format, register
from skinning.exchange.meshes import colour_warnings, vertex_colours
from skinning.exchange.sequence import FrameSequence
from skinning.types import Mesh


class PlyFrames:
    """Per-frame PLY bytes for one mesh (faces of any size, as ``list uchar int``)."""

    def __init__(self, mesh: Mesh, with_normals: bool = False, comment: str = "mocapskin"):
        self.n_vertices = mesh.n_vertices
        self.with_normals = with_normals
        sizes = mesh.face_sizes
        if sizes.size and sizes.max() > 255:
            raise MocapskinError(f"{mesh.source}: a face with {sizes.max()} corners does not fit PLY's corner count "
                                 "(at most 255): export obj instead")
        header = ["ply", "format binary_little_endian 1.0", f"comment {comment}",
                  f"element vertex {mesh.n_vertices}", "property float x", "property float y", "property float z"]
        fields = [("position", "<f4", 3)]
        if with_normals:
            header += ["property float nx", "property float ny", "property float nz"]
            fields.append(("normal", "<f4", 3))
        colours = vertex_colours(mesh)
        self.colours = None if colours is None else np.round(colours * 255).astype(np.uint8)
        if self.colours is not None:
            header += ["property uchar red", "property uchar green", "property uchar blue"]
            fields.append(("colour", "u1", 3))
        header += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header", ""]
        self.header = "\n".join(header).encode("ascii")
        self.record = np.dtype(fields)                                   # packed: PLY's vertex record
        self.faces = _face_block(mesh.face_offsets, mesh.face_vertices)

    def frame(self, vertices: np.ndarray, normals: np.ndarray | None = None) -> list:
        """The whole file for one frame as pieces to write in order: (V, 3) positions (and
        (V, 3) normals) -> [header, vertex block, faces]."""
        if len(self.record.names) == 1:
            return [self.header, np.ascontiguousarray(vertices, dtype="<f4"), self.faces]
        block = np.empty(self.n_vertices, dtype=self.record)
        block["position"] = vertices
        if self.with_normals:
            block["normal"] = normals
        if self.colours is not None:
            block["colour"] = self.colours
        return [self.header, block, self.faces]


def _face_block(face_offsets: np.ndarray, face_vertices: np.ndarray) -> bytes:
    """Faces as PLY records: a uchar count then int32 indices, packed without a Python loop."""
    sizes = np.diff(face_offsets)
    n_faces, n_corners = sizes.size, face_vertices.size
    out = np.zeros(n_faces + 4 * n_corners, dtype=np.uint8)
    record_start = face_offsets[:-1] * 4 + np.arange(n_faces)          # byte offset of each record
    out[record_start] = sizes.astype(np.uint8)
    corner_face = np.repeat(np.arange(n_faces), sizes)
    corner_byte = record_start[corner_face] + 1 + 4 * (np.arange(n_corners) - face_offsets[:-1][corner_face])
    indices = np.ascontiguousarray(face_vertices, dtype="<i4").view(np.uint8).reshape(-1, 4)
    out[corner_byte[:, None] + np.arange(4)[None, :]] = indices
    return out.tobytes()


class PlySequence(FrameSequence):
    """``export ply DIR``: one binary PLY per frame and method (normals with ``--normals``)."""

    ext = "ply"

    def encoder(self, mesh, normal_set):
        return PlyFrames(mesh, with_normals=normal_set is not None).frame

    def mesh_warnings(self, mesh) -> tuple:
        return colour_warnings(mesh, "ply")


register(Format("ply", "DIR", "binary little-endian PLY per frame and method: vertices (+ normals, + an OBJ's "
                "vertex colours), the mesh's faces", "Blender, MeshLab, trimesh, Open3D", PlySequence, per_frame=True))

