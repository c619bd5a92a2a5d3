"""What a glTF / GLB file's JSON says beyond its triangles (which trimesh reads): the skins'
joints, which nodes instance a skinned mesh and where a viewer shows it, and the geometry trimesh
would read wrong (compressed, quantized), refused by name."""

from __future__ import annotations

import json
import os
import struct

import numpy as np

from skinning.errors import MocapskinError


def gltf_document(path: str) -> dict | None:
    """The JSON document of a glTF / GLB file (None when it cannot be read: trimesh then says
    what is wrong with the file)."""
    try:
        with open(path, "rb") as handle:
            if path.lower().endswith(".glb"):
                header = handle.read(20)
                if len(header) < 20 or header[:4] != b"glTF" or header[16:20] != b"JSON":
                    return None
                (length,) = struct.unpack("<I", header[12:16])
                document = json.loads(handle.read(min(length, 64 << 20)))
            else:
                document = json.loads(handle.read(64 << 20))
    except (OSError, ValueError, RecursionError):
        return None
    return document if isinstance(document, dict) else None


def gltf_skin_joints(document: dict | None) -> int:
    """Joints of the skins a glTF document declares (0 when none)."""
    return len({joint for skin in _list((document or {}).get("skins")) if isinstance(skin, dict)
                for joint in _list(skin.get("joints")) if isinstance(joint, int)})


def gltf_skinned_frames(document: dict | None) -> dict:
    """{frame: node index}: the scene-graph frames (as trimesh names them: the node's name, or its
    index as text when it has none) of the glTF nodes that instance a skinned mesh, where that
    name is the node's alone. glTF 2.0 ("Skins"): such a node's transform, and its parents', MUST
    be ignored (only the joints move a skinned mesh): :func:`skin_transforms` says what does."""
    from collections import Counter

    nodes = _list((document or {}).get("nodes"))
    keys = [str(n.get("name", i)) if isinstance(n, dict) else str(i) for i, n in enumerate(nodes)]
    counts = Counter(keys)
    return {key: k for k, (key, node) in enumerate(zip(keys, nodes))
            if isinstance(node, dict) and "skin" in node and "mesh" in node and counts[key] == 1}


def _local(node: dict) -> np.ndarray:
    """(4, 4) a glTF node's local transform: its ``matrix`` (column-major), else T * R * S."""
    M = np.eye(4)
    if isinstance(node.get("matrix"), list) and len(node["matrix"]) == 16:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = (node.get("rotation") or [0.0, 0.0, 0.0, 1.0])[:4]
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M[:3, :3] = R * np.asarray(node.get("scale") or [1.0, 1.0, 1.0], dtype=np.float64)[None, :3]
    M[:3, 3] = np.asarray(node.get("translation") or [0.0, 0.0, 0.0], dtype=np.float64)[:3]
    return M


def _globals(nodes: list) -> list:
    """(4, 4) world transform of every node (parents through their ``children``; a node no
    scene reaches is its own root). Cycles and bad indices end a chain."""
    parent = {}
    for k, node in enumerate(nodes):
        for child in _list(node.get("children")) if isinstance(node, dict) else []:
            if isinstance(child, int) and 0 <= child < len(nodes) and child not in parent:
                parent[child] = k
    out: dict = {}

    def world(k, seen=()):
        if k not in out:
            local = _local(nodes[k]) if isinstance(nodes[k], dict) else np.eye(4)
            up = parent.get(k)
            out[k] = local if up is None or up in seen else world(up, seen + (k,)) @ local
        return out[k]

    import sys

    depth = sys.getrecursionlimit()
    try:
        sys.setrecursionlimit(max(depth, 4 * len(nodes) + 100))
        return [world(k) for k in range(len(nodes))]
    finally:
        sys.setrecursionlimit(depth)


def _bin_chunk(path: str) -> tuple | None:
    """(where its data starts, the length its header declares) of a GLB's BIN chunk, None where
    there is none; raises OSError or struct.error for a file cut short."""
    with open(path, "rb") as handle:
        header = handle.read(20)
        (length,) = struct.unpack("<I", header[12:16])
        handle.seek(20 + length)
        chunk = handle.read(8)
    if len(chunk) < 8 or chunk[4:8] != b"BIN\0":
        return None
    return 28 + length, struct.unpack("<I", chunk[:4])[0]


def _beside(path: str, uri: str) -> str:
    """The file a glTF's relative ``uri`` names."""
    from urllib.parse import unquote

    return os.path.join(os.path.dirname(path), unquote(uri))


def _buffer(path: str, document: dict, index: int) -> bytes | None:
    """The bytes of buffer ``index``: a GLB's BIN chunk, a data URI, or a file beside ``path``."""
    import base64

    buffers = _list(document.get("buffers"))
    entry = buffers[index] if 0 <= index < len(buffers) and isinstance(buffers[index], dict) else None
    if entry is None:
        return None
    uri = entry.get("uri")
    try:
        if uri is None and path.lower().endswith(".glb"):
            found = _bin_chunk(path)
            if found is None:
                return None
            start, length = found
            with open(path, "rb") as handle:
                handle.seek(start)
                return handle.read(length)
        if isinstance(uri, str) and uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        if isinstance(uri, str):
            with open(_beside(path, uri), "rb") as handle:
                return handle.read()
    except (OSError, ValueError, IndexError, struct.error):
        return None
    return None


def _matrices(path: str, document: dict, index) -> np.ndarray | None:
    """(n, 4, 4) a MAT4 float accessor (inverse bind matrices), None where it cannot be read."""
    accessors, views = _list(document.get("accessors")), _list(document.get("bufferViews"))
    accessor = accessors[index] if isinstance(index, int) and 0 <= index < len(accessors) else None
    if not isinstance(accessor, dict) or accessor.get("componentType") != _GLTF_FLOAT or accessor.get("type") != "MAT4":
        return None
    view = views[accessor.get("bufferView", -1)] if 0 <= accessor.get("bufferView", -1) < len(views) else None
    if not isinstance(view, dict):
        return None
    data = _buffer(path, document, view.get("buffer", -1))
    count, stride = int(accessor.get("count", 0)), int(view.get("byteStride") or 64)
    start = int(view.get("byteOffset", 0)) + int(accessor.get("byteOffset", 0))
    span = stride * (count - 1) + 64                     # the bytes the accessor covers
    if data is None or count < 1 or stride < 64 or stride % 4 or start + span > len(data):
        return None
    floats = np.frombuffer(data, dtype="<f4", count=span // 4, offset=start)
    rows = np.lib.stride_tricks.as_strided(floats, (count, 16), (stride, 4))
    return np.asarray(rows, dtype=np.float64).reshape(count, 4, 4).transpose(0, 2, 1)     # column-major


def skin_transforms(path: str, document: dict, nodes_wanted) -> dict:
    """{node: (4, 4)} where a viewer shows the stored vertices of each skinned mesh node at rest:
    the joints' world transform times their inverse bind matrix, when that is one transform for
    all of the skin's joints (the scene in its bind pose: the identity as most exporters write it,
    or a uniform one such as an armature's scale that its inverse bind matrices include); the
    identity otherwise (the vertices as stored: the bind pose's space), or where the skin cannot
    be read. The scene's world transforms and each skin's matrices are read once."""
    with np.errstate(all="ignore"):      # (a damaged file's NaN and huge values: refused below as not finite)
        return _skin_transforms(path, document, nodes_wanted)


def _skin_transforms(path: str, document: dict, nodes_wanted) -> dict:
    nodes, skins = _list(document.get("nodes")), _list(document.get("skins"))
    world, shown_by_skin, out = None, {}, {}
    for node in nodes_wanted:
        index = nodes[node].get("skin") if isinstance(nodes[node], dict) else None
        if not isinstance(index, int) or not 0 <= index < len(skins) or not isinstance(skins[index], dict):
            out[node] = np.eye(4)
            continue
        if index not in shown_by_skin:
            skin = skins[index]
            joints = [j for j in _list(skin.get("joints")) if isinstance(j, int) and 0 <= j < len(nodes)]
            inverse = (_matrices(path, document, skin.get("inverseBindMatrices")) if "inverseBindMatrices" in skin
                       else np.broadcast_to(np.eye(4), (len(joints), 4, 4)))
            shown = np.eye(4)
            if joints and inverse is not None and len(inverse) >= len(joints) and np.isfinite(inverse).all():
                world = _globals(nodes) if world is None else world
                each = np.array([world[j] @ inverse[k] for k, j in enumerate(joints)])
                if np.isfinite(each).all() and np.abs(each - each[0]).max() <= 1e-4 * max(1.0, np.abs(each[0]).max()):
                    shown = each[0]
            shown_by_skin[index] = shown
        out[node] = shown_by_skin[index]
    return out


#: glTF extensions whose geometry trimesh cannot decode (it read zeros in their place).
GLTF_COMPRESSION = {"KHR_draco_mesh_compression": "Draco", "EXT_meshopt_compression": "meshoptimizer",
                    "KHR_meshopt_compression": "meshoptimizer"}
#: Float accessors' component type; glTF's others are integers.
_GLTF_FLOAT = 5126


def _list(value) -> list:
    """``value`` where it is a JSON array, else [] (a malformed file: trimesh then names what is wrong)."""
    return value if isinstance(value, list) else []


def _buffer_size(path: str, document: dict, index: int) -> int | None:
    """Bytes buffer ``index`` holds (a file beside ``path``: its size, unread), None where it is
    not there (a missing file is the reader's to name)."""
    entry = _list(document.get("buffers"))[index]
    uri = entry.get("uri") if isinstance(entry, dict) else None
    try:                                            # (a file's or the BIN chunk's bytes on disk, unread)
        if isinstance(uri, str) and not uri.startswith("data:"):
            return os.path.getsize(_beside(path, uri))
        if uri is None and path.lower().endswith(".glb"):
            found = _bin_chunk(path)
            return None if found is None else min(found[1], os.path.getsize(path) - found[0])
    except (OSError, ValueError, struct.error):
        return None
    data = _buffer(path, document, index)
    return None if data is None else len(data)


def check_gltf(path: str, document: dict | None) -> None:
    """Raise MocapskinError for a glTF whose buffers are shorter than it declares (trimesh raised
    a bare AssertionError), or whose geometry trimesh would read wrong: compressed (Draco,
    meshoptimizer: it read zeros in their place, and said so on stderr), or with positions,
    normals or texture coordinates stored as normalized integers (KHR_mesh_quantization; the
    core spec's integer UVs), whose values trimesh takes as they are, up to 65,535 times too large.
    Integer attributes that are not normalized are read right (a quantizing node's scale applies)."""
    if not document:
        return
    required = [e for e in _list(document.get("extensionsRequired")) if isinstance(e, str) and e in GLTF_COMPRESSION]
    if required:
        raise MocapskinError(f"{path}: cannot read mesh: its geometry is {GLTF_COMPRESSION[required[0]]}-"
                             f"compressed ({required[0]}), which this tool does not decode: export it "
                             "uncompressed")
    for k, entry in enumerate(_list(document.get("buffers"))):
        declared = entry.get("byteLength") if isinstance(entry, dict) else None
        held = _buffer_size(path, document, k) if isinstance(declared, int) else None
        if held is not None and held < declared:
            name = entry.get("uri") if isinstance(entry.get("uri"), str) and not entry["uri"].startswith("data:") \
                else ("its BIN chunk" if entry.get("uri") is None else "its data URI")
            raise MocapskinError(f"{path}: cannot read mesh: buffer {k} ({name}) holds {held:,} bytes, the file "
                                 f"declares {declared:,} (truncated?)")
    accessors = _list(document.get("accessors"))
    for mesh in _list(document.get("meshes")):
        for primitive in _list(mesh.get("primitives")) if isinstance(mesh, dict) else []:
            attributes = primitive.get("attributes") if isinstance(primitive, dict) else None
            for name, index in (attributes.items() if isinstance(attributes, dict) else ()):
                if not (name in ("POSITION", "NORMAL") or str(name).startswith("TEXCOORD_")):
                    continue
                accessor = accessors[index] if isinstance(index, int) and 0 <= index < len(accessors) else {}
                if (isinstance(accessor, dict) and accessor.get("normalized")
                        and accessor.get("componentType") != _GLTF_FLOAT):
                    raise MocapskinError(
                        f"{path}: cannot read mesh: its {name} are normalized integers (quantized: "
                        "KHR_mesh_quantization, gltfpack), which this tool does not read: export it with "
                        "float attributes (gltfpack -noq)")
