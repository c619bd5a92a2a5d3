"""The bind stage as one pure function: mesh + skeleton -> :class:`Binding`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from skinning import weights as skin_weights
from skinning.align import (
    INSIDE_WARN,
    TURN_WARN_DEG,
    Alignment,
    aligned_bind_pose,
    bones_inside,
    estimate_alignment,
    fitted_skeleton,
    ground_parts,
    shoulder_turn,
    stance,
    stance_notes,
    turn_residual,
    up_axis,
)
from skinning.errors import MocapskinError
from skinning.exchange.meshes import check_mesh
from skinning.exchange.weights import load_centres, load_weights
from skinning.geometry import CANONICAL_FROM_MESH, triangulate
from skinning.kinematics import bone_ends
from skinning.types import Binding, Mesh, Skeleton

WEIGHT_METHODS = ("projection", "nearest", "heat")
#: Largest mesh units per skeleton unit (mm per m is 1e3): with the mesh's coordinates and the
#: motion's lengths below 1e12, skinned frames then stay far inside float32's range.
MAX_SCALE = 1e12


#: A mesh less tall than this fraction of its width is no whole standing figure (a T-pose is
#: about 1; an upper body in T-pose 0.5).
FIGURE_ASPECT = 0.7


def surface_points(mesh, leave_out: np.ndarray | None = None) -> np.ndarray:
    """(S, 3) the positions a mesh's faces use, each once, in file order: what the alignment
    measures. A vertex no face uses (a stray point at 100 m) or the copies of a position that a UV
    seam splits (a glTF's) would move its extents and centres; for a mesh with neither, the
    vertices as they are. ``leave_out`` (V,) bool: vertices not measured (ground parts)."""
    vertices = np.asarray(mesh.vertices)
    used = np.zeros(len(vertices), dtype=bool)
    used[np.asarray(mesh.face_vertices)] = True
    if leave_out is not None:
        used &= ~np.asarray(leave_out, dtype=bool)
    rows = np.flatnonzero(used)
    _, first = np.unique(vertices[rows], axis=0, return_index=True)
    if len(first) == len(vertices):
        return vertices
    return vertices[rows[np.sort(first)]]


def _ground(mesh, triangles, surface, up) -> np.ndarray:
    """(V,) bool: the mesh's ground parts (:func:`skinning.align.ground_parts`) along ``up``, else
    along the up axis measured on ``surface``, else along the other one where, without them, the
    mesh measures up that way: a floor wider than the figure is tall made it lie along Z."""
    if up is not None:
        return ground_parts(mesh.vertices, triangles, up)
    measured = up_axis(surface)
    found = ground_parts(mesh.vertices, triangles, measured)
    if found.any():
        return found
    other = "z" if measured == "y" else "y"
    found = ground_parts(mesh.vertices, triangles, other)
    if found.any() and up_axis(surface_points(mesh, leave_out=found)) == other:
        return found
    return np.zeros(len(mesh.vertices), dtype=bool)


def bind(skeleton: Skeleton, mesh: Mesh, align: str = "auto", up: str | None = None, scale: float | None = None,
         offset=None, arm_angle: float | None = None, leg_angle: float | None = None,
         weights: str = "projection", smooth: int = 2, max_influences: int = skin_weights.MAX_INFLUENCES,
         weights_file: str | None = None, limbs: str | None = None, progress=None, centres: bool = False) -> Binding:
    """Align ``mesh`` to ``skeleton`` and weight it.

    Parameters
    ----------
    align : str
        ``"auto"`` measures what is not given (up, facing, scale, offset, arm and leg angles,
        limb aims); ``"none"`` uses the skeleton's rest pose as it is, with only the given
        ``up``/``scale``/``offset`` (defaults Y, 1, 0) and ``arm_angle``/``leg_angle`` applied.
    limbs : str, optional
        ``"fit"`` (the default with ``align="auto"``) scales the arm bones to the mesh's elbows,
        wrists and fingertips (and shortens toes reaching past its feet), and the frames are
        played on those lengths; ``"keep"`` (the default with ``align="none"``) keeps the
        ASF's lengths.
    weights : str
        ``"projection"`` (the paper's method), ``"heat"`` (heat diffusion over the surface, Baran &
        Popovic 2007: :func:`skinning.weights.heat_weights`) or ``"nearest"``; ignored with
        ``weights_file``.
    smooth : int
        Rounds of smoothing over mesh edges after computing (not after loading) weights; the
        default 2 nearly halves the largest weight jump across an edge (0.77-1.0 -> 0.44-0.55
        on the shared meshes with four CMU subjects) where a bone's box ends.
    progress : callable, optional
        Called with 1 after each smoothing round.
    centres : bool
        Also give the binding its centres of rotation for CoR skinning: a weight file's own
        (``cor_centres``, when its weights are used as they are), else computed.

    Errors about the mesh name ``mesh.source``. A mesh that carries its own skin (a rigged
    glTF) is weighted all the same, with a warning in ``Binding.warnings``.
    """
    if align not in ("auto", "none"):
        raise MocapskinError(f"--align must be auto or none, not {align!r}")
    if limbs not in (None, "fit", "keep"):
        raise MocapskinError(f"--limbs must be fit or keep, not {limbs!r}")
    if limbs == "fit" and align == "none":
        raise MocapskinError("--limbs fit needs --align auto (it measures the mesh's arms)")
    if up not in (None, "y", "z"):
        raise MocapskinError(f"--up must be y or z, not {up!r}")
    for name, value in (("--scale", scale), ("--arm-angle", arm_angle), ("--leg-angle", leg_angle)):
        if value is not None and not np.isfinite(value):
            raise MocapskinError(f"{name} must be a finite number, not {value!r}")
    if scale is not None and not scale > 0:
        raise MocapskinError(f"--scale must be positive, not {scale!r}")
    if offset is not None and (np.shape(offset) != (3,) or not np.isfinite(offset).all()):
        raise MocapskinError(f"--offset must be three finite numbers, not {offset!r}")
    check_mesh(mesh)
    source = mesh.source
    # Absurd inputs (a stray vertex at 1e200, --scale 1e-200) overflow on the way; the bones are
    # checked below (weights.bone_segments) and named in one error instead of numpy warnings.
    triangles = triangulate(mesh.face_offsets, mesh.face_vertices)
    grounded = None
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        surface = surface_points(mesh)
        if align == "auto":
            grounded = _ground(mesh, triangles, surface, up)
            if grounded.any():
                surface = surface_points(mesh, leave_out=grounded)
            alignment = estimate_alignment(skeleton, surface, up=up, scale=scale, offset=offset,
                                           arm_angle=arm_angle, leg_angle=leg_angle, limbs=limbs or "fit",
                                           source=source)
        else:
            alignment = Alignment(up=up or "y", scale=1.0 if scale is None else float(scale),
                                  offset=np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64),
                                  arm_angle=arm_angle, leg_angle=leg_angle)
        bind_world = aligned_bind_pose(skeleton, alignment)
        rig = fitted_skeleton(skeleton, alignment)
        starts, ends = bind_world[:, :3, 3], bone_ends(rig, bind_world)
    skin_weights.bone_segments(starts, ends, source)
    if not (np.isfinite(alignment.mesh_from_skeleton).all() and abs(alignment.scale) < MAX_SCALE):
        raise MocapskinError(f"{source}: the alignment's scale {alignment.scale:.3g} is absurd (mesh units per "
                             f"skeleton unit, at most {MAX_SCALE:g}): check the mesh's size and --scale")
    metres = np.asarray(rig.lengths, dtype=np.float64) * rig.metres_per_unit
    refitted = tuple(name for name, *_ in alignment.lengths)
    warnings = ()
    if align == "auto":
        turn = shoulder_turn(surface, alignment.up)
        if abs(turn_residual(turn, alignment.facing)) > TURN_WARN_DEG:
            warnings += (f"{source}: its shoulders run {turn:.0f} deg from the left-right axis (X; up "
                         f"{alignment.up.upper()}): bind turns a mesh by quarter turns only, so this one is not "
                         "aligned right; turn it to face +Z, -Z, +X or -X",)
        warnings += tuple(f"{skeleton.source}: {note}" for note in stance_notes(stance(skeleton)))
        canonical = surface @ CANONICAL_FROM_MESH[alignment.up].T
        tall, wide = np.ptp(canonical[:, 1]), max(np.ptp(canonical[:, 0]), np.ptp(canonical[:, 2]))
        if tall < FIGURE_ASPECT * wide:
            warnings += (f"{source}: it is {wide / tall:.1f} times as wide as it is tall (up "
                         f"{alignment.up.upper()}): a whole standing figure, feet to head, is about as tall as its "
                         "arm span or taller, and bind sizes the skeleton by the mesh's height; a part of a figure "
                         "(an upper body) binds the whole skeleton into it",)
    if grounded is not None and grounded.any():
        warnings += (f"{source}: {int(grounded.sum())} of its vertices are a floor or base the figure stands on (a "
                     "flat piece at the bottom, wider than feet): the alignment leaves them out, but they are "
                     "skinned with the feet; keep only the figure in the file",)
    with np.errstate(all="ignore"):
        inside, looked = bones_inside(rig, bind_world, mesh.vertices, triangles)
    if looked and inside < INSIDE_WARN * looked:
        warnings += (f"{source}: only {inside} of {looked} limb and spine bones lie inside the mesh as bound (up "
                     f"{alignment.up.upper()}, scale {alignment.scale:.4g}): the alignment is likely wrong (a mesh "
                     "upside down or lying down, a floor or a prop in the file, another unit); pin --up, --scale "
                     "or --offset, or keep only the body in the file",)
    if mesh.skin_joints:
        warnings += (f"{source}: its own skin ({mesh.skin_joints} joints) is not used; weights are computed"
                     if weights_file is None else
                     f"{source}: its own skin ({mesh.skin_joints} joints) is not used; weights are from "
                     f"{weights_file}",)
    cor = None
    if weights_file is not None:
        w = load_weights(weights_file, skeleton.names, mesh.n_vertices, metres, refitted, mesh=mesh)
        if centres and w.n_influences <= max_influences:      # made with these weights (at these positions): kept
            cor = load_centres(weights_file, mesh.n_vertices, len(skeleton.names), mesh=mesh)
        w = skin_weights.with_influences(w, max_influences) if w.n_influences > max_influences else w
        if w.bone_metres is None and refitted:
            warnings += (f"{weights_file} does not say which bone lengths its weights were made for, and this "
                        f"binding fitted {', '.join(sorted({r.split('_', 1)[1] for *_, r in alignment.lengths}))} "
                        "to the mesh: if they were "
                        "made with the ASF's lengths (an older mocapskin, or --limbs keep), bind with --limbs keep",)
    else:
        if weights == "projection":
            used = np.zeros(mesh.n_vertices, dtype=bool)
            used[mesh.face_vertices] = True
            w = skin_weights.projection_weights(mesh.vertices, starts, ends, skeleton.names, max_influences,
                                                source=source, used=used)
        elif weights == "heat":
            w = skin_weights.heat_weights(mesh.vertices, triangulate(mesh.face_offsets, mesh.face_vertices), starts,
                                          ends, skeleton.names, max_influences, source=source)
        elif weights == "nearest":
            w = skin_weights.nearest_weights(mesh.vertices, starts, ends, skeleton.names, max_influences,
                                             source=source)
        else:
            raise MocapskinError(f"unknown weights {weights!r} (expected projection, heat, nearest or a .npz file)")
        w = replace(w, bone_metres=metres)
        if smooth:
            w = skin_weights.smooth_weights(w, triangulate(mesh.face_offsets, mesh.face_vertices), smooth,
                                            progress=progress, vertices=mesh.vertices)
    if centres and cor is None:
        from skinning.cor import centres_of_rotation

        cor = centres_of_rotation(mesh.vertices, triangulate(mesh.face_offsets, mesh.face_vertices), w.joints,
                                  w.weights)
    return Binding(mesh=mesh, bind_world=bind_world, mesh_from_skeleton=alignment.mesh_from_skeleton, weights=w,
                   summary=alignment.describe(), up=alignment.up, facing=alignment.facing, scale=alignment.scale,
                   skeleton=rig, warnings=warnings, centres=cor)
