"""Import a mocapskin USD or glTF file into Blender and compare Blender's vertices with the npz of the
same chain: the check a user does by hand, scripted.

    blender -b -P tools/blender_compare.py -- OUT.usdc OUT.npz
    python tools/blender_compare.py OUT.glb OUT.npz        (with the bpy module: pip install bpy)

Make both files in one chain, e.g. ``... skin export usd OUT.usdc --skel export gltf OUT.glb
export npz OUT.npz``. USD is imported with every prim ("Visible Primitives Only" off); each mesh
(``lbs``, ``dqbs``, the rig's ``mesh`` deformed by Blender's armature) is evaluated at every tenth
frame's time code and compared, in the object's world (Blender's Y-up to Z-up turn), with
``vertices_<method>`` (the rig with ``vertices_lbs``). The glTF is imported at the clip's fps and
its mesh evaluated at frame ``round(t * fps)``; its vertices (split at UV seams) are paired with the
input's by their rest position and compared with the npz's LBS times the file's ``mocapskin_units``
node, turned to Blender's axes (x, -z, y). Prints the largest difference per mesh, in metres.
Not part of the test suite (Blender is not a dependency); Blender 4.2 gave 1e-6 m.
"""

from __future__ import annotations

import json
import struct
import sys

import bpy
import numpy as np


def evaluated(obj) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    world = np.array(ev.matrix_world)
    points = np.array([tuple(v.co) for v in mesh.vertices], dtype=np.float64)
    ev.to_mesh_clear()
    return points @ world[:3, :3].T + world[:3, 3]


def compare_usd(path, data) -> None:
    numbers, metres = data["frame_numbers"], float(data["metres_per_unit"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path, import_visible_only=False, set_frame_range=True)
    objects = {o.name: o for o in bpy.data.objects}
    worst: dict = {}
    for k in range(0, len(numbers), 10):
        bpy.context.scene.frame_set(int(numbers[k]))
        for name, key in (("lbs", "lbs"), ("dqbs", "dqbs"), ("mesh", "lbs")):
            if name not in objects or f"vertices_{key}" not in data:
                continue
            frame = objects["skeleton"] if name == "mesh" else objects[name]
            M = np.array(frame.matrix_world)
            expected = data[f"vertices_{key}"][k].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
            worst[name] = max(worst.get(name, 0.0), np.abs(evaluated(objects[name]) - expected).max() * metres)
    for name, value in worst.items():
        print(f"{path}: {name}: largest |Blender - mocapskin| {value:.3g} m")


def compare_gltf(path, data) -> None:
    numbers, fps = data["frame_numbers"], float(data["fps"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = int(round(fps))
    bpy.ops.import_scene.gltf(filepath=path)
    if path.lower().endswith(".glb"):
        raw = open(path, "rb").read()
        document = json.loads(raw[20:20 + struct.unpack("<I", raw[12:16])[0]])
    else:
        document = json.load(open(path))
    units = next(n for n in document["nodes"] if n.get("name") == "mocapskin_units")
    scale = units.get("scale", [1.0, 1.0, 1.0])[0]
    turn = np.eye(3)
    if "rotation" in units:                              # Z up -> Y up: (x, y, z) -> (x, z, -y)
        turn = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    gltf_to_blender = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])     # the importer's (x, y, z) -> (x, -z, y)
    to_blender = gltf_to_blender @ turn * scale
    mesh = next(o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys is None
                and len(o.data.vertices) >= len(data["rest_vertices"]))
    rest = np.asarray(data["rest_vertices"], dtype=np.float64)
    local = np.array([tuple(v.co) for v in mesh.data.vertices], dtype=np.float64) @ gltf_to_blender   # -> POSITION
    source = np.concatenate([np.argmin(((block[:, None, :] - rest[None]) ** 2).sum(-1), axis=1)   # nearest rest vertex
                             for block in np.array_split(local, max(1, len(local) // 256))])
    print(f"{path}: {len(local)} Blender vertices paired with {len(rest)} input vertices, largest rest distance "
          f"{np.abs(local - rest[source]).max():.3g} (mesh units)")
    worst = 0.0
    for k in range(0, len(numbers), 10):
        bpy.context.scene.frame_set(int(round((numbers[k] - numbers[0]) / fps * bpy.context.scene.render.fps)))
        expected = data["vertices_lbs"][k][source].astype(np.float64) @ to_blender.T
        worst = max(worst, np.abs(evaluated(mesh) - expected).max())
    print(f"{path}: largest |Blender - mocapskin| {worst:.3g} m")


def main(argv) -> None:
    if len(argv) != 2:
        raise SystemExit("usage: blender -b -P tools/blender_compare.py -- FILE.usd[c|a]|FILE.glb|FILE.gltf FILE.npz")
    path, npz = argv
    data = np.load(npz, allow_pickle=False)
    (compare_gltf if path.lower().endswith((".glb", ".gltf")) else compare_usd)(path, data)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
