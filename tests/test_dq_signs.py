"""The sign of each influence in DQBS (and CoR's quaternion blend): per bone along the hierarchy
against Blender's per-vertex running sum, on a constructed case past 180 degrees where the
running sum tears the skin; the per-bone rule's invariants (hypothesis, derandomised)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from skinning.deform import DEFAULT_DQ_SIGNS, DQ_SIGNS, skin
from skinning.errors import MocapskinError
from skinning.rotations import dual_quats_from_transforms, hemisphere_along_hierarchy, transforms_from_dual_quats

PARENTS = np.array([-1, 0, 1])             # a chain A -> B -> C


def twisted_chain(n=101):
    """A row of vertices 1 from the twist axis, spacing 0.005, influenced by all three bones of a
    chain twisted 100 degrees per bone (C is 200 degrees from A): the weights of B and C cross
    halfway, so the running sum (heaviest first) meets C before B in the second half."""
    s = np.linspace(0.0, 1.0, n)
    rest = np.stack([s * 0.5, np.ones(n), np.zeros(n)], axis=1)
    dense = np.stack([np.full(n, 0.5), 0.3 - 0.1 * s, 0.2 + 0.1 * s], axis=1)
    order = np.argsort(-dense, axis=1, kind="stable")
    T = np.tile(np.eye(4), (1, 3, 1, 1))
    for j, degrees in ((1, 100.0), (2, 200.0)):
        T[0, j, :3, :3] = Rotation.from_rotvec([np.radians(degrees), 0.0, 0.0]).as_matrix()
    return rest, order, np.take_along_axis(dense, order, axis=1), T


def neighbour_stretch(points, rest):
    """Largest distance between consecutive vertices over its rest value."""
    return float((np.linalg.norm(np.diff(points, axis=0), axis=1)
                  / np.linalg.norm(np.diff(rest, axis=0), axis=1)).max())


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("method", ["dqbs", "cor"])
def test_per_bone_signs_do_not_tear_where_the_running_sum_does(method, backend):
    rest, joints, weights, T = twisted_chain()
    options = dict(backend=backend, parents=PARENTS, centres=rest * [1.0, 0.0, 0.0])   # cor: centres on the axis
    blender = skin(method, rest, joints, weights, T, dq_signs="blender", **options)[0][0]
    hierarchy = skin(method, rest, joints, weights, T, dq_signs="hierarchy", **options)[0][0]
    assert neighbour_stretch(blender, rest) > 50          # the running sum flips C halfway: a tear
    assert neighbour_stretch(hierarchy, rest) < 2         # every vertex blends the same signs
    # both agree where the running sum did not flip (the first half)
    np.testing.assert_allclose(blender[:50], hierarchy[:50], atol=1e-5)


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_the_rules_agree_below_180_degrees(backend):
    """Influences within 180 degrees of each other: the two rules give the same skin."""
    rng = np.random.default_rng(3)
    V, J = 300, 3
    rest = rng.normal(size=(V, 3))
    joints = np.stack([rng.permutation(J) for _ in range(V)])
    weights = -np.sort(-rng.random((V, J)), axis=1)
    weights /= weights.sum(1, keepdims=True)
    T = np.tile(np.eye(4), (2, J, 1, 1))
    for f in range(2):
        for j in range(J):
            T[f, j, :3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
            T[f, j, :3, 3] = rng.normal(size=3)
    a = skin("dqbs", rest, joints, weights, T, backend=backend, dq_signs="blender")[0]
    b = skin("dqbs", rest, joints, weights, T, backend=backend, dq_signs="hierarchy", parents=PARENTS)[0]
    np.testing.assert_allclose(a, b, atol=1e-5)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 10_000))
def test_hemisphere_along_hierarchy_keeps_the_transforms_and_puts_children_beside_parents(seed):
    rng = np.random.default_rng(seed)
    J = 7
    parents = np.array([-1, 0, 1, 2, 0, 4, 1])
    T = np.tile(np.eye(4), (3, J, 1, 1))
    T[..., :3, :3] = Rotation.random(3 * J, random_state=rng).as_matrix().reshape(3, J, 3, 3)
    T[..., :3, 3] = rng.normal(size=(3, J, 3))
    dq = dual_quats_from_transforms(T)
    signed = hemisphere_along_hierarchy(dq, parents)
    np.testing.assert_allclose(transforms_from_dual_quats(signed), T, atol=1e-9)     # the same transforms
    assert np.allclose(np.abs(signed), np.abs(dq))                                    # only signs changed
    for j, p in enumerate(parents):
        if p >= 0:
            assert (np.einsum("fi,fi->f", signed[:, j, :4], signed[:, p, :4]) >= 0).all()


def test_hemisphere_signs_equal_a_joint_by_joint_loop_with_zero_and_nan_dots():
    """The signs, found in one pass of dots and a product down the tree, are those of flipping
    joint after joint against its parent as already flipped (a 0 or NaN dot: no flip)."""
    rng = np.random.default_rng(8)
    parents = np.array([-1, 0, 1, 2, 0, 4, 1, -1, 7])
    q = rng.normal(size=(40, 9, 8))
    q[3, 2, :4] = 0.0                                            # a 0 dot with its parent and child
    q[5, 1, :4], q[5, 0, :4] = [1, 0, 0, 0], [0, 1, 0, 0]        # orthogonal to its parent
    q[6, 4, 1] = np.nan
    expected = q.copy()
    for f in range(q.shape[0]):
        for j, p in enumerate(parents):
            if p >= 0 and float(np.dot(expected[f, j, :4], expected[f, p, :4])) < 0:
                expected[f, j] = -expected[f, j]
    np.testing.assert_array_equal(hemisphere_along_hierarchy(q, parents), expected)
    np.testing.assert_array_equal(hemisphere_along_hierarchy(q[0, :, :4], parents), expected[0, :, :4])


def test_hierarchy_needs_parents_in_order():
    rest, joints, weights, T = twisted_chain(5)
    with pytest.raises(MocapskinError, match="parents"):
        skin("dqbs", rest, joints, weights, T, dq_signs="hierarchy")
    with pytest.raises(MocapskinError, match="topological"):
        skin("dqbs", rest, joints, weights, T, dq_signs="hierarchy", parents=np.array([1, -1, 0]))
    with pytest.raises(MocapskinError, match="sign rule"):
        skin("dqbs", rest, joints, weights, T, dq_signs="kavan")
    assert DEFAULT_DQ_SIGNS in DQ_SIGNS


def test_the_chain_uses_per_bone_signs_by_default_and_blender_on_request():
    """stream.frames on the bundled clip: the default is the per-bone rule, 'blender' is
    skin()'s running sum, frame for frame."""
    from skinning import stream
    from skinning.asfamc import load_amc, load_asf
    from skinning.bind import bind
    from skinning.deform import skinning_transforms
    from skinning.exchange.meshes import load_mesh
    from skinning.kinematics import forward_kinematics

    from conftest import SAMPLES

    skeleton = load_asf(SAMPLES / "sample.asf")
    motion = load_amc(SAMPLES / "stress.amc", skeleton).select(np.array([120, 360]))
    binding = bind(skeleton, load_mesh(SAMPLES / "body.obj"))
    rig = binding.rig(skeleton)
    world, _ = forward_kinematics(rig, motion.root_translation, motion.angles)
    T = skinning_transforms(binding.mesh_from_skeleton @ world, binding.bind_world)
    w = binding.weights
    for signs in ("blender", "hierarchy"):
        chunk = next(stream.frames(skeleton, motion, binding, ("dqbs",), dq_signs=signs))
        expected = skin("dqbs", binding.mesh.vertices, w.joints, w.weights, T, dq_signs=signs,
                        parents=rig.parents)[0]
        np.testing.assert_array_equal(chunk.points["dqbs"], expected)
    default = next(stream.frames(skeleton, motion, binding, ("dqbs",))).points["dqbs"]
    np.testing.assert_array_equal(default, chunk.points["dqbs"])          # the last one: hierarchy
