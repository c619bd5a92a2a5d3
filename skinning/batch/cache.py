"""The binding cache: a binding is computed once per (skeleton, mesh, bind options) and shared
by every clip of that subject, in every worker.

The key is a digest of the parsed skeleton (its arrays: the same ASF read twice, or two BVH
files with one hierarchy, give one key), the mesh file's bytes, the bind options (and the bytes
of a ``--weights FILE``), and the source of the modules that compute bindings (a new version
recomputes). An entry is two files in ``CACHE/bindings/``: ``KEY.weights.npz`` (a weight file,
:mod:`skinning.exchange.weights`, read back with its checks) and ``KEY.binding.npz`` (the
alignment: bind pose, mesh-from-skeleton, bone lengths, summary), each written atomically, the
second last. Workers take an exclusive lock on ``KEY.lock`` while they look and compute, so
concurrent workers wait for the first one's entry instead of computing it again. Each process
also keeps the bindings it used in memory.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace

import numpy as np

from skinning.errors import MocapskinError

#: Bump when the entry layout changes.
VERSION = 1
#: Modules whose code decides a binding's numbers (the roles the alignment asks for, the mesh as
#: read, the weights, the bind pose).
_CODE = ("skinning.bind", "skinning.align", "skinning.weights", "skinning.kinematics", "skinning.geometry",
         "skinning.roles", "skinning.exchange.meshes", "skinning.exchange.gltf_scene", "skinning.exchange.obj",
         "skinning.heat", "skinning.cor")
#: Options of :func:`skinning.bind.bind` that the key covers (besides the mesh).
BIND_KEYS = ("align", "up", "scale", "offset", "arm_angle", "leg_angle", "limbs", "weights", "smooth",
             "influences")

_MEMORY: dict = {}          # key -> Binding, per process
_MESHES: dict = {}          # (realpath, mtime_ns, size) -> (digest, Mesh)
_CODE_DIGEST: list = []


def _file_digest(path: str) -> str:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    except OSError as error:
        raise MocapskinError(f"{path}: cannot read: {error.strerror or error}") from None
    return digest.hexdigest()


def _code_digest() -> str:
    if not _CODE_DIGEST:
        import importlib

        digest = hashlib.sha256()
        for name in _CODE:
            module = importlib.import_module(name)
            with open(module.__file__, "rb") as handle:
                digest.update(handle.read())
        _CODE_DIGEST.append(digest.hexdigest())
    return _CODE_DIGEST[0]


def skeleton_digest(skeleton) -> str:
    """A digest of everything in a Skeleton but its source name (its ``--joint-map`` included:
    other roles, another binding)."""
    digest = hashlib.sha256()
    for value in (skeleton.names, skeleton.axis_orders, skeleton.dofs, skeleton.root_order, skeleton.length_unit,
                  skeleton.length_scale, skeleton.metres_per_unit, skeleton.mass, skeleton.angle_unit,
                  skeleton.joint_map, skeleton.channels):
        digest.update(repr(value).encode())
    attach = skeleton.attach if skeleton.attach is not None else np.zeros(0)
    for array in (skeleton.parents, skeleton.directions, skeleton.lengths, skeleton.axis_angles,
                  skeleton.root_position, attach, *skeleton.limits):
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def load_mesh_once(path: str):
    """(content digest, Mesh) of a mesh file, read once per process (again when the file changes)."""
    from skinning.exchange.meshes import load_mesh

    try:
        stat = os.stat(path)
    except OSError as error:
        raise MocapskinError(f"{path}: cannot read: {error.strerror or error}") from None
    key = (os.path.realpath(path), stat.st_mtime_ns, stat.st_size)
    if key not in _MESHES:
        _MESHES[key] = (_file_digest(path), load_mesh(path))
    return _MESHES[key]


def binding_key(skeleton, mesh_digest: str, options: dict) -> str:
    """The cache key of binding ``skeleton`` to a mesh (its file's digest) with ``options``."""
    weights = options.get("weights", "projection")
    weights_digest = _file_digest(weights) if weights not in ("projection", "nearest") else ""
    chosen = {k: options.get(k) for k in BIND_KEYS}
    text = json.dumps([VERSION, _code_digest(), skeleton_digest(skeleton), mesh_digest, weights_digest, chosen],
                      sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def compute_binding(skeleton, mesh, options: dict):
    """:func:`skinning.bind.bind` with the bind stage's options."""
    from skinning.bind import WEIGHT_METHODS, bind

    weights = options.get("weights", "projection")
    method, weights_file = (weights, None) if weights in WEIGHT_METHODS else ("projection", weights)
    smooth = options.get("smooth", 2)
    return bind(skeleton, mesh, align=options.get("align", "auto"), up=options.get("up"),
                scale=options.get("scale"), offset=options.get("offset"), arm_angle=options.get("arm_angle"),
                leg_angle=options.get("leg_angle"), weights=method, smooth=smooth if weights_file is None else 0,
                max_influences=options.get("influences", 4), weights_file=weights_file, limbs=options.get("limbs"))


def _save(folder: str, key: str, binding) -> None:
    from skinning.exchange.atomic import atomic_open
    from skinning.exchange.weights import save_weights

    save_weights(os.path.join(folder, f"{key}.weights.npz"), binding.weights, binding.centres, mesh=binding.mesh)
    rig = binding.skeleton
    with atomic_open(os.path.join(folder, f"{key}.binding.npz"), "wb") as handle:
        np.savez(handle, bind_world=binding.bind_world, mesh_from_skeleton=binding.mesh_from_skeleton,
                 lengths=np.asarray(rig.lengths, dtype=np.float64), summary=np.asarray(binding.summary),
                 up=np.asarray(binding.up), facing=np.int64(binding.facing), scale=np.float64(binding.scale),
                 warnings=np.asarray(list(binding.warnings) or [""], dtype=str))


def _load(folder: str, key: str, skeleton, mesh):
    """The cached Binding, or None when the entry is absent or unreadable."""
    from skinning.exchange.weights import READ_ERRORS, load_centres, load_weights
    from skinning.types import Binding

    pose = os.path.join(folder, f"{key}.binding.npz")
    if not os.path.isfile(pose):
        return None
    try:
        with np.load(pose, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        rig = replace(skeleton, lengths=arrays["lengths"])
        metres = np.asarray(rig.lengths, dtype=np.float64) * rig.metres_per_unit
        path = os.path.join(folder, f"{key}.weights.npz")
        weights = load_weights(path, skeleton.names, mesh.n_vertices, metres, mesh=mesh)
        centres = load_centres(path, mesh.n_vertices, len(skeleton.names), mesh=mesh)
    except (*READ_ERRORS, MocapskinError):
        return None                     # damaged (empty, truncated, garbage): computed again and rewritten
    warnings = tuple(str(w) for w in arrays["warnings"] if str(w))
    return Binding(mesh=mesh, bind_world=arrays["bind_world"], mesh_from_skeleton=arrays["mesh_from_skeleton"],
                   weights=weights, summary=str(arrays["summary"]), up=str(arrays["up"]),
                   facing=int(arrays["facing"]), scale=float(arrays["scale"]), skeleton=rig, warnings=warnings,
                   centres=centres)


class _Locked:
    """An exclusive lock on a file (``flock``) for the ``with`` block."""

    def __init__(self, path: str):
        self.path = path

    def __enter__(self):
        import fcntl

        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as error:
            raise MocapskinError(f"{self.path}: cannot open the cache's lock: {error.strerror or error}") from None
        fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        os.close(self.fd)               # closing releases the lock
        return False


def cached_binding(skeleton, options: dict, cache: str | None, centres: bool = False) -> tuple:
    """(Binding, how) for ``skeleton`` and the bind options (``mesh`` and :data:`BIND_KEYS`);
    ``how``: ``"memory"`` (this process had it), ``"disk"`` (another clip's, from the cache
    directory) or ``"computed"`` (and stored). ``cache`` None: memory only. ``centres``: the
    binding also carries its CoR centres of rotation, computed once and stored with the entry's
    weights (``cor_centres``)."""
    digest, mesh = load_mesh_once(options["mesh"])
    key = binding_key(skeleton, digest, options)
    if key in _MEMORY and (_MEMORY[key].centres is not None or not centres):
        binding = _MEMORY[key]
        if binding.mesh is mesh:
            return binding, "memory"
        _MEMORY[key] = binding = replace(binding, mesh=mesh)
        return binding, "memory"
    if cache is None:
        binding, how = _MEMORY.get(key) or compute_binding(skeleton, mesh, options), "computed"
        if centres and binding.centres is None:
            binding = _with_centres(binding)
    else:
        folder = os.path.join(cache, "bindings")
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as error:
            raise MocapskinError(f"{folder}: cannot create the binding cache: {error.strerror or error}") from None
        with _Locked(os.path.join(folder, f"{key}.lock")):
            # A worker killed while it wrote this entry left its temporaries (the entry is written
            # under this lock, so any other writer of it is gone).
            from skinning.exchange.atomic import sweep_stale

            sweep_stale([os.path.join(folder, f"{key}.{part}.npz") for part in ("weights", "binding")])
            binding, how = _load(folder, key, skeleton, mesh), "disk"
            if binding is None or (centres and binding.centres is None):
                computed = binding or compute_binding(skeleton, mesh, options)
                if centres:
                    computed = _with_centres(computed)
                _save(folder, key, computed)
                # What every other clip will read: the same numbers whichever worker computed them.
                binding, how = _load(folder, key, skeleton, mesh) or computed, "computed"
    _MEMORY[key] = binding
    return binding, how


def _with_centres(binding):
    from skinning.stream import centres

    return replace(binding, centres=centres(binding))
