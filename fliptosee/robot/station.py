"""The regrasp station: UR10e + RG6 on a table, one object, a fixed depth camera.

    diagram = make_station(config, meshcat=None)
    parts = StationParts.of(diagram)        # plant, commands, object body, ...

``make_station`` builds in named steps, as manipulation's ``MakeHardwareStation``
does: parse the fixed models (robot, table, camera body) -> add the object -> the
finger pads -> Finalize -> collision filters -> controllers (PD gains and command
sources) -> default state -> camera and segmenter -> prior -> visualisation ->
export ports -> Build.  The caller owns the Simulator.

Contact (SAP, point contact throughout):
  * object-table: 1 mm spheres at the object's hull vertices against the table box,
    as in the drop plant (``fliptosee.sim.plant``), with the same stiffness model;
  * object-gripper: the object's convex pieces (one box per voxel for polycubes,
    which is an exact convex decomposition; for YCB scans the V-HACD decomposition
    that ships with them, so a bowl's rim can be pinched (``StationConfig.gripper_contact``);
    the convex hull for a user's mesh) against a 3 x 3 grid of 4 mm spheres on each
    finger pad (multi-point contact resists twisting about the grasp axis);
  * object pieces never touch the table (filtered), spheres never touch each other.
Control: the arm and the left finger carry SAP's implicit PD controllers; the right
finger follows by the URDF's mimic (a coupler constraint).  Gravity is disabled on
the arm and gripper (ideal gravity compensation), not on the object.
Perception: RgbdSensor -> DepthImageToPointCloud (world frame) -> crop box above the
table (``ObjectCloudSegmenter``), exported as ``object_cloud``.  With a ``prior``
(:class:`fliptosee.robot.prior_system.PlacementPriorSystem`), the segmenter also feeds
the ``placement_prior`` system, whose ranked proposals are exported as ``proposals``.
W is world-aligned with +z against gravity: the frame the prior expects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from pydrake.common import MemoryFile
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    ClippingRange,
    CollisionFilterDeclaration,
    Convex,
    DepthRange,
    DepthRenderCamera,
    GeometrySet,
    InMemoryMesh,
    MakeRenderEngineVtk,
    Mesh,
    ProximityProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import PdControllerGains, RotationalInertia, SpatialInertia
from pydrake.perception import BaseField, DepthImageToPointCloud, Fields, PointCloud
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from fliptosee.geometry.objects import MESH_SUFFIXES, RigidObject, is_mesh_path, mesh_file_object
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import resting_rotation, rot_z
from fliptosee.geometry.stable_faces import stable_faces
from fliptosee.robot.config import CameraConfig, StationConfig
from fliptosee.robot.models import (
    ARM_JOINTS,
    CAMERA_URL,
    FINGER_JOINTS,
    MODELS_DIR,
    RG6_URL,
    TABLE_URL,
    UR10E_URL,
    add_models_package,
)

# Embedded polycubes (voxel coordinates; edge StationConfig.voxel_edge).  ``l_block`` is the
# L tetromino (12 x 4 x 8 cm at 4 cm voxels), like the paper's robot-demo block; unequal arms
# leave it without a rotational symmetry, so registration has one right answer;
# ``l_small`` is the 3-voxel L (8 x 4 x 8 cm) used by the smoke test.
EMBEDDED_BLOCKS = {
    "l_block": np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 1]]),
    "l_small": np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1]]),
}
# Ready pose: TCP 0.30 m above the workspace centre (0.65, 0), pointing down, elbow up
# (found by collision-free IK); the seed of every pick-side IK.  Home is the same posture
# panned by -1.57 rad, out of the camera's view (TCP near (0.0, -0.65, 0.30) by the DH model).
Q_READY = np.array([0.273, -1.504, -1.919, -1.295, 1.569, -1.282])
Q_HOME = Q_READY + np.array([-1.57, 0.0, 0.0, 0.0, 0.0, 0.0])
# The table top (z = 0) as ``drake_models/table.sdf`` and the weld in :func:`_add_fixed_models`
# place it: ((x_min, y_min), (x_max, y_max)) in W (m), and its Coulomb friction (the parser's
# default: the model states none).  Its -y edge is the one pushes go to
# (``fliptosee.robot.push.station_edge``).
TABLE_TOP_W = ((-0.35, -0.30), (1.25, 0.60))
TABLE_LINK_W = (0.45, 0.15, -0.025)   # the slab's centre (its link frame), welded there
TABLE_FRICTION = 1.0
OBJECT_CONTACT_POINTS = 48     # hull-vertex spheres for table contact (drop plant keeps 96 for scans)
CONTACT_SPHERE_RADIUS = 1e-3   # m, as in fliptosee.sim.plant
PAD_SPHERE_RADIUS = 0.004      # m; centres 3 mm inside the pad, so they stand 1 mm proud of it
# A pad sphere that passes the middle of a convex piece thinner than its diameter is pushed out the
# far side: knocked by the pads on the way home, a cup (its wall pieces ~4 mm) flew 1 m off the table.
# So thinner pieces of a decomposition are stretched to this across their thin axis (m).
CONTACT_PIECE_THICKNESS = 2 * PAD_SPHERE_RADIUS
PAD_GRID_X = (-0.010, 0.0, 0.010)        # m, across the finger (x_G)
PAD_GRID_Z = (0.045, 0.060, 0.075)  # m, along the finger from its joint frame (z_G 0.200-0.230)
FINGER_KP, FINGER_KD = 5000.0, 60.0   # N/m, N s/m: the finger PD (SAP implicit), tracks the opening ramp
# Closing targets this far (m) beyond the saturation point (see GripperCommand), so the PD force
# stays above the effort limit down to a closed gripper: grip_force + 10 N at width 0.
SQUEEZE_MARGIN = 0.002
# The dataset config whose hull-face merging (coplanar_tol_deg, face_margin) the start face uses.
DATASET_CONFIGS = {"blocks": MODELS_DIR.parent / "configs" / "blocks.yaml",
                   "ycb": MODELS_DIR.parent / "configs" / "ycb.yaml"}


def make_object(config: StationConfig) -> RigidObject:
    """The station's object: an embedded polycube, a YCB scan or a mesh file (see
    :class:`~fliptosee.robot.config.StationConfig`), of uniform ``config.density``, or of
    ``config.mass`` when that is set.

    Raises:
        ValueError: unknown embedded name that is not a YCB id or a mesh file either; a broken
            mesh file (naming it; :func:`~fliptosee.geometry.objects.mesh_file_object`).
        FileNotFoundError: a YCB id without a YCB folder (names ``FLIPTOSEE_YCB_DIR``), a
            missing mesh file.
    """
    from fliptosee.geometry.ycb import YCB_ID, ycb_object

    if config.object in EMBEDDED_BLOCKS:
        obj = polycube_object(EMBEDDED_BLOCKS[config.object], config.voxel_edge, config.density, config.object)
    elif is_mesh_path(config.object):
        obj = mesh_file_object(config.object, config.mesh_scale, config.density)
    elif YCB_ID.fullmatch(config.object):
        obj = ycb_object(config.object, config.ycb_dir, config.density)
    else:
        raise ValueError(f"unknown object {config.object!r}: use one of {sorted(EMBEDDED_BLOCKS)}, "
                         f"a YCB id such as '004_sugar_box' or a mesh file ({', '.join(MESH_SUFFIXES)})")
    if config.mass is None:
        return obj
    # Uniform density: the inertia is proportional to the mass.
    return RigidObject(obj.name, obj.mesh_O, config.mass, obj.I_SScm_O * (config.mass / obj.mass))


def convex_pieces_O(obj: RigidObject, config: StationConfig) -> list[tuple[RigidTransform, object]]:
    """Convex collision pieces of ``obj`` in O: voxel boxes for polycubes, the shipped convex
    decomposition for a YCB scan (:func:`~fliptosee.geometry.ycb.ycb_convex_pieces_O`) unless
    ``config.gripper_contact`` is ``hull``, else (a user's mesh, or a scan without one) the hull."""
    from fliptosee.geometry.ycb import YCB_ID, ycb_convex_pieces_O

    if obj.name in EMBEDDED_BLOCKS:
        vox = EMBEDDED_BLOCKS[obj.name].astype(float)
        e = config.voxel_edge
        com = ((vox + 0.5) * e).mean(axis=0)
        return [(RigidTransform((v + 0.5) * e - com), Box(e, e, e)) for v in vox]
    if YCB_ID.fullmatch(config.object) and config.gripper_contact == "decomposition":
        pieces = ycb_convex_pieces_O(config.object, config.ycb_dir)
        if pieces:
            return [(RigidTransform(), convex_from_points(thickened(v, CONTACT_PIECE_THICKNESS), f"{obj.name}_{k}"))
                    for k, v in enumerate(pieces)]
    return [(RigidTransform(), convex_from_points(obj.hull_vertices_O(), obj.name))]


def thickened(points: np.ndarray, thickness: float) -> np.ndarray:
    """Points (n, 3) stretched along their least principal axis, about their middle on it, to at
    least ``thickness`` (m) across (a convex piece stays convex); thicker ones are returned as given."""
    from fliptosee.geometry.ycb import thin_axis

    axis, d = thin_axis(points)
    extent = float(np.ptp(d))
    if extent >= thickness:
        return points
    mid = (d.max() + d.min()) / 2
    return points + np.outer((d - mid) * (thickness / extent - 1.0), axis)


def convex_from_points(points: np.ndarray, name: str) -> Convex:
    """A Drake ``Convex`` shape of the hull of ``points`` (N, 3), from an in-memory OBJ."""
    return Convex(InMemoryMesh(mesh_file=MemoryFile(_obj_text(trimesh.convex.convex_hull(points)),
                                                    ".obj", f"{name}.obj")))


def mesh_shape(mesh: trimesh.Trimesh, name: str) -> Mesh:
    """A Drake ``Mesh`` (for illustration and rendering) from an in-memory OBJ."""
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(_obj_text(mesh), ".obj", f"{name}.obj")))


def _obj_text(mesh: trimesh.Trimesh) -> str:
    """OBJ text with one normal per face (flat shading; Drake's renderer needs normals)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices)]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.face_normals)]
    lines += [f"f {a + 1}//{k + 1} {b + 1}//{k + 1} {c + 1}//{k + 1}"
              for k, (a, b, c) in enumerate(np.asarray(mesh.faces))]
    return "\n".join(lines) + "\n"


def camera_pose_W(camera: CameraConfig) -> RigidTransform:
    """X_WK of a look-at camera in Drake's sensor convention (+z forward, +x right, +y down)."""
    p = np.asarray(camera.position_W, float)
    z = np.asarray(camera.target_W, float) - p
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("CameraConfig: the camera must not look straight up or down")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), p)


def face_merging(obj: RigidObject) -> tuple[float, float]:
    """(face_margin (m), coplanar_tol_deg) of the dataset ``obj`` belongs to, read from its config:
    ``configs/blocks.yaml`` for the embedded polycubes, ``configs/ycb.yaml`` for YCB scans
    (3 deg there: at 1 deg the flat faces of a scan split into slivers)."""
    from fliptosee.config import DatasetConfig, load_config

    dataset = load_config(DatasetConfig, DATASET_CONFIGS["blocks" if obj.name in EMBEDDED_BLOCKS else "ycb"])
    return dataset.face_margin, dataset.coplanar_tol_deg


def start_pose_W(obj: RigidObject, config: StationConfig) -> RigidTransform:
    """X_WO resting on the ``start_face``-th most probable stable face, 1 mm above the table.

    Faces are merged as in the object's dataset (:func:`face_merging`)."""
    margin, coplanar_tol_deg = face_merging(obj)
    faces = sorted((f for f in stable_faces(obj.contact_points_O(OBJECT_CONTACT_POINTS), margin, coplanar_tol_deg)
                    if f.stable), key=lambda f: -f.probability)
    if config.start_face >= len(faces):
        raise ValueError(f"StationConfig.start_face {config.start_face} out of range: "
                         f"{obj.name} has {len(faces)} stable faces")
    R_WO = rot_z(np.deg2rad(config.start_yaw_deg)) @ resting_rotation(faces[config.start_face].normal_O)
    return resting_pose_W(obj, R_WO, config.object_xy, 1e-3)


def resting_pose_W(obj: RigidObject, R_WO: np.ndarray, xy, clearance: float) -> RigidTransform:
    """X_WO with rotation ``R_WO`` whose lowest contact sphere is ``clearance`` above z = 0."""
    p_OV = obj.contact_points_O(OBJECT_CONTACT_POINTS)
    z = clearance + CONTACT_SPHERE_RADIUS - (p_OV @ R_WO.T)[:, 2].min()
    return RigidTransform(RotationMatrix(R_WO), [xy[0], xy[1], z])


class ArmTrajectorySource(LeafSystem):
    """Desired arm state [q; v] (12,) from a joint trajectory held in the Context.

    The abstract state holds ``(trajectory, t_start)``; before ``t_start`` and after
    the end the trajectory is clamped (v = 0).  Set it with :meth:`set_trajectory` or
    hold a pose with :meth:`hold`.
    """

    def __init__(self, q0: np.ndarray):
        super().__init__()
        self._q0 = np.asarray(q0, float).copy()
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Hold(self._q0)))
        self.DeclareVectorOutputPort("desired_state", 2 * len(q0), self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        command = context.get_abstract_state(self._state).get_value()
        output.SetFromVector(command.state(context.get_time()))

    def set_trajectory(self, root_context, trajectory, t_start: float) -> None:
        """Follow ``trajectory`` (a pydrake Trajectory of q, time from 0) from ``t_start``."""
        context = self.GetMyMutableContextFromRoot(root_context)
        context.get_mutable_abstract_state(self._state).set_value(_Timed(trajectory, t_start))

    def hold(self, root_context, q: np.ndarray) -> None:
        context = self.GetMyMutableContextFromRoot(root_context)
        context.get_mutable_abstract_state(self._state).set_value(_Hold(np.asarray(q, float).copy()))


class _Hold:
    def __init__(self, q):
        self.q = q

    def state(self, t: float) -> np.ndarray:
        return np.concatenate([self.q, np.zeros_like(self.q)])


class _Timed:
    def __init__(self, trajectory, t_start: float):
        self.trajectory = trajectory
        self.velocity = trajectory.MakeDerivative()
        self.t_start = t_start

    def state(self, t: float) -> np.ndarray:
        s = t - self.t_start
        if s <= self.trajectory.start_time() or s >= self.trajectory.end_time():
            s = min(max(s, self.trajectory.start_time()), self.trajectory.end_time())
            return np.concatenate([self.trajectory.value(s).ravel(), np.zeros(self.trajectory.rows())])
        return np.concatenate([self.trajectory.value(s).ravel(), self.velocity.value(s).ravel()])


class GripperCommand(LeafSystem):
    """Desired left-finger state [q; v] (2,): q is half the opening (m), ramped at ``speed``.

    The abstract state holds (q_from, q_to, t_start); :meth:`set_opening` starts a ramp
    to a new opening, :meth:`close` a ramp to ``-squeeze_depth``, beyond closed (the joint
    stops at 0).  With ``squeeze_depth >= effort_limit / kp`` the finger PD force
    kp (q - q_to) exceeds the actuator's effort limit at every width q >= 0, so on an
    object of any width within the stroke it saturates there: that is the grip force.
    """

    def __init__(self, opening0: float, speed: float = 0.1, squeeze_depth: float = 0.0):
        super().__init__()
        self._speed = speed
        self.squeeze_depth = squeeze_depth
        self._state = self.DeclareAbstractState(AbstractValue.Make((opening0 / 2, opening0 / 2, 0.0)))
        self.DeclareVectorOutputPort("desired_state", 2, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        q_from, q_to, t0 = context.get_abstract_state(self._state).get_value()
        travel = abs(q_to - q_from)
        duration = travel / self._speed
        s = 1.0 if duration <= 0 else min(max((context.get_time() - t0) / duration, 0.0), 1.0)
        v = 0.0 if s >= 1.0 or s <= 0.0 else np.sign(q_to - q_from) * self._speed
        output.SetFromVector([q_from + s * (q_to - q_from), v])

    def set_opening(self, root_context, opening: float, current_opening: float) -> float:
        """Ramp from ``current_opening`` to ``opening`` (m); returns the ramp duration (s)."""
        context = self.GetMyMutableContextFromRoot(root_context)
        context.get_mutable_abstract_state(self._state).set_value(
            (current_opening / 2, opening / 2, context.get_time()))
        return abs(opening - current_opening) / 2 / self._speed

    def close(self, root_context, current_opening: float) -> float:
        """Squeeze with the grip force (ramp to ``-squeeze_depth``); returns the ramp duration (s)."""
        context = self.GetMyMutableContextFromRoot(root_context)
        context.get_mutable_abstract_state(self._state).set_value(
            (current_opening / 2, -self.squeeze_depth, context.get_time()))
        return (current_opening / 2 + self.squeeze_depth) / self._speed


class ObjectCloudSegmenter(LeafSystem):
    """Keep the scene points inside an axis-aligned box of W (above the table, off the robot).

    Input ``scene_cloud``: PointCloud in W.  Output ``object_cloud``: PointCloud in W.
    """

    def __init__(self, crop_min_W, crop_max_W):
        super().__init__()
        self._lo = np.asarray(crop_min_W, float)
        self._hi = np.asarray(crop_max_W, float)
        self._in = self.DeclareAbstractInputPort("scene_cloud", AbstractValue.Make(PointCloud(0)))
        self.DeclareAbstractOutputPort("object_cloud", lambda: AbstractValue.Make(PointCloud(0)), self._calc)

    def _calc(self, context, output) -> None:
        xyz = self._in.Eval(context).xyzs()
        ok = np.all(np.isfinite(xyz), axis=0)
        ok[ok] &= np.all((xyz[:, ok] >= self._lo[:, None]) & (xyz[:, ok] <= self._hi[:, None]), axis=0)
        cloud = PointCloud(int(ok.sum()), Fields(BaseField.kXYZs))
        cloud.mutable_xyzs()[:] = xyz[:, ok]
        output.set_value(cloud)


@dataclass
class StationParts:
    """Handles into a station diagram (found by name, so any caller can rebuild them)."""

    diagram: Diagram
    plant: object
    scene_graph: object
    arm: object
    gripper: object
    object_body: object
    arm_command: ArmTrajectorySource
    gripper_command: GripperCommand
    obj: RigidObject

    @classmethod
    def of(cls, diagram: Diagram) -> StationParts:
        plant = diagram.GetSubsystemByName("plant")
        return cls(diagram, plant, diagram.GetSubsystemByName("scene_graph"),
                   plant.GetModelInstanceByName("ur10e"), plant.GetModelInstanceByName("rg6"),
                   plant.GetBodyByName("object"), diagram.GetSubsystemByName("arm_command"),
                   diagram.GetSubsystemByName("gripper_command"), diagram.station_object)

    def object_pose(self, context) -> RigidTransform:
        """X_WO from the simulator (ground truth: for evaluation only)."""
        return self.plant.EvalBodyPoseInWorld(self.plant.GetMyContextFromRoot(context), self.object_body)

    def arm_q(self, context) -> np.ndarray:
        return self.plant.GetPositions(self.plant.GetMyContextFromRoot(context), self.arm)

    def opening(self, context) -> float:
        return 2.0 * float(self.plant.GetPositions(self.plant.GetMyContextFromRoot(context), self.gripper)[0])


def _contact(config: StationConfig, friction: float) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(point_stiffness=config.contact_stiffness, friction=CoulombFriction(friction, friction),
                       properties=props)
    props.AddProperty("material", "relaxation_time", config.contact_relaxation_time)
    return props


def add_robot(plant, parser: Parser) -> tuple[object, object]:
    """Parse the UR10e and RG6, weld the arm to the world and the gripper to ``tool0``."""
    add_models_package(parser)
    arm = parser.AddModels(url=UR10E_URL)[0]
    gripper = parser.AddModels(url=RG6_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    plant.WeldFrames(plant.GetFrameByName("tool0", arm), plant.GetFrameByName("base_link", gripper))
    return arm, gripper


def make_station(config: StationConfig, meshcat=None, prior: LeafSystem | None = None) -> Diagram:
    """Build the station diagram (see the module docstring); the object starts at rest.

    Args:
        config: the station.  meshcat: visualise in this Meshcat (None: headless).
        prior: a system with a ``point_cloud`` input and a ``proposals`` output (a
            :class:`~fliptosee.robot.prior_system.PlacementPriorSystem`), added as
            ``placement_prior`` on the segmented ``object_cloud``; None: no prior.

    Exported output ports: ``object_cloud`` (PointCloud in W), ``color_image``,
    ``depth_image``, ``plant_state``, and with a prior ``proposals`` (``list[RankedNormal]``,
    best first).  The diagram also carries ``station_object`` (the :class:`RigidObject`)
    for :class:`StationParts`.
    """
    obj = make_object(config)
    X_WK = camera_pose_W(config.camera)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step, discrete_contact_approximation="sap",
                             contact_model="point"), builder)
    arm, gripper, table, camera = _add_fixed_models(plant, X_WK)
    body, pieces, spheres = _add_object(plant, obj, config)
    _add_finger_pads(plant, gripper, config)
    plant.set_gravity_enabled(arm, False)        # ideal gravity compensation; the object keeps gravity
    plant.set_gravity_enabled(gripper, False)
    plant.Finalize()

    _apply_collision_filters(plant, scene_graph, arm, gripper, table, pieces, spheres)
    _apply_controllers(builder, plant, arm, gripper, config)
    _set_default_state(plant, arm, gripper, body, start_pose_W(obj, config))
    sensor, segmenter = _add_camera(builder, plant, scene_graph, camera, X_WK, config)
    if prior is not None:
        builder.AddNamedSystem("placement_prior", prior)
        builder.Connect(segmenter.get_output_port(), prior.GetInputPort("point_cloud"))
    if meshcat is not None:
        _add_visualisation(builder, scene_graph, meshcat)
    _export_ports(builder, plant, sensor, segmenter, prior)
    diagram = builder.Build()
    diagram.set_name("regrasp_station")
    diagram.station_object = obj
    diagram.station_config = config
    return diagram


def _add_fixed_models(plant, X_WK: RigidTransform) -> tuple[object, object, object, object]:
    """Parse the robot (:func:`add_robot`), the table (top face at z = 0) and the camera body
    (its optical frame welded at ``X_WK``); returns the model instances (arm, gripper, table, camera)."""
    parser = Parser(plant)
    arm, gripper = add_robot(plant, parser)
    table = parser.AddModels(url=TABLE_URL)[0]
    camera = parser.AddModels(url=CAMERA_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table_top", table),
                     RigidTransform(TABLE_LINK_W))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("optical_frame", camera), X_WK)
    return arm, gripper, table, camera


def _add_object(plant, obj: RigidObject, config: StationConfig) -> tuple[object, list, list]:
    """The object body: mass properties from ``obj``, its visual mesh and two collision sets.

    Returns:
        (body, piece ids, sphere ids): the convex pieces (:func:`convex_pieces_O`, which touch
        the fingers) and the hull-vertex spheres (which touch the table).
    """
    I = obj.I_SScm_O
    body = plant.AddRigidBody("object", plant.AddModelInstance("object"), SpatialInertia.MakeFromCentralInertia(
        obj.mass, np.zeros(3), RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])))
    plant.RegisterVisualGeometry(body, RigidTransform(), mesh_shape(obj.mesh_O, obj.name), "object_visual",
                                 np.array([0.90, 0.50, 0.10, 1.0]))
    pieces = [plant.RegisterCollisionGeometry(body, X_OP, shape, f"piece_{k}", _contact(config, config.pad_friction))
              for k, (X_OP, shape) in enumerate(convex_pieces_O(obj, config))]
    spheres = [plant.RegisterCollisionGeometry(body, RigidTransform(p_OV), Sphere(CONTACT_SPHERE_RADIUS),
                                               f"hull_{k}", _contact(config, config.friction))
               for k, p_OV in enumerate(obj.contact_points_O(OBJECT_CONTACT_POINTS))]
    return body, pieces, spheres


def _add_finger_pads(plant, gripper, config: StationConfig) -> None:
    """A 3 x 3 grid of ``PAD_SPHERE_RADIUS`` spheres on each finger's inner face."""
    for side, sign in (("left", 1.0), ("right", -1.0)):
        finger = plant.GetBodyByName(f"{side}_finger", gripper)
        for i, x in enumerate(PAD_GRID_X):
            for j, z in enumerate(PAD_GRID_Z):
                plant.RegisterCollisionGeometry(
                    finger, RigidTransform([x, sign * (PAD_SPHERE_RADIUS - 0.001), z]),
                    Sphere(PAD_SPHERE_RADIUS), f"{side}_pad_{i}{j}", _contact(config, config.pad_friction))


def _apply_collision_filters(plant, scene_graph, arm, gripper, table, pieces: list, spheres: list) -> None:
    """The robot never checks itself (its motions are planned collision-free), the base stands on
    the table, object pieces leave table contact to the hull spheres, spheres never touch each other."""
    robot_set = GeometrySet([g for m in (arm, gripper) for b in plant.GetBodyIndices(m)
                             for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))])
    table_ids = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("table_top", table))
    base_ids = [g for name in ("base_link", "shoulder_link")
                for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, arm))]
    manager = scene_graph.collision_filter_manager()
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(robot_set))
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(table_ids), GeometrySet(base_ids)))
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(table_ids), GeometrySet(pieces)))
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(spheres)))


def _apply_controllers(builder: DiagramBuilder, plant, arm, gripper, config: StationConfig) -> None:
    """Implicit PD (SAP) on every actuator, fed by ``arm_command`` and ``gripper_command``.

    Closing drives the finger target through the object (:meth:`GripperCommand.close`); the effort
    limit caps the force.  Through the coupler, each pad presses the object with half of it.
    """
    for index in plant.GetJointActuatorIndices(arm):
        plant.get_joint_actuator(index).set_controller_gains(PdControllerGains(p=config.arm_kp, d=config.arm_kd))
    for index in plant.GetJointActuatorIndices(gripper):
        actuator = plant.get_joint_actuator(index)
        actuator.set_controller_gains(PdControllerGains(p=FINGER_KP, d=FINGER_KD))
        actuator.set_effort_limit(config.grip_force)
    arm_command = builder.AddNamedSystem("arm_command", ArmTrajectorySource(Q_HOME))
    gripper_command = builder.AddNamedSystem("gripper_command", GripperCommand(
        0.14, squeeze_depth=config.grip_force / FINGER_KP + SQUEEZE_MARGIN))
    builder.Connect(arm_command.get_output_port(), plant.get_desired_state_input_port(arm))
    builder.Connect(gripper_command.get_output_port(), plant.get_desired_state_input_port(gripper))


def _set_default_state(plant, arm, gripper, body, X_WO: RigidTransform) -> None:
    """The arm at ``Q_HOME``, the gripper open (2 x 0.07 m), the object at ``X_WO``."""
    for name, q in zip(ARM_JOINTS, Q_HOME):
        plant.GetJointByName(name, arm).set_default_angle(q)
    for name in FINGER_JOINTS:
        plant.GetJointByName(name, gripper).set_default_translation(0.07)
    plant.SetDefaultFloatingBaseBodyPose(body, X_WO)


def _add_camera(builder: DiagramBuilder, plant, scene_graph, camera, X_WK: RigidTransform,
                config: StationConfig) -> tuple[RgbdSensor, ObjectCloudSegmenter]:
    """Depth camera on the ``camera`` body (at ``X_WK``) -> world-frame cloud -> crop to
    ``config.crop_min_W``..``crop_max_W``.

    Returns:
        (sensor, segmenter): the ``camera`` RgbdSensor and the ``segmenter`` whose output is
        the object's points in W.
    """
    cam = config.camera
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    info = CameraInfo(width=cam.width, height=cam.height, fov_y=np.deg2rad(cam.fov_y_deg))
    core = RenderCameraCore("vtk", info, ClippingRange(0.05, cam.depth_max + 0.5), RigidTransform())
    sensor = builder.AddNamedSystem("camera", RgbdSensor(
        plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("optical_frame", camera).index()), RigidTransform(),
        DepthRenderCamera(core, DepthRange(cam.depth_min, cam.depth_max))))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    to_cloud = builder.AddNamedSystem("depth_to_cloud", DepthImageToPointCloud(info, fields=BaseField.kXYZs))
    builder.Connect(sensor.depth_image_32F_output_port(), to_cloud.depth_image_input_port())
    pose = builder.AddNamedSystem("camera_pose", ConstantValueSource(AbstractValue.Make(X_WK)))
    builder.Connect(pose.get_output_port(), to_cloud.camera_pose_input_port())
    segmenter = builder.AddNamedSystem("segmenter", ObjectCloudSegmenter(config.crop_min_W, config.crop_max_W))
    builder.Connect(to_cloud.point_cloud_output_port(), segmenter.get_input_port())
    return sensor, segmenter


def _add_visualisation(builder: DiagramBuilder, scene_graph, meshcat) -> None:
    """A ``meshcat_visualizer`` publishing at 30 Hz."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

    params = MeshcatVisualizerParams()
    params.publish_period = 1.0 / 30.0
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params).set_name("meshcat_visualizer")


def _export_ports(builder: DiagramBuilder, plant, sensor: RgbdSensor, segmenter: ObjectCloudSegmenter,
                  prior: LeafSystem | None) -> None:
    """The diagram's outputs, in this order: object_cloud, [proposals], color_image, depth_image,
    plant_state."""
    builder.ExportOutput(segmenter.get_output_port(), "object_cloud")
    if prior is not None:
        builder.ExportOutput(prior.GetOutputPort("proposals"), "proposals")
    builder.ExportOutput(sensor.color_image_output_port(), "color_image")
    builder.ExportOutput(sensor.depth_image_32F_output_port(), "depth_image")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
