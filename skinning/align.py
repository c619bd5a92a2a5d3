"""Align a skin mesh and a skeleton: up axis, facing, scale, offset, and the bind pose's limbs.

Real meshes come in any unit, up axis and rest pose; the CMU rest pose (all angles zero) has the
arms horizontal and each femur 20 degrees outward. :func:`estimate_alignment` measures the mesh
and returns an :class:`Alignment`; :func:`aligned_bind_pose` turns it into the bind pose, in the
mesh's own coordinates, that the skin weights and the skinning transforms use.

The output stays in the mesh's space (its units and axes), so a skinned frame overlays the input
mesh and point caches apply to it unchanged: ``mesh_from_skeleton`` (a similarity: rotation for
the up axis and facing, uniform scale, offset) maps the skeleton's world into the mesh's, and
per-frame joint transforms are ``mesh_from_skeleton @ joint_world``.

Measurements (all in a canonical frame: Y up, facing +Z, left = +X):

* up axis: the larger of the mesh's Y and Z extents (a standing figure is taller than deep);
* facing: the toes point forward: the lowest vertices lie in front of the shins;
* scale: mesh height over the skeleton's joint height in the bind pose, divided by
  :data:`HEIGHT_FACTOR` (the skin reaches above the head joint and below the toes);
* offset: feet on the mesh's floor (:data:`SOLE`), root centred on the mesh's pelvis;
* arm angle: from each shoulder joint to the centroid of the far end of that arm's vertices,
  degrees below horizontal; leg angle: from each hip joint to the centroid of that leg's ankle
  region, degrees outward from vertical. The bind pose rotates each arm and leg subtree about
  its shoulder or hip to those angles; then each limb bone is aimed at the mesh (``aims``),
  the toes at their foot's front (:func:`_fit_toes`);
* arm lengths (``limbs="fit"``): the arm's centreline is traced from the shoulder to the fingertip
  (centroids of the skin on spheres about the shoulder, :func:`_trace_limb`); the wrist is the
  far end of its narrowest stretch, the elbow the point dividing shoulder-wrist in the
  skeleton's own upper-arm : forearm ratio, the fingertip the trace's end. The arm bones are
  scaled to reach them (upper arm and forearm aimed at them), and the motion is played on those
  lengths (its joint angles kept: the reach changes). At the height-based scale CMU arms are
  1.15-1.5x as long as the shared meshes' and their hands (``hand`` + ``fingers``) 0.3-0.42 as
  long, so with the ASF lengths the elbow and wrist land past the mesh's and the bones leave an
  A-pose arm. A fit that is not plausible for both arms is refused (:func:`_agreed`), the reason
  kept in ``fit_note``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from skinning.errors import MocapskinError
from skinning.geometry import CANONICAL_FROM_MESH, FACING_TURNS, mesh_from_canonical
from skinning.kinematics import bind_pose, bone_ends, bone_offsets, subtree
from skinning.roles import REQUIRED, SIDES
from skinning.rotations import matrix_rotating
from skinning.types import Skeleton

#: Mesh height / skeleton joint height for a standing figure: the head's skin reaches above
#: the head joint, the sole below the toe joint (both shared meshes and the sample: 1.03-1.06).
HEIGHT_FACTOR = 1.05
#: Height of the lowest joint above the mesh's floor, as a fraction of the mesh height.
SOLE = 0.015
#: Limb roots, by role (:mod:`skinning.roles`): (left, right).
ARMS = ("left_upper_arm", "right_upper_arm")
LEGS = ("left_thigh", "right_thigh")



@dataclass(frozen=True)
class Alignment:
    """How a skeleton sits in a mesh.

    Attributes
    ----------
    up : str
        The mesh's up axis, ``"y"`` or ``"z"``.
    facing : int
        +1 when the mesh faces +Z in the canonical frame (as CMU skeletons do), -1 when it
        faces -Z (it is turned 180 degrees about the up axis), +2 / -2 when it faces +X / -X (a
        quarter turn; :data:`skinning.geometry.FACING_TURNS`).
    scale : float
        Mesh units per skeleton unit.
    offset : (3,) float
        Where the skeleton's origin lands, in mesh coordinates.
    arm_angle : float or None
        Degrees below horizontal of both arms in the bind pose (None: left as the skeleton has it).
    leg_angle : float or None
        Degrees outward from vertical of both legs in the bind pose (None: as the skeleton has it).
    aims : tuple of (joint name, (3,) float)
        Limb bones re-aimed, after the arm and leg angles, at the centroid of the mesh's
        cross-section at their far end (skeleton frame, Y up): (bone, direction) pairs applied
        in order, each turning the bone's subtree about the bone's start.
    lengths : tuple of (joint name, float, float, str)
        Bone lengths fitted to the mesh (skeleton units), their factor of the parsed length and the
        bone's role (``left_forearm``; a hand's other bones count as ``left_hand``):
        they replace the ASF's in the bind pose and in every frame (see :func:`fitted_skeleton`);
        empty: the ASF's lengths.
    fit_note : str
        Why the arm lengths were not fitted although asked to ("" when they were, or were not asked).
    lift : float
        Skeleton units the bind pose is raised along the canonical up axis (Y) above the rest
        pose (root at its ASF / BVH position) so that it stands on the motion's floor, height 0,
        where a capture's feet are: its lowest joint :data:`SOLE` of the mesh's height above it,
        as the mesh's sole is below that joint. The offset maps that floor to the mesh's, so the
        skinned frames stand on the mesh's floor (with the rest pose itself, whose root is at 0
        and feet below it, they floated a hip height above it). 0 with ``--align none``: the mesh
        is in the rest pose's own space.
    turn : (3, 3) float
        Rotation from the skeleton's axes to the canonical frame (Y up, facing +Z, left +X),
        measured on its rest pose by :func:`stance` (a BVH from a Z-up tool, or one whose
        figure faces -Z or +X); the identity for CMU skeletons and most BVH, and with
        ``--align none``. The bind pose is turned by it before anything is measured.
    """

    up: str = "y"
    facing: int = 1
    scale: float = 1.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    arm_angle: float | None = None
    leg_angle: float | None = None
    aims: tuple = ()
    lengths: tuple = ()
    fit_note: str = ""
    lift: float = 0.0
    turn: np.ndarray = field(default_factory=lambda: np.eye(3))

    @property
    def mesh_from_canonical(self) -> np.ndarray:
        """(4, 4) similarity: the canonical frame (the skeleton's world turned by ``turn``) ->
        mesh coordinates."""
        M = np.eye(4)
        M[:3, :3] = self.scale * mesh_from_canonical(self.up, self.facing)
        M[:3, 3] = self.offset
        return M

    @property
    def mesh_from_skeleton(self) -> np.ndarray:
        """(4, 4) similarity: skeleton world -> mesh coordinates."""
        turn = np.eye(4)
        turn[:3, :3] = self.turn
        return self.mesh_from_canonical @ turn

    def describe(self) -> str:
        arm = "as rest" if self.arm_angle is None else f"{self.arm_angle:.1f} deg below horizontal"
        leg = "as rest" if self.leg_angle is None else f"{self.leg_angle:.1f} deg from vertical"
        offset = ",".join(f"{v:.4g}" for v in self.offset)
        facing = {1: "facing as the skeleton", -1: "turned 180 deg to face as the skeleton",
                  2: "turned 90 deg (from facing +X) to face as the skeleton",
                  -2: "turned 90 deg (from facing -X) to face as the skeleton"}[self.facing]
        text = (f"up {self.up.upper()}, {facing}, scale {self.scale:.4g}, "
                f"offset {offset}, arms {arm}, legs {leg}")
        if not np.allclose(self.turn, np.eye(3)):
            text += f", skeleton turned from {axis_name(self.turn[1])} up, facing {axis_name(self.turn[2])}"
        if self.fit_note:
            text += f", ASF arm lengths ({self.fit_note})"
        return f"{text}, {self.fitted}" if self.lengths else text

    @property
    def fitted(self) -> str:
        """The fitted lengths as factors of the ASF's, means of both sides: "upper arms x0.66,
        forearms x0.67, hands x2.63" ("ASF arm lengths" when none were fitted)."""
        if not self.lengths:
            return "ASF arm lengths"
        parts = []
        for label, bones in (("upper arms", ("upper_arm",)), ("forearms", ("forearm", "forearm_twist")),
                             ("hands", ("hand", "fingers", "thumb")), ("toes", ("toes",))):
            factors = [f for _, _, f, role in self.lengths if role.split("_", 1)[1] in bones]
            if factors:
                parts.append(f"{label} x{np.mean(factors):.2f}")
        return ", ".join(parts)


def axis_name(axis) -> str:
    """``(0, 0, -1)`` -> ``"-Z"``."""
    k = int(np.argmax(np.abs(axis)))
    return ("+" if axis[k] > 0 else "-") + "XYZ"[k]


def fitted_skeleton(skeleton: Skeleton, alignment: Alignment) -> Skeleton:
    """``skeleton`` with the bone lengths of ``alignment.lengths``: the skeleton that the bind pose
    and the frames of this alignment use (the skeleton itself when nothing was fitted)."""
    return _with_lengths(skeleton, alignment.lengths)


def _with_lengths(skeleton: Skeleton, fitted) -> Skeleton:
    """``skeleton`` with the (bone, length, factor) entries of ``fitted`` as its bone lengths."""
    if not fitted:
        return skeleton
    lengths = np.array(skeleton.lengths, dtype=np.float64)
    for name, length, *_ in fitted:
        lengths[skeleton.index(name)] = length
    return replace(skeleton, lengths=lengths)


def body(skeleton: Skeleton) -> np.ndarray:
    """(n,) int: the joints of the figure, the subtree of the deepest joint above all its limbs
    (:data:`skinning.roles.REQUIRED`; the whole skeleton when a limb has no role). A BVH of
    several ROOTs (a figure and a prop, each its own ROOT under the point joint ``world``) is
    measured by its figure: the prop's joints made the skeleton taller (its scale 0.84x)."""
    limbs = [skeleton.role(r) for r in REQUIRED]
    if any(j is None for j in limbs):
        return np.arange(skeleton.n_joints)

    def chain(j):
        out = []
        while j >= 0:
            out.append(j)
            j = int(skeleton.parents[j])
        return out[::-1]                              # root first

    chains = [chain(j) for j in limbs]
    top = 0
    for level in zip(*chains):
        if len(set(level)) > 1:
            break
        top = level[0]
    return subtree(skeleton, top)


#: Degrees the rest pose's body (hips to head) may bend off its legs' line (ankles to hips)
#: before it does not stand (LaFAN1's, at all angles zero: spine and legs run the same way), and
#: nothing is turned; up and left more than 45 deg off every axis do not stand either.
STANDING_DEG = 35.0


@dataclass(frozen=True)
class Stance:
    """How a skeleton's rest pose stands (:func:`stance`).

    Attributes
    ----------
    turn : (3, 3) float
        Rotation from the skeleton's axes to the canonical frame (the identity where it does not
        stand, or a role is missing).
    bent : float
        Degrees the body (hips to head) runs off the legs' line (ankles to hips); 90 where they
        cannot be measured (head on the ankles, hip on hip).
    lean : float
        Degrees up (ankles to head) and left (right hip to left) lie off the axes taken for them.
    mirrored : bool
        The toes point back for the up and left its names give (a rig named mirror-wise).
    """

    turn: np.ndarray
    bent: float = 0.0
    lean: float = 0.0
    mirrored: bool = False

    @property
    def stands(self) -> bool:
        return self.bent <= STANDING_DEG and self.lean <= 45.0


def stance(skeleton: Skeleton) -> Stance:
    """How the skeleton's rest pose stands, by its roles: up from between the ankles (the shins'
    ends) to the head (or neck, else between the shoulders), left from the right thigh's start
    to the left's, each taken as the nearest axis, forward their cross product (:attr:`Stance.turn`,
    from the skeleton's axes to Y up, facing +Z, left +X); how far the body bends off the legs
    and the two lean off those axes; and whether the toes (else the feet) point the way the
    names' left and up say is forward.

    CMU skeletons and most BVH releases are in the canonical frame; a BVH written Z-up (turned
    about X) or with its figure facing -Z or +X bound with legs 180 deg from vertical, or crossed."""
    head = skeleton.role("head") if skeleton.role("head") is not None else skeleton.role("neck")
    needs = [skeleton.role(r) for r in ("left_shin", "right_shin", "left_thigh", "right_thigh",
                                         "left_upper_arm", "right_upper_arm")]
    if any(j is None for j in needs):
        return Stance(np.eye(3))
    world, ends = bind_pose(skeleton)
    ankles = 0.5 * (ends[needs[0]] + ends[needs[1]])
    # the head (or neck), else between the shoulders (the upper arms' starts: roles bind needs)
    top = world[head, :3, 3] if head is not None else 0.5 * (world[needs[4], :3, 3] + world[needs[5], :3, 3])
    up = top - ankles
    left = world[needs[2], :3, 3] - world[needs[3], :3, 3]
    pelvis = 0.5 * (world[needs[2], :3, 3] + world[needs[3], :3, 3])
    body, legs = top - pelvis, pelvis - ankles                 # both up, in a standing figure
    if not (np.linalg.norm(body) > 0 and np.linalg.norm(legs) > 0):
        return Stance(np.eye(3), bent=90.0)
    bent = float(np.degrees(np.arccos(np.clip(body @ legs / (np.linalg.norm(body) * np.linalg.norm(legs)), -1, 1))))
    axes, lean = [], 0.0
    for vector in (up, left):
        size = float(np.linalg.norm(vector))
        if not size > 0:                          # head on the ankles, or hip on hip
            return Stance(np.eye(3), bent=90.0)
        k = int(np.argmax(np.abs(vector)))
        axis = np.zeros(3)
        axis[k] = np.sign(vector[k])
        lean = max(lean, float(np.degrees(np.arccos(np.clip(abs(vector[k]) / size, -1.0, 1.0)))))
        axes.append(axis)
    if abs(axes[0] @ axes[1]) > 0.5:              # up and left along one axis: no standing figure
        return Stance(np.eye(3), bent=bent, lean=90.0)
    up_unit, left_unit = axes
    forward = np.cross(left_unit, up_unit)
    pointing = []
    for side in SIDES:
        toes, foot = skeleton.role(f"{side}_toes"), skeleton.role(f"{side}_foot")
        if toes is not None:
            pointing.append(ends[toes] - world[toes, :3, 3])
        elif foot is not None:
            pointing.append(ends[foot] - world[foot, :3, 3])
    mirrored = bool(pointing) and float(np.mean(pointing, axis=0) @ forward) < 0
    result = Stance(np.array([left_unit, up_unit, forward]), bent=bent, lean=lean, mirrored=mirrored)
    return result if result.stands else replace(result, turn=np.eye(3))


#: Degrees a standing rest pose may lean off its axes before bind says it is not aligned right
#: (the shared CMU subjects and BVH: 1.4-3.0; their spines run 3-7 deg off their legs' line).
LEAN_WARN_DEG = 12.0


def stance_notes(found: Stance) -> tuple:
    """What a user should hear of a rest pose's :class:`Stance`, one line each (bind warns, info
    lists): that it does not stand, leans off its axes, or is named mirror-wise."""
    if not found.stands:
        how = f"its spine runs {found.bent:.0f} deg off its legs' line" if found.bent > STANDING_DEG \
            else f"its head-over-ankles or hip-beside-hip lie {found.lean:.0f} deg off every axis"
        return (f"its rest pose (all angles zero) does not stand: {how} (bones along their joints' own axes, as "
                "LaFAN1 writes them?): the mesh is bound to that pose as it is, which a standing mesh does not fit; "
                "give the motion a standing rest pose (a T- or A-pose)",)
    notes = ()
    if found.lean > LEAN_WARN_DEG:
        notes += (f"its rest pose stands {found.lean:.0f} deg off its axes (turned or tilted by other than a "
                  "quarter turn): bind turns a skeleton by quarter turns only, so this one is not aligned right",)
    if found.mirrored:
        notes += ("its left and right joints are named mirror-wise: for the up and left its names give, its toes "
                  "point back (the mesh is bound as named, the figure walking backwards); name them the other "
                  "way with --joint-map",)
    return notes


def adapted_bind_pose(skeleton: Skeleton, arm_angle: float | None = None, leg_angle: float | None = None,
                      lift: float = 0.0, turn=None):
    """The skeleton's rest pose turned by ``turn`` into the canonical frame and raised by ``lift``
    along its Y (:attr:`Alignment.turn`, :attr:`Alignment.lift`), with the arm
    and leg subtrees turned about their root joints so that each arm points ``arm_angle`` degrees
    below horizontal and each leg ``leg_angle`` degrees outward from vertical (in the skeleton's
    own frame: Y up, facing +Z, left +X).

    Returns (J, 4, 4) float64 world transforms.
    """
    world, _ = bind_pose(skeleton)
    if turn is not None:
        world = _turned(world, turn)
    world[:, 1, 3] += lift
    for names, angle, vertical in ((ARMS, arm_angle, False), (LEGS, leg_angle, True)):
        if angle is None:
            continue
        for side, role in zip((1.0, -1.0), names):
            j = skeleton.role(role)
            if j is None:
                continue
            current = bone_ends(skeleton, world)[j] - world[j, :3, 3]
            a = np.radians(angle)
            if vertical:
                target = np.array([side * np.sin(a), -np.cos(a), 0.0])
            else:
                target = np.array([side * np.cos(a), -np.sin(a), 0.0])
            # Keep the bone's forward (Z) lean; change only its angle in the frontal plane.
            target = target * np.linalg.norm(current[:2]) + np.array([0.0, 0.0, current[2]])
            world = _turn_subtree(skeleton, world, j, target)
    return world


def _turned(world: np.ndarray, turn) -> np.ndarray:
    """(J, 4, 4) ``world`` turned by the (3, 3) rotation ``turn`` about the origin."""
    T = np.eye(4)
    T[:3, :3] = turn
    return T @ world


def _turn_subtree(skeleton: Skeleton, world: np.ndarray, joint: int, direction: np.ndarray) -> np.ndarray:
    """Turn ``joint``'s subtree about the joint's start so that the bone points along ``direction``."""
    start = world[joint, :3, 3]
    R = matrix_rotating(bone_ends(skeleton, world)[joint] - start, direction)
    pivot = np.eye(4)
    pivot[:3, :3] = R
    pivot[:3, 3] = start - R @ start
    idx = subtree(skeleton, joint)
    world = world.copy()
    world[idx] = pivot @ world[idx]
    return world


def _relink(skeleton: Skeleton, world: np.ndarray) -> np.ndarray:
    """The pose ``world`` (J, 4, 4) with every joint moved to its parent's bone end under
    ``skeleton``'s lengths (rotations kept): a pose after bone lengths change."""
    world = world.copy()
    local = bone_offsets(skeleton)
    attach = skeleton.attach if skeleton.attach is not None else np.zeros((skeleton.n_joints, 3))
    for j in range(1, skeleton.n_joints):
        p = skeleton.parents[j]
        world[j, :3, 3] = world[p, :3, :3] @ (local[p] + attach[j]) + world[p, :3, 3]
    return world


def aligned_bind_pose(skeleton: Skeleton, alignment: Alignment) -> np.ndarray:
    """(J, 4, 4) bind pose in mesh coordinates: ``mesh_from_skeleton @ adapted_bind_pose``, then
    the limb bones re-aimed (``alignment.aims``), with the fitted lengths (``alignment.lengths``;
    use :func:`fitted_skeleton` for the bone ends of this pose)."""
    world = _aimed_pose(fitted_skeleton(skeleton, alignment), alignment.arm_angle, alignment.leg_angle,
                        alignment.aims, alignment.lift, alignment.turn)
    return alignment.mesh_from_canonical @ world


def _aimed_pose(skeleton: Skeleton, arm_angle, leg_angle, aims, lift: float = 0.0, turn=None) -> np.ndarray:
    """(J, 4, 4) :func:`adapted_bind_pose` with ``aims`` applied in order (canonical frame)."""
    world = adapted_bind_pose(skeleton, arm_angle, leg_angle, lift, turn)
    for name, direction in aims:
        world = _turn_subtree(skeleton, world, skeleton.index(name), np.asarray(direction))
    return world


def _joint_extent(points: np.ndarray) -> tuple:
    return points[:, 1].min(), points[:, 1].max()


def estimate_alignment(skeleton: Skeleton, vertices: np.ndarray, up: str | None = None,
                       scale: float | None = None, offset: np.ndarray | None = None,
                       arm_angle: float | None = None, leg_angle: float | None = None,
                       facing: int | None = None, aim: bool = True, limbs: str = "fit",
                       source: str = "the mesh") -> Alignment:
    """Measure how ``skeleton`` fits the mesh ``vertices`` (V, 3); given values are kept as they
    are (the CLI's ``--up --scale --offset --arm-angle --leg-angle``), the rest measured.
    ``aim`` re-aims the limb bones at the mesh's limb cross-sections (see :class:`Alignment`);
    ``limbs="fit"`` also fits the arm bones' lengths to the mesh's elbows, wrists and fingertips
    (with ``aim`` and a measured arm angle; with a pinned one ``fit_note`` says why not) and
    shortens toes that reach past the feet; ``"keep"`` keeps the ASF's lengths.

    Raises MocapskinError, naming ``source`` (the mesh's file), when the mesh is too small or
    degenerate to measure.
    """
    if limbs not in ("fit", "keep"):
        raise MocapskinError(f"limbs must be fit or keep, not {limbs!r}")
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1:] != (3,) or len(v) < 8 or not np.isfinite(v).all():
        raise MocapskinError(f"{source}: too few or non-finite vertices to align (expected at least 8)")
    if up is None:
        up = _up_axis(v)
    P = v @ CANONICAL_FROM_MESH[up].T                                       # canonical: Y up
    if facing is None:
        facing = _facing(P, across=_across(P))
    P = P @ FACING_TURNS[int(facing)].T
    height = P[:, 1].max() - P[:, 1].min()
    if not height > 0 or not np.isfinite(height):
        raise MocapskinError(f"{source}: the mesh has no (finite) height along its up axis {up.upper()}")
    missing = [r for r in REQUIRED if skeleton.role(r) is None]
    if missing:
        raise MocapskinError(f"{skeleton.source}: cannot find the joints for {', '.join(missing)} (the alignment "
                             "measures the limbs): give --joint-map FILE (joint name -> role; 'mocapskin info' "
                             "shows the roles found), or bind with --align none")
    has_limbs = True
    auto_arm, auto_leg = arm_angle is None and has_limbs, leg_angle is None and has_limbs
    arm = arm_angle if arm_angle is not None else (0.0 if has_limbs else None)
    leg = leg_angle if leg_angle is not None else (5.0 if has_limbs else None)
    turn = stance(skeleton).turn
    figure = body(skeleton)
    for _ in range(3):                                   # scale <-> limb angles settle in 2-3 rounds
        world = adapted_bind_pose(skeleton, arm, leg, 0.0, turn)
        joints = np.concatenate([world[figure, :3, 3], bone_ends(skeleton, world)[figure]])
        low, high = _joint_extent(joints)
        s = scale if scale is not None else height / ((high - low) * HEIGHT_FACTOR)
        # Raised to stand on the motion's floor, its lowest joint as high above it as the mesh's
        # sole is below that joint (SOLE): the offset then puts that floor on the mesh's.
        lift = SOLE * height / s - low
        world[:, 1, 3] += lift
        joints[:, 1] += lift
        if offset is None:
            o = _offset(P, joints, s, world[figure[0], :3, 3], height)
        else:
            o = np.asarray(offset, dtype=np.float64) @ mesh_from_canonical(up, facing)
        canon = s * world[:, :3, 3] + o                                  # joints in canonical mesh frame
        if auto_arm:
            arm = _measure_arm(P, canon, skeleton, s, height)
        if auto_leg:
            leg = _measure_leg(P, canon, skeleton, height)
    o_mesh = o @ mesh_from_canonical(up, facing).T if offset is None else np.asarray(offset, float)
    chains = tuple(c for c in _CHAINS if (auto_leg or _part(c[0]) not in _LEG_PARTS)
                   and (auto_arm or _part(c[0]) not in ("clavicle", "upper_arm", "forearm")))
    pose = adapted_bind_pose(skeleton, arm, leg, lift, turn)
    fit = limbs == "fit" and aim and arm is not None and all(skeleton.role(f"{side}_{b}") is not None
                                                              for side in SIDES for b in ARM_NEEDS)
    aims, fits = _aim_limbs(P, skeleton, pose, s, o, height, chains, arm if fit and auto_arm else None) \
        if aim else ((), {})
    lengths, fit_note = _agreed(fits) if fit and auto_arm else ((), "")
    if fit and not auto_arm:
        # A pinned arm angle keeps the arms (and clavicles) as posed, so the shoulders are not in
        # the mesh's arms and a trace from them measures the wrong lengths.
        fit_note = "the arm angle is pinned; the fit needs the measured one"
    elif limbs == "fit" and aim and arm is not None and not fit:
        missing = [f"{side}_{b}" for side in SIDES for b in ARM_NEEDS if skeleton.role(f"{side}_{b}") is None]
        fit_note = f"the skeleton has no {', '.join(missing)}" if missing else ""
    if fits and not lengths and auto_arm:   # the fit was refused: aim the arms with the ASF lengths
        aims, _ = _aim_limbs(P, skeleton, pose, s, o, height, chains, None)
    if aim and auto_leg:                  # toes: at the front of the mesh's feet (no longer, with fit)
        fitted = _with_lengths(skeleton, lengths)
        toe_aims, toe_lengths = _fit_toes(P, fitted, _aimed_pose(fitted, arm, leg, aims, lift, turn), s, o, height,
                                          shorten=limbs == "fit")
        aims, lengths = aims + toe_aims, lengths + toe_lengths
    if aims:   # report the angles the limbs ended with: shoulder to wrist, and hip to ankle
        fitted = _with_lengths(skeleton, lengths)
        final = _aimed_pose(fitted, arm, leg, aims, lift, turn)
        wrists = tuple(f"{side}_forearm_twist" if skeleton.role(f"{side}_forearm_twist") is not None
                       else f"{side}_forearm" for side in SIDES)
        arm = _limb_angles(fitted, final, ARMS, wrists, vertical=False) if auto_arm else arm
        leg = _limb_angles(fitted, final, LEGS, tuple(f"{side}_shin" for side in SIDES), vertical=True) \
            if auto_leg else leg
    return Alignment(up=up, facing=int(facing), scale=float(s), offset=np.asarray(o_mesh, dtype=np.float64),
                     arm_angle=None if arm is None else float(arm), leg_angle=None if leg is None else float(leg),
                     aims=aims, lengths=lengths, fit_note=fit_note, lift=lift, turn=turn)


#: Chains re-aimed at the mesh, by role: (bone, the bones whose summed length reach its far end).
_CHAINS = tuple((f"{side}_{bone}", reach and tuple(f"{side}_{r}" for r in reach)) for side in SIDES
                for bone, reach in (("thigh", ("thigh",)), ("shin", ("shin",)), ("foot", ("foot",))))
_CHAINS += tuple((f"{side}_{bone}", reach and tuple(f"{side}_{r}" for r in reach)) for side in SIDES
                 for bone, reach in (("clavicle", None), ("upper_arm", ("upper_arm",)),
                                     ("forearm", ("forearm", "forearm_twist"))))
_LEG_PARTS = ("thigh", "shin", "foot")


def _part(role: str) -> str:
    """``left_upper_arm`` -> ``upper_arm``."""
    return role.split("_", 1)[1]
#: A shin is aimed at its cross-section this far down (of the tibia's length), above the foot.
SHIN_REACH = 0.85
#: The shoulder joint sits this far (fraction of the height) below the top of the skin above it.
SHOULDER_DEPTH = 0.035


def _limb_angles(skeleton, world, roots, tips, vertical) -> float:
    """Mean angle of root-start -> tip-end over both sides: below horizontal or from vertical."""
    ends = bone_ends(skeleton, world)
    angles = []
    for root, tip in zip(roots, tips):
        d = ends[skeleton.role(tip)] - world[skeleton.role(root), :3, 3]
        angles.append(np.arctan2(abs(d[0]), -d[1]) if vertical else np.arctan2(-d[1], abs(d[0])))
    return float(np.degrees(np.mean(angles)))


def _aim_limbs(P, skeleton, world, s, o, height, chains=_CHAINS, fit_angle=None) -> tuple:
    """Aim each limb bone (in order down the chain) at the centroid of the mesh vertices on a
    sphere around its start, at the radius of the far end: the limb's cross-section there.
    With ``fit_angle`` (the arms' angle below horizontal), each arm's bone lengths are first
    fitted (:func:`_fit_arm`) once its shoulder is placed, and the arm is aimed with them.

    Returns (aims, fits): the (bone, direction) pairs, and per fitted arm root the result of
    :func:`_fit_arm`; a fitted arm's humerus and radius are aimed at its located elbow and
    wrist (its hand, left straight on, reaches the fingertip's distance).
    """
    aims, fits, targets = [], {}, {}
    centre_x = 0.5 * (P[:, 0].min() + P[:, 0].max())
    for role, reach_bones in chains:
        j = skeleton.role(role)
        if j is None:
            continue
        name = skeleton.names[j]
        side = 1.0 if role.startswith("left") else -1.0
        start = s * world[j, :3, 3] + o
        if fit_angle is not None and role in ARMS:
            fits[role] = _fit_arm(P, skeleton, role, start, fit_angle, s, height)
            fitted, _, located = fits[role]
            if fitted:
                skeleton = _with_lengths(skeleton, fitted)
                world = _relink(skeleton, world)
                targets.update(located)
        if name in targets:                          # a fitted arm: aim at its located joints
            direction = targets[name] - start
            aims.append((name, direction / np.linalg.norm(direction)))
            world = _turn_subtree(skeleton, world, j, direction)
            continue
        if reach_bones is None:                        # clavicle: put the shoulder inside the arm's root
            end = s * bone_ends(skeleton, world)[j] + o
            column = P[np.abs(P[:, 0] - end[0]) < 0.01 * height]
            column = column[column[:, 1] < end[1] + 0.1 * height]
            if len(column) < 8:
                continue
            top = column[:, 1].max()
            cap = column[column[:, 1] > top - 2 * SHOULDER_DEPTH * height]
            target = np.array([end[0], top - SHOULDER_DEPTH * height, cap[:, 2].mean()])
            direction = target - start
            aims.append((name, direction / np.linalg.norm(direction)))
            world = _turn_subtree(skeleton, world, j, direction)
            continue
        current = bone_ends(skeleton, world)[j] - world[j, :3, 3]
        current = current / np.linalg.norm(current)
        radius = s * sum(skeleton.lengths[skeleton.role(b)] for b in reach_bones if skeleton.role(b) is not None)
        if _part(role) == "shin":  # the sphere through the ankle also cuts the top of the foot in front
            radius *= SHIN_REACH
        dist = np.linalg.norm(P - start, axis=1)
        ahead = (P - start) @ current
        # Legs: this side of the midline; arms: beyond the shoulder (not the chest beside it).
        reference = centre_x if _part(role) in _LEG_PARTS else start[0]
        shell = ((np.abs(dist - radius) < 0.015 * height) & (ahead > 0.7 * radius)
                 & (side * (P[:, 0] - reference) > 0.02 * height))
        if shell.sum() < 8:
            continue
        direction = P[shell].mean(0) - start
        aims.append((name, direction / np.linalg.norm(direction)))
        world = _turn_subtree(skeleton, world, j, direction)
    return tuple(aims), fits


#: Arm tracing, as fractions of the mesh height: the step between spheres, their shells' half
#: width, and the radius about the predicted centre that keeps the trace on the arm (not the
#: torso or a thigh beside it).
TRACE_STEP = 0.01
TRACE_WIDTH = 0.01
TRACE_RADIUS = 0.06
#: The farthest a traced limb reaches from its start (fraction of the height).
TRACE_REACH = 0.6
#: The trace keeps the given direction out to HEADING_FROM (fraction of the height: past the
#: armpit, where the torso beside the arm would pull it in), then follows its centres, the
#: heading measured over HEADING_STEPS steps (one step is too noisy).
HEADING_FROM = 0.12
HEADING_STEPS = 2
#: The trace stops when its centre comes back this far toward the midline (fraction of the
#: height): it has left the arm for the torso, or the hand curls back.
TRACE_RETURN = 0.03
#: The wrist is sought on the trace between these fractions of its length from the shoulder; it
#: is the far end of the narrowest stretch (cross-sections within WRIST_FLAT of the narrowest),
#: where the hand starts to widen, which the hand must do by HAND_WIDENS.
WRIST_WINDOW = (0.45, 0.9)
WRIST_FLAT = 0.1
HAND_WIDENS = 1.3
#: Plausible figures, as fractions of the mesh height (people: shoulder to wrist about 0.3, wrist
#: to fingertip about 0.11); a fit outside them, or one whose arms disagree by more than
#: ARM_AGREEMENT, is refused and the ASF lengths are kept.
ARM_REACH = (0.18, 0.42)
HAND_LENGTH = (0.05, 0.16)
ARM_AGREEMENT = 0.2
#: Feet: the skin below FOOT_BAND of the height above the floor; a toe's cap: within TOE_CAP of its tip.
FOOT_BAND = 0.06
TOE_CAP = 0.01
#: The bones of an arm below the clavicle, by role without the side: fitted together (the
#: forearm's twist bone with the forearm, every bone below the hand with the hand); the arm fit
#: needs ARM_NEEDS.
ARM_BONES = ("upper_arm", "forearm", "forearm_twist", "hand")
ARM_NEEDS = ("upper_arm", "forearm", "hand")


def _trace_limb(P: np.ndarray, start: np.ndarray, direction: np.ndarray, height: float, side: float = 0.0) -> tuple:
    """Follow a limb from ``start`` along ``direction``: on spheres about ``start`` of growing
    radius, the centroid of the vertices near the predicted centre, until none are left or (for
    ``side`` +1/-1, the limb's side along X) the centre turns back toward the midline.

    Returns (centres (n, 3): the start first, spreads (n - 1,): the largest standard deviation of
    each sphere's vertices about their centroid, the cross-section's half-width).
    """
    step, width, near = TRACE_STEP * height, TRACE_WIDTH * height, TRACE_RADIUS * height
    dist = np.linalg.norm(P - start, axis=1)
    reach = dist < TRACE_REACH * height                  # one cut instead of a full scan per sphere
    P, dist = P[reach], dist[reach]
    centres, spreads = [np.asarray(start, dtype=np.float64)], []
    heading = direction / np.linalg.norm(direction)
    furthest = 0.0
    r = 0.04 * height
    while r < TRACE_REACH * height:
        last = centres[-1]
        predicted = last + heading * max(r - np.linalg.norm(last - start), step)
        ring = P[(np.abs(dist - r) < width) & (np.linalg.norm(P - predicted, axis=1) < near)]
        if len(ring) < 3:
            break
        centre = ring.mean(0)
        lateral = side * (centre[0] - start[0])
        if side and lateral < furthest - TRACE_RETURN * height:
            break
        furthest = max(furthest, lateral)
        if r > HEADING_FROM * height and len(centres) > HEADING_STEPS:   # over a baseline, not one step
            back = centre - centres[-HEADING_STEPS]
            if np.linalg.norm(back) > 0:
                heading = back / np.linalg.norm(back)
        X = ring - centre
        spreads.append(np.sqrt(max(np.linalg.eigvalsh(X.T @ X / len(X))[-1], 0.0)))
        centres.append(centre)
        r += step
    return np.array(centres), np.array(spreads)


def _locate_wrist(centres: np.ndarray, spreads: np.ndarray) -> int | None:
    """Index into ``centres`` of the wrist: past the narrowest cross-section in
    :data:`WRIST_WINDOW` of the trace, the last one still within :data:`WRIST_FLAT` of it; None
    when the trace is too short or the hand beyond does not widen by :data:`HAND_WIDENS`."""
    if len(spreads) < 10:
        return None
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))])[1:]
    smooth = np.convolve(np.pad(spreads, 1, mode="edge"), [0.25, 0.5, 0.25], mode="valid")
    window = np.flatnonzero((arc >= WRIST_WINDOW[0] * arc[-1]) & (arc <= WRIST_WINDOW[1] * arc[-1]))
    if len(window) == 0:
        return None
    i = window[np.argmin(smooth[window])]
    if smooth[i:].max() < HAND_WIDENS * smooth[i]:
        return None
    narrow = smooth[i]
    while i + 1 < len(smooth) and smooth[i + 1] <= (1 + WRIST_FLAT) * narrow:
        i += 1
    return int(i) + 1                                     # spreads[k] belongs to centres[k + 1]


def _fit_arm(P, skeleton: Skeleton, role: str, start, angle: float, s: float, height: float) -> tuple:
    """Arm bone lengths that reach the mesh's elbow, wrist and fingertip from the shoulder
    ``start`` (canonical mesh frame), tracing the arm from ``angle`` degrees below horizontal.

    Returns (fitted, reason, targets): fitted is [(bone, length in skeleton units, factor of the
    parsed length, role)] for the side's upper arm, forearm (with its twist bone: one factor),
    hand and every bone below it (one factor), or [] with the reason when the arm cannot be
    traced or the result is implausible; targets maps the upper arm and forearm to the located
    elbow and wrist (canonical mesh frame) that they point at. (Aiming the hand at the
    fingertip too raised the edge stretch at the fingers by a third on the shared meshes.)
    """
    arm = role.split("_", 1)[0]
    joints = {b: skeleton.role(f"{arm}_{b}") for b in ARM_BONES if skeleton.role(f"{arm}_{b}") is not None}
    bones = {b: skeleton.names[j] for b, j in joints.items()}
    length = {b: float(skeleton.lengths[j]) for b, j in joints.items()}
    fingers = skeleton.role(f"{arm}_fingers")
    # the hand, everything below it, and its fingers and thumb wherever they hang (CMU's thumb
    # is a child of the wrist bone, beside the hand)
    hand_bones = np.unique(np.concatenate([subtree(skeleton, j) for j in
                                           (joints["hand"], fingers, skeleton.role(f"{arm}_thumb")) if j is not None]))
    lateral = 1.0 if arm == "left" else -1.0
    a = np.radians(angle)
    centres, spreads = _trace_limb(P, start, np.array([lateral * np.cos(a), -np.sin(a), 0.0]), height, lateral)
    w = _locate_wrist(centres, spreads)
    if w is None or w < 3:
        return [], f"no wrist found on the {arm} arm", {}
    wrist, tip = centres[w], centres[-1]
    upper, fore = length["upper_arm"], length["forearm"] + length.get("forearm_twist", 0.0)
    # The elbow divides shoulder -> wrist in the skeleton's own upper-arm : forearm ratio.
    candidates = centres[1:w]
    e = np.argmin(np.abs(np.linalg.norm(candidates - start, axis=1) * fore
                         - np.linalg.norm(wrist - candidates, axis=1) * upper))
    elbow = candidates[e]
    reach = (np.linalg.norm(elbow - start) + np.linalg.norm(wrist - elbow)) / height
    hand = np.linalg.norm(tip - wrist) / height
    if not ARM_REACH[0] < reach < ARM_REACH[1]:
        return [], f"{arm} shoulder to wrist {reach:.2f} of the height, expected {ARM_REACH[0]}-{ARM_REACH[1]}", {}
    if not HAND_LENGTH[0] < hand < HAND_LENGTH[1]:
        return [], f"{arm} hand {hand:.2f} of the height, expected {HAND_LENGTH[0]}-{HAND_LENGTH[1]}", {}
    k_arm = np.linalg.norm(elbow - start) / (s * upper)
    k_fore = np.linalg.norm(wrist - elbow) / (s * fore)
    k_hand = hand * height / (s * _hand_reach(skeleton, joints["hand"], fingers))
    factors = {"upper_arm": k_arm, "forearm": k_fore, "forearm_twist": k_fore}
    fitted = [(bones[b], length[b] * float(k), float(k), f"{arm}_{b}") for b, k in factors.items() if b in bones]
    fitted += [(skeleton.names[j], float(skeleton.lengths[j]) * float(k_hand), float(k_hand),
                skeleton.role_of(j) or f"{arm}_hand") for j in hand_bones]
    targets = {bones["upper_arm"]: elbow, bones["forearm"]: wrist}
    return fitted, "", targets


def _hand_reach(skeleton: Skeleton, hand: int, fingers: int | None) -> float:
    """How far the hand reaches in the rest pose, skeleton units: the hand and its fingers bone
    (CMU), else the farthest bone end below the hand from the hand's start."""
    if fingers is not None:
        return float(skeleton.lengths[hand] + skeleton.lengths[fingers])
    world, ends = bind_pose(skeleton)
    below = subtree(skeleton, hand)
    return float(np.linalg.norm(ends[below] - world[hand, :3, 3], axis=1).max())


def _fit_toes(P, skeleton: Skeleton, world, s: float, o, height: float, shorten: bool = True) -> tuple:
    """Each toes bone is aimed at the centroid of its foot's front cap (the skin within
    :data:`TOE_CAP` of the vertex farthest along the toes: one toe's tip, as a line to the
    centroid of several toes would pass between them), and shortened to end there when it
    reaches further (with ``shorten``). Returns (aims, lengths) as in :class:`Alignment`."""
    aims, lengths = (), ()
    floor = P[:, 1].min()
    centre_x = 0.5 * (P[:, 0].min() + P[:, 0].max())
    for side, role in ((1.0, "left_toes"), (-1.0, "right_toes")):
        j = skeleton.role(role)
        if j is None:
            continue
        name = skeleton.names[j]
        start, end = s * world[j, :3, 3] + o, s * bone_ends(skeleton, world)[j] + o
        length = np.linalg.norm(end - start)
        foot = P[(P[:, 1] < floor + FOOT_BAND * height) & (side * (P[:, 0] - centre_x) > 0)]
        if length <= 0 or len(foot) < 8:
            continue
        along = (foot - start) @ ((end - start) / length)
        front = foot[np.argmax(along)]                # the longest toe's tip: its cap, not all toes'
        tip = foot[np.linalg.norm(foot - front, axis=1) < TOE_CAP * height].mean(0)
        reach = np.linalg.norm(tip - start)
        if reach <= 0:
            continue
        aims += ((name, (tip - start) / reach),)
        if shorten and reach < length:                # past the front of the foot: shorten
            lengths += ((name, float(skeleton.lengths[j]) * reach / length, float(reach / length), role),)
    return aims, lengths


def _agreed(fits: dict) -> tuple:
    """(lengths, note): both arms' fitted lengths when both were fitted and their lengths agree
    within :data:`ARM_AGREEMENT`, else () and why not."""
    reasons = [reason for _, reason, _ in fits.values() if reason]
    if reasons or len(fits) < 2:
        return (), "; ".join(reasons) or "arms not traced"
    left, right = fits[ARMS[0]][0], fits[ARMS[1]][0]
    right_length = {}
    for _, length, _, role in right:
        right_length.setdefault(_part(role), length)
    compared = set()
    for _, a, _, role in left:                                # the lengths: the ASF's may differ by side
        part = _part(role)
        b = right_length.get(part)
        if part in compared:
            continue
        compared.add(part)
        if b is not None and a > 0 and b > 0 and abs(a / b - 1) > ARM_AGREEMENT:
            return (), f"the left and right {part} lengths disagree: {a:.3g} and {b:.3g}"
    return tuple(left + right), ""


#: Degrees the shoulders' line may run from the left-right axis or from the front-back one before
#: bind warns (a mesh turned about its up axis by other than a quarter turn: the alignment turns
#: it by quarter turns only).
TURN_WARN_DEG = 20.0


#: The bones whose middles a right alignment puts inside the mesh: the limbs it measures and the
#: spine. Measured on the shared and sample meshes (four CMU subjects): all inside; open meshes
#: (no hands, half a front): 11 of 13; a mesh upside down, lying, with a floor or a prop in the
#: file: 0-6 of 13.
INSIDE_ROLES = REQUIRED + ("spine",)
#: Below this fraction of :data:`INSIDE_ROLES` bones inside, bind warns.
INSIDE_WARN = 0.75


def bones_inside(skeleton: Skeleton, bind_world: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> tuple:
    """(bones of :data:`INSIDE_ROLES` whose middle lies inside the mesh, bones looked at): the
    generalised winding number of each middle, its magnitude above 1/2 (an inside-out or
    mirrored mesh counts too). One point at a time, so memory is a few arrays of the triangles."""
    from skinning.geometry import winding_numbers
    from skinning.kinematics import bone_ends

    joints = [j for role in INSIDE_ROLES for j in skeleton.roles.get(role, ())]
    if not joints or not len(triangles):
        return 0, 0
    ends = bone_ends(skeleton, bind_world)
    middles = (bind_world[joints, :3, 3] + ends[joints]) / 2
    winding = winding_numbers(vertices, triangles, middles, chunk=1)
    return int((np.abs(winding) > 0.5).sum()), len(joints)


def shoulder_turn(vertices: np.ndarray, up: str) -> float:
    """Degrees (-90, 90] from the canonical left-right axis (X) to the main horizontal axis of the
    mesh's vertices at 70-85 % of its height (shoulders and chest: wider across than deep). 0 for
    a mesh facing +Z or -Z; measured on the shared and sample meshes: 0.0 each, major axis 6.5 to
    190 times the minor's variance; 90 for a mesh facing +X or -X."""
    return _shoulder_band(np.asarray(vertices, dtype=np.float64) @ CANONICAL_FROM_MESH[up].T)[0]


def _shoulder_band(P: np.ndarray) -> tuple:
    """(:func:`shoulder_turn`'s angle, the band's major variance over its minor: how clearly it is
    wider one way) of canonical points (Y up)."""
    y0, h = P[:, 1].min(), np.ptp(P[:, 1])
    band = P[(P[:, 1] > y0 + 0.70 * h) & (P[:, 1] < y0 + 0.85 * h)][:, [0, 2]]
    if len(band) < 8 or not h > 0:
        return 0.0, 1.0
    values, axes = np.linalg.eigh(np.cov((band - band.mean(0)).T))
    angle = float(np.degrees(np.arctan2(axes[1, 1], axes[0, 1])))
    angle = (angle + 90.0) % 180.0 - 90.0                  # a line's direction: into [-90, 90)
    return (90.0 if angle == -90.0 else angle), float(values[1] / max(values[0], 1e-300))


#: A quarter turn is taken only where the shoulders' band is this many times wider (in variance)
#: one way than the other (the shared and sample meshes: 6.5 to 190): arms held forward, a cape
#: or a deep chest make a rounder band, and the mesh is then left facing ±Z (and warned about).
QUARTER_ELONGATION = 2.0


def _across(P: np.ndarray) -> int:
    """0 where the shoulders run along X (or no clear way), 2 where they clearly run along Z."""
    angle, elongation = _shoulder_band(P)
    return 2 if abs(angle) > 45.0 and elongation >= QUARTER_ELONGATION else 0


def up_axis(vertices: np.ndarray) -> str:
    """The mesh's up axis as the alignment measures it (``"y"`` or ``"z"``)."""
    return _up_axis(np.asarray(vertices, dtype=np.float64))


def turn_residual(turn: float, facing: int) -> float:
    """Degrees from the shoulders' line (:func:`shoulder_turn`) to the axis the alignment took as
    left-right: X for ``facing`` ±1, Z for ±2 (bind warns past :data:`TURN_WARN_DEG`)."""
    off = turn if abs(facing) == 1 else turn - 90.0
    return (off + 90.0) % 180.0 - 90.0


def _facing(P: np.ndarray, across: int = 0) -> int:
    """Where the toes (the lowest vertices) point from the shins (canonical points, Y up): ``across``
    0 (shoulders along X): +1 for +Z, -1 for -Z; 2 (shoulders along Z, a quarter-turned mesh): +2
    for +X, -2 for -X (:data:`skinning.geometry.FACING_TURNS`)."""
    axis, unit = (2, 1) if across == 0 else (0, 2)
    y0, h = P[:, 1].min(), np.ptp(P[:, 1])
    feet = P[P[:, 1] < y0 + 0.03 * h]
    shins = P[(P[:, 1] > y0 + 0.1 * h) & (P[:, 1] < y0 + 0.25 * h)]
    if len(feet) == 0 or len(shins) == 0:
        return unit
    return unit if feet[:, axis].mean() >= shins[:, axis].mean() else -unit


#: Two axes' extents within this factor of each other do not tell the up axis from the arm span
#: (a T-pose, or a wide A-pose, turned a quarter about its up axis).
UP_AMBIGUOUS = 1.3


#: A ground part (:func:`ground_parts`): a piece of the mesh no taller than this fraction of the
#: mesh's height, at its bottom, and at least :data:`GROUND_WIDE` of it across (the widest stance
#: of the shared meshes' feet: 0.26).
GROUND_FLAT, GROUND_WIDE = 0.08, 0.4


def ground_parts(vertices: np.ndarray, triangles: np.ndarray, up: str) -> np.ndarray:
    """(V,) bool: the vertices of the mesh's ground parts, pieces of it (connected through its
    triangles, positions that coincide welded) that lie flat at the bottom and reach wider than
    feet do (:data:`GROUND_FLAT`, :data:`GROUND_WIDE`): a floor, a plinth, a base the figure
    stands on. The alignment leaves them out: a plinth's symmetric footprint turned the figure
    180 deg (the toes are found as the lowest vertices), its height and a floor's width moved
    the scale, and a floor's vertices at the soles twisted the toe bones."""
    P = np.asarray(vertices, dtype=np.float64) @ CANONICAL_FROM_MESH[up].T
    out = np.zeros(len(P), dtype=bool)
    corners = np.unique(np.asarray(triangles, dtype=np.int64).ravel())
    if not len(corners):
        return out
    used = P[corners]
    height = np.ptp(used[:, 1])
    band = used[used[:, 1] <= used[:, 1].min() + GROUND_FLAT * height]
    if not (height > 0 and max(np.ptp(band[:, 0]), np.ptp(band[:, 2])) >= GROUND_WIDE * height):
        return out                          # (feet: nothing wide at the bottom; no pieces to look at)
    from skinning.geometry import pieces
    from skinning.heat import welded

    positions, tris, inverse = welded(P, triangles)
    if len(tris) == 0:
        return out
    n = len(positions)
    piece = pieces(n, np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]]]))
    count = int(piece.max()) + 1
    if count < 2:
        return out
    used = np.zeros(n, dtype=bool)
    used[tris.ravel()] = True
    low, height = positions[used, 1].min(), np.ptp(positions[used, 1])
    if not height > 0:
        return out
    order = np.argsort(piece)
    starts = np.searchsorted(piece[order], np.arange(count + 1))
    ground = np.zeros(count, dtype=bool)
    for k in range(count):
        members = order[starts[k]:starts[k + 1]]
        members = members[used[members]]
        if len(members) == 0:
            continue
        box_low, box_high = positions[members].min(axis=0), positions[members].max(axis=0)
        ground[k] = (box_high[1] - box_low[1] <= GROUND_FLAT * height and box_low[1] - low <= 0.01 * height
                     and max(box_high[0] - box_low[0], box_high[2] - box_low[2]) >= GROUND_WIDE * height)
    if ground.all():
        return out
    return ground[piece][inverse]


def _up_axis(vertices: np.ndarray) -> str:
    """``"y"`` or ``"z"``: the longer of the two, or where their extents are within
    :data:`UP_AMBIGUOUS` (a quarter-turned T-pose: height against arm span), the one along
    which fewer vertices lie in the middle 30-70 % (a body's height has the legs and the head
    out there; its span has the torso, legs and head in the middle and only the arms out there:
    measured on the shared and sample meshes, 0.14-0.36 of the vertices along the height against
    0.54-0.79 along the span)."""
    extent = np.ptp(vertices, axis=0)
    if max(extent[1], extent[2]) > UP_AMBIGUOUS * min(extent[1], extent[2]):
        return "y" if extent[1] >= extent[2] else "z"

    def middle(axis):
        t = (vertices[:, axis] - vertices[:, axis].min()) / max(extent[axis], 1e-300)
        return float(((t > 0.3) & (t < 0.7)).mean())

    return "y" if middle(1) <= middle(2) else "z"


def _offset(P, joints, s, root, height) -> np.ndarray:
    """Feet (the lowest of ``joints``) on the floor, ``root`` (the figure's top joint) centred
    left-right on the mesh and front-back on its pelvis."""
    low = joints[:, 1].min()
    y = P[:, 1].min() + SOLE * height - s * low
    centre_x = 0.5 * (P[:, 0].min() + P[:, 0].max())
    pelvis_y = s * root[1] + y
    # The torso only: hands often hang at pelvis height (A-pose) and would pull the centre forward.
    band = (np.abs(P[:, 1] - pelvis_y) < 0.03 * height) & (np.abs(P[:, 0] - centre_x) < 0.1 * height)
    centre_z = P[band, 2].mean() if band.any() else P[:, 2].mean()
    return np.array([centre_x - s * root[0], y, centre_z - s * root[2]])


def _measure_arm(P, canon, skeleton, s, height) -> float:
    """Shoulder joint to the centroid of the arm's vertices at wrist reach (the skeleton's upper
    arm + forearm length), degrees below horizontal, averaged over both arms."""
    angles = []
    for side, role in zip((1.0, -1.0), ARMS):
        j = skeleton.role(role)
        shoulder = canon[j]
        reach_wrist = s * (skeleton.lengths[j] + skeleton.lengths[skeleton.role(role.replace("upper_arm", "forearm"))])
        lateral = side * (P[:, 0] - shoulder[0])
        reach = np.linalg.norm(P - shoulder, axis=1)
        ring = ((lateral > 0.03 * height) & (np.abs(reach - reach_wrist) < 0.02 * height)
                & (P[:, 1] < shoulder[1] + 0.05 * height))
        if ring.sum() < 5:
            continue
        d = P[ring].mean(0) - shoulder
        angles.append(np.degrees(np.arctan2(-d[1], abs(d[0]))))
    return float(np.mean(angles)) if angles else 0.0


def _measure_leg(P, canon, skeleton, height) -> float:
    angles = []
    floor = P[:, 1].min()
    for side, role in zip((1.0, -1.0), LEGS):
        hip = canon[skeleton.role(role)]
        centre = canon[0, 0]
        band = (P[:, 1] > floor + 0.05 * height) & (P[:, 1] < floor + 0.12 * height) & (side * (P[:, 0] - centre) > 0)
        if band.sum() < 5:
            continue
        ankle = P[band].mean(0)
        d = ankle - hip
        angles.append(np.degrees(np.arctan2(side * d[0], -d[1])))
    return float(np.mean(angles)) if angles else 5.0
