"""The station's models: they parse offline, the UR10e matches its DH table, the RG6 its stroke."""

import numpy as np
import pytest

pydrake = pytest.importorskip("pydrake")

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from fliptosee.robot.models import (
    ARM_JOINTS,
    CAMERA_URL,
    RG6_STROKE,
    RG6_URL,
    TABLE_URL,
    UR10E_DH,
    UR10E_MASSES,
    UR10E_URL,
    add_models_package,
    ur10e_dh_fk,
)


def _plant(*urls):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_models_package(parser)
    instances = [parser.AddModels(url=u)[0] for u in urls]
    return plant, instances


def test_all_models_parse_offline_from_the_local_package():
    plant, (arm, gripper, _table, _camera) = _plant(UR10E_URL, RG6_URL, TABLE_URL, CAMERA_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    plant.WeldFrames(plant.GetFrameByName("tool0", arm), plant.GetFrameByName("base_link", gripper))
    plant.Finalize()
    assert plant.num_positions(arm) == 6
    assert plant.num_positions(gripper) == 2
    assert plant.num_actuators(arm) == 6 and plant.num_actuators(gripper) == 1   # one actuated finger DOF


def test_ur10e_link_masses_and_joint_limits_match_the_data_sheet():
    plant, (arm,) = _plant(UR10E_URL)
    plant.Finalize()
    links = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
    assert [plant.GetBodyByName(n, arm).default_mass() for n in links] == pytest.approx(UR10E_MASSES)
    for name in ARM_JOINTS:
        joint = plant.GetJointByName(name, arm)
        limit = np.pi if name == "elbow_joint" else 2 * np.pi
        assert joint.position_lower_limits()[0] == pytest.approx(-limit, abs=1e-6)
        assert joint.position_upper_limits()[0] == pytest.approx(limit, abs=1e-6)


def test_ur10e_forward_kinematics_matches_an_independent_dh_model():
    plant, (arm,) = _plant(UR10E_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(5)
    configurations = [np.zeros(6), np.array([0.3, -1.2, 1.0, -0.7, 1.5, 2.0])] + \
        [rng.uniform(-np.pi, np.pi, 6) for _ in range(8)]
    for q in configurations:
        plant.SetPositions(context, arm, q)
        X = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName("tool0", arm))
        # 1e-9: both are exact products of the same rotations and translations (float round-off only).
        np.testing.assert_allclose(X.GetAsMatrix4(), ur10e_dh_fk(q), atol=1e-9)


def test_ur10e_flange_at_zero_angles_is_the_closed_form_dh_position():
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = UR10E_DH
    # All joints at zero: the arm lies along -x; d4 and d6 point along -y, d5 down.
    np.testing.assert_allclose(ur10e_dh_fk(np.zeros(6))[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-12)
    np.testing.assert_allclose(ur10e_dh_fk(np.zeros(6))[:3, 3], [-1.18425, -0.2907, 0.06085], atol=1e-12)


def test_rg6_stroke_is_160_mm_and_the_right_finger_mimics_the_left():
    plant, (gripper,) = _plant(RG6_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", gripper))
    plant.Finalize()
    left = plant.GetJointByName("left_finger_joint", gripper)
    right = plant.GetJointByName("right_finger_joint", gripper)
    for joint in (left, right):
        assert joint.position_lower_limits()[0] == 0.0
    opening = left.position_upper_limits()[0] + right.position_upper_limits()[0]
    assert opening == pytest.approx(RG6_STROKE) == pytest.approx(0.160)


def test_rg6_fingers_are_coupled_in_the_sap_station():
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import StationParts, make_station

    diagram = make_station(StationConfig(object="l_small"))
    parts = StationParts.of(diagram)
    assert parts.plant.num_constraints() == 1        # the mimic became a coupler constraint
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    parts.gripper_command.set_opening(context, 0.10, parts.opening(context))
    simulator.AdvanceTo(1.0)
    q_left, q_right = parts.plant.GetPositions(parts.plant.GetMyContextFromRoot(context), parts.gripper)
    # 1 mm: PD tracking of a 100 mm opening with the coupler enforced by SAP (compliant constraint).
    assert q_left == pytest.approx(0.05, abs=1e-3)
    assert q_right == pytest.approx(q_left, abs=1e-4)


def test_station_grip_force_is_the_finger_actuator_effort_limit_and_a_bad_crop_box_is_refused():
    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import StationParts, make_station

    for force in (25.0, 120.0):
        parts = StationParts.of(make_station(StationConfig(object="l_small", grip_force=force)))
        limits = [parts.plant.get_joint_actuator(i).effort_limit()
                  for i in parts.plant.GetJointActuatorIndices(parts.gripper)]
        assert limits == [force]                      # one motor; the right finger is coupled
    with pytest.raises(ValueError, match="crop_min_W must be below crop_max_W"):
        StationConfig(crop_min_W=(1.0, 1.0, 1.0))

