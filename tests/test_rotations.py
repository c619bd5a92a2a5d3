"""Euler angles -> matrices against an independent Rodrigues construction."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from skinning.rotations import matrices_about_axis, matrices_from_euler

from reference_fk import euler as reference_euler

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")] + ["X", "ZX", ""]


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(ORDERS), st.lists(st.floats(-20, 20, allow_nan=False), min_size=3, max_size=3))
def test_euler_matches_rodrigues(order, angles):
    a = np.asarray(angles[: len(order)])
    R = matrices_from_euler(a, order)
    np.testing.assert_allclose(R, reference_euler(a, order), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0


def test_first_angle_applies_first():
    # XYZ = Rz @ Ry @ Rx: a vector on X, turned 90 deg about X (no change) then Z (to +Y).
    R = matrices_from_euler(np.radians([90.0, 0.0, 90.0]), "XYZ")
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-15)


def test_batched_over_leading_dimensions():
    rng = np.random.default_rng(1)
    a = rng.uniform(-7, 7, (4, 5, 3))
    R = matrices_from_euler(a, "ZXY")
    assert R.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(R[2, 3], matrices_from_euler(a[2, 3], "ZXY"), atol=1e-15)
    np.testing.assert_allclose(matrices_about_axis(a[..., 0], "y")[1, 1], reference_euler([a[1, 1, 0]], "Y"),
                               atol=1e-15)
