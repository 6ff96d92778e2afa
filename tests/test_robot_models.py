"""The station's models: they parse offline, the UR10e matches its DH table, the RG6 its stroke."""

import xml.etree.ElementTree as ET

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
    models_dir,
    ur10e_dh_fk,
)

# The UR10e DH table as Universal Robots publish it ("DH parameters for calculations of
# kinematics and dynamics"), typed in here rather than imported, so that the URDF, the
# package's UR10E_DH and its FK twin are each checked against the source, not against each
# other.  Rows (d_i, a_i, alpha_i) in metres and radians.
PUBLISHED_UR10E_DH = (
    (0.1807, 0.0, np.pi / 2),
    (0.0, -0.6127, 0.0),
    (0.0, -0.57155, 0.0),
    (0.17415, 0.0, np.pi / 2),
    (0.11985, 0.0, -np.pi / 2),
    (0.11655, 0.0, 0.0),
)
# Non-zero configurations that move every joint, so each a_i and d_i shows on its own.
NONZERO_Q = (
    np.array([0.3, -1.2, 1.0, -0.7, 1.5, 2.0]),
    np.array([0.0, -np.pi / 2, np.pi / 2, 0.4, np.pi / 2, -0.3]),
    np.array([-2.1, 0.5, -2.0, 1.2, -0.8, -2.5]),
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


def _published_dh_fk(q: np.ndarray, table=PUBLISHED_UR10E_DH) -> np.ndarray:
    """X_B6 (4, 4) from a DH table, each link composed as Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).

    Built from elementary transforms, not the package's closed-form link matrix.
    """
    def rot(axis: int, angle: float) -> np.ndarray:
        c, s = np.cos(angle), np.sin(angle)
        i, j = [k for k in range(3) if k != axis]
        X = np.eye(4)
        X[i, i], X[i, j], X[j, i], X[j, j] = c, -s, s, c
        return X

    def trans(axis: int, distance: float) -> np.ndarray:
        X = np.eye(4)
        X[axis, 3] = distance
        return X

    X = np.eye(4)
    for theta, (d, a, alpha) in zip(q, table):
        X = X @ rot(2, theta) @ trans(2, d) @ trans(0, a) @ rot(0, alpha)
    return X


def _drake_X_B6(configurations):
    plant, (arm,) = _plant(UR10E_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    for q in configurations:
        plant.SetPositions(context, arm, q)
        yield plant.CalcRelativeTransform(context, plant.world_frame(),
                                          plant.GetFrameByName("tool0", arm)).GetAsMatrix4()


def test_package_dh_table_is_the_published_one():
    np.testing.assert_array_equal(UR10E_DH, np.array(PUBLISHED_UR10E_DH))


def test_ur10e_urdf_joint_origins_are_the_published_dh_rows():
    """Joint 1 sits at the base; joint i+1 (the flange after joint 6) at xyz (a_i, 0, d_i),
    rpy (alpha_i, 0, 0) in link i."""
    robot = ET.parse(models_dir() / "ur10e.urdf").getroot()
    joints = {joint.get("name"): joint for joint in robot.findall("joint")}   # not <transmission>'s
    chain = [joints[name] for name in (*ARM_JOINTS, "flange_joint")]
    for parent, child in zip(chain, chain[1:]):                  # a serial chain, in DH order
        assert child.find("parent").get("link") == parent.find("child").get("link")

    def origin(joint):
        element = joint.find("origin")
        return (np.array(element.get("xyz", "0 0 0").split(), float),
                np.array(element.get("rpy", "0 0 0").split(), float))

    for joint in chain[:6]:
        assert joint.get("type") == "revolute"
        np.testing.assert_array_equal(np.array(joint.find("axis").get("xyz").split(), float), [0, 0, 1])
    xyz, rpy = origin(chain[0])
    np.testing.assert_array_equal(np.r_[xyz, rpy], np.zeros(6))
    for joint, (d, a, alpha) in zip(chain[1:], PUBLISHED_UR10E_DH):
        xyz, rpy = origin(joint)
        np.testing.assert_allclose(xyz, [a, 0.0, d], atol=1e-12, err_msg=joint.get("name"))
        # 1e-9: the URDF writes pi/2 as 1.570796327.
        np.testing.assert_allclose(rpy, [alpha, 0.0, 0.0], atol=1e-9, err_msg=joint.get("name"))


def test_ur10e_forward_kinematics_matches_the_published_dh_table():
    for q, X_B6 in zip(NONZERO_Q, _drake_X_B6(NONZERO_Q)):
        # 1e-9: the URDF's 10-digit pi/2 over a ~1.3 m reach (~1e-10 m).
        np.testing.assert_allclose(X_B6, _published_dh_fk(q), atol=1e-9)


def test_the_fk_check_tells_swapped_dh_lengths_apart():
    table = [list(row) for row in PUBLISHED_UR10E_DH]
    swaps = {"a2/a3": ((1, 1), (2, 1)), "d4/d6": ((3, 0), (5, 0)), "d4/d5": ((3, 0), (4, 0))}
    for name, ((i, k), (j, l)) in swaps.items():
        swapped = [row[:] for row in table]
        swapped[i][k], swapped[j][l] = table[j][l], table[i][k]
        gap = max(np.abs(_published_dh_fk(q, swapped)[:3, 3] - _published_dh_fk(q)[:3, 3]).max()
                  for q in NONZERO_Q)
        assert gap > 0.01, name                                   # > 1 cm, far above the 1e-9 tolerance


def test_package_dh_fk_twin_matches_drake():
    rng = np.random.default_rng(5)
    configurations = [np.zeros(6), *NONZERO_Q] + [rng.uniform(-np.pi, np.pi, 6) for _ in range(8)]
    for q, X_B6 in zip(configurations, _drake_X_B6(configurations)):
        # 1e-9: both are exact products of the same rotations and translations (float round-off only).
        np.testing.assert_allclose(X_B6, ur10e_dh_fk(q), atol=1e-9)


def test_ur10e_flange_at_zero_angles_is_the_closed_form_dh_position():
    # All joints at zero: the arm lies along -x; d4 and d6 point along -y, d5 down.
    # (Sums only: the tests above pin each length on its own.)
    d1, a2, a3, d4, d5, d6 = 0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655
    p_B6 = [a2 + a3, -(d4 + d6), d1 - d5]
    np.testing.assert_allclose(p_B6, [-1.18425, -0.2907, 0.06085], atol=1e-12)
    np.testing.assert_allclose(_published_dh_fk(np.zeros(6))[:3, 3], p_B6, atol=1e-12)
    np.testing.assert_allclose(ur10e_dh_fk(np.zeros(6))[:3, 3], p_B6, atol=1e-12)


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



def test_station_objects_are_the_embedded_blocks_or_any_ycb_id_variant_letters_included(tmp_path):
    """'065-a_cups'-style ids are YCB ids too (they were refused as unknown); other names are refused."""
    import trimesh

    from fliptosee.geometry.ycb import MESH_FILENAME
    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import make_object

    for ycb_id in ("004_sugar_box", "065-a_cups"):
        (tmp_path / ycb_id).mkdir()
        trimesh.creation.box(extents=(0.05, 0.06, 0.08)).export(tmp_path / ycb_id / MESH_FILENAME)
        obj = make_object(StationConfig(object=ycb_id, ycb_dir=str(tmp_path)))
        assert obj.mass == pytest.approx(500.0 * 0.05 * 0.06 * 0.08)      # the YCB density, 500 kg/m^3
    station = StationConfig(object="l_small")
    assert make_object(station).mass == pytest.approx(3 * station.density * station.voxel_edge ** 3)
    for name in ("no_such_thing", "65_cups", "065-ab_cups"):
        with pytest.raises(ValueError, match=f"unknown object '{name}'"):
            make_object(StationConfig(object=name, ycb_dir=str(tmp_path)))


def test_station_contact_is_damped_by_the_configured_relaxation_time():
    """SAP reads the relaxation time, not Hunt-Crossley dissipation: the station sets it on the
    object and the finger pads; the model files' geometry (table top, arm and gripper links)
    keeps SceneGraph's default, 0.1 s."""
    from pydrake.geometry import SceneGraph

    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small", contact_relaxation_time=0.05))
    scene_graph = next(s for s in diagram.GetSystems() if isinstance(s, SceneGraph))
    inspector = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(diagram.CreateDefaultContext())).inspector()
    times = {}
    for g in inspector.GetAllGeometryIds():
        if inspector.GetProximityProperties(g) is not None:
            name = inspector.GetName(g)
            ours = name.startswith("object::") or "_pad_" in name
            times.setdefault(ours, set()).add(inspector.GetProximityProperties(g).GetProperty("material",
                                                                                              "relaxation_time"))
    assert times == {True: {0.05}, False: {0.1}}


def test_a_scan_with_a_decomposition_gives_the_pads_its_pieces_stretched_to_the_pad_spheres(tmp_path):
    """A YCB id whose folder ships ``textured_vhacd.stl`` touches the pads with its pieces, each
    thinner one stretched across its thin axis to a pad sphere's diameter about its middle (the
    rest as given); ``gripper_contact: hull``, or no decomposition, gives the hull alone."""
    import trimesh

    from fliptosee.geometry.ycb import DECOMPOSITION_FILENAME, MESH_FILENAME
    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.station import CONTACT_PIECE_THICKNESS, PAD_SPHERE_RADIUS, convex_pieces_O, make_object, thickened

    assert CONTACT_PIECE_THICKNESS == 2 * PAD_SPHERE_RADIUS
    slab = trimesh.creation.box(extents=(0.06, 0.04, 0.002)).vertices + [0.01, 0.02, 0.03]
    wide = thickened(slab, 0.008)
    np.testing.assert_allclose(np.ptp(wide, axis=0), [0.06, 0.04, 0.008], atol=1e-12)
    np.testing.assert_allclose(wide.mean(axis=0), slab.mean(axis=0), atol=1e-12)
    assert thickened(slab, 0.001) is slab

    folder = tmp_path / "065-a_cups"
    folder.mkdir()
    trimesh.creation.box(extents=(0.05, 0.06, 0.08)).export(folder / MESH_FILENAME)
    station = StationConfig(object="065-a_cups", ycb_dir=str(tmp_path))
    obj = make_object(station)
    assert len(convex_pieces_O(obj, station)) == 1   # no decomposition: the hull
    halves = [trimesh.creation.box(extents=(0.05, 0.06, 0.04)) for _ in range(2)]
    halves[0].apply_translation((0, 0, -0.02))
    halves[1].apply_translation((0, 0, 0.02))
    trimesh.util.concatenate(halves).export(folder / DECOMPOSITION_FILENAME)
    assert len(convex_pieces_O(obj, station)) == 2
    assert len(convex_pieces_O(obj, StationConfig(object="065-a_cups", ycb_dir=str(tmp_path),
                                                   gripper_contact="hull"))) == 1
    with pytest.raises(ValueError, match=r"StationConfig.gripper_contact must be decomposition\|hull, got 'mesh'"):
        StationConfig(object="065-a_cups", gripper_contact="mesh")
