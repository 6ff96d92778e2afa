"""IK reaches a reachable pose and reports an unreachable one; grasps and trajectories are sound."""

import itertools

import numpy as np
import pytest

pytest.importorskip("pydrake")

from test_robot_prior_system import _box_cloud

from fliptosee.robot.config import PlannerConfig
from fliptosee.robot.grasps import (
    RG6_STROKE,
    TCP_OFFSET_G,
    antipodal_grasps,
    gripper_above_table,
)
from fliptosee.robot.models import ur10e_dh_fk
from fliptosee.robot.planning import PlanningScene, X_WG_for, plan_segment, solve_ik
from fliptosee.robot.station import Q_READY


@pytest.fixture(scope="module")
def scene():
    return PlanningScene.build(_box_cloud(), PlannerConfig())


def _down(p):
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0])   # z_T along -z_W
    X[:3, 3] = p
    return X


def test_ik_reaches_a_reachable_pose_collision_free(scene):
    X_WT = _down([0.55, 0.20, 0.25])
    q = solve_ik(scene.free, X_WT, 0.05, Q_READY, np.random.default_rng(0), 2, 0.004)
    assert q is not None
    # Check with the independent DH model: flange pose X_WG = X_WT X_TG (base = world here).
    X_WG = ur10e_dh_fk(q)
    np.testing.assert_allclose(X_WG[:3, 3], X_WG_for(X_WT).translation(), atol=1.5e-3)   # IK box 1 mm per axis
    np.testing.assert_allclose(X_WG[:3, :3] @ [0, 0, TCP_OFFSET_G] + X_WG[:3, 3], X_WT[:3, 3], atol=2e-3)
    assert scene.free.collision_free(scene.free.full_q(q, 0.05), 0.004)


def test_ik_reports_an_unreachable_pose(scene):
    # 2.5 m from the base: the UR10e reaches 1.3 m.
    assert solve_ik(scene.free, _down([2.5, 0.0, 0.3]), 0.05, Q_READY, np.random.default_rng(0), 2, 0.004) is None


def test_ik_reports_a_pose_inside_the_table(scene):
    assert solve_ik(scene.free, _down([0.5, -0.3, -0.05]), 0.05, Q_READY, np.random.default_rng(0), 1, 0.004) is None


def test_antipodal_grasps_on_a_box_close_across_its_faces():
    cloud = _box_cloud()
    normals = np.zeros_like(cloud)
    local = cloud - [0.65, 0.0, 0.02]
    half = np.array([0.06, 0.03, 0.02])
    axis = np.argmax(np.abs(local) / half, axis=1)
    normals[np.arange(len(cloud)), axis] = np.sign(local[np.arange(len(cloud)), axis])
    grasps = antipodal_grasps(cloud, normals, np.random.default_rng(0))
    assert grasps
    for g in grasps:
        # Horizontal closing across the 6 or 12 cm sides (1 mm: the cloud's sampled faces).
        assert min(abs(g.width - 0.06), abs(g.width - 0.12)) < 1e-3
        assert g.opening <= RG6_STROKE
        assert abs(g.X_WT[2, 1]) < 1e-6
        assert -g.approach_W[2] >= np.cos(np.deg2rad(60)) - 1e-9
        assert gripper_above_table(g.X_WT, g.opening)
    assert all(a.score >= b.score for a, b in itertools.pairwise(grasps))


def test_trajectory_between_two_ik_solutions_is_collision_free(scene):
    rng = np.random.default_rng(1)
    q0 = solve_ik(scene.free, _down([0.55, 0.20, 0.30]), 0.05, Q_READY, rng, 2, 0.004)
    q1 = solve_ik(scene.free, _down([0.55, -0.20, 0.30]), 0.05, q0, rng, 2, 0.004)
    traj = plan_segment(scene.free, q0, q1, 0.05, PlannerConfig())
    assert traj is not None
    arm = scene.free.arm_index
    np.testing.assert_allclose(traj.value(traj.start_time()).ravel()[arm], q0, atol=1e-6)
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel()[arm], q1, atol=1e-6)
    for t in np.linspace(traj.start_time(), traj.end_time(), 25):
        assert scene.free.collision_free(traj.value(t).ravel(), 0.004 - 1e-4)
