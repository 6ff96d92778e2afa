"""Drake drop tests: settling, modes of simple blocks, robustness and proposal verification.

Kept to a few seconds: small blocks (8 contact spheres each) and few drops.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fliptosee.config import DatasetConfig, SettleCriteria
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import GRAVITY_W, angle_between, axis_angle_to_matrix, resting_rotation, rot_z, unit
from fliptosee.geometry.stable_faces import stable_faces
from fliptosee.sim.drops import (
    mode_robustness, random_drops_seeded, release_pose, simulate_until_settled, verify_proposal)
from fliptosee.sim.ground_truth import object_ground_truth
from fliptosee.sim.plant import make_drop_scene

EDGE = 0.04
EPS = np.deg2rad(10.0)
# A settled block rests on three or more contact spheres of equal radius, so its support
# normal matches the face normal up to the spheres' differential penetration (~1e-5 m over
# 4 cm, i.e. ~0.01 deg).  1 deg is the "unchanged" tolerance the task sets, 100x that.
REST_TOL = np.deg2rad(1.0)
AXES = np.vstack([np.eye(3), -np.eye(3)])


@pytest.fixture(scope="module")
def cube():
    return polycube_object(np.zeros((1, 3), int), EDGE, 1000.0, "cube")


@pytest.fixture(scope="module")
def cuboid():
    """2x1x1: long axis x; long faces +-y, +-z, end faces +-x."""
    return polycube_object(np.array([[0, 0, 0], [1, 0, 0]]), EDGE, 1000.0, "cuboid")


@pytest.fixture(scope="module")
def cuboid_scene(cuboid):
    return make_drop_scene(cuboid)


def small_config(**kw) -> DatasetConfig:
    return DatasetConfig(id_counts={}, ood_counts={}, **kw)


def test_unit_cube_ground_truth(cube):
    """A unit cube has 6 stable modes with robustness 1 (STYLE section 8)."""
    config = small_config(n_drops=30)  # default tilts: 4 angles x 4 directions per mode
    record, _ = object_ground_truth(cube, config, object_seed=123)
    assert record["drops"] == {**record["drops"], "n": 30, "settled": 30}
    modes = record["modes"]
    assert len(modes) == 6
    assert sum(m["count"] for m in modes) == 30
    assert [m["count"] for m in modes] == sorted((m["count"] for m in modes), reverse=True)
    normals = np.array([m["normal_O"] for m in modes])
    # Each mode is one face: the nearest axis is within REST_TOL, and all six axes are hit.
    nearest = np.argmax(normals @ AXES.T, axis=1)
    assert sorted(nearest.tolist()) == list(range(6))
    assert np.all(angle_between(normals, AXES[nearest]) < REST_TOL)
    assert all(m["robustness"] == 1.0 for m in modes)
    # Analytic cross-check: 6 faces of probability 1/6, matched one-to-one.
    assert sorted(m["analytic_face"] for m in modes) == list(range(6))
    assert [f["probability"] for f in record["analytic_faces"]] == pytest.approx([1 / 6] * 6, abs=1e-6)  # 6-decimal rounding
    assert record["disagreements"] == {"modes_without_face": [], "faces_without_mode": []}
    assert record["mass"] == pytest.approx(1000.0 * EDGE**3, abs=1e-6)  # 6-decimal rounding


def test_ground_truth_of_drops_that_never_settle_is_an_error(cube):
    config = small_config(n_drops=2, settle=SettleCriteria(max_time=0.3, hold_time=0.2))   # still falling at 0.3 s
    with pytest.raises(RuntimeError, match="cube: none of its 2 drops settled within max_time=0.3 s"):
        object_ground_truth(cube, config, object_seed=123)


def test_cuboid_long_faces_more_frequent(cuboid):
    config = small_config(n_drops=60, tilts_deg=(5.0, 10.0), n_tilt_dirs=2)
    record, _ = object_ground_truth(cuboid, config, object_seed=7)
    modes = record["modes"]
    assert len(modes) == 6
    assert record["drops"]["settled"] == 60
    normals = np.array([m["normal_O"] for m in modes])
    counts = np.array([m["count"] for m in modes])
    nearest = np.argmax(normals @ AXES.T, axis=1)
    assert sorted(nearest.tolist()) == list(range(6))
    is_end = np.abs(AXES[nearest][:, 0]) > 0.5
    # Analytic (quasi-static) shares are 0.872 long vs 0.128 end; with 60 drops the end
    # count is ~8 +- 3, so "long total > 2x end total" holds far from the boundary.
    assert counts[~is_end].sum() > 2 * counts[is_end].sum()
    assert all(m["robustness"] == 1.0 for m in modes)
    assert record["disagreements"] == {"modes_without_face": [], "faces_without_mode": []}


def test_sap_contact_damping_is_scene_graphs_relaxation_time(cuboid_scene):
    """SAP ignores Hunt-Crossley dissipation: its damping is the relaxation time, which the
    scene leaves at SceneGraph's default. Pin that default (0.1 s), as BUILD-NOTES records it."""
    from pydrake.geometry import SceneGraph

    scene_graph = next(s for s in cuboid_scene.diagram.GetSystems() if isinstance(s, SceneGraph))
    inspector = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(cuboid_scene.simulator.get_context())).inspector()
    assert cuboid_scene.config.contact_approximation == "sap"
    for gid in inspector.GetAllGeometryIds():
        props = inspector.GetProximityProperties(gid)
        assert props.GetProperty("material", "relaxation_time") == 0.1, inspector.GetName(gid)


def test_drops_are_replayable(cuboid_scene):
    crit = SettleCriteria()
    a = random_drops_seeded(cuboid_scene, 3, 99, 0.01, crit)
    b = random_drops_seeded(cuboid_scene, 3, 99, 0.01, crit)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.n_O, y.n_O)
        assert x.time == y.time


@pytest.mark.parametrize("n_O", AXES.tolist())
def test_object_at_rest_on_a_face_stays(cuboid_scene, n_O):
    n_O = np.array(n_O)
    r = simulate_until_settled(cuboid_scene, release_pose(cuboid_scene, resting_rotation(n_O), 0.0),
                               SettleCriteria())
    assert r.settled
    assert angle_between(r.n_O, n_O) < REST_TOL
    np.testing.assert_allclose(r.R_WO.T @ GRAVITY_W, r.n_O, atol=1e-12)  # same product, round-off only
    # Already at rest: settles in hold_time plus the first few check intervals of contact bounce.
    assert r.time < SettleCriteria().hold_time + 0.5


def test_settled_pose_invariant_to_yaw(cuboid_scene):
    # Gravity, the table and isotropic friction are symmetric about z: yawing the release
    # pose must not change which face the object lands on.
    R = Rotation.from_euler("xyz", [0.9, 0.4, 0.0]).as_matrix()
    crit = SettleCriteria()
    base = simulate_until_settled(cuboid_scene, release_pose(cuboid_scene, R, 0.01), crit)
    assert base.settled
    for yaw in (0.5, 2.0, -2.7):
        r = simulate_until_settled(cuboid_scene, release_pose(cuboid_scene, rot_z(yaw) @ R, 0.01), crit)
        assert r.settled and angle_between(r.n_O, base.n_O) < REST_TOL


def test_support_normals_match_analytic_faces(cuboid_scene):
    # The scene's contact points are the same points the analytic faces are built from.
    faces = stable_faces(cuboid_scene.hull_O)
    assert len(faces) == 6
    # Hull vertices are exact +-2 cm / +-4 cm corners, so normals are axes to round-off.
    assert np.allclose(np.sort(np.abs([f.normal_O for f in faces]), axis=1), [0, 0, 1], atol=1e-12)


def test_mode_robustness_of_a_face_is_one(cuboid_scene):
    rob = mode_robustness(cuboid_scene, np.array([0.0, 0.0, -1.0]), (5.0, 10.0), 3, EPS, 0.001, SettleCriteria())
    assert rob == 1.0


def test_verify_proposal(cuboid_scene):
    crit = SettleCriteria()
    R_cur = resting_rotation(np.array([0.0, 0.0, -1.0]))  # resting on the long face -z
    # The current support normal is gravity in C: proposing it changes nothing.
    same = verify_proposal(cuboid_scene, R_cur, GRAVITY_W, EPS, 0.01, crit)
    assert (same.success, same.settled, same.reason) == (False, True, "same face")
    # The opposite long face (half-turn) and an end face are valid targets.
    for n_C in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]):
        v = verify_proposal(cuboid_scene, R_cur, np.array(n_C), EPS, 0.01, crit)
        assert (v.success, v.settled, v.reason) == (True, True, "ok"), n_C
        assert angle_between(v.n_settled_C, np.array(n_C)) < REST_TOL
    # Between two faces (45 deg from each) it must land on one of them, i.e. elsewhere.
    v = verify_proposal(cuboid_scene, R_cur, unit(np.array([1.0, 0.0, -1.0])), EPS, 0.01, crit)
    assert (v.success, v.settled, v.reason) == (False, True, "landed elsewhere")
    # Unnormalised proposals are normalised.
    v = verify_proposal(cuboid_scene, R_cur, np.array([0.0, 0.0, 5.0]), EPS, 0.01, crit)
    assert v.success


def test_verify_proposal_uses_targets_from_any_placement(cuboid_scene):
    # From placement i (resting on +y), n_ij = R_i n_j reaches face j.
    crit = SettleCriteria()
    R_i = resting_rotation(np.array([0.0, 1.0, 0.0]))
    for n_j in ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]):
        v = verify_proposal(cuboid_scene, R_i, R_i @ np.array(n_j), EPS, 0.01, crit)
        assert v.success, n_j
        # Back in O, the settled normal is face j.
        assert angle_between(R_i.T @ v.n_settled_C, np.array(n_j)) < REST_TOL


@pytest.mark.parametrize("n_C", [[np.nan, 0.0, -1.0], [0.0, 0.0, 0.0], [np.inf, 0.0, 0.0], [0.0, 1.0], [1e-12, 0, 0]],
                         ids=["nan", "zero", "inf", "short", "tiny"])
def test_verify_proposal_rejects_bad_input(cuboid_scene, n_C):
    with pytest.raises(ValueError, match="finite non-zero 3-vector"):
        verify_proposal(cuboid_scene, np.eye(3), np.array(n_C), EPS, 0.01, SettleCriteria())


def test_unsettleable_simulation_returns_unsettled(cuboid_scene):
    crit = SettleCriteria(max_time=0.5, hold_time=0.4)
    # Released 0.5 m up, it is in free fall for sqrt(2 * 0.5 / 9.81) = 0.32 s, leaving
    # under 0.4 s of possible contact before max_time: it cannot settle, whatever the contacts.
    r = simulate_until_settled(cuboid_scene, release_pose(cuboid_scene, resting_rotation(GRAVITY_W), 0.5), crit)
    assert not r.settled
    # It stops exactly at max_time (the last check interval is clipped).
    assert r.time == pytest.approx(crit.max_time, abs=1e-12)
    # verify_proposal reports it rather than guessing.
    v = verify_proposal(cuboid_scene, np.eye(3), np.array([0.0, 0.0, 1.0]), EPS, 0.5, crit)
    assert (v.success, v.settled, v.reason) == (False, False, "did not settle")


def test_tilted_release_returns_to_its_face(cuboid_scene):
    # 10 deg tilt about the long axis: the COM stays over the support, so it rocks back.
    R = axis_angle_to_matrix([1.0, 0.0, 0.0], np.deg2rad(10.0)) @ resting_rotation(np.array([0.0, 0.0, -1.0]))
    r = simulate_until_settled(cuboid_scene, release_pose(cuboid_scene, R, 0.001), SettleCriteria())
    assert r.settled and angle_between(r.n_O, np.array([0.0, 0.0, -1.0])) < REST_TOL
