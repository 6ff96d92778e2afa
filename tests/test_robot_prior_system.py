"""PlacementPriorSystem under FixValue/Eval; the Rodrigues alignment that turns a normal into a placement."""

import itertools

import numpy as np
import pytest

pytest.importorskip("pydrake")

from pydrake.perception import PointCloud

from fliptosee.geometry.rotations import GRAVITY_W, rotation_aligning
from fliptosee.prior import DEFAULT_WEIGHTS
from fliptosee.robot.planning import placement_motion
from fliptosee.robot.prior_system import PlacementPriorSystem, make_proposer


def _box_cloud(size=(0.12, 0.06, 0.04), n=2000, seed=0) -> np.ndarray:
    """Points on the five faces of a box resting on z = 0 that a camera above could see."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size) / 2
    pts = rng.uniform(-half, half, (n, 3))
    axis = rng.integers(0, 3, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    sign[axis == 2] = 1.0                                      # the bottom is never seen
    pts[np.arange(n), axis] = sign * half[axis]
    return pts + [0.65, 0.0, half[2]]


def _eval(system, cloud: np.ndarray):
    context = system.CreateDefaultContext()
    pc = PointCloud(len(cloud))
    pc.mutable_xyzs()[:] = cloud.T
    system.get_input_port(0).FixValue(context, pc)
    return system.get_output_port(0).Eval(context)


def test_chsa_system_ranks_the_box_side_faces():
    proposals = _eval(PlacementPriorSystem("chsa", k=5), _box_cloud())
    assert 1 <= len(proposals) <= 5
    assert [p.rank for p in proposals] == list(range(len(proposals)))
    assert all(a.score >= b.score for a, b in itertools.pairwise(proposals))
    for p in proposals:
        assert np.linalg.norm(p.normal_C) == pytest.approx(1.0)
        # An axis-aligned box rests on axis-aligned faces; the current one (-z) is excluded.
        assert np.max(np.abs(p.normal_C)) == pytest.approx(1.0, abs=1e-6)
        assert p.normal_C[2] > -0.99


def test_system_gives_no_proposals_for_a_tiny_cloud():
    assert _eval(PlacementPriorSystem("chsa"), _box_cloud(n=10)) == []


def test_random_method_is_seeded():
    a = make_proposer("random", k=3, seed=7)(_box_cloud())
    b = make_proposer("random", k=3, seed=7)(_box_cloud())
    np.testing.assert_array_equal([p.normal_C for p in a], [p.normal_C for p in b])


def test_unknown_method_and_missing_weights_are_clear_errors():
    with pytest.raises(ValueError, match="unknown proposal method"):
        make_proposer("nope")
    with pytest.raises(FileNotFoundError):
        make_proposer("vmf", weights="/nonexistent/model.pt")
    if not DEFAULT_WEIGHTS.is_file():
        with pytest.raises(FileNotFoundError, match="no committed weights"):
            make_proposer("vmf")


@pytest.mark.parametrize("n", [[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0],   # +z: antiparallel to g
                               [0.0, 0.0, -1.0], [0.3, -0.5, 0.81]])
def test_rodrigues_alignment_takes_the_normal_onto_gravity(n):
    n = np.asarray(n) / np.linalg.norm(n)
    R = rotation_aligning(n, GRAVITY_W)
    np.testing.assert_allclose(R @ n, GRAVITY_W, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Minimal: the rotation angle equals the angle between n and g (pi when antiparallel).
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    assert angle == pytest.approx(np.arccos(np.clip(n @ GRAVITY_W, -1, 1)), abs=1e-7)


def test_placement_motion_puts_the_proposed_face_down_at_the_sampled_spot():
    cloud = _box_cloud()
    n_C = np.array([1.0, 0.0, 0.0])
    X = placement_motion(cloud, n_C, yaw=0.7, xy=np.array([0.6, 0.1]), clearance=0.01)
    np.testing.assert_allclose(X[:3, :3] @ n_C, GRAVITY_W, atol=1e-12)   # yaw keeps it on g
    moved = cloud @ X[:3, :3].T + X[:3, 3]
    assert moved[:, 2].min() == pytest.approx(0.01)
    np.testing.assert_allclose(moved.mean(axis=0)[:2], [0.6, 0.1], atol=1e-12)
