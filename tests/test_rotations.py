"""Tests for fliptosee.geometry.rotations: aligning rotations, support normals, cube group, sphere lattice."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fliptosee.geometry.rotations import (
    GRAVITY_W, angle_between, axis_angle_to_matrix, fibonacci_sphere, proper_cube_rotations,
    resting_rotation, rot_z, rotation_aligning, support_normal_for_placement, unit)

# Products of a few 3x3 float64 matrices with O(1) entries: round-off is ~1e-16 per
# operation, so 1e-12 is generous and still far below any physical angle we care about.
ATOL = 1e-12


def assert_proper_rotation(R):
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ATOL)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=ATOL)


def random_unit(rng, n):
    return unit(rng.normal(size=(n, 3)))


def test_rotation_aligning_random_pairs():
    rng = np.random.default_rng(0)
    for a, b in zip(random_unit(rng, 50), random_unit(rng, 50)):
        R = rotation_aligning(a, b)
        assert_proper_rotation(R)
        np.testing.assert_allclose(R @ a, b, atol=ATOL)
        # Minimal rotation: its angle equals the angle between a and b, about a x b.
        angle = np.linalg.norm(Rotation.from_matrix(R).as_rotvec())
        assert angle == pytest.approx(float(angle_between(a, b)), abs=1e-9)  # arccos near 0/pi loses digits
        # The axis a x b is left fixed.
        k = np.cross(a, b)
        np.testing.assert_allclose(R @ k, k, atol=ATOL)


def test_rotation_aligning_accepts_unnormalised_input():
    R = rotation_aligning([3.0, 0.0, 0.0], [0.0, 0.0, -0.5])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], atol=ATOL)


@pytest.mark.parametrize("a", [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.3, -0.4, 0.5], [1e-3, 1.0, -2e-3]])
def test_rotation_aligning_parallel_and_antiparallel(a):
    a = unit(np.array(a, dtype=float))
    R_same = rotation_aligning(a, a)
    np.testing.assert_allclose(R_same, np.eye(3), atol=ATOL)
    R_flip = rotation_aligning(a, -a)
    assert_proper_rotation(R_flip)  # a reflection would also map a -> -a; it must not be one
    np.testing.assert_allclose(R_flip @ a, -a, atol=ATOL)
    # A half-turn: R^2 = I and trace = -1.
    np.testing.assert_allclose(R_flip @ R_flip, np.eye(3), atol=ATOL)
    assert np.trace(R_flip) == pytest.approx(-1.0, abs=ATOL)
    # Deterministic.
    np.testing.assert_array_equal(R_flip, rotation_aligning(a, -a))


def test_rotation_aligning_zero_vector_raises():
    with pytest.raises(ValueError, match="zero-length"):
        rotation_aligning(np.zeros(3), [0.0, 0.0, 1.0])


def test_axis_angle_and_rot_z_closed_form():
    for angle in (0.0, 0.3, np.pi / 2, np.pi, -2.0):
        np.testing.assert_allclose(axis_angle_to_matrix([0, 0, 1], angle), rot_z(angle), atol=ATOL)
        np.testing.assert_allclose(axis_angle_to_matrix([0, 0, 2], angle),
                                   Rotation.from_rotvec([0, 0, angle]).as_matrix(), atol=ATOL)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=ATOL)


def test_resting_rotation_puts_normal_on_gravity():
    rng = np.random.default_rng(1)
    for n in list(random_unit(rng, 20)) + [GRAVITY_W, -GRAVITY_W]:
        R = resting_rotation(n)
        assert_proper_rotation(R)
        np.testing.assert_allclose(R @ n, GRAVITY_W, atol=ATOL)
        np.testing.assert_allclose(R.T @ GRAVITY_W, n, atol=ATOL)


def test_support_normal_for_placement_is_R_i_R_j_T_g():
    rng = np.random.default_rng(2)
    Rs = Rotation.random(20, random_state=rng).as_matrix()
    for R_i, R_j in zip(Rs[:10], Rs[10:]):
        n_C = support_normal_for_placement(R_i, R_j)
        np.testing.assert_allclose(n_C, R_i @ R_j.T @ GRAVITY_W, atol=ATOL)
        assert np.linalg.norm(n_C) == pytest.approx(1.0, abs=ATOL)
        # Meaning: turning placement i so that n_C points along gravity puts the same
        # body direction down as placement j does (verify_proposal's construction).
        R_new = rotation_aligning(n_C, GRAVITY_W) @ R_i
        np.testing.assert_allclose(R_new.T @ GRAVITY_W, R_j.T @ GRAVITY_W, atol=ATOL)
    # The current placement maps to gravity itself.
    np.testing.assert_allclose(support_normal_for_placement(Rs[0], Rs[0]), GRAVITY_W, atol=ATOL)
    # With canonical resting rotations, R_j^T g is mode j's normal, so n_ij = R_i n_j.
    n_i, n_j = random_unit(rng, 2)
    np.testing.assert_allclose(support_normal_for_placement(resting_rotation(n_i), resting_rotation(n_j)),
                               resting_rotation(n_i) @ n_j, atol=ATOL)


def test_support_normal_invariant_to_yaw_about_gravity():
    # C is world-aligned, so yawing both placements by Rz about gravity rotates the
    # proposal with them: Rz R_i R_j^T Rz^T g = Rz (R_i R_j^T g) because Rz^T g = g.
    rng = np.random.default_rng(3)
    R_i, R_j = Rotation.random(2, random_state=rng).as_matrix()
    Rz = rot_z(0.7)
    np.testing.assert_allclose(support_normal_for_placement(Rz @ R_i, Rz @ R_j),
                               Rz @ support_normal_for_placement(R_i, R_j), atol=ATOL)


def test_proper_cube_rotations():
    mats = proper_cube_rotations()
    assert mats.shape == (24, 3, 3)
    assert np.issubdtype(mats.dtype, np.integer)
    assert len({m.tobytes() for m in mats}) == 24
    for m in mats:
        np.testing.assert_array_equal(m @ m.T, np.eye(3, dtype=int))
        assert round(np.linalg.det(m)) == 1
    # Closed under composition: it is the rotation group of the cube.
    keys = {m.tobytes() for m in mats}
    for a in mats[::5]:
        for b in mats:
            assert (a @ b).tobytes() in keys
    assert np.eye(3, dtype=int).tobytes() in keys


@pytest.mark.parametrize("n", [1, 2, 7, 100, 1001])
def test_fibonacci_sphere(n):
    p = fibonacci_sphere(n)
    assert p.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=ATOL)
    # Equal-area bands: z_i = 1 - (2i + 1)/n exactly, which sums to zero.
    np.testing.assert_allclose(p[:, 2], 1.0 - (2 * np.arange(n) + 1) / n, atol=ATOL)
    assert abs(p[:, 2].sum()) < 1e-9 * n  # sum of n round-off terms


def test_fibonacci_sphere_near_uniform():
    p = fibonacci_sphere(2000)
    # The first moment of a uniform sphere is zero; the lattice gets it to O(1/n) (z exactly,
    # x and y to the lattice's spiral discrepancy), so 1e-2 is 20x the 1/n = 5e-4 scale.
    assert np.linalg.norm(p.mean(axis=0)) < 1e-2
    # Second moment of a uniform sphere is I/3; lattice quadrature error is O(1/n) = 5e-4 here.
    np.testing.assert_allclose(p.T @ p / len(p), np.eye(3) / 3, atol=1e-3)
