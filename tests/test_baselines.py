"""Tests for fliptosee.baselines.geometric on closed-form boxes and a rendered box view."""

from __future__ import annotations

import numpy as np
import pytest

from fliptosee.baselines import GEOMETRIC_METHODS
from fliptosee.baselines import geometric as geo
from fliptosee.data.views import observe
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import GRAVITY_W, angle_between, rot_z

# Normals of exact grid samples on a box come from float64 hulls / SVDs of O(1) coordinates.
EXACT_DEG = 1e-6
# Landing probabilities are sums of exact triangle solid angles (see test_stable_faces).
PROB_ATOL = 1e-9
# A rendered view is farthest-point sampled from float32 ray hits: plane refits are good to
# a few 0.01 deg; 2 deg is still far below the 90 deg between box faces.
VIEW_DEG = 2.0
# Box face areas are products of float64 extents of O(1): round-off only.
AREA_ATOL = 1e-9

X, Y, Z = np.eye(3)


def box_cloud(dims, n=9, R=np.eye(3)):
    """Points on all 6 faces of an axis-aligned box of size ``dims`` centred at 0 (n x n grid per
    face, edges and corners included so the hull is exactly the box), then rotated by R."""
    g = np.linspace(-0.5, 0.5, n)
    u, v = (a.ravel() for a in np.meshgrid(g, g))
    faces = []
    for axis in range(3):
        i, j = (a for a in range(3) if a != axis)
        for side in (-0.5, 0.5):
            p = np.zeros((len(u), 3))
            p[:, axis], p[:, i], p[:, j] = side, u, v
            faces.append(p)
    return (np.concatenate(faces) * np.asarray(dims, dtype=float)) @ R.T


def assert_normals(got, expected, tol_deg):
    assert got.shape == np.shape(expected), (got, expected)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_less(np.degrees(angle_between(got, np.asarray(expected))), tol_deg)


def contains(got, n, tol_deg):
    return bool(np.any(np.degrees(angle_between(got, n)) < tol_deg))


def tilted_down(deg):
    """Unit vector ``deg`` from +z toward +x."""
    return np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])


# ---------------------------------------------------------------- BBF
def test_bbf_box_faces_by_area():
    """3 x 2 x 1 box: areas 6 (+-z), 3 (+-y), 2 (+-x); equal pairs tie-break upward/positive first."""
    normals, scores = geo.bbf(box_cloud((3, 2, 1)), k=6, exclude_rad=-1.0)
    assert_normals(normals, [Z, -Z, Y, -Y, X, -X], EXACT_DEG)
    np.testing.assert_allclose(scores, [6, 6, 3, 3, 2, 2], atol=AREA_ATOL)
    # Resting on its -z face: that is the current support and is dropped.
    normals, scores = geo.bbf(box_cloud((3, 2, 1)), k=6)
    assert_normals(normals, [Z, Y, -Y, X, -X], EXACT_DEG)
    np.testing.assert_allclose(scores, [6, 3, 3, 2, 2], atol=AREA_ATOL)
    # k truncates.
    assert len(geo.bbf(box_cloud((3, 2, 1)), k=2)[0]) == 2


def test_bbf_follows_yaw():
    """The oriented box, not the axis-aligned one: a yawed box gives yawed face normals."""
    R = rot_z(0.5)
    normals, scores = geo.bbf(box_cloud((3, 2, 1), R=R), k=5)
    np.testing.assert_allclose(scores, [6, 3, 3, 2, 2], atol=AREA_ATOL)
    assert_normals(normals[:1], [Z], EXACT_DEG)
    # Within an equal-area pair the order follows the yawed components: compare as sets.
    for pair, axis in ((normals[1:3], R @ Y), (normals[3:5], R @ X)):
        assert contains(pair, axis, EXACT_DEG) and contains(pair, -axis, EXACT_DEG), (pair, axis)


def test_finalise_drops_support_and_duplicates():
    normals = np.array([-Z, Z, tilted_down(5.0), X, -tilted_down(8.0)])
    scores = np.array([9.0, 5.0, 4.0, 3.0, 2.0])
    got, s = geo.finalise_proposals(normals, scores, k=5)
    # -Z and the one 8 deg from -Z are the current support; the one 5 deg from +z duplicates it.
    assert_normals(got, [Z, X], EXACT_DEG)
    np.testing.assert_array_equal(s, [5.0, 3.0])
    got, _ = geo.finalise_proposals(normals, scores, k=5, exclude_rad=-1.0, min_separation_rad=-1.0)
    assert len(got) == 5


# ---------------------------------------------------------------- CHSA
def test_chsa_cube_five_equal_modes():
    """A cube has 6 stable faces of probability 1/6; the current support (-z) is dropped."""
    normals, scores = geo.chsa(box_cloud((1, 1, 1)), k=6)
    assert_normals(normals, [Z, Y, X, -X, -Y], EXACT_DEG)  # tie order: z, then y, then x, descending
    np.testing.assert_allclose(scores, 1 / 6, atol=PROB_ATOL)
    with_support, s6 = geo.chsa(box_cloud((1, 1, 1)), k=6, exclude_rad=-1.0)
    assert len(with_support) == 6 and contains(with_support, -Z, EXACT_DEG)
    np.testing.assert_allclose(s6.sum(), 1.0, atol=PROB_ATOL)


def test_chsa_ranks_by_probability():
    """A 3 x 2 x 1 box lands most often on its large faces: +z first, then +-y, then +-x."""
    normals, scores = geo.chsa(box_cloud((3, 2, 1)), k=5)
    assert_normals(normals, [Z, Y, -Y, X, -X], EXACT_DEG)
    assert np.all(np.diff(scores) <= PROB_ATOL)


def test_bbf_boxes_a_flat_cloud_by_its_sides_and_a_line_by_its_axis():
    rng = np.random.default_rng(0)
    square = np.column_stack([rng.uniform(-1, 1, (400, 2)), np.zeros(400)]) @ rot_z(np.radians(20.0)).T
    normals, scores = geo.bbf(square, k=5)
    # the square's upper face (its lower one is the support, left out), then its four sides at 20 deg
    np.testing.assert_allclose(normals[0], [0, 0, 1], atol=1e-9)
    assert scores[0] == pytest.approx(4.0, rel=0.02) and np.all(scores[1:] < 1e-9)
    side_deg = np.degrees(np.arctan2(normals[1:, 1], normals[1:, 0])) % 90.0
    np.testing.assert_allclose(side_deg, 20.0, atol=1.0)
    line = np.column_stack([np.linspace(-1, 1, 50), np.zeros(50), np.zeros(50)]) @ rot_z(np.radians(30.0)).T
    normals, _ = geo.bbf(line, k=5, exclude_rad=0.0)   # trimesh cannot box it: principal axes
    assert np.max(np.abs(normals @ [np.cos(np.radians(30)), np.sin(np.radians(30)), 0])) == pytest.approx(1.0)


def test_chsa_flat_cloud_proposes_nothing():
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.uniform(size=(50, 2)), np.zeros(50)])
    normals, scores = geo.chsa(flat)
    assert normals.shape == (0, 3) and scores.shape == (0,)


# ---------------------------------------------------------------- RPF
@pytest.fixture(scope="module")
def box_view():
    """2 x 1 x 1 polycube (long along x) resting on a 2 x 1 face, seen from lattice view 13
    (azimuth 56 deg, elevation 35 deg): the +z top and the +x and +y sides are visible."""
    obj = polycube_object(np.array([[0, 0, 0], [1, 0, 0]]), 0.04, 500.0, "box211")
    return observe(obj, np.eye(3), 13, 1024, np.random.default_rng(0)).points_C


def test_rpf_finds_visible_planes(box_view):
    normals, scores = geo.rpf(box_view, k=5, rng=np.random.default_rng(1))
    for n in (Z, X, Y):
        assert contains(normals, n, VIEW_DEG), (n, normals)
    assert not contains(normals, GRAVITY_W, 10.0)
    assert np.all(np.diff(scores) <= 0)                  # ranked by inlier count
    assert scores.sum() <= len(box_view)                 # inliers are removed, never reused


def test_rpf_deterministic_given_rng(box_view):
    """Repeated calls agree exactly (open3d's multithreaded early stop once broke this ~40 % of the time)."""
    ref = geo.rpf(box_view, rng=np.random.default_rng(7))
    for _ in range(10):
        again = geo.rpf(box_view, rng=np.random.default_rng(7))
        np.testing.assert_array_equal(again[0], ref[0])
        np.testing.assert_array_equal(again[1], ref[1])
    c = geo.rpf(box_view), geo.rpf(box_view)             # rng=None: fixed seed
    np.testing.assert_array_equal(c[0][0], c[1][0])


def test_rpf_outward_on_complete_box():
    normals, _ = geo.rpf(box_cloud((3, 2, 1)), k=5)
    for n in (Z, Y, -Y, X, -X):
        assert contains(normals, n, EXACT_DEG), n


# ---------------------------------------------------------------- floors and interface
def test_flip_is_one_upward_normal():
    normals, scores = geo.flip(box_cloud((1, 1, 1)), k=5)
    np.testing.assert_array_equal(normals, [[0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(scores, [1.0])


def test_random_reproducible_and_unit():
    cloud = box_cloud((1, 1, 1))
    a, sa = geo.random_normals(cloud, 5, rng=np.random.default_rng(3))
    b, _ = geo.random_normals(cloud, 5, rng=np.random.default_rng(3))
    c, _ = geo.random_normals(cloud, 5, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.shape == (5, 3) and sa.shape == (5,)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="rng"):
        geo.random_normals(cloud, 5)
    # Uniform on S^2: the mean of 20000 draws is 0 to ~sqrt(1/3 / 20000) = 0.004 per axis.
    many, _ = geo.random_normals(cloud, 20000, rng=np.random.default_rng(5))
    np.testing.assert_allclose(many.mean(axis=0), 0.0, atol=0.02)


def test_registry_interface():
    assert set(GEOMETRIC_METHODS) == {"chsa", "bbf", "rpf", "flip", "random"}
    cloud = box_cloud((3, 2, 1))
    for name, propose in GEOMETRIC_METHODS.items():
        normals, scores = propose(cloud, k=3, rng=np.random.default_rng(0))
        assert normals.ndim == 2 and normals.shape[1] == 3 and len(normals) <= 3, name
        assert scores.shape == (len(normals),), name
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(GEOMETRIC_METHODS))
@pytest.mark.parametrize("bad, match", [
    (np.zeros((0, 3)), "empty"),
    (np.array([[0.0, 0.0, np.nan]] * 10), "NaN"),
    (np.zeros((10, 2)), r"\(N, 3\)"),
    (np.zeros(3), r"\(N, 3\)"),
])
def test_bad_clouds_raise(name, bad, match):
    with pytest.raises(ValueError, match=match):
        GEOMETRIC_METHODS[name](bad, rng=np.random.default_rng(0))


@pytest.mark.parametrize("name", sorted(GEOMETRIC_METHODS))
def test_bad_k_raises(name):
    with pytest.raises(ValueError, match="k must be"):
        GEOMETRIC_METHODS[name](box_cloud((1, 1, 1)), k=0, rng=np.random.default_rng(0))
