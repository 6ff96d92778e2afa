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
    grasps = antipodal_grasps(cloud, normals, np.random.default_rng(0)).grasps
    assert grasps
    for g in grasps:
        # Horizontal closing across the 6 or 12 cm sides (1 mm: the cloud's sampled faces).
        assert min(abs(g.width - 0.06), abs(g.width - 0.12)) < 1e-3
        assert g.opening <= RG6_STROKE
        assert abs(g.X_WT[2, 1]) < 1e-6
        assert -g.approach_W[2] >= np.cos(np.deg2rad(100)) - 1e-9   # the default approach limit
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


def test_a_flat_cloud_is_a_value_error_naming_the_cause_not_a_qhull_error():
    """A view that saw one face only (here the top of the box, z = const) has no convex hull."""
    from fliptosee.robot.config import PlannerConfig
    from fliptosee.robot.regrasp import VisibilityObjective, make_planner

    cloud = _box_cloud()
    flat = cloud[np.isclose(cloud[:, 2], 0.04)]
    normals = np.tile([0.0, 0.0, 1.0], (len(flat), 1))
    camera = np.array([1.1, 0.26, 0.5])
    with pytest.raises(ValueError, match="antipodal_grasps: .* flat or degenerate"):
        antipodal_grasps(flat, normals, np.random.default_rng(0))
    with pytest.raises(ValueError, match="VisibilityObjective: .* flat or degenerate"):
        VisibilityObjective(flat, [], camera, np.random.default_rng(0))
    with pytest.raises(ValueError, match="make_planner: .* flat or degenerate"):
        make_planner(flat, normals, [], camera, PlannerConfig(), np.random.default_rng(0))


@pytest.mark.parametrize("grip_force", [25.0, 120.0])
def test_the_fingers_squeeze_a_narrow_object_with_the_configured_grip_force(grip_force):
    """A 16 mm wide L (16 mm voxels) held at home: the finger actuator pushes with
    ``grip_force`` however narrow the object (the PD alone, aiming at closed, gave 5000 N/m x 8 mm
    = 40 N), and each pad presses the object with half of it (the right finger is coupled)."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import StationParts, make_station

    edge = 0.016
    diagram = make_station(StationConfig(object="l_small", voxel_edge=edge, density=2000.0, grip_force=grip_force))
    parts = StationParts.of(diagram)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant = parts.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    X_WT = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("base_link", parts.gripper)) \
        @ RigidTransform([0.0, 0.0, TCP_OFFSET_G])
    # The L's first voxel centred at the TCP (O is its voxel frame less the COM), one voxel across
    # the fingers; the pads (1 mm proud of the fingers) start 0.2 mm from its faces.
    com = edge * np.mean([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 0.5, 1.5]], axis=0)
    plant.SetFreeBodyPose(plant_context, parts.object_body,
                          X_WT @ RigidTransform(com - 0.5 * edge * np.ones(3)).inverse())
    half = edge / 2 + 0.0012
    plant.SetPositions(plant_context, parts.gripper, [half, half])
    simulator.AdvanceTo(parts.gripper_command.close(context, 2 * half) + 0.3)

    assert parts.opening(context) > edge - 0.004            # still holding it (pads 1 mm proud, soft contact)
    u = plant.get_net_actuation_output_port(parts.gripper).Eval(plant_context)
    assert u[0] == pytest.approx(-grip_force, rel=1e-3)     # closing is -q; saturated at the effort limit
    y_T = X_WT.rotation().col(1)
    squeeze = {"left_finger": 0.0, "right_finger": 0.0}    # force on the object along y_T, per finger
    results = plant.get_contact_results_output_port().Eval(plant_context)
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        a, b = plant.get_body(info.bodyA_index()).name(), plant.get_body(info.bodyB_index()).name()
        if "object" in (a, b) and {a, b} & squeeze.keys():
            sign = 1.0 if b == "object" else -1.0          # contact_force acts on body B
            squeeze[a if b == "object" else b] += sign * float(info.contact_force() @ y_T)
    # 2 %: the object's weight (0.2 N) and the SAP solve's tolerance.
    assert -squeeze["left_finger"] == pytest.approx(grip_force / 2, rel=0.02)
    assert squeeze["right_finger"] == pytest.approx(grip_force / 2, rel=0.02)


def test_grip_force_outside_the_rg6_range_is_refused():
    from fliptosee.robot.config import StationConfig

    for force in (24.0, 121.0):
        with pytest.raises(ValueError, match="StationConfig.grip_force must be within the RG6's 25-120 N"):
            StationConfig(grip_force=force)


def test_the_start_face_of_a_scan_is_merged_at_the_datasets_angle():
    """Polycubes as configs/blocks.yaml (1 deg), YCB scans as configs/ycb.yaml (3 deg).  A scan-like
    brick (a subdivided 10 x 6 x 4 cm box, 0.3 mm vertex noise): at 1 deg its big faces split into
    slivers and the most probable face came out a 6 x 4 cm end; at 3 deg it is a 10 x 6 cm face."""
    from types import SimpleNamespace

    import trimesh

    from fliptosee.config import DatasetConfig, load_config
    from fliptosee.geometry.objects import rigid_object_from_mesh
    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import DATASET_CONFIGS, face_merging, start_pose_W

    ycb = load_config(DatasetConfig, DATASET_CONFIGS["ycb"])
    assert face_merging(SimpleNamespace(name="061_foam_brick")) == (ycb.face_margin, ycb.coplanar_tol_deg) == (1e-3, 3.0)
    assert face_merging(SimpleNamespace(name="l_block")) == (1e-3, 1.0)

    mesh = trimesh.creation.box((0.10, 0.06, 0.04)).subdivide().subdivide().subdivide()
    mesh.vertices += np.random.default_rng(0).normal(0.0, 3e-4, mesh.vertices.shape)
    scan = rigid_object_from_mesh(mesh, 500.0, "900_scan_brick")
    R_WO = start_pose_W(scan, StationConfig(object=scan.name)).rotation().matrix()
    down_O = R_WO.T @ [0.0, 0.0, -1.0]
    assert abs(down_O[2]) > np.cos(np.deg2rad(3.0)), down_O     # resting on a 10 x 6 cm face (3 deg: the noise)


def test_a_proposal_is_placed_on_the_hull_face_nearest_it():
    """Placing by contact turns down the cumulative hull's stable face within eps of the proposal
    (a 110 x 80 x 15 mm slab: its bottom, 3 deg off the proposal, and its 80 x 15 mm end), and the
    proposal itself where the hull has no stable face near it."""
    from types import SimpleNamespace

    from fliptosee.robot.grasps import Grasp
    from fliptosee.robot.planning import RegraspPlanner

    cloud = _box_cloud(size=(0.11, 0.08, 0.015))
    some_grasp = Grasp(_down([0.65, 0.0, 0.0075]), 0.08, 1.0, np.zeros((2, 3)))
    planner = RegraspPlanner(SimpleNamespace(config=PlannerConfig()), cloud, [some_grasp], np.random.default_rng(0))
    tilted = np.array([0.05, 0.0, -1.0]) / np.linalg.norm([0.05, 0.0, -1.0])
    n, on_face, area = planner.resting_normal(tilted)
    assert on_face and n @ [0.0, 0.0, -1.0] > np.cos(np.deg2rad(1.0))   # snapped onto the bottom face
    assert area == pytest.approx(0.11 * 0.08, rel=0.05)
    n, on_face, area = planner.resting_normal(np.array([1.0, 0.0, 0.0]))
    assert on_face and n @ [1.0, 0.0, 0.0] > np.cos(np.deg2rad(1.0))
    assert area == pytest.approx(0.08 * 0.015, rel=0.1)
    edge = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)                        # 45 deg from every face
    n, on_face, area = planner.resting_normal(edge)
    assert not on_face and np.array_equal(n, edge) and area == 0.0
