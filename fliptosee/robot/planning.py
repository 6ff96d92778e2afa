"""Feasibility of ranked support normals: grasp, IK at five stages, trajectories between them.

For a proposal n_C the object must turn by the minimal rotation taking its resting
normal onto g = [0, 0, -1] (Rodrigues, :func:`fliptosee.geometry.rotations.rotation_aligning`),
then by a free yaw about g, and land at a free table position; yaw and position are
sampled (:func:`placement_motion`).  The resting normal is the hull face nearest n_C
within eps that holds (:meth:`RegraspPlanner.resting_normal`): of the cumulative hull, or of
it completed down to the table; a proposal with none is infeasible.  Placing is by contact, not by drop: the object is
carried with that face parallel to the table and lowered until the face is
``place_gap`` (3 mm) above it, then released.  A planner on pinches of the part that
overhangs the table edge (``RegraspPlanner(edge=...)``) puts the object down at the edge again,
where it is, at evenly spaced yaws.  The motion is X_rel: the rigid transform that maps
the object's current pose to its placed pose, ``X_WO_placed = X_rel X_WO_now``, so a
grasp ``X_WT`` becomes ``X_rel X_WT`` at the place.

A regrasp is feasible iff some grasp has collision-free IK (pydrake
``InverseKinematics`` with a ``MinimumDistanceLowerBoundConstraint``, a seeded start
and ``ik_starts`` random restarts) at every stage -- pre-grasp, grasp, lift, pre-place,
place -- and ``KinematicTrajectoryOptimization`` finds collision-free paths from home to
the pre-grasp and between consecutive stages.  Collision geometry comes from what the robot has seen: the object
is the convex hull of the cumulative cloud, in one of two planning plants (built once
per step): ``free`` (object welded to W at a settable anchor) and ``carry`` (object
welded to the TCP at the grasp).  Frame poses are Context parameters, so moving the
anchor costs nothing.

An infeasible proposal names the constraint that failed (:data:`CONSTRAINTS`): no
antipodal pair within the stroke; every grasp collides with the table (or the object) at
the pick; no grasp keeps a reachable approach after the turn; every grasp collides with the table at
the place; IK finds no solution; the trajectory optimiser finds no collision-free path.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    ProximityProperties,
)
from pydrake.math import BsplineBasis, KnotVectorType, RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    InverseKinematics,
    MinimumDistanceLowerBoundConstraint,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import FixedOffsetFrame, SpatialInertia, UnitInertia
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.rotations import GRAVITY_W, angle_between, rot_z, rotation_aligning
from fliptosee.geometry.stable_faces import stable_faces
from fliptosee.robot.config import PlannerConfig
from fliptosee.robot.grasps import (
    NO_ANTIPODAL_PAIR,
    OBJECT_AT_PICK,
    TABLE_AT_PICK,
    TCP_OFFSET_G,
    Grasp,
    cloud_hull,
    gripper_above_table,
    hull_centroid,
)
from fliptosee.robot.models import ARM_JOINTS, FINGER_JOINTS, TABLE_URL
from fliptosee.robot.station import Q_HOME, Q_READY, TABLE_LINK_W, add_robot, convex_from_points

STAGES = ("pregrasp", "grasp", "lift", "preplace", "place")
ARM_VELOCITY_LIMIT = 1.0   # rad/s, planned speed (UR10e allows 2.1-3.1; slower is gentler on the grasp)
POSITION_TOL = 1e-3        # m, IK TCP position tolerance
ORIENTATION_TOL = np.deg2rad(1.0)
NO_REACH_AFTER_TURN = "no grasp keeps a reachable approach after the turn"
TABLE_AT_PLACE = "every grasp collides with the table at the place"
NO_IK = "IK finds no solution"
NO_PATH = "the trajectory optimiser finds no collision-free path"
NO_EDGE_GRASP = "no antipodal pair on the part beyond the table edge"
COM_OFF_EDGE = "every placement at the edge leaves the centre of mass beyond it"
# Objects put down on a hull face under PlannerConfig.min_support_area tip over (all 14 such steps
# in a probe); at the table edge that is off the table (the YCB plate, put down on its rim).
NARROW_AT_EDGE = "the face is too narrow to put down at the table edge: it would tip off"
CONSTRAINTS = (NO_ANTIPODAL_PAIR, TABLE_AT_PICK, OBJECT_AT_PICK, NO_REACH_AFTER_TURN,
               TABLE_AT_PLACE, NO_IK, NO_PATH, NO_EDGE_GRASP, COM_OFF_EDGE, NARROW_AT_EDGE)
# m, a push to the table edge leaves the hull's centroid this far inside it: with 2 cm, an 18 cm
# disc tipped off the edge at the end of its push (fliptosee.robot.push).  A placement at the
# edge, which keeps the object where the push left it, turned about its cloud's mean, must keep
# the centroid PLACE_COM_MARGIN inside.
EDGE_COM_MARGIN = 0.04
PLACE_COM_MARGIN = 0.01
# Hull faces of a scanned object merge at 3 deg, as the YCB dataset's stable faces do.
REST_FACE_COPLANAR_DEG = 3.0
# The placed face is the cumulative hull's stable face nearest the proposal (COM at the hull's
# centroid).  No gate on how far a face tilts before the object tips off it: a one-view hull
# misjudges that angle (the L block's end: -2 deg observed, 22 true; a padlock side 10 observed, 3
# true), and gating on it (>= 12 deg observed, or >= 20 completed down to the table) cut the
# sweep's executed steps from 60.3 to 25.0 % and its median coverage from 88.1 to 72.5 % for
# 100 % settled-as-predicted on what remained (BUILD-NOTES, robot/).


@dataclass
class PlanningPlant:
    """One planning plant (continuous, no dynamics) with its context and handles."""

    diagram: object
    plant: object
    context: object          # the plant's context (owned by diagram_context)
    diagram_context: object
    anchor: FixedOffsetFrame
    gripper_base: object     # the RG6 base frame G (the TCP is TCP_OFFSET_G along its +z)
    min_distance: MinimumDistanceLowerBoundConstraint
    finger_index: np.ndarray  # position indices of the two finger joints
    arm_index: np.ndarray

    def set_anchor(self, X_PA: np.ndarray) -> None:
        self.anchor.SetPoseInParentFrame(self.context, RigidTransform(X_PA))

    def full_q(self, q_arm: np.ndarray, half_opening: float) -> np.ndarray:
        q = np.zeros(self.plant.num_positions())
        q[self.arm_index] = q_arm
        q[self.finger_index] = half_opening
        return q

    def collision_free(self, q: np.ndarray, bound: float) -> bool:
        return bool(self.min_distance.CheckSatisfied(q, 1e-6)) if bound > 0 else True


def _build_planning_plant(hull_points_W: np.ndarray, carry: bool, min_distance: float) -> PlanningPlant:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    arm, gripper = add_robot(plant, parser)
    table = parser.AddModels(url=TABLE_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table_top", table), RigidTransform(TABLE_LINK_W))
    # Object frame P = W at the current placement: the hull is given in W coordinates.
    obj_instance = plant.AddModelInstance("object")
    body = plant.AddRigidBody("object", obj_instance, SpatialInertia(0.1, np.zeros(3), UnitInertia(1e-3, 1e-3, 1e-3)))
    shape = convex_from_points(hull_points_W, "planning_object")
    plant.RegisterCollisionGeometry(body, RigidTransform(), shape, "object", ProximityProperties())
    parent = plant.GetFrameByName("base_link", gripper) if carry else plant.world_frame()
    anchor = plant.AddFrame(FixedOffsetFrame("anchor", parent, RigidTransform()))
    plant.WeldFrames(anchor, body.body_frame())
    plant.Finalize()

    ids = {plant.get_body(b).name(): plant.GetCollisionGeometriesForBody(plant.get_body(b))
           for b in plant.GetBodyIndices(arm)}
    gripper_ids = [g for b in plant.GetBodyIndices(gripper) for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))]
    robot = GeometrySet([g for v in ids.values() for g in v] + gripper_ids)
    # Self-collision: only the wrist and gripper against the base, shoulder and upper arm.
    upper = GeometrySet(ids["base_link"] + ids["shoulder_link"] + ids["upper_arm_link"])
    lower = GeometrySet(ids["wrist_2_link"] + ids["wrist_3_link"] + gripper_ids)
    table_set = GeometrySet(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("table_top", table)))
    object_set = GeometrySet(plant.GetCollisionGeometriesForBody(body))
    manager = scene_graph.collision_filter_manager()
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(robot))
    manager.Apply(CollisionFilterDeclaration().AllowBetween(upper, lower))
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(table_set, GeometrySet(
        ids["base_link"] + ids["shoulder_link"])))
    # The fingers against the object are checked by the grasp filter (against the cloud and
    # the uncarved hull, which allows concave grasps); carried, the whole gripper holds it.
    fingers_ids = [g for n in ("left_finger", "right_finger")
                   for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(n, gripper))]
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(
        GeometrySet(gripper_ids if carry else fingers_ids), object_set))
    if carry:   # placed by contact: the carried object ends place_gap (< min_distance) above the table
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(object_set, table_set))
    diagram = builder.Build()
    diagram_context = diagram.CreateDefaultContext()
    context = plant.GetMyMutableContextFromRoot(diagram_context)
    constraint = MinimumDistanceLowerBoundConstraint(plant, min_distance, context, None, 0.02)
    fingers = np.array([plant.GetJointByName(n, gripper).position_start() for n in FINGER_JOINTS])
    arm_idx = np.array([plant.GetJointByName(n, arm).position_start() for n in ARM_JOINTS])
    return PlanningPlant(diagram, plant, context, diagram_context, anchor,
                         plant.GetFrameByName("base_link", gripper), constraint, fingers, arm_idx)


@dataclass
class PlanningScene:
    """The two planning plants of one step (object = hull of the cumulative cloud, in W now)."""

    free: PlanningPlant
    carry: PlanningPlant
    config: PlannerConfig

    @classmethod
    def build(cls, hull_points_W: np.ndarray, config: PlannerConfig) -> PlanningScene:
        return cls(_build_planning_plant(hull_points_W, False, config.min_distance),
                   _build_planning_plant(hull_points_W, True, config.min_distance), config)


def X_WG_for(X_WT: np.ndarray) -> RigidTransform:
    """Gripper base pose from a TCP pose (X_WG = X_WT X_TG)."""
    X_TG = np.eye(4)
    X_TG[2, 3] = -TCP_OFFSET_G
    return RigidTransform(X_WT @ X_TG)


def solve_ik(pp: PlanningPlant, X_WT: np.ndarray, half_opening: float, q_seed: np.ndarray,
             rng: np.random.Generator, starts: int, min_distance: float) -> np.ndarray | None:
    """Arm angles (6,) putting the TCP at ``X_WT`` collision-free, or None.

    The first try starts at ``q_seed``; then ``starts`` random restarts within +-90 deg of
    it.  A small cost toward ``q_seed`` keeps consecutive stages close together.
    """
    plant = pp.plant
    X_WG = X_WG_for(X_WT)
    for attempt in range(1 + starts):
        ik = InverseKinematics(plant, pp.context, with_joint_limits=True)
        q = ik.q()
        ik.AddPositionConstraint(pp.gripper_base, np.zeros(3), plant.world_frame(),
                                 X_WG.translation() - POSITION_TOL, X_WG.translation() + POSITION_TOL)
        ik.AddOrientationConstraint(pp.gripper_base, RotationMatrix(), plant.world_frame(), X_WG.rotation(),
                                    ORIENTATION_TOL)
        prog = ik.get_mutable_prog()
        for i in pp.finger_index:
            prog.AddBoundingBoxConstraint(half_opening, half_opening, q[i])
        q_nominal = pp.full_q(q_seed, half_opening)
        prog.AddQuadraticErrorCost(0.01 * np.eye(len(q_nominal)), q_nominal, q)
        if min_distance > 0:
            prog.AddConstraint(pp.min_distance, q)
        if attempt == 0:
            guess = q_nominal
        else:
            lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
            guess = pp.full_q(q_seed + rng.uniform(-np.pi / 2, np.pi / 2, 6), half_opening)
            guess = np.clip(guess, lo, hi)
        result = Solve(prog, guess)
        if result.is_success():
            return result.GetSolution(q)[pp.arm_index]
    return None


def plan_segment(pp: PlanningPlant, q_arm_start: np.ndarray, q_arm_end: np.ndarray, half_opening: float,
                 config: PlannerConfig) -> BsplineTrajectory | None:
    """Collision-free joint trajectory between two arm configurations (KTO), or None.

    First solved without collision constraints (from a straight-line guess); if any of
    3 x ``kto_collision_samples`` path samples is in collision, minimum-distance
    constraints are added at ``kto_collision_samples`` path points and it is re-solved.
    Times start at 0; start and end velocities are zero.
    """
    plant = pp.plant
    nq = plant.num_positions()
    q0, q1 = pp.full_q(q_arm_start, half_opening), pp.full_q(q_arm_end, half_opening)
    n_cp = config.kto_control_points
    duration = max(0.5, 1.2 * np.abs(q1 - q0).max() / ARM_VELOCITY_LIMIT)

    def guess_spline(points: np.ndarray, T: float) -> BsplineTrajectory:

        basis = BsplineBasis(4, n_cp, KnotVectorType.kClampedUniform, 0.0, T)
        return BsplineTrajectory(basis, [points[:, i:i + 1] for i in range(n_cp)])

    straight = np.linspace(q0, q1, n_cp).T
    guess = guess_spline(straight, duration)

    def solve(with_collisions: bool, initial: BsplineTrajectory):
        trajopt = KinematicTrajectoryOptimization(nq, n_cp, 4, initial.end_time())
        prog = trajopt.get_mutable_prog()
        lo, hi = plant.GetPositionLowerLimits().copy(), plant.GetPositionUpperLimits().copy()
        lo[pp.finger_index] = hi[pp.finger_index] = half_opening
        trajopt.AddPositionBounds(lo, hi)
        vmax = np.full(nq, ARM_VELOCITY_LIMIT)
        vmax[pp.finger_index] = 0.0
        trajopt.AddVelocityBounds(-vmax, vmax)
        trajopt.AddDurationConstraint(0.3, 10.0)
        trajopt.AddDurationCost(1.0)
        trajopt.AddPathLengthCost(1.0)
        trajopt.AddPathPositionConstraint(q0, q0, 0.0)
        trajopt.AddPathPositionConstraint(q1, q1, 1.0)
        trajopt.AddPathVelocityConstraint(np.zeros(nq), np.zeros(nq), 0.0)
        trajopt.AddPathVelocityConstraint(np.zeros(nq), np.zeros(nq), 1.0)
        if with_collisions:
            for s in np.linspace(0.0, 1.0, config.kto_collision_samples)[1:-1]:
                trajopt.AddPathPositionConstraint(pp.min_distance, float(s))
        trajopt.SetInitialGuess(initial)
        result = Solve(prog)
        return trajopt.ReconstructTrajectory(result) if result.is_success() else None

    def path_clear(traj: BsplineTrajectory) -> bool:
        ts = np.linspace(traj.start_time(), traj.end_time(), 3 * config.kto_collision_samples)
        return all(pp.collision_free(traj.value(t).ravel(), config.min_distance) for t in ts[1:-1])

    traj = solve(False, guess)
    if traj is not None and path_clear(traj):
        return traj
    traj = solve(True, traj if traj is not None else guess)
    if traj is not None and path_clear(traj):
        return traj
    return None


def arm_trajectory(traj: BsplineTrajectory, arm_index: np.ndarray, n: int = 40) -> PiecewisePolynomial:
    """The arm rows of a planned B-spline as a cubic Hermite PiecewisePolynomial (times from 0)."""
    ts = np.linspace(traj.start_time(), traj.end_time(), n)
    dtraj = traj.MakeDerivative()
    Q = np.column_stack([traj.value(t).ravel()[arm_index] for t in ts])
    V = np.column_stack([dtraj.value(t).ravel()[arm_index] for t in ts])
    V[:, 0] = V[:, -1] = 0.0
    return PiecewisePolynomial.CubicHermite(ts - ts[0], Q, V)


def placement_motion(cloud_W: np.ndarray, n_C: np.ndarray, yaw: float, xy: np.ndarray,
                     clearance: float) -> np.ndarray:
    """X_rel (4, 4): rotate the object so ``n_C`` points along g, yaw it, set it down at ``xy``.

    The rotation is about the cloud centroid; the placed cloud's lowest point is
    ``clearance`` above the table (the unseen underside is bounded by the hull of
    what has been seen, so this is an estimate).  With ``n_C`` a hull face's normal,
    that face is then parallel to the table at height ``clearance``.

    Args:
        cloud_W: (N, 3) the (cumulative) object cloud at its current pose, in W (m).
        n_C: (3,) unit support normal in the world-aligned observation frame.
    """
    R = rot_z(yaw) @ rotation_aligning(np.asarray(n_C, float), GRAVITY_W)
    c = cloud_W.mean(axis=0)
    rotated = (cloud_W - c) @ R.T
    p_new = np.array([xy[0], xy[1], clearance - rotated[:, 2].min()])
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p_new - R @ c
    return X


def _up(X_WT: np.ndarray, dz: float) -> np.ndarray:
    X = X_WT.copy()
    X[2, 3] += dz
    return X


def _back(X_WT: np.ndarray, d: float) -> np.ndarray:
    X = X_WT.copy()
    X[:3, 3] -= d * X[:3, 2]
    return X


@dataclass
class RegraspPlan:
    """A feasible regrasp: the grasp, the predicted object motion and the joint plan.

    Attributes:
        X_rel: (4, 4) predicted object motion in W (placed = X_rel @ now).
        yaw, xy: the sampled placement.  visibility: its objective value (m^2).
        q: arm angles (6,) per stage.  segments: (name, PiecewisePolynomial, opening (m)).
        n_rest_C: (3,) the normal it is predicted to rest on (a hull face's, or the proposal's).
        on_hull_face: whether ``n_rest_C`` is a stable face of the cumulative hull.
        support_area: that face's area (m^2; 0 when it is none).
        from_home: the path from ``Q_HOME`` to the pre-grasp, found by the check (a plan
            executed from home follows it rather than planning that leg again).
    """

    grasp: Grasp
    X_rel: np.ndarray
    yaw: float
    xy: np.ndarray
    visibility: float
    q: dict = field(default_factory=dict)
    segments: list = field(default_factory=list)
    n_rest_C: np.ndarray | None = None
    on_hull_face: bool = False
    support_area: float = 0.0
    from_home: object | None = None


@dataclass
class Feasibility:
    """Verdict on one proposal: ``feasible`` with a ``plan``, or the ``reason`` it is not.

    ``constraint`` is the failed one of :data:`CONSTRAINTS` ("" when feasible); ``reason``
    is it with the details (which stages or segments failed, how often).
    """

    proposal: object
    feasible: bool
    reason: str
    plan: RegraspPlan | None = None
    seconds: float = 0.0
    attempts: int = 0
    constraint: str = ""


def resting_faces(points_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) outward normals (W) and (F,) areas (m^2) of the stable faces of the hull of
    ``points_W`` (N, 3), its COM at the hull's centroid (none when the centroid is on the hull's
    boundary).

    Raises:
        ValueError: a flat or degenerate point set (no convex hull).
    """
    hull = cloud_hull(points_W, "RegraspPlanner")
    try:
        faces = stable_faces(hull.points[hull.vertices] - hull_centroid(hull), coplanar_tol_deg=REST_FACE_COPLANAR_DEG)
    except ValueError:   # the COM estimate on the hull's boundary: no face is known stable
        faces = []
    stable = [f for f in faces if f.stable]
    return np.array([f.normal_O for f in stable]).reshape(-1, 3), np.array([f.area for f in stable])


class RegraspPlanner:
    """Checks ranked proposals against one step's planning scene; caches pick-side work per grasp."""

    def __init__(self, scene: PlanningScene, cloud_W: np.ndarray, grasps: list[Grasp], rng: np.random.Generator,
                 no_grasp_reason: str = NO_ANTIPODAL_PAIR, edge=None):
        """``no_grasp_reason``: the constraint that left ``grasps`` empty (``GraspSearch.failure``).

        ``edge``: a :class:`fliptosee.robot.push.TableEdge` the grasps pinch the overhang of
        (:func:`fliptosee.robot.push.edge_grasps`).  One finger is below the object there, so
        it can only be put down at the edge again: every placement keeps the object's centroid
        where it is, at ``config.edge_yaw_samples`` evenly spaced yaws, with the gripper clear
        of the table (``edge.clears``) and the centre of mass inside the edge, on a hull face of
        at least ``config.min_support_area`` (:data:`NARROW_AT_EDGE`).  None: placements
        anywhere in the place region, the gripper above the table."""
        self.scene, self.cloud_W, self.grasps, self.rng = scene, np.asarray(cloud_W, float), grasps, rng
        self.config = scene.config
        self.no_grasp_reason = no_grasp_reason
        self.edge = edge
        self._pick: dict[int, tuple | None] = {}
        self.rest_normals, self.rest_areas = resting_faces(self.cloud_W)
        self._com = None if edge is None else hull_centroid(cloud_hull(self.cloud_W, "RegraspPlanner"))

    def lift_height(self, g: Grasp) -> float:
        """How high (m) grasp ``g`` lifts the object before the turn, and holds it above the place.

        The carry plant does not check the object against the table (it is placed by contact),
        so the turn must happen clear of it: ``config.lift_height`` above a grasp near the
        middle, and above an edge grasp (which holds the object at one end) as much again as
        the object reaches from the grasp, or a plate swung over would strike the table."""
        if self.edge is None:
            return self.config.lift_height
        return self.config.lift_height + float(np.linalg.norm(self.cloud_W - g.X_WT[:3, 3], axis=1).max())

    def resting_normal(self, n_C: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """The normal the object rests on when ``n_C`` (3,) is turned down, whether it is a hull
        face, and that face's area (m^2; 0 for none): the cumulative hull's stable face nearest
        ``n_C`` within eps, else ``n_C`` itself."""
        n_C = np.asarray(n_C, float)
        if len(self.rest_normals):
            angles = np.array([angle_between(n_C, n) for n in self.rest_normals])
            k = int(np.argmin(angles))
            if angles[k] <= EPS_RAD:
                return self.rest_normals[k], True, float(self.rest_areas[k])
        return n_C, False, 0.0

    def _pick_side(self, gi: int):
        """(q per pick stage, segments, path from home) for grasp ``gi``, or (constraint, stage); cached.

        The path from ``Q_HOME`` (where every step starts) to the pre-grasp is part of the
        check: without it, 7 of the sweep's 68 steps spent a try on a plan whose pre-grasp
        the arm could not reach from home."""
        if gi in self._pick:
            return self._pick[gi]
        cfg, g = self.config, self.grasps[gi]
        free, carry = self.scene.free, self.scene.carry
        free.set_anchor(np.eye(4))
        X_grasp = g.X_WT
        X_pre = _back(X_grasp, cfg.pregrasp_distance)
        X_lift = _up(X_grasp, self.lift_height(g))
        X_WG = X_WG_for(X_grasp).GetAsMatrix4()
        carry.set_anchor(np.linalg.inv(X_WG))   # X_GP with P = W at the current placement
        open_half, closed_half = g.opening / 2, max(g.width / 2 - 0.002, 0.0)
        out = None
        q_pre = solve_ik(free, X_pre, open_half, Q_READY, self.rng, cfg.ik_starts, cfg.min_distance)
        from_home = plan_segment(free, Q_HOME, q_pre, open_half, cfg) if q_pre is not None else None
        if q_pre is None:
            out = (NO_IK, "pregrasp")
        elif from_home is None:
            out = (NO_PATH, "home->pregrasp")
        else:
            q_grasp = solve_ik(free, X_grasp, open_half, q_pre, self.rng, cfg.ik_starts, cfg.min_distance)
            if q_grasp is None:
                out = (NO_IK, "grasp")
            else:
                q_lift = solve_ik(carry, X_lift, closed_half, q_grasp, self.rng, cfg.ik_starts, cfg.min_distance)
                if q_lift is None:
                    out = (NO_IK, "lift")
                else:
                    s1 = plan_segment(free, q_pre, q_grasp, open_half, cfg)
                    free.set_anchor(far_away())   # the lifted object moves with the gripper
                    s2 = plan_segment(free, q_grasp, q_lift, closed_half, cfg) if s1 is not None else None
                    free.set_anchor(np.eye(4))
                    if s1 is None:
                        out = (NO_PATH, "pregrasp->grasp")
                    elif s2 is None:
                        out = (NO_PATH, "grasp->lift")
                    else:
                        out = ({"pregrasp": q_pre, "grasp": q_grasp, "lift": q_lift},
                               [("approach", s1, g.opening), ("lift", s2, g.width)], from_home)
        self._pick[gi] = out
        return out

    def check(self, proposal, visibility: Callable[[np.ndarray], float] | None = None) -> Feasibility:
        """Feasibility of one proposal (anything with ``normal_C``)."""
        t0 = time.perf_counter()
        cfg = self.config
        if not self.grasps:
            return Feasibility(proposal, False, self.no_grasp_reason, constraint=self.no_grasp_reason)
        n_rest, on_face, support_area = self.resting_normal(proposal.normal_C)
        if self.edge is not None and support_area < cfg.min_support_area:
            return Feasibility(proposal, False, NARROW_AT_EDGE, seconds=time.perf_counter() - t0,
                               constraint=NARROW_AT_EDGE)
        cos_limit = np.cos(np.deg2rad(cfg.approach_limit_deg))
        lo, hi = np.asarray(cfg.place_region_min), np.asarray(cfg.place_region_max)
        if self.edge is None:
            poses = [(float(self.rng.uniform(-np.pi, np.pi)), self.rng.uniform(lo, hi))
                     for _ in range(cfg.placement_samples)]
            clear = gripper_above_table
        else:
            here = self.cloud_W.mean(axis=0)[:2]
            poses = [(float(yaw), here) for yaw in np.linspace(-np.pi, np.pi, cfg.edge_yaw_samples, endpoint=False)]
            clear = self.edge.clears
        placements = []
        for yaw, xy in poses:
            X_rel = placement_motion(self.cloud_W, n_rest, yaw, xy, cfg.place_gap)
            if self.edge is not None and self.edge.beyond(X_rel[:3, :3] @ self._com + X_rel[:3, 3]) > -PLACE_COM_MARGIN:
                continue
            placements.append((visibility(X_rel) if visibility else 0.0, yaw, xy, X_rel))
        if not placements:
            return Feasibility(proposal, False, COM_OFF_EDGE, seconds=time.perf_counter() - t0, constraint=COM_OFF_EDGE)
        placements.sort(key=lambda p: -p[0])
        # Grasps whose approach is still within the limit after the turn (yaw keeps the angle).
        R = placements[0][3][:3, :3]
        usable = [i for i, g in enumerate(self.grasps) if -(R @ g.approach_W)[2] >= cos_limit - 1e-9]
        if not usable:
            return Feasibility(proposal, False, NO_REACH_AFTER_TURN, seconds=time.perf_counter() - t0,
                               constraint=NO_REACH_AFTER_TURN)
        failures: list[tuple[str, str]] = []   # (constraint, stage or segment) per failed attempt
        attempts = 0
        carry = self.scene.carry
        for vis, yaw, xy, X_rel in placements:
            for gi in usable:
                g = self.grasps[gi]
                X_place = X_rel @ g.X_WT
                if not clear(X_place, g.opening):
                    continue
                if attempts >= cfg.max_attempts:
                    break
                attempts += 1
                pick = self._pick_side(gi)
                if isinstance(pick[0], str):
                    failures.append(pick)
                    continue
                q_pick, segs, from_home = pick
                carry.set_anchor(np.linalg.inv(X_WG_for(g.X_WT).GetAsMatrix4()))
                closed_half = max(g.width / 2 - 0.002, 0.0)
                X_pre = _up(X_place, self.lift_height(g))
                q_pre = solve_ik(carry, X_pre, closed_half, q_pick["lift"], self.rng, cfg.ik_starts, cfg.min_distance)
                if q_pre is None:
                    failures.append((NO_IK, "preplace"))
                    continue
                q_place = solve_ik(carry, X_place, closed_half, q_pre, self.rng, cfg.ik_starts, cfg.min_distance)
                if q_place is None:
                    failures.append((NO_IK, "place"))
                    continue
                s3 = plan_segment(carry, q_pick["lift"], q_pre, closed_half, cfg)
                if s3 is None:
                    failures.append((NO_PATH, "lift->preplace"))
                    continue
                s4 = plan_segment(carry, q_pre, q_place, closed_half, cfg)
                if s4 is None:
                    failures.append((NO_PATH, "preplace->place"))
                    continue
                plan = RegraspPlan(g, X_rel, yaw, np.asarray(xy), vis,
                                   {**q_pick, "preplace": q_pre, "place": q_place},
                                   segs + [("carry", s3, g.width), ("lower", s4, g.width)], n_rest, on_face,
                                   support_area, from_home)
                return Feasibility(proposal, True, "ok", plan, time.perf_counter() - t0, attempts)
            if attempts >= cfg.max_attempts:
                break
        constraint, reason = failure_reason(failures)
        return Feasibility(proposal, False, reason, None, time.perf_counter() - t0, attempts, constraint)

    def retreat(self, plan: RegraspPlan) -> list:
        """Segments after the place: back off along the approach, rise ``lift_height``, go home
        (best effort; the placed object stays an obstacle throughout).  When backing off finds no
        path, the gripper rises straight up from the place instead (the open fingers slide up
        along the faces they held).

        The rise matters for side grasps: backed off sideways, the open fingers (which the free
        plant does not check against the object) would otherwise swing home past it.  Without
        either, the move home (:meth:`Explorer.go_home`) sweeps through the placed object: that
        knocked a duplo brick onto another face.
        """
        cfg, free = self.config, self.scene.free
        free.set_anchor(plan.X_rel)
        g = plan.grasp
        X_place = plan.X_rel @ g.X_WT
        X_back = _back(X_place, cfg.pregrasp_distance)
        half = g.opening / 2
        segments = []
        for route in ((("retreat", X_back), ("rise", _up(X_back, cfg.lift_height))),
                      (("rise", _up(X_place, cfg.lift_height)),)):
            segments, q_from = [], plan.q["place"]
            for name, X in route:
                q = solve_ik(free, X, half, q_from, self.rng, cfg.ik_starts, cfg.min_distance)
                s = plan_segment(free, q_from, q, half, cfg) if q is not None else None
                if s is None:
                    break
                segments.append((name, s, g.opening))
                q_from = q
            else:
                home = plan_segment(free, q_from, Q_HOME, half, cfg)
                if home is not None:
                    segments.append(("home", home, g.opening))
                break
        free.set_anchor(np.eye(4))
        return segments

    def approach_from(self, q_now: np.ndarray, plan: RegraspPlan):
        """Segment from the current arm pose to the plan's pre-grasp (the checked one from home), or None."""
        if plan.from_home is not None and np.abs(np.asarray(q_now) - Q_HOME).max() < 1e-2:
            return plan.from_home
        free = self.scene.free
        free.set_anchor(np.eye(4))
        return plan_segment(free, q_now, plan.q["pregrasp"], plan.grasp.opening / 2, self.config)


def failure_reason(failures: list[tuple[str, str]]) -> tuple[str, str]:
    """(constraint, reason) of a proposal from its failed attempts [(constraint, stage)]:
    the most frequent constraint, with its stages and counts; none attempted means every
    usable grasp hit the table at the place."""
    if not failures:
        return TABLE_AT_PLACE, TABLE_AT_PLACE
    constraints = [c for c, _ in failures]
    constraint = max(dict.fromkeys(constraints), key=constraints.count)
    stages = [stage for c, stage in failures if c == constraint]
    detail = ", ".join(f"{stage} x{stages.count(stage)}" for stage in dict.fromkeys(stages))
    return constraint, f"{constraint} ({detail})"


def far_away() -> np.ndarray:
    """(4, 4) an anchor 50 m below the table: parks a planning plant's object out of reach,
    so that plant plans for the arm alone (a lift, a move home)."""
    X = np.eye(4)
    X[:3, 3] = [0.0, 0.0, -50.0]
    return X
