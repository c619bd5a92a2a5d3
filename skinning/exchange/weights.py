"""Weight files (npz) <-> :class:`SkinWeights`.

A weight file is an npz archive (``np.savez``, compressed or not) holding

=====================  ================  ====================================================
key                    shape, dtype      meaning
=====================  ================  ====================================================
``joint_names``        (J,) str          the joints the indices refer to
``influence_joints``   (V, K) int        joint index per vertex and influence
``influence_weights``  (V, K) float      weight per vertex and influence
``bone_metres``        (J,) float        optional: bone lengths (metres) the weights were made for
``cor_centres``        (V, 3) float      optional: centres of rotation for CoR skinning made
                                         with these weights (NaN rows: none); other readers
                                         ignore the extra array
``mesh_faces_sha256``  () str            optional: digest of the mesh's faces: a mesh with other
                                         faces and other positions is refused (its vertices
                                         in another order; a re-triangulated or reshaped mesh
                                         of the same vertices is not)
``mesh_points_sha256`` () str            optional: digest of the rest positions the centres
                                         were computed at: on a moved, scaled or reshaped mesh
                                         they are computed again
=====================  ================  ====================================================

Reading checks each array's shape and dtype in its ``.npy`` header against the mesh and the
skeleton before reading any data, so a file whose header claims a huge array is refused in one
line instead of allocating it; nothing is unpickled.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import atomic_open
from skinning.types import SkinWeights
from skinning.weights import dense_weights, truncate

#: The arrays a weight file must hold, and the optional one.
REQUIRED = ("joint_names", "influence_joints", "influence_weights")
OPTIONAL = ("bone_metres", "cor_centres", "mesh_faces_sha256", "mesh_points_sha256")
#: Most influences per vertex a file may hold (other tools write 4 or 8; the binding keeps at most
#: :data:`skinning.weights.INFLUENCE_LIMIT`).
MAX_FILE_INFLUENCES = 64
#: Longest joint name, in characters.
MAX_NAME = 1024
#: What reading an archive member can raise on a damaged or hostile file.
READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, NotImplementedError, RuntimeError,
                zlib.error, struct.error, SyntaxError, RecursionError)


def mesh_digests(mesh) -> dict:
    """``mesh_faces_sha256`` (of the face lists: the vertex order) and ``mesh_points_sha256`` (of
    the rest positions, float64) of a :class:`skinning.types.Mesh`."""
    import hashlib

    faces = hashlib.sha256(np.ascontiguousarray(mesh.face_offsets, dtype=np.int64).tobytes())
    faces.update(np.ascontiguousarray(mesh.face_vertices, dtype=np.int64).tobytes())
    points = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    return {"mesh_faces_sha256": faces.hexdigest(), "mesh_points_sha256": points.hexdigest()}


def save_weights(path: str | os.PathLike, weights: SkinWeights, centres: np.ndarray | None = None,
                 mesh=None) -> None:
    """npz with ``joint_names`` (J,) str, ``influence_joints`` (V, K) int64, ``influence_weights``
    (V, K) float64 and, when known, ``bone_metres`` (J,) float64 (the bone lengths in metres of
    the skeleton the weights were made for, see :func:`load_weights`), ``cor_centres`` (V, 3)
    float64 (``centres``, see :func:`load_centres`) and the ``mesh``'s digests
    (:func:`mesh_digests`); written atomically."""
    arrays = dict(joint_names=np.asarray(weights.joint_names, dtype=str),
                  influence_joints=weights.joints.astype(np.int64), influence_weights=weights.weights)
    if weights.bone_metres is not None:
        arrays["bone_metres"] = np.asarray(weights.bone_metres, dtype=np.float64)
    if centres is not None:
        arrays["cor_centres"] = np.asarray(centres, dtype=np.float64)
    if mesh is not None:
        arrays.update({key: np.asarray(value) for key, value in mesh_digests(mesh).items()})
    with atomic_open(path, "wb") as handle:
        np.savez(handle, **arrays)


def _one_line(error: BaseException) -> str:
    text = str(error).strip()
    return (text.splitlines()[0] if text else type(error).__name__)[:200]


def _not_a_weight_file(path: str, why: str) -> MocapskinError:
    return MocapskinError(f"{path}: not a mocapskin weight file (an npz with joint_names, influence_joints, "
                          f"influence_weights): {why}")


def _header(archive: zipfile.ZipFile, member: str) -> tuple:
    """(shape, dtype) from the ``.npy`` header of ``member``, reading nothing else."""
    with archive.open(member) as handle:
        version = np.lib.format.read_magic(handle)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
        else:               # 2.0 and 3.0 (utf-8 field names) share the layout
            shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
    return tuple(int(n) for n in shape), dtype


def _check_headers(path: str, headers: dict, n_vertices: int, n_joints: int) -> None:
    """Refuse shapes and dtypes that do not fit the mesh and the skeleton (before any data is read)."""
    shape, dtype = headers["joint_names"]
    if len(shape) > 1 or dtype.kind not in "US":
        raise MocapskinError(f"{path}: joint_names must be a 1-D array of strings, got shape {shape} "
                             f"dtype {dtype.str}")
    count = shape[0] if shape else 1
    if not 1 <= count <= n_joints:
        raise MocapskinError(f"{path}: {count} joint names; the skeleton has {n_joints} joints")
    if dtype.itemsize > 4 * MAX_NAME:
        raise MocapskinError(f"{path}: joint names longer than {MAX_NAME} characters")
    joints, weights = headers["influence_joints"], headers["influence_weights"]
    for key, (shape, dtype), kinds in (("influence_joints", joints, "iu"), ("influence_weights", weights, "iuf")):
        if len(shape) != 2:
            raise MocapskinError(f"{path}: {key} must be (V, K), got shape {shape}")
        if dtype.kind not in kinds:
            raise MocapskinError(f"{path}: {key} must hold {'integers' if kinds == 'iu' else 'numbers'}, "
                                 f"got dtype {dtype.str}")
    if joints[0] != weights[0]:
        raise MocapskinError(f"{path}: influence_joints {joints[0]} and influence_weights {weights[0]} "
                             "must both be (V, K)")
    if joints[0][0] != n_vertices:
        raise MocapskinError(f"{path}: weights for {joints[0][0]} vertices, the mesh has {n_vertices}")
    if not 1 <= joints[0][1] <= MAX_FILE_INFLUENCES:
        raise MocapskinError(f"{path}: {joints[0][1]} influences per vertex, expected 1..{MAX_FILE_INFLUENCES}")
    if "cor_centres" in headers:
        shape, dtype = headers["cor_centres"]
        if shape != (n_vertices, 3) or dtype.kind != "f":
            raise MocapskinError(f"{path}: cor_centres must be ({n_vertices}, 3) numbers, one centre per vertex, "
                                 f"got shape {shape} dtype {dtype.str}")
    for key in ("mesh_faces_sha256", "mesh_points_sha256"):
        if key in headers and (headers[key][0] != () or headers[key][1].kind not in "US"
                               or headers[key][1].itemsize > 4 * 64):
            raise MocapskinError(f"{path}: {key} must be one digest (a string), got shape {headers[key][0]} "
                                 f"dtype {headers[key][1].str}")
    if "bone_metres" in headers:
        shape, dtype = headers["bone_metres"]
        if shape != (count,) or dtype.kind not in "iuf":
            raise MocapskinError(f"{path}: bone_metres must be {count} numbers, one per joint, "
                                 f"got shape {shape} dtype {dtype.str}")


def read_weight_arrays(path: str | os.PathLike, n_vertices: int, n_joints: int) -> dict:
    """The arrays of a weight file (:data:`REQUIRED`, and :data:`OPTIONAL` when present), their
    headers checked first against ``n_vertices`` and ``n_joints``; MocapskinError naming the file
    for anything else (not an npz, a missing or misshapen array, damaged data)."""
    path = os.fspath(path)
    try:
        archive = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else _one_line(error)
        raise _not_a_weight_file(path, f"not an npz archive ({reason})") from None
    with archive:
        members = {name[:-4]: name for name in archive.namelist() if name.endswith(".npy")}
        missing = [key for key in REQUIRED if key not in members]
        if missing:
            raise _not_a_weight_file(path, f"no {', '.join(missing)}")
        keys = REQUIRED + tuple(key for key in OPTIONAL if key in members)
        try:
            headers = {key: _header(archive, members[key]) for key in keys}
        except READ_ERRORS as error:
            raise _not_a_weight_file(path, f"damaged array header ({_one_line(error)})") from None
        _check_headers(path, headers, n_vertices, n_joints)
        arrays = {}
        for key in keys:
            try:
                with archive.open(members[key]) as handle:
                    arrays[key] = np.lib.format.read_array(handle, allow_pickle=False)
            except READ_ERRORS as error:
                raise _not_a_weight_file(path, f"cannot read {key} ({_one_line(error)})") from None
            if arrays[key].shape != headers[key][0]:
                raise _not_a_weight_file(path, f"{key} is truncated")
    return arrays


def load_weights(path: str | os.PathLike, joint_names: tuple, n_vertices: int,
                 bone_metres: np.ndarray | None = None, refitted: tuple = (), mesh=None) -> SkinWeights:
    """Read a weight file and check it against the skeleton and mesh; joint indices are mapped by
    name, so a file written for the same joints in another order still applies. A file that
    records ``bone_metres`` must match the given ones (weights made for an arm fitted to the mesh
    do not fit the ASF's longer arm, nor the other way round); other tools' files need not, and
    load with ``bone_metres`` None. ``refitted`` names the bones whose lengths the binding may
    have changed (for the message). A file that records its mesh (:func:`mesh_digests`) is
    refused for a ``mesh`` with other faces and other positions: the same count of vertices in
    another order. Every problem is a one-line MocapskinError naming the file.
    """
    path = os.fspath(path)
    arrays = read_weight_arrays(path, n_vertices, len(joint_names))
    if mesh is not None and "mesh_faces_sha256" in arrays and "mesh_points_sha256" in arrays:
        digests = mesh_digests(mesh)        # other faces and other positions: the vertices in another order
        if all(str(arrays[key]) != digests[key] for key in ("mesh_faces_sha256", "mesh_points_sha256")):
            raise MocapskinError(f"{path}: these weights were saved for a mesh with other faces and positions "
                                 f"than {mesh.source} (its vertices in another order?); compute weights for this "
                                 "mesh")
    names = tuple(n.decode("utf-8", "replace") if isinstance(n, bytes) else str(n)
                  for n in np.atleast_1d(arrays["joint_names"]))
    joints = arrays["influence_joints"]
    w = np.asarray(arrays["influence_weights"], dtype=np.float64)
    saved = np.asarray(arrays["bone_metres"], dtype=np.float64) if "bone_metres" in arrays else None
    missing = [n for n in names if n not in joint_names]
    if missing:
        raise MocapskinError(f"{path}: joints not in the skeleton: {', '.join(repr(n) for n in missing[:8])}"
                             + (" ..." if len(missing) > 8 else ""))
    if len(set(names)) != len(names):
        repeated = next(n for n in names if names.count(n) > 1)
        raise MocapskinError(f"{path}: joint {repeated!r} is named twice in joint_names")
    if joints.size and (joints.min() < 0 or joints.max() >= len(names)):
        raise MocapskinError(f"{path}: joint indices outside 0..{len(names) - 1}")
    joints = joints.astype(np.int64)
    if not np.isfinite(w).all() or (w < 0).any():
        raise MocapskinError(f"{path}: weights must be finite and non-negative")
    mapping = np.array([joint_names.index(n) for n in names], dtype=np.int64)
    if saved is not None:
        if not np.isfinite(saved).all():
            raise MocapskinError(f"{path}: bone_metres must be {len(names)} finite numbers, one per joint")
        if bone_metres is not None:
            _check_lengths(path, names, saved, np.asarray(bone_metres, dtype=np.float64)[mapping], refitted)
        if len(names) == len(joint_names):
            saved = saved[np.argsort(mapping)]        # into the skeleton's joint order
        else:
            saved = None                              # a subset of the joints: lengths incomplete
    joints = mapping[joints]
    largest = w.max(axis=1, keepdims=True) if w.size else np.zeros((len(w), 1))
    if (largest <= 0).any():
        raise MocapskinError(f"{path}: vertex {int(np.flatnonzero(largest[:, 0] <= 0)[0])} has no weight")
    with np.errstate(over="ignore", invalid="ignore"):
        well_formed = (np.allclose(w.sum(1), 1.0, atol=1e-9) and (np.diff(w, axis=1) <= 0).all())
    if not well_formed:          # another tool's file: sort, renormalise (rows scaled to 1 first: no overflow)
        joints, w = truncate(dense_weights(SkinWeights(joints, w / largest, tuple(joint_names))), joints.shape[1])
    return SkinWeights(joints=joints, weights=w, joint_names=tuple(joint_names), bone_metres=saved)


def load_centres(path: str | os.PathLike, n_vertices: int, n_joints: int, mesh=None) -> np.ndarray | None:
    """The ``cor_centres`` (V, 3) float64 of a weight file (NaN rows: no centre), or None when it
    has none, or when ``mesh`` is given and its rest positions are not those the centres were
    computed at (``mesh_points_sha256`` another, or not recorded): centres are positions, so a
    mesh moved, scaled or reshaped since needs its own (computed again). The file is checked as
    :func:`read_weight_arrays` does, and infinite centres are refused (MocapskinError naming the
    file)."""
    path = os.fspath(path)
    arrays = read_weight_arrays(path, n_vertices, n_joints)
    centres = arrays.get("cor_centres")
    if centres is None:
        return None
    if mesh is not None and str(arrays.get("mesh_points_sha256", "")) != mesh_digests(mesh)["mesh_points_sha256"]:
        return None
    centres = np.asarray(centres, dtype=np.float64)
    if np.isinf(centres).any():
        raise MocapskinError(f"{path}: cor_centres must be finite (NaN for a vertex without a centre)")
    return centres


def _check_lengths(path: str, names: tuple, saved: np.ndarray, current: np.ndarray, refitted: tuple) -> None:
    """Raise MocapskinError naming the bones whose saved length (metres) differs from the current one."""
    differ = np.flatnonzero(~np.isclose(saved, current, rtol=1e-6, atol=1e-12))
    if not len(differ):
        return
    listed = ", ".join(f"{names[i]} {saved[i]:.4g} m (now {current[i]:.4g} m)" for i in differ[:4])
    listed += " ..." if len(differ) > 4 else ""
    if all(names[i] in refitted for i in differ):
        hint = "bind with the --limbs option they were saved with"
    else:
        hint = "they were made for another skeleton"
    raise MocapskinError(f"{path}: weights made for other bone lengths: {listed}; {hint}")
