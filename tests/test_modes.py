"""Tests for fliptosee.geometry.modes: clustering support normals and matching them."""

from __future__ import annotations

import numpy as np
import pytest

from fliptosee.geometry.modes import cluster_normals, match_normals, pick_distinct
from fliptosee.geometry.rotations import angle_between, axis_angle_to_matrix, unit

EPS = np.deg2rad(10.0)


def noisy_around(centre, n, sigma_rad, rng):
    """n unit vectors within a few sigma of ``centre`` (tangent-plane Gaussian noise)."""
    centre = unit(np.asarray(centre, dtype=float))
    t = rng.normal(scale=sigma_rad, size=(n, 3))
    t -= (t @ centre)[:, None] * centre
    return unit(centre + t)


def test_recovers_known_directions_and_counts():
    rng = np.random.default_rng(0)
    centres = unit(np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0], [1, 1, 1], [-1, 0.2, 0.9]]))
    sizes = [40, 25, 12, 7, 3]
    # sigma 1 deg: every sample lies within 5 deg (5 sigma per axis, 4.3 sigma for the
    # 2-D norm) of its centre, and the centres are >= 40 deg apart, so the clusters are
    # separated by more than the 10 deg eps and the answer is unambiguous.
    samples = np.vstack([noisy_around(c, k, np.deg2rad(1.0), rng) for c, k in zip(centres, sizes)])
    truth = np.repeat(np.arange(len(sizes)), sizes)
    perm = rng.permutation(len(samples))
    modes = cluster_normals(samples[perm], EPS)
    assert modes.counts.tolist() == sizes  # decreasing size, so in the order given
    np.testing.assert_allclose(np.linalg.norm(modes.normals, axis=1), 1.0, atol=1e-12)  # float64 normalisation
    # Representatives are means of k samples with 1 deg noise: within ~1 deg/sqrt(k) x a few.
    assert np.all(np.rad2deg(angle_between(modes.normals, centres)) < 1.5)
    np.testing.assert_array_equal(modes.labels, truth[perm])


def test_representative_is_normalised_member_mean():
    rng = np.random.default_rng(1)
    s = noisy_around([0, 0, 1], 10, np.deg2rad(2.0), rng)
    modes = cluster_normals(s, EPS)
    assert modes.counts.tolist() == [10]
    np.testing.assert_allclose(modes.normals[0], unit(s.sum(axis=0)), atol=1e-12)  # same sum, any order: round-off


@pytest.mark.parametrize("offset_deg, n_modes", [(-1e-4, 1), (1e-4, 2)])
def test_eps_boundary(offset_deg, n_modes):
    # Two normals just inside / just outside eps apart (1e-4 deg is ~1e6 x float64 resolution).
    a = np.array([0.0, 0.0, 1.0])
    b = axis_angle_to_matrix([1, 0, 0], np.deg2rad(10.0 + offset_deg)) @ a
    modes = cluster_normals(np.stack([a, b]), EPS)
    assert len(modes.counts) == n_modes
    assert modes.counts.sum() == 2


def test_chain_is_not_merged_beyond_eps():
    # A chain of normals 6 deg apart: neighbours are within eps, but a mode only takes
    # the seed's own eps-neighbourhood, so 0..24 deg splits into several modes.
    a = np.array([0.0, 0.0, 1.0])
    chain = np.stack([axis_angle_to_matrix([1, 0, 0], np.deg2rad(6.0 * k)) @ a for k in range(5)])
    # By hand: degrees are 2,3,3,3,2, so the seed is #1 (lowest index among ties) and takes
    # {0,1,2}; of the rest, #3 seeds {3,4}.  The representative of {0,1,2} is exactly #1.
    modes = cluster_normals(chain, EPS)
    assert modes.labels.tolist() == [0, 0, 0, 1, 1]
    assert modes.counts.tolist() == [3, 2]
    np.testing.assert_allclose(modes.normals[0], chain[1], atol=1e-12)
    np.testing.assert_allclose(modes.normals[1], unit(chain[3] + chain[4]), atol=1e-12)


def test_densest_seed_first_and_deterministic():
    rng = np.random.default_rng(2)
    s = np.vstack([noisy_around([1, 0, 0], 3, 0.01, rng), noisy_around([0, 1, 0], 5, 0.01, rng)])
    m1, m2 = cluster_normals(s, EPS), cluster_normals(s, EPS)
    assert m1.counts.tolist() == [5, 3]
    assert m1.labels.tolist() == [1, 1, 1, 0, 0, 0, 0, 0]
    np.testing.assert_array_equal(m1.normals, m2.normals)


def test_empty_and_bad_shape():
    m = cluster_normals(np.zeros((0, 3)), EPS)
    assert m.normals.shape == (0, 3) and len(m.counts) == 0 and len(m.labels) == 0
    with pytest.raises(ValueError, match=r"\(S, 3\)"):
        cluster_normals(np.zeros((4, 2)), EPS)
    for bad in ([0.0, 0.0, np.nan], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]):
        with pytest.raises(ValueError, match="row 1 is"):
            cluster_normals(np.array([[1.0, 0.0, 0.0], bad]), EPS)


def test_match_normals():
    b = np.eye(3)
    a = np.array([unit([1.0, 0.05, 0.0]),                  # 2.9 deg from x
                  unit([0.0, 0.0, -1.0]),                  # nothing near -z
                  unit([0.02, 1.0, 0.0]),                  # 1.1 deg from y
                  axis_angle_to_matrix([1, 0, 0], np.deg2rad(10.5)) @ [0, 0, 1.0],   # just outside eps of z
                  axis_angle_to_matrix([1, 0, 0], np.deg2rad(9.5)) @ [0, 0, 1.0]])   # just inside
    np.testing.assert_array_equal(match_normals(a, b, EPS), [0, -1, 1, -1, 2])
    # Nearest wins when two are within eps.
    b2 = np.array([[1.0, 0, 0], unit([1.0, 0.1, 0])])
    assert match_normals(np.array([unit([1.0, 0.08, 0])]), b2, EPS).tolist() == [1]
    assert match_normals(np.zeros((0, 3)), b, EPS).shape == (0,)
    assert match_normals(a, np.zeros((0, 3)), EPS).tolist() == [-1] * len(a)


def test_pick_distinct_skips_avoided_and_repeated_faces_in_order():
    deg = np.deg2rad
    normals = np.array([[0.0, 0.0, -1.0],                            # the support: avoided
                        [1.0, 0.0, 0.0],
                        [np.cos(deg(9.0)), np.sin(deg(9.0)), 0.0],   # 9 deg from the pick before: the same face
                        [np.cos(deg(11.0)), np.sin(deg(11.0)), 0.0],  # 11 deg: another face
                        [0.0, 1.0, 0.0],
                        [0.0, 0.0, 1.0]])
    g = np.array([0.0, 0.0, -1.0])
    assert pick_distinct(normals, 5, g) == [1, 3, 4, 5]
    assert pick_distinct(normals, 2, g) == [1, 3]                    # stops at k
    assert pick_distinct(normals, 9, g, avoid_rad=-1.0) == [0, 1, 3, 4, 5]
    assert pick_distinct(normals, 9, None, separation_rad=-1.0) == [0, 1, 2, 3, 4, 5]
    assert pick_distinct(normals, 9, normals[4:]) == [0, 1, 3]       # avoid holds several rows
    assert pick_distinct(np.zeros((0, 3)), 3, g) == []
