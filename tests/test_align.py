"""Alignment and binding quality on the sample body and the two shared meshes (made by others)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skinning.align import aligned_bind_pose, estimate_alignment, fitted_skeleton
from skinning.asfamc import load_amc, load_asf
from skinning.bind import bind
from skinning.deform import skin, skinning_transforms
from skinning.exchange.meshes import load_mesh
from skinning.geometry import points_inside, triangulate, unique_edges
from skinning.kinematics import bone_ends, motion_world

from conftest import MESHES, SAMPLES, cmu_path

LEGS = ["lfemur", "ltibia", "rfemur", "rtibia"]
FEET = ["lfoot", "rfoot"]
SPINE = ["lowerback", "upperback", "thorax", "lowerneck", "upperneck"]
ARMS = ["lhumerus", "lradius", "rhumerus", "rradius"]


def mesh_path(name):
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"{path} not available (../shared is absent)")
    return path


def outside_bones(skeleton, mesh, alignment, names, samples=7):
    """Bones of ``names`` with a sample point (5%..95% along the bone) outside the mesh, in the
    bind pose of ``alignment`` (with its fitted lengths)."""
    bind_world = aligned_bind_pose(skeleton, alignment)
    skeleton = fitted_skeleton(skeleton, alignment)
    ends = bone_ends(skeleton, bind_world)
    tri = triangulate(mesh.face_offsets, mesh.face_vertices)
    bad = []
    for name in names:
        j = skeleton.index(name)
        start = bind_world[j, :3, 3]
        pts = start + np.linspace(0.05, 0.95, samples)[:, None] * (ends[j] - start)
        inside = points_inside(mesh.vertices, tri, pts)
        if not inside.all():
            bad.append((name, int(inside.sum())))
    return bad


def test_sample_body_aligns_to_its_own_skeleton():
    sk = load_asf(SAMPLES / "sample.asf")
    mesh = load_mesh(SAMPLES / "body.obj")
    a = estimate_alignment(sk, mesh.vertices)
    print(a.describe())
    # The body was built around this skeleton's rest pose: identity, T-pose, CMU leg spread.
    assert a.up == "y" and a.facing == 1
    assert abs(a.scale - 1.0) < 0.02
    # The skeleton's origin is the motion's floor: it lands on the body's floor, a rest pose's
    # hip height (the lift) below the body's origin, which is its root.
    floor = mesh.vertices[:, 1].min()
    np.testing.assert_allclose(a.offset, [0.0, -a.scale * a.lift, 0.0], atol=0.01)
    assert abs(a.offset[1] - floor) < 0.03
    assert abs(a.arm_angle) < 3 and abs(a.leg_angle - 20) < 2
    assert outside_bones(sk, mesh, a, LEGS + SPINE + ARMS) == []


@pytest.mark.parametrize("name,truth_height_units,unit_scale", [
    ("makehuman_body.obj", 16.66, 10.0),                 # decimetres (SOURCES.md)
    ("quaternius_superhero_male_body.obj", 1.82, 1.0),   # metres
])
def test_shared_meshes_scale_and_up_axis(name, truth_height_units, unit_scale):
    sk = load_asf(cmu_path("07.asf"))
    mesh = load_mesh(mesh_path(name))
    a = estimate_alignment(sk, mesh.vertices)
    print(name, a.describe())
    assert a.up == "y" and a.facing == 1
    # Scale = mesh units per skeleton metre; the figures differ from CMU subject 07 by their
    # heights (1.67 m and 1.82 m against about 1.6 m), so allow 20 % around the unit factor.
    assert 0.9 * unit_scale < a.scale < 1.25 * unit_scale
    np.testing.assert_allclose(np.ptp(mesh.vertices[:, 1]), truth_height_units, rtol=0.01)


def test_arm_angle_of_the_a_pose_mesh():
    sk = load_asf(cmu_path("07.asf"))
    a = estimate_alignment(sk, load_mesh(mesh_path("makehuman_body.obj")).vertices)
    print(a.describe())
    assert abs(a.arm_angle - 47) < 5                   # SOURCES.md: upper arm -> wrist 47 deg down
    assert a.leg_angle < 12                            # legs nearly parallel, not CMU's 20 deg


def test_t_pose_mesh_arm_angle():
    sk = load_asf(cmu_path("09.asf"))
    a = estimate_alignment(sk, load_mesh(mesh_path("quaternius_superhero_male_body.obj")).vertices)
    assert abs(a.arm_angle) < 8 and a.leg_angle < 5


def test_z_up_and_turned_meshes_are_recognised():
    sk = load_asf(cmu_path("09.asf"))
    mesh = load_mesh(mesh_path("quaternius_superhero_male_body.obj"))
    ref = estimate_alignment(sk, mesh.vertices)
    z_up = mesh.vertices @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T      # Y up -> Z up
    a = estimate_alignment(sk, z_up)
    assert a.up == "z" and a.facing == 1 and abs(a.scale - ref.scale) < 1e-9
    turned = mesh.vertices * [-1.0, 1.0, -1.0]                                      # faces -Z
    b = estimate_alignment(sk, turned)
    assert b.facing == -1 and abs(b.scale - ref.scale) < 1e-9
    # The bind pose follows the mesh: the same joints, rotated with it.
    world = aligned_bind_pose(sk, a)[:, :3, 3]
    expected = aligned_bind_pose(sk, ref)[:, :3, 3] @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T
    np.testing.assert_allclose(world, expected, atol=1e-9)


@pytest.mark.parametrize("name", ["makehuman_body.obj", "quaternius_superhero_male_body.obj"])
@pytest.mark.parametrize("subject", ["07", "09", "16", "131"])
def test_legs_feet_and_spine_lie_inside_the_shared_meshes(name, subject):
    """(The toes, fingers and thumbs are left out: a CMU toe or finger bone stands for several
    separate toes or fingers and its line passes between them.)"""
    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path(name))
    assert outside_bones(sk, mesh, estimate_alignment(sk, mesh.vertices), LEGS + FEET + SPINE) == []


@pytest.mark.parametrize("subject", ["07", "09", "16", "131"])
def test_arms_lie_inside_the_t_pose_mesh(subject):
    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path("quaternius_superhero_male_body.obj"))
    assert outside_bones(sk, mesh, estimate_alignment(sk, mesh.vertices), ARMS) == []


@pytest.mark.parametrize("subject", ["07", "09", "16", "131"])
def test_arms_lie_inside_the_a_pose_mesh(subject):
    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path("makehuman_body.obj"))
    assert outside_bones(sk, mesh, estimate_alignment(sk, mesh.vertices), ARMS) == []


def test_asf_arm_lengths_leave_the_a_pose_arms():
    """Why the arm lengths are fitted: with CMU subject 07's (1.2-1.5x makehuman's at the
    height-based scale) the bones cross the bent elbow and end past the wrist."""
    sk = load_asf(cmu_path("07.asf"))
    mesh = load_mesh(mesh_path("makehuman_body.obj"))
    assert outside_bones(sk, mesh, estimate_alignment(sk, mesh.vertices, limbs="keep"), ARMS) != []


def author_arm_joints(name):
    """Elbow and wrist positions per side ("l", "r") from the rig the mesh's author made: for
    makehuman the default .mhskel (a joint is the centroid of its marker vertices in base.obj),
    for Quaternius the glTF skin's joint nodes (read by trimesh's scene graph)."""
    if name == "makehuman_body.obj":
        import json

        rig = json.loads(mesh_path("makehuman_default.mhskel").read_text())
        base = np.array([line.split()[1:4] for line in mesh_path("makehuman_base.obj").read_text().splitlines()
                         if line.startswith("v ")], dtype=float)
        joint = {n: base[idx].mean(0) for n, idx in rig["joints"].items()}
        return {side: {"elbow": joint[rig["bones"][f"lowerarm01.{side.upper()}"]["head"]],
                       "wrist": joint[rig["bones"][f"wrist.{side.upper()}"]["head"]]} for side in "lr"}
    import trimesh

    scene = trimesh.load(mesh_path("quaternius_superhero_male.glb"))
    node = {n: scene.graph.get(frame_to=n)[0][:3, 3] for n in scene.graph.nodes}
    return {side: {"elbow": node[f"lowerarm_{side}"], "wrist": node[f"hand_{side}"]} for side in "lr"}


@pytest.mark.parametrize("name,subject", [("makehuman_body.obj", "07"), ("makehuman_body.obj", "16"),
                                          ("quaternius_superhero_male_body.obj", "09"),
                                          ("quaternius_superhero_male_body.obj", "131")])
def test_fitted_elbows_and_wrists_match_the_authors_rigs(name, subject):
    """The fitted arm reaches the elbow and wrist joints of the mesh author's own skeleton, an
    independent reference: within 3 % of the height (5 cm; measured 0.5-2.1 %). The ASF lengths
    put the CMU wrist 4.7-14 % of the height away (past the makehuman wrist, at its fingertips)."""
    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path(name))
    height = np.ptp(mesh.vertices[:, 1])
    truth = author_arm_joints(name)
    fitted = {}
    for limbs in ("fit", "keep"):
        a = estimate_alignment(sk, mesh.vertices, limbs=limbs)
        rig = fitted_skeleton(sk, a)
        world = aligned_bind_pose(sk, a)
        for side in "lr":
            elbow = world[rig.index(f"{side}radius"), :3, 3]
            wrist = world[rig.index(f"{side}hand"), :3, 3]
            errors = [np.linalg.norm(elbow - truth[side]["elbow"]) / height,
                      np.linalg.norm(wrist - truth[side]["wrist"]) / height]
            print(name, subject, limbs, side, np.round(errors, 3))
            if limbs == "fit":
                assert max(errors) < 0.03
                fitted[side] = errors[1]
            else:
                assert errors[1] > max(0.04, 2 * fitted[side])


@pytest.mark.parametrize("name,subject,rounds", [("quaternius_superhero_male_body.obj", "09", 2),
                                                 ("makehuman_body.obj", "07", 1)])
def test_arm_fit_does_not_depend_on_the_mesh_density(name, subject, rounds):
    """The same surface with 4x or 16x the vertices (trimesh's midpoint subdivision, so the
    vertex density varies over the surface) gives the same fit: arm lengths within 10 % (the
    trace's step, 1 % of the height, is 7 % of a forearm), fitted elbows and wrists within 1.5 %
    of the height."""
    import trimesh

    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path(name))
    vertices, faces = mesh.vertices, triangulate(mesh.face_offsets, mesh.face_vertices)
    for _ in range(rounds):
        vertices, faces = trimesh.remesh.subdivide(vertices, faces)
    height = np.ptp(mesh.vertices[:, 1])
    fits = [estimate_alignment(sk, v) for v in (mesh.vertices, vertices)]
    assert [n for n, *_ in fits[0].lengths] == [n for n, *_ in fits[1].lengths] != []
    for (name_, _, dense, _), (_, _, plain, _) in zip(fits[1].lengths, fits[0].lengths):
        assert abs(dense / plain - 1) < 0.1, name_
    joints = []
    for a in fits:
        rig, world = fitted_skeleton(sk, a), aligned_bind_pose(sk, a)
        joints.append(world[[rig.index(n) for n in ("lradius", "lhand", "rradius", "rhand")], :3, 3])
    assert np.linalg.norm(joints[1] - joints[0], axis=1).max() < 0.015 * height


def reposed(skeleton, mesh, degrees):
    """The mesh with both arms turned ``degrees`` further down (in the frontal plane) about the
    shoulders of its default binding, by LBS; and the rigid motion of each arm ("l", "r")."""
    from skinning.kinematics import subtree

    b = bind(skeleton, mesh)
    transforms = np.tile(np.eye(4), (skeleton.n_joints, 1, 1))
    moves = {}
    for side, name in ((1.0, "lhumerus"), (-1.0, "rhumerus")):
        shoulder = b.bind_world[skeleton.index(name), :3, 3]
        a = -side * np.radians(degrees)
        M = np.eye(4)
        M[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        M[:3, 3] = shoulder - M[:3, :3] @ shoulder
        transforms[subtree(skeleton, skeleton.index(name))] = M
        moves[name[0]] = M
    points, _ = skin("lbs", mesh.vertices, b.weights.joints, b.weights.weights, transforms[None])
    return points[0].astype(np.float64), moves


@pytest.mark.parametrize("name,subject,degrees", [("quaternius_superhero_male_body.obj", "09", 15),
                                                  ("quaternius_superhero_male_body.obj", "09", 30),
                                                  ("quaternius_superhero_male_body.obj", "09", 60),
                                                  ("makehuman_body.obj", "07", -45),
                                                  ("makehuman_body.obj", "07", -15),
                                                  ("makehuman_body.obj", "07", 30)])
def test_arm_fit_holds_from_t_pose_to_hanging_arms(name, subject, degrees):
    """Both shared meshes re-posed by LBS with their arms 3-79 degrees below horizontal: the fit
    finds the authors' elbows and wrists, moved with the arms, within 3 % of the height (measured
    0.5-1.8 %; before the trace kept its heading past the armpit, arms 15-45 degrees down
    slid into the torso and the fit was refused)."""
    sk = load_asf(cmu_path(f"{subject}.asf"))
    mesh = load_mesh(mesh_path(name))
    vertices, moves = reposed(sk, mesh, degrees)
    a = estimate_alignment(sk, vertices)
    assert a.lengths, a.describe()
    rig, world = fitted_skeleton(sk, a), aligned_bind_pose(sk, a)
    height = np.ptp(mesh.vertices[:, 1])
    truth = author_arm_joints(name)
    for side in "lr":
        M = moves[side]
        for joint, key in (("radius", "elbow"), ("hand", "wrist")):
            expected = M[:3, :3] @ truth[side][key] + M[:3, 3]
            assert np.linalg.norm(world[rig.index(side + joint), :3, 3] - expected) < 0.03 * height, (side, key)


def test_a_pinned_arm_angle_keeps_the_asf_arm_lengths_and_says_why():
    """A pinned angle keeps the arms and clavicles as posed, so the shoulders are not in the mesh's
    arms and a trace from them measured lengths 17 % off: the fit is refused, and said so."""
    sk = load_asf(cmu_path("07.asf"))
    mesh = load_mesh(mesh_path("makehuman_body.obj"))
    auto = estimate_alignment(sk, mesh.vertices)
    pinned = estimate_alignment(sk, mesh.vertices, arm_angle=auto.arm_angle)
    assert auto.lengths and pinned.arm_angle == auto.arm_angle
    assert not any(name[1:] in ("humerus", "radius", "hand") for name, *_ in pinned.lengths)
    assert "ASF arm lengths (the arm angle is pinned" in pinned.describe()
    assert estimate_alignment(sk, mesh.vertices, limbs="keep").lengths == ()


def test_a_skeleton_without_hands_binds_with_its_arm_lengths():
    """The sample skeleton without wrists, hands, fingers and thumbs: the arms are aimed (with the
    radius as the forearm), not fitted, and the summary names the missing bones."""
    import re

    text = (SAMPLES / "sample.asf").read_text()
    gone = [side + b for side in "lr" for b in ("wrist", "hand", "fingers", "thumb")]
    for name in gone:
        text = re.sub(r"\n\s*begin\n(?:(?!\bend\b).)*?\bname " + name + r"\n.*?\bend\b", "", text, flags=re.S)
    head, hierarchy = text.split(":hierarchy")
    kept = []
    for line in hierarchy.splitlines():              # drop the bones from the parent-child lines
        words = [w for w in line.split() if w not in gone]
        if len(words) != 1 or words[0] in ("begin", "end"):
            kept.append(" ".join(words))
    from skinning.asfamc import parse_asf

    sk = parse_asf(head + ":hierarchy\n" + "\n".join(kept) + "\n")
    assert not any(n in sk.names for n in gone)
    mesh = load_mesh(SAMPLES / "body.obj")
    a = estimate_alignment(sk, mesh.vertices)
    assert not any(name[1:] in ("humerus", "radius") for name, *_ in a.lengths)
    assert "the skeleton has no left_hand, right_hand" in a.describe()
    assert outside_bones(sk, mesh, a, ARMS) == []


def test_a_mesh_with_helper_geometry_aligns_like_the_bare_body():
    """makehuman's base.obj: the body plus 125 joint-marker cubes inside it and helper meshes
    (tights, skirt, hair, eyes, teeth) around it, 19,158 vertices; the bare body is its first
    13,380. Both align to the same up axis and nearly the same scale (the hair adds height),
    and the arms fit within 10 %."""
    sk = load_asf(cmu_path("07.asf"))
    base = estimate_alignment(sk, load_mesh(mesh_path("makehuman_base.obj")).vertices)
    body = estimate_alignment(sk, load_mesh(mesh_path("makehuman_body.obj")).vertices)
    assert base.up == body.up == "y" and base.facing == body.facing == 1
    assert abs(base.scale / body.scale - 1) < 0.03
    arms = {name: factor for name, _, factor, _ in body.lengths if name[1:] in ("humerus", "radius")}
    fitted = {name: factor for name, _, factor, _ in base.lengths if name in arms}
    assert fitted.keys() == arms.keys()
    for name, factor in arms.items():
        assert abs(fitted[name] / factor - 1) < 0.1, name


def test_a_mesh_without_arms_keeps_the_asf_lengths_and_says_why():
    """A capsule of human height has no arms to trace: the ASF lengths stay and the summary says why."""
    import trimesh

    sk = load_asf(cmu_path("07.asf"))
    capsule = trimesh.creation.capsule(height=1.4, radius=0.15, count=[24, 24])
    a = estimate_alignment(sk, capsule.vertices @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]).T)
    assert a.lengths == () and "ASF arm lengths (" in a.describe()


def edge_stretch(mesh, points):
    """|len / len_rest - 1| over all frames and the mesh's edges longer than 10 % of the median
    edge (marching-cubes slivers of micrometres would dominate a relative measure)."""
    edges = unique_edges(triangulate(mesh.face_offsets, mesh.face_vertices))
    rest = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
    keep = rest > 0.1 * np.median(rest)
    edges, rest = edges[keep], rest[keep]
    length = np.linalg.norm(points[:, edges[:, 0]] - points[:, edges[:, 1]], axis=2)
    return np.abs(length / rest - 1)


STRETCH_BOUND = 1.65


@pytest.mark.slow
@pytest.mark.parametrize("name,subject,clip", [("makehuman_body.obj", "07", "07_01"),
                                               ("makehuman_body.obj", "09", "09_06"),
                                               ("quaternius_superhero_male_body.obj", "07", "07_01"),
                                               ("quaternius_superhero_male_body.obj", "09", "09_06")])
def test_binding_quality_edge_stretch(name, subject, clip):
    """99.9th percentile of edge stretch with LBS over a walk and a run.

    The bound, 1.65, separates a working binding from a broken one by measurement: rigid
    nearest-bone binding (skin torn at every joint, visibly broken) gives 2.1-6.1 on these clips
    and meshes; the default binding gives 1.0-1.3, its worst edges at the fingers (1.65 is about
    the geometric mean of 1.3 and 2.1). Before the
    arm lengths were fitted it gave 1.2-2.1 (hands), and before a box's leftover weight went to
    the nearest bone 1.55 on makehuman's walk (a chin pulled onto a clavicle).
    """
    sk = load_asf(cmu_path(f"{subject}.asf"))
    motion = load_amc(cmu_path(f"{clip}.amc"), sk).frames_between(step=2)
    mesh = load_mesh(mesh_path(name))
    scores = {}
    for weights in ("projection", "nearest"):
        b = bind(sk, mesh, weights=weights)
        world = b.mesh_from_skeleton @ motion_world(b.rig(sk), motion)[0]
        points, _ = skin("lbs", mesh.vertices, b.weights.joints, b.weights.weights,
                         skinning_transforms(world, b.bind_world))
        scores[weights] = float(np.quantile(edge_stretch(mesh, points), 0.999))
    print(f"{name} {clip}: p99.9 edge stretch projection {scores['projection']:.2f}, "
          f"nearest {scores['nearest']:.2f}")
    assert scores["projection"] < STRETCH_BOUND < scores["nearest"]


@pytest.mark.parametrize("name,subject,clip", [("makehuman_body.obj", "07", "07_05"),
                                               ("quaternius_superhero_male_body.obj", "09", "09_06")])
def test_skinned_frames_stand_on_the_meshs_floor(name, subject, clip):
    """A capture's feet are on its floor (y = 0; its root translation holds the hip height), and
    the output stays in the mesh's space: the skinned feet must be on the mesh's floor. They
    floated a hip height above it (0.88 m on makehuman, 0.93 m on quaternius): the mesh was
    aligned to the rest pose, whose root is at 0 and feet below it. Measured independently of the
    alignment: the lowest toe joint of the capture above its floor (FK, metres) against the lowest
    skinned vertex above the mesh's lowest vertex (metres)."""
    sk = load_asf(cmu_path(f"{subject}.asf"))
    motion = load_amc(cmu_path(f"{clip}.amc"), sk).frames_between(step=10)
    mesh = load_mesh(mesh_path(name))
    b = bind(sk, mesh)
    captured = motion_world(sk, motion)[0][:, :, 1, 3].min(axis=1) * sk.metres_per_unit      # (F,) toe joints
    world = b.mesh_from_skeleton @ motion_world(b.rig(sk), motion)[0]
    points, _ = skin("lbs", mesh.vertices, b.weights.joints, b.weights.weights,
                     skinning_transforms(world, b.bind_world))
    metres_per_mesh_unit = sk.metres_per_unit / np.linalg.norm(b.mesh_from_skeleton[:3, 1])      # (1 / scale)
    lowest = (points[..., 1].min(axis=1) - mesh.vertices[:, 1].min()) * metres_per_mesh_unit
    assert np.abs(captured).max() < 0.15                          # (the capture's own floor: CMU's toes)
    assert np.abs(lowest - captured).max() < 0.1, (lowest.min(), lowest.max())
    # In a walk a foot is always down: the sole on the floor, to a few cm (the capture's toe
    # joints are 5 cm up, the mesh's 1.5 % of its height; with the lowest joint at 0 it was 9.5 cm).
    assert abs(float(np.median(lowest))) < 0.03, np.median(lowest)


@pytest.mark.parametrize("vertices,message", [
    (np.zeros((4, 3)), "too few or non-finite vertices"),
    (np.full((20, 3), np.nan), "too few or non-finite vertices"),
    (np.zeros((20, 3)), "no (finite) height"),
    (np.c_[np.zeros(20), np.linspace(0, 1e308, 20) * [(-1) ** k for k in range(20)], np.zeros(20)],
     "no (finite) height"),
])
def test_alignment_errors_name_the_mesh(vertices, message):
    from skinning.errors import MocapskinError

    skeleton = load_asf(SAMPLES / "sample.asf")
    with np.errstate(all="ignore"), pytest.raises(MocapskinError) as info:
        estimate_alignment(skeleton, vertices, source="odd.ply")
    assert str(info.value).startswith("odd.ply: ") and message in str(info.value)


def test_the_hand_fit_scales_fingers_and_thumb_with_the_hand():
    """CMU's thumb hangs from the wrist bone, beside the hand: found by its role, it is scaled with
    the hand all the same (and the fingers below the hand)."""
    sk = load_asf(cmu_path("09.asf"))
    a = estimate_alignment(sk, load_mesh(mesh_path("makehuman_body.obj")).vertices)
    factors = {name: factor for name, _, factor, _ in a.lengths}
    for side in "lr":
        assert sk.parents[sk.index(f"{side}thumb")] == sk.index(f"{side}wrist")
        assert factors[f"{side}thumb"] == factors[f"{side}fingers"] == factors[f"{side}hand"] > 1.5


def test_a_stray_vertex_and_seam_copies_do_not_move_the_alignment():
    """The alignment measures the surface: a vertex no face uses (100 units away) and the copies
    of positions a UV seam splits (the Quaternius GLB against its OBJ) leave it as it is."""
    from dataclasses import replace

    skeleton = load_asf(SAMPLES / "sample.asf")
    body = load_mesh(SAMPLES / "body.obj")
    stray = replace(body, vertices=np.vstack([body.vertices, [[100.0, 100.0, 100.0]]]))
    plain, strayed = bind(skeleton, body), bind(skeleton, stray)
    np.testing.assert_array_equal(strayed.mesh_from_skeleton, plain.mesh_from_skeleton)
    np.testing.assert_array_equal(strayed.bind_world, plain.bind_world)
    glb, obj = load_mesh(mesh_path("quaternius_superhero_male.glb")), load_mesh(
        mesh_path("quaternius_superhero_male_body.obj"))
    assert glb.n_vertices > obj.n_vertices                       # split at its UV seams
    subject = load_asf(cmu_path("131.asf"))
    # (the GLB's positions are float32, the OBJ's 6-decimal text: 3e-7 apart; the seam copies moved
    # the offset by 3.5e-4 of 1.1e-2)
    np.testing.assert_allclose(bind(subject, glb).mesh_from_skeleton, bind(subject, obj).mesh_from_skeleton,
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("degrees,warned", [(0, False), (180, False), (90, False), (-90, False), (-30, True),
                                             (60, True), (10, False)])
def test_a_mesh_turned_about_its_up_axis_is_warned_about(degrees, warned):
    """bind turns a mesh by quarter turns; one turned by 30 or 60 deg is bound wrongly, and says so
    in one warning (the shoulders' line against X). Meshes turned by quarters: none (a quarter
    turn was warned about and bound wrongly, with the up axis misread, before)."""
    from dataclasses import replace

    skeleton = load_asf(SAMPLES / "sample.asf")
    body = load_mesh(SAMPLES / "body.obj")
    a = np.radians(degrees)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    binding = bind(skeleton, replace(body, vertices=body.vertices @ turn.T), smooth=0)
    said = [w for w in binding.warnings if "shoulders run" in w]
    assert bool(said) == warned, binding.warnings
    if warned:
        assert "deg from the left-right axis" in said[0] and "\n" not in said[0]


QUARTER_TURNS = [(90, "y", 2), (-90, "y", -2), (180, "y", -1), (90, "z", 2), (-90, "z", -2)]


@pytest.mark.parametrize("mesh", ["body.obj", "quaternius_superhero_male_body.obj"])
@pytest.mark.parametrize("degrees,up,facing", QUARTER_TURNS)
def test_a_mesh_turned_by_quarters_binds_as_the_unturned_one(mesh, degrees, up, facing):
    """Facing +X or -X (a quarter turn about the up axis), Y up or Z up: the alignment turns it
    back, so the binding is the unturned mesh's, turned: the same weights, the bind pose's joints
    turned with the mesh. Both meshes are wide-armed (span 1.07x and 1.02x the height), so the
    quarter turn also leaves the up axis to the vertices' spread along it (:func:`_up_axis`): it
    was taken as Z from the extents, and the mesh bound lying down."""
    from dataclasses import replace

    from skinning.weights import dense_weights

    path = SAMPLES / mesh if mesh == "body.obj" else mesh_path(mesh)
    skeleton = load_asf(SAMPLES / "sample.asf" if mesh == "body.obj" else cmu_path("09.asf"))
    body = load_mesh(path)
    a = np.radians(degrees)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    if up == "z":
        turn = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]) @ turn
    ref = bind(skeleton, body, smooth=1)
    turned = bind(skeleton, replace(body, vertices=body.vertices @ turn.T), smooth=1)
    assert (turned.up, turned.facing) == (up, facing) and not [w for w in turned.warnings if "shoulders" in w]
    np.testing.assert_allclose(dense_weights(turned.weights), dense_weights(ref.weights), atol=1e-9)
    np.testing.assert_allclose(turned.bind_world[:, :3, 3], ref.bind_world[:, :3, 3] @ turn.T, atol=1e-9)
    np.testing.assert_allclose(turned.mesh_from_skeleton[:3, :3], turn @ ref.mesh_from_skeleton[:3, :3], atol=1e-9)


@pytest.mark.parametrize("case,warned", [("as it is", False), ("mirrored", False), ("upside down", True),
                                         ("lying", True), ("with a floor", False)])
def test_a_binding_whose_bones_leave_the_mesh_is_warned_about(case, warned):
    """Bound upside down or lying down, the limb and spine bones leave the mesh: one warning
    saying so (bind exited 0 with a wrong binding and nothing said). A mirrored mesh (inside out)
    is bound right and counts its bones as inside."""
    from dataclasses import replace

    from skinning.types import Mesh

    skeleton = load_asf(SAMPLES / "sample.asf")
    body = load_mesh(SAMPLES / "body.obj")
    v = np.asarray(body.vertices, dtype=np.float64)
    if case == "mirrored":
        body = replace(body, vertices=v * [-1.0, 1.0, 1.0])
    elif case == "upside down":
        body = replace(body, vertices=v * [1.0, -1.0, -1.0])
    elif case == "lying":
        body = replace(body, vertices=v @ np.array([[0.0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]).T)
    elif case == "with a floor":
        n = len(v)
        floor = np.array([[-3.0, v[:, 1].min(), -3.0], [3.0, v[:, 1].min(), -3.0], [3.0, v[:, 1].min(), 3.0],
                          [-3.0, v[:, 1].min(), 3.0]])
        body = Mesh(vertices=np.concatenate([v, floor]),
                    face_offsets=np.concatenate([body.face_offsets, body.face_offsets[-1] + [4]]),
                    face_vertices=np.concatenate([body.face_vertices, n + np.arange(4)]), source="floor.obj")
    warnings = bind(skeleton, body, smooth=0).warnings
    said = [w for w in warnings if "lie inside the mesh" in w]
    assert bool(said) == warned, said
    # A floor plane in the file is left out of the measuring now (it scaled the body down, the
    # bones out of it): said once, and the bones are inside.
    assert len([w for w in warnings if "a floor or base the figure stands on" in w]) == (case == "with a floor")
    if warned:
        assert "the alignment is likely wrong" in said[0] and "\n" not in said[0]


def _with_parts(mesh, parts):
    """``mesh`` with extra pieces: (vertices (n, 3), faces as lists of corners) each."""
    from dataclasses import replace as _replace

    vertices, offsets, corners = [mesh.vertices], list(mesh.face_offsets), [mesh.face_vertices]
    base = mesh.n_vertices
    for points, faces in parts:
        vertices.append(np.asarray(points, dtype=np.float64))
        for face in faces:
            corners.append(np.asarray(face, dtype=np.int64) + base)
            offsets.append(offsets[-1] + len(face))
        base += len(points)
    return _replace(mesh, vertices=np.concatenate(vertices), face_offsets=np.asarray(offsets, dtype=np.int64),
                    face_vertices=np.concatenate(corners), uvs=None, face_uvs=None, normals=None, face_normals=None,
                    obj_segments=None)


def _box(low, high):
    x0, y0, z0 = low
    x1, y1, z1 = high
    points = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return points, faces


@pytest.mark.parametrize("name", ["makehuman_body.obj", "quaternius_superhero_male_body.obj"])
def test_a_floor_or_plinth_under_the_figure_is_left_out_of_the_alignment(name):
    """A plinth 0.5 of the height wide under the feet turned makehuman 180 deg (the lowest
    vertices, where the toes are looked for, were the plinth's) and a flat floor twisted the toe
    bones, without a word. Such flat, wide pieces at the bottom are left out: the alignment and
    the bind pose are the figure's alone, and a warning says so."""
    sk = load_asf(cmu_path("07.asf"))
    mesh = load_mesh(mesh_path(name))
    plain = bind(sk, mesh)
    low, high = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    h = high[1] - low[1]
    centre = 0.5 * (low + high)
    plinth = _box((centre[0] - 0.25 * h, low[1] - 0.05 * h, centre[2] - 0.25 * h),
                  (centre[0] + 0.25 * h, low[1], centre[2] + 0.25 * h))
    floor = ([(centre[0] - 0.5 * h, low[1], centre[2] - 0.5 * h), (centre[0] + 0.5 * h, low[1], centre[2] - 0.5 * h),
              (centre[0] + 0.5 * h, low[1], centre[2] + 0.5 * h), (centre[0] - 0.5 * h, low[1], centre[2] + 0.5 * h)],
             [(0, 3, 2, 1)])
    wide = ([(centre[0] - 0.7 * h, low[1], centre[2] - 0.7 * h), (centre[0] + 0.7 * h, low[1], centre[2] - 0.7 * h),
             (centre[0] + 0.7 * h, low[1], centre[2] + 0.7 * h), (centre[0] - 0.7 * h, low[1], centre[2] + 0.7 * h)],
            [(0, 3, 2, 1)])                     # wider than the figure is tall: it measured up along Z
    for extra in (plinth, floor, wide):
        b = bind(sk, _with_parts(mesh, [extra]))
        said = [w for w in b.warnings if "a floor or base the figure stands on" in w]
        assert len(said) == 1, b.warnings
        assert b.facing == plain.facing and b.scale == pytest.approx(plain.scale, rel=1e-6)
        np.testing.assert_allclose(b.bind_world, plain.bind_world, atol=1e-6 * h)
    assert not [w for w in plain.warnings if "floor or base" in w]


def test_an_upper_body_alone_is_said_to_be_no_whole_figure():
    """Only the faces above the hips of the quaternius body: bound at half the scale, the whole
    skeleton in the torso, without a word."""
    from dataclasses import replace as _replace

    sk = load_asf(cmu_path("07.asf"))
    mesh = load_mesh(mesh_path("quaternius_superhero_male_body.obj"))
    cut = mesh.vertices[:, 1].min() + 0.5 * np.ptp(mesh.vertices[:, 1])
    sizes = np.diff(mesh.face_offsets)
    keep = np.array([(mesh.vertices[mesh.face_vertices[a:a + n], 1] > cut).all()
                     for a, n in zip(mesh.face_offsets[:-1], sizes)])
    corners = np.concatenate([mesh.face_vertices[a:a + n] for a, n in zip(mesh.face_offsets[:-1][keep], sizes[keep])])
    upper = _replace(mesh, face_offsets=np.concatenate([[0], np.cumsum(sizes[keep])]), face_vertices=corners,
                     uvs=None, face_uvs=None, normals=None, face_normals=None, obj_segments=None)
    said = [w for w in bind(sk, upper).warnings if "times as wide as it is tall" in w]
    assert len(said) == 1
    assert not [w for w in bind(sk, mesh).warnings if "times as wide as it is tall" in w]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(1, 300), st.integers(0, 600), st.integers(0, 2 ** 31 - 1))
def test_pieces_partition_as_scipys_connected_components(n, e, seed):
    """The mesh pieces ground_parts counts (union by hooking, path halving) against scipy's graph
    search on random graphs: the same partition, numbered by smallest point."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from skinning.geometry import pieces

    pairs = np.random.default_rng(seed).integers(0, n, (e, 2))
    mine = pieces(n, pairs)
    count, ref = connected_components(coo_matrix((np.ones(e), (pairs[:, 0], pairs[:, 1])), shape=(n, n)),
                                      directed=False)
    assert mine.max() + 1 == count and len(set(zip(mine.tolist(), ref.tolist()))) == count
    firsts = [int(np.flatnonzero(mine == k)[0]) for k in range(count)]
    assert firsts == sorted(firsts)
