"""Plain data types: frozen dataclasses of numpy arrays, shapes in the docstrings.

Dimensions: J joints (the root first, then parents before children), F frames.
Lengths are in the skeleton's ``length_unit`` (metres unless the user kept ASF units);
angles are radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from skinning.errors import MocapskinError
from skinning.rotations import matrices_from_euler

#: Rotational degrees of freedom a joint may carry, as written in ASF ``dof`` lines.
ROTATION_DOFS = ("rx", "ry", "rz")


@dataclass(frozen=True)
class Skeleton:
    """An Acclaim ASF skeleton.

    Attributes
    ----------
    names : tuple of J str
        Joint (bone) names; ``names[0]`` is ``"root"``.
    parents : (J,) int
        Index of each joint's parent, -1 for the root; ``parents[j] < j``.
    directions : (J, 3) float
        Unit bone direction in world rest coordinates (zero for the root).
    lengths : (J,) float
        Bone lengths in ``length_unit`` (zero for the root).
    axis_angles : (J, 3) float
        The bone's local frame as Euler angles (radians), from the ASF ``axis`` line
        (the root's ``orientation``), listed in ``axis_orders`` (the file's numbers are those of
        X, Y and Z: :func:`skinning.asfamc.in_order`).
    axis_orders : tuple of J str
        Euler order of ``axis_angles`` per joint, e.g. ``"XYZ"``.
    dofs : tuple of J tuple of str
        Rotational channels per joint in file order, each one of ``rx ry rz``. For the root,
        the rotation channels of the root ``order`` line, in that order.
    limits : tuple of J (n_j, 2) float arrays
        ``limits`` per dof (radians), ``(0, 2)`` when the file gives none; may hold +-inf.
    root_order : tuple of str
        The root's AMC channels in file order, each of ``tx ty tz rx ry rz``.
    root_position : (3,) float
        The root's rest position (``:root position``), in ``length_unit``.
    length_unit : str
        ``"m"`` (metres) or ``"asf"`` (the file's own units).
    length_scale : float
        ``length_unit`` per ASF length unit (0.0254 / ``:units length`` for metres).
    metres_per_unit : float
        Metres per ``length_unit`` (1 for metres; 0.0254 / ``:units length`` for ASF units).
    mass : float
        ``:units mass``.
    angle_unit : str
        ``:units angle`` (``"deg"`` or ``"rad"``); an AMC without ``:DEGREES``/``:RADIANS``
        uses it.
    ids : (J,) int
        ASF bone ids (0 for the root).
    source : str
        Where the skeleton came from (the ASF or BVH file, for messages).
    attach : (J, 3) float or None
        Where each joint starts relative to its parent's bone end, in the parent's bone frame
        (``W_p``); None: every joint starts at its parent's end (ASF). A BVH joint that is not
        its parent's main child (a clavicle off the chest, a finger off the hand) has one.
    joint_map : tuple of (str, str)
        (joint name, role) pairs given by the user (``--joint-map``), which take precedence over
        the naming tables of :mod:`skinning.roles`.
    unit_note : str
        How the file's length unit was chosen, for messages (BVH: ``"cm (guessed ...)"``).
    channels : tuple of J tuple of str
        BVH: each joint's channels in file order (``"tx"`` for Xposition, ``"rz"`` for
        Zrotation), position channels on any joint included; () for an ASF (its ``root_order``
        and ``dofs`` are the file's).
    """

    names: tuple
    parents: np.ndarray
    directions: np.ndarray
    lengths: np.ndarray
    axis_angles: np.ndarray
    axis_orders: tuple
    dofs: tuple
    limits: tuple
    root_order: tuple
    root_position: np.ndarray
    length_unit: str = "m"
    length_scale: float = 0.0254
    metres_per_unit: float = 1.0
    mass: float = 1.0
    angle_unit: str = "deg"
    ids: np.ndarray | None = None
    source: str = "<asf>"
    attach: np.ndarray | None = None
    joint_map: tuple = ()
    unit_note: str = ""
    channels: tuple = ()

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @cached_property
    def roles(self) -> dict:
        """role -> tuple of joint indices (see :mod:`skinning.roles`), found once per skeleton."""
        from skinning.kinematics import bind_pose
        from skinning.roles import find_roles

        world, ends = bind_pose(self)
        rest = np.stack([world[:, :3, 3], ends], axis=1)
        return find_roles(self.names, self.parents, rest, dict(self.joint_map))

    def role(self, role: str) -> int | None:
        """The joint with ``role`` (the first of a chain), None when the skeleton has none."""
        joints = self.roles.get(role)
        return joints[0] if joints else None

    def role_of(self, joint: int) -> str | None:
        """The role of joint index ``joint``, None when it has none."""
        return next((r for r, js in self.roles.items() if joint in js), None)

    @cached_property
    def axis_matrices(self) -> np.ndarray:
        """C per joint: (J, 3, 3) float, world-from-bone-local rotation in the rest pose (computed
        once per skeleton, read-only: forward kinematics and the alignment ask for it often)."""
        matrices = np.stack([matrices_from_euler(a, o) for a, o in zip(self.axis_angles, self.axis_orders)])
        matrices.setflags(write=False)
        return matrices

    def index(self, name: str) -> int:
        """Joint index of ``name``; MocapskinError naming the skeleton's file if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise MocapskinError(f"{self.source}: the skeleton has no joint {name!r}") from None


@dataclass(frozen=True)
class Motion:
    """An Acclaim AMC motion, read against a :class:`Skeleton`.

    Attributes
    ----------
    frame_numbers : (F,) int
        AMC frame numbers.
    root_translation : (F, 3) float
        Root translation channels (TX TY TZ) in the skeleton's ``length_unit``; zero for a
        channel the root ``order`` lacks. The root's world position is
        ``root_position + root_translation``.
    angles : (F, J, 3) float
        Rotation channels in radians per joint, in that joint's ``dofs`` order, zero-padded
        (``angles[:, j, :len(dofs[j])]`` are the values). Not wrapped: +-1000 deg stays so.
    fps : float
        Frames per second (CMU: 120; the files do not say).
    translations : (F, J, 3) float or None
        Per-frame change of each non-root joint's start, in its parent's bone frame (BVH
        position channels on joints other than the root); None: none. Row 0 (the root) is unused.
    frame_time : float or None
        Seconds per frame as the file wrote it (BVH ``Frame Time``), None when it does not say.
    """

    frame_numbers: np.ndarray
    root_translation: np.ndarray
    angles: np.ndarray
    fps: float = 120.0
    translations: np.ndarray | None = None
    frame_time: float | None = None

    @property
    def n_frames(self) -> int:
        return int(self.frame_numbers.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the end of the last: ``(last - first + 1) / fps`` of
        the frame numbers (``F / fps`` where none is missing)."""
        if self.n_frames == 0:
            return 0.0
        return float(self.frame_numbers[-1] - self.frame_numbers[0] + 1) / self.fps

    def select(self, rows: np.ndarray) -> Motion:
        """The frames at positions ``rows`` ((n,) int or bool mask)."""
        return Motion(
            frame_numbers=self.frame_numbers[rows],
            root_translation=self.root_translation[rows],
            angles=self.angles[rows],
            fps=self.fps,
            translations=None if self.translations is None else self.translations[rows],
            frame_time=self.frame_time,
        )

    def frames_between(self, start: int | None = None, stop: int | None = None, step: int = 1,
                       source: str = "motion") -> Motion:
        """Frames by AMC frame number with Python-slice semantics: ``start <= n < stop``,
        every ``step``-th frame counted from ``start`` (or from the first frame). A negative
        ``start`` or ``stop`` counts from the end, as in Python: ``-5`` is the last frame
        number + 1 - 5, so ``start=-5`` keeps the last five frames of a contiguous clip.

        Raises MocapskinError (naming ``source``) when ``step < 1`` or no frame is selected.
        """
        if step < 1:
            raise MocapskinError(f"{source}: frame step must be at least 1, got {step}")
        n = self.frame_numbers
        given = (start, stop)
        if start is not None and start < 0:          # clamped to the first frame, as slices are
            start = max(int(n[-1]) + 1 + start, int(n[0]))
        if stop is not None and stop < 0:
            stop = int(n[-1]) + 1 + stop
        first = n[0] if start is None else start
        keep = n >= first
        if stop is not None:
            keep &= n < stop
        keep &= (n - first) % step == 0
        if not keep.any():
            wanted = ":".join("" if v is None else str(v) for v in given)
            raise MocapskinError(f"{source}: no frames in {wanted}:{step} "
                                 f"(the motion has frames {n[0]}..{n[-1]})")
        return self.select(np.flatnonzero(keep))


@dataclass(frozen=True)
class Mesh:
    """A polygon mesh as a modelling tool wrote it: vertex order and count kept, faces of any size.

    Faces are stored CSR-style: face i uses ``face_vertices[face_offsets[i]:face_offsets[i+1]]``.

    Attributes
    ----------
    vertices : (V, 3) float64
        Positions, in file order.
    face_offsets : (n_faces + 1,) int64
        Start of each face in the corner arrays; ``face_offsets[-1] == N`` corners.
    face_vertices : (N,) int64
        0-based vertex index per face corner.
    uvs : (T, 2) float64 or None
        Texture coordinates (OBJ ``vt``), None when the file has none.
    face_uvs : (N,) int64 or None
        0-based ``vt`` index per corner, -1 where a corner has none.
    normals : (Nn, 3) float64 or None
        Normals as stored (OBJ ``vn``), None when the file has none.
    face_normals : (N,) int64 or None
        0-based ``vn`` index per corner, -1 where a corner has none.
    obj_segments : tuple or None
        For meshes read from OBJ: the file as a sequence of ``("text", str)`` pieces kept
        verbatim and ``("v", start, stop)`` / ``("vn", start, stop)`` runs of vertex / normal
        lines, so a writer can re-emit everything else exactly as the input had it.
    vertex_extras : (V, k) float64 or None
        The values an OBJ's ``v`` lines give after x y z (``w``, or the colour ``r g b``) when
        every ``v`` line gives the same number k >= 1 of them; the OBJ writers write them back
        after each vertex's new position. None otherwise.
    source : str
        Where the mesh came from (for messages).
    skin_joints : int
        Joints of the skin (skeleton and weights) the file carries itself (a rigged glTF's
        ``skins``), 0 when none; the binding computes its own weights and says so.
    metres_per_unit : float or None
        Metres per coordinate unit where the file's format states it (glTF: metres), else None
        (OBJ, PLY, OFF and STL carry no unit: the binding infers it from the skeleton's size).
    """

    vertices: np.ndarray
    face_offsets: np.ndarray
    face_vertices: np.ndarray
    uvs: np.ndarray | None = None
    face_uvs: np.ndarray | None = None
    normals: np.ndarray | None = None
    face_normals: np.ndarray | None = None
    obj_segments: tuple | None = None
    vertex_extras: np.ndarray | None = None
    source: str = "<mesh>"
    skin_joints: int = 0
    metres_per_unit: float | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.face_offsets.shape[0] - 1)

    @property
    def face_sizes(self) -> np.ndarray:
        """(n_faces,) int64: corners per face."""
        return np.diff(self.face_offsets)


@dataclass(frozen=True)
class SkinWeights:
    """Sparse skin weights: per vertex K (joint, weight) pairs.

    Attributes
    ----------
    joints : (V, K) int64
        Joint index per influence (into ``joint_names``), sorted by decreasing weight; an
        unused slot has weight 0 (and any valid joint index).
    weights : (V, K) float64
        Non-negative, each row summing to 1.
    joint_names : tuple of J str
        The skeleton's joint names the indices refer to.
    bone_metres : (J,) float64 or None
        Bone lengths in metres of the skeleton the weights were made for (weight files record
        them, see ``skinning.exchange.weights.load_weights``); None when not known (another tool's file).
    """

    joints: np.ndarray
    weights: np.ndarray
    joint_names: tuple
    bone_metres: np.ndarray | None = None

    @property
    def n_influences(self) -> int:
        return int(self.joints.shape[1])


@dataclass(frozen=True)
class Binding:
    """A mesh bound to a skeleton: everything the skin stage needs besides the motion.

    Attributes
    ----------
    mesh : Mesh
        The skin, as loaded (its vertices are the rest positions).
    bind_world : (J, 4, 4) float64
        The bind pose in mesh coordinates (the npz's ``bind_world`` once a mesh is bound).
    mesh_from_skeleton : (4, 4) float64
        Similarity from the skeleton's world (FK output) into mesh coordinates.
    weights : SkinWeights
    summary : str
        What the alignment found, for messages.
    up, facing, scale : str, int, float
        The mesh's up axis, facing (+1 / -1: +Z / -Z, +2 / -2: +X / -X in the canonical frame,
        :data:`skinning.geometry.FACING_TURNS`) and mesh units per skeleton unit (for views and
        millimetre figures).
    skeleton : Skeleton or None
        The skeleton the bind pose and the frames use: the parsed one with bone lengths fitted
        to the mesh (the joint angles of the motion are played on it); None: the parsed one.
    warnings : tuple of str
        What a user should know about this binding (the CLI prints them).
    centres : (V, 3) float64 or None
        Centres of rotation for CoR skinning (:func:`skinning.cor.centres_of_rotation`, NaN rows
        for vertices without one), made with these weights; None: not computed (the stream
        computes them when ``cor`` is asked for).
    """

    mesh: Mesh
    bind_world: np.ndarray
    mesh_from_skeleton: np.ndarray
    weights: SkinWeights
    summary: str = ""
    up: str = "y"
    facing: int = 1
    scale: float = 1.0
    skeleton: Skeleton | None = None
    warnings: tuple = ()
    centres: np.ndarray | None = None

    def rig(self, parsed: Skeleton) -> Skeleton:
        """The skeleton whose bones drive this binding: its own, else ``parsed``."""
        return self.skeleton if self.skeleton is not None else parsed

    def metres_per_mesh_unit(self, parsed: Skeleton) -> float:
        """Metres per mesh unit: the mesh file's own (glTF's metres), else the rig's metres per
        skeleton unit over the scale (mesh units per skeleton unit; e.g. 0.1 for a mesh in
        decimetres): the figure is then as tall as the capture's subject."""
        if self.mesh.metres_per_unit is not None:
            return float(self.mesh.metres_per_unit)
        return float(self.rig(parsed).metres_per_unit) / float(self.scale)
