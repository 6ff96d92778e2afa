"""Pre-grasp sliding: push an object across the table until it overhangs the edge, then pinch
the overhang.

A parallel-jaw gripper cannot turn a plate over from the middle of the table (its lower finger
would go into the table), but it can pinch the part that overhangs an edge.  :func:`plan_push`
plans the straight push that makes the overhang, :func:`plan_push_motion` the arm's motion,
:func:`execute_push` runs it in the station, and :func:`edge_grasps` finds the pinches.

The edge (:func:`station_edge`) is the table top's -y side, y = -0.30 m in W
(``station.TABLE_TOP_W``, from ``drake_models/table.sdf``): within the arm's reach and at the
margin of the camera's view, inside ``StationConfig.crop_min_W`` (y >= -0.40).  The object at the
edge is observed and registered there, but its overhang barely (of a disc's 1738 points there,
6 lay beyond the edge): the pinch is planned on the cumulative cloud.  The push runs
perpendicular to it, along its outward normal d, on the line through the estimated centre of
mass (the volume centroid of the hull of the cloud completed down to the table, as the
planner's resting faces use), until the hull reaches ``PlannerConfig.push_overhang`` beyond the
edge, or less where that would leave the centre of mass under
:data:`~fliptosee.robot.planning.EDGE_COM_MARGIN` inside it.
An object so small that no overhang keeps that margin is not pushed (:data:`FALLS_OFF_EDGE`).
The overhang must be deep and the margin wide: pinched 9 mm from its rim (a 4 cm overhang),
the YCB plate slipped out of the pads when turned, and pinched over 7 cm it turned over; with a
2 cm margin, an 18 cm disc tipped over the edge at the end of its push (it stands on the spheres
at its hull vertices, the station's limit below), with 4 cm it did not.

Known limit of the station, not of the plan: the object touches the table only through spheres
at its hull vertices (``station.OBJECT_CONTACT_POINTS``), so a face spanning the edge has no
support between them.  A box whose leading corners pass the edge tips into the table there
(a 12 x 12 x 2 cm box at 4 cm overhang fell, its COM 2 cm inside the edge); a disc or a scan
keeps rim vertices on the table and stays.

The pusher is the closed RG6 (opening 0), leaning ``push_tilt_deg`` from vertical with its
fingertips leading, its fingers' leading bottom edge (32 mm across d) at ``push_height`` above
the table, starting :data:`PUSH_GAP` behind the object.  Its frame T:
x_T = cos(tilt) d + sin(tilt) z_W, z_T = -cos(tilt) z_W + sin(tilt) d (the approach, down and
forward), y_T = z_T x x_T.  Where it first touches the object is found by sweeping the RG6 box
model (``grasps.gripper_boxes_T``) along d through samples of the completed hull.

No tipping (quasi-static, rigid, the object translating with the pusher): with support
friction mu (object on table, Drake's combination of ``StationConfig.friction`` and the
table's), the base friction mu m g acts in the table plane, so about the leading edge of the
support region the pusher's moment F h must stay below gravity's m g a:

    mu h + (A / g) |h_com - h| <= TIP_MARGIN * a

where h is the highest point of the pusher's first contact above the table, a the distance
along d from the COM's projection to the support region's leading boundary (the completed
hull's footprint, or the table edge once the object overhangs it, whichever is nearer), A the
push profile's peak acceleration (the inertial term, m A at the COM height h_com) and
``TIP_MARGIN`` < 1 absorbs the errors of the COM and footprint estimates.  The pusher moves
horizontally, so its friction on the object has no vertical component.  A push that breaks the
condition is refused (:data:`TIPS_WHEN_PUSHED`).
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
from scipy.spatial import ConvexHull

from fliptosee.robot.config import PlannerConfig, StationConfig
from fliptosee.robot.grasps import (
    TABLE_CLEARANCE,
    TCP_OFFSET_G,
    Grasp,
    antipodal_grasps,
    box_corners_W,
    cloud_hull,
    gripper_boxes_T,
    gripper_hits_points,
    hull_centroid,
    sample_hull_surface,
)
from fliptosee.robot.planning import EDGE_COM_MARGIN, NO_IK, NO_PATH, arm_trajectory, plan_segment, solve_ik
from fliptosee.robot.station import Q_HOME, Q_READY, TABLE_FRICTION, TABLE_TOP_W

GRAVITY = 9.81             # m/s^2
PUSH_GAP = 0.01            # m, the pusher starts this far behind the object along the push
WAYPOINT_STEP = 0.02       # m, pusher travel between IK waypoints (joint-space spline between)
CONTACT_BAND = 0.001       # m, hull samples hit within this of the first contact form the patch
TIP_MARGIN = 0.8           # the tipping moment may use this share of the restoring one
HULL_SAMPLES = 3000        # completed-hull surface samples for the contact sweep
MAX_WAYPOINT_JUMP = 0.3    # rad, largest joint change between push waypoints (no branch flips)
OVERHANG_TOL = 0.005       # m, an object within this of its planned overhang is not pushed again

ALREADY_OVERHANGS = "the object already overhangs the edge by the planned amount"
FALLS_OFF_EDGE = "no overhang keeps the centre of mass inside the edge"
TIPS_WHEN_PUSHED = "the push would tip the object"
PUSHER_MISSES = "the object is lower than the pusher's contact (push_height)"
PUSHER_AT_TABLE = "the pusher would touch the table (push_height too low for push_tilt_deg)"
PUSHER_HITS_OBJECT = "the pusher meets the object on its way down"


@dataclass(frozen=True)
class TableEdge:
    """A straight table edge: points p of W with ``normal_W . p > offset`` lie beyond it.

    Attributes:
        normal_W: (3,) horizontal unit outward normal.  offset: the edge's distance along it (m).
    """

    normal_W: np.ndarray
    offset: float

    def beyond(self, points_W: np.ndarray) -> np.ndarray:
        """(N,) how far each point (N, 3) lies beyond the edge (m; negative: over the table)."""
        return np.asarray(points_W, float) @ self.normal_W - self.offset

    def clears(self, X_WT: np.ndarray, opening: float, clearance: float = TABLE_CLEARANCE) -> bool:
        """Whether every RG6 box (``grasps.gripper_boxes_T``) at TCP pose ``X_WT`` (4, 4) and
        ``opening`` (m) is ``clearance`` (m) above the table top or beyond the edge: either
        plane separates the box from the table slab (conservative: a box clear of the slab
        otherwise, below it or past another edge, counts as touching)."""
        corners = box_corners_W(X_WT, opening).reshape(-1, 8, 3)
        above = corners[:, :, 2].min(axis=1) >= clearance
        past = self.beyond(corners.reshape(-1, 3)).reshape(-1, 8).min(axis=1) >= clearance
        return bool(np.all(above | past))


def station_edge() -> TableEdge:
    """The station table's -y edge, the one pushes go to (``station.TABLE_TOP_W``)."""
    return TableEdge(np.array([0.0, -1.0, 0.0]), -TABLE_TOP_W[0][1])


def support_friction(config: StationConfig) -> float:
    """Object-table Coulomb friction as Drake combines it: 2 mu_o mu_t / (mu_o + mu_t)."""
    return 2.0 * config.friction * TABLE_FRICTION / (config.friction + TABLE_FRICTION)


def completed_points(cloud_W: np.ndarray) -> np.ndarray:
    """(2N, 3) the cloud (N, 3) and its projection onto the table (z = 0): the hull of these is
    the object's hull completed down to the table it rests on (its unseen underside)."""
    cloud_W = np.asarray(cloud_W, float)
    return np.concatenate([cloud_W, cloud_W * [1.0, 1.0, 0.0]])


@dataclass
class PushPlan:
    """A planned push (``refused`` empty) or the reason it is refused.

    Attributes:
        direction_W: (3,) unit push direction d.  X_start: (4, 4) pusher TCP pose at the start.
        travel: pusher travel (m).  object_travel: the object's predicted travel (m).
        duration: push time (s).  contact_W: (3,) centre of the first contact patch.
        contact_height: h (m).  lever: a (m).  com_W: (3,) the COM estimate.
        overhang_before, overhang: the hull's reach beyond the edge before and after (m).
        mu: support friction used.  tipping_ratio: (mu h + A/g |h_com - h|) / a.
    """

    refused: str = ""
    direction_W: np.ndarray | None = None
    X_start: np.ndarray | None = None
    travel: float = 0.0
    object_travel: float = 0.0
    duration: float = 0.0
    contact_W: np.ndarray | None = None
    contact_height: float = 0.0
    lever: float = 0.0
    com_W: np.ndarray | None = None
    overhang_before: float = 0.0
    overhang: float = 0.0
    mu: float = 0.0
    tipping_ratio: float = 0.0

    @property
    def X_rel(self) -> np.ndarray:
        """(4, 4) the object's predicted motion in W (a translation along d)."""
        X = np.eye(4)
        X[:3, 3] = self.object_travel * self.direction_W
        return X


def pusher_pose(p_lead_W: np.ndarray, d_W: np.ndarray, tilt: float) -> np.ndarray:
    """(4, 4) TCP pose X_WT of the closed RG6 whose fingers' leading bottom edge is centred at
    ``p_lead_W`` (3,), pushing along horizontal unit ``d_W`` (3,), leaning ``tilt`` (rad)."""
    z_W = np.array([0.0, 0.0, 1.0])
    x = np.cos(tilt) * d_W + np.sin(tilt) * z_W
    z = -np.cos(tilt) * z_W + np.sin(tilt) * d_W
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    X[:3, 3] = p_lead_W - X[:3, :3] @ _lead_T()
    return X


def _lead_T() -> np.ndarray:
    """(3,) the centre of the closed fingers' leading bottom edge in T (front face, tip)."""
    c, h = gripper_boxes_T(0.0)[2]
    return np.array([c[0] + h[0], 0.0, c[2] + h[2]])


def sweep_distance(X_WT: np.ndarray, d_W: np.ndarray, points_W: np.ndarray, opening: float = 0.0) -> np.ndarray:
    """(N,) how far the gripper (its box model at ``opening``) travels along ``d_W`` (3,) before
    it touches each point (N, 3): 0 for a point inside a box now, inf for one it never meets."""
    R, p = X_WT[:3, :3], X_WT[:3, 3]
    q = (np.asarray(points_W, float) - p) @ R
    u = R.T @ d_W
    best = np.full(len(q), np.inf)
    for c, h in gripper_boxes_T(opening):
        lo = np.full(len(q), -np.inf)
        hi = np.full(len(q), np.inf)
        for i in range(3):
            rel = q[:, i] - c[i]
            if abs(u[i]) < 1e-12:
                outside = np.abs(rel) > h[i]
                lo[outside], hi[outside] = np.inf, -np.inf
                continue
            a, b = (rel - h[i]) / u[i], (rel + h[i]) / u[i]
            lo = np.maximum(lo, np.minimum(a, b))
            hi = np.minimum(hi, np.maximum(a, b))
        hit = (lo <= hi) & (hi >= 0.0)
        best[hit] = np.minimum(best[hit], np.maximum(lo[hit], 0.0))
    return best


def _ray_exit_2d(points_xy: np.ndarray, origin: np.ndarray, u: np.ndarray) -> float:
    """Distance along unit ``u`` (2,) from ``origin`` (2,) to where the ray leaves the 2-D hull of
    ``points_xy`` (N, 2); 0 when ``origin`` is outside it."""
    eq = ConvexHull(points_xy).equations
    side = eq[:, :2] @ origin + eq[:, 2]
    if np.any(side > 0):
        return 0.0
    nu = eq[:, :2] @ u
    return float(np.min(-side[nu > 1e-12] / nu[nu > 1e-12]))


def plan_push(cloud_W: np.ndarray, config: PlannerConfig, mu: float, rng: np.random.Generator,
              edge: TableEdge | None = None) -> PushPlan:
    """The push that slides the object resting on the table until it overhangs ``edge`` by
    ``config.push_overhang`` (or less, keeping :data:`~fliptosee.robot.planning.EDGE_COM_MARGIN`),
    or its refusal (the module docstring states the condition).

    Args:
        cloud_W: (N, 3) the (cumulative) object cloud at its current pose in W (m).
        config: ``push_*`` fields, ``min_distance`` (the pusher's lowest point stays 1 mm above
            it: the IK tolerance), ``pregrasp_distance`` (the descent checked for contact).
        mu: support friction (:func:`support_friction`).  rng: hull sampling.
        edge: default :func:`station_edge`.
    Raises:
        ValueError: a flat or degenerate cloud (no hull).
    """
    edge = station_edge() if edge is None else edge
    d = np.asarray(edge.normal_W, float)
    points = completed_points(cloud_W)
    hull = cloud_hull(points, "plan_push")
    samples = np.concatenate([points[hull.vertices], sample_hull_surface(hull, HULL_SAMPLES, rng)[0]])
    com = hull_centroid(hull)
    plan = PushPlan(direction_W=d, com_W=com, mu=mu, overhang_before=float(edge.beyond(samples).max()))
    h = config.push_height
    if samples[:, 2].max() < h + 0.002:
        plan.refused = f"{PUSHER_MISSES}: it stands {1e3 * samples[:, 2].max():.1f} mm, the contact {1e3 * h:.1f} mm"
        return plan
    reach = plan.overhang_before - float(edge.beyond(com[None])[0])   # COM to the leading boundary, along d
    overhang = min(config.push_overhang, reach - EDGE_COM_MARGIN)
    if overhang <= 0.0:
        plan.refused = (f"{FALLS_OFF_EDGE}: the object reaches {1e3 * reach:.1f} mm ahead of it, "
                        f"under the {1e3 * EDGE_COM_MARGIN:.0f} mm margin")
        return plan
    object_travel = overhang - plan.overhang_before
    if object_travel <= OVERHANG_TOL:
        plan.refused = f"{ALREADY_OVERHANGS} ({1e3 * plan.overhang_before:.1f} mm, planned {1e3 * overhang:.1f})"
        return plan
    trailing = float(((samples - com) @ d).min())
    p_lead = np.array([com[0], com[1], h]) + (trailing - PUSH_GAP) * d
    X_start = pusher_pose(p_lead, d, np.deg2rad(config.push_tilt_deg))
    lowest = float(box_corners_W(X_start, 0.0)[:, 2].min())
    if lowest < config.min_distance + 0.001:
        plan.refused = f"{PUSHER_AT_TABLE}: its lowest point {1e3 * lowest:.1f} mm above the table"
        return plan
    X_pre = X_start.copy()
    for back in np.linspace(0.0, config.pregrasp_distance, 5):
        X_pre[:3, 3] = X_start[:3, 3] - back * X_start[:3, 2]
        if gripper_hits_points(X_pre, 0.0, samples):
            plan.refused = PUSHER_HITS_OBJECT
            return plan
    s = sweep_distance(X_start, d, samples)
    s_hit = float(s.min())
    if not np.isfinite(s_hit):
        plan.refused = f"{PUSHER_MISSES}: the sweep along the push meets no hull point"
        return plan
    patch = samples[s <= s_hit + CONTACT_BAND]
    plan.contact_W, plan.contact_height = patch.mean(axis=0), float(patch[:, 2].max())
    plan.X_start, plan.object_travel, plan.overhang = X_start, float(object_travel), float(overhang)
    plan.travel = s_hit + plan.object_travel
    plan.duration = 1.5 * plan.travel / config.push_speed   # smooth step: peak speed 1.5 travel / T
    peak_acceleration = 6.0 * plan.travel / plan.duration ** 2
    com_inside = reach - overhang   # the final COM's distance inside the edge (>= EDGE_COM_MARGIN)
    footprint = samples[samples[:, 2] <= 1e-9, :2]
    plan.lever = min(_ray_exit_2d(footprint, com[:2], d[:2]), com_inside)
    moment = mu * plan.contact_height + peak_acceleration / GRAVITY * abs(com[2] - plan.contact_height)
    plan.tipping_ratio = moment / max(plan.lever, 1e-9)
    if plan.tipping_ratio > TIP_MARGIN:
        plan.refused = (f"{TIPS_WHEN_PUSHED}: mu h = {mu:.2f} x {1e3 * plan.contact_height:.1f} mm (+ inertia) "
                        f"is {plan.tipping_ratio:.2f} of the lever a = {1e3 * plan.lever:.1f} mm "
                        f"(at most {TIP_MARGIN})")
    return plan


def _backed_off(X_WT: np.ndarray, distance: float) -> np.ndarray:
    X = X_WT.copy()
    X[:3, 3] -= distance * X[:3, 2]
    return X


def _translated(X: np.ndarray, offset_W: np.ndarray) -> np.ndarray:
    X = X.copy()
    X[:3, 3] += offset_W
    return X


def _tcp_ik(pp, X_WT: np.ndarray, q_seed: np.ndarray, rng: np.random.Generator, cfg: PlannerConfig):
    """``solve_ik`` for the closed gripper, then once more with the target shifted by the TCP's
    error: its 1 deg orientation tolerance at the flange moves the TCP up to 0.215 sin 1 deg =
    3.8 mm, enough to push a disc off its line (measured 3 mm, then 4.7 mm of drift)."""
    q = solve_ik(pp, X_WT, 0.0, q_seed, rng, cfg.ik_starts, cfg.min_distance)
    if q is None:
        return None
    pp.plant.SetPositions(pp.context, pp.full_q(q, 0.0))
    p_WT = pp.plant.CalcRelativeTransform(pp.context, pp.plant.world_frame(), pp.gripper_base) @ [0, 0, TCP_OFFSET_G]
    corrected = solve_ik(pp, _translated(X_WT, X_WT[:3, 3] - p_WT), 0.0, q, rng, cfg.ik_starts, cfg.min_distance)
    return q if corrected is None else corrected


def plan_push_motion(scene, plan: PushPlan, q_now: np.ndarray, config: PlannerConfig,
                     rng: np.random.Generator) -> tuple[list, str]:
    """The arm's motion for a feasible ``plan``: (segments, "") or ([], the failed constraint).

    Segments (name, PiecewisePolynomial of the 6 arm angles, times from 0): ``approach`` (from
    ``q_now`` to ``pregrasp_distance`` back along the pusher's approach), ``descend``, ``push``
    (collision-free IK at waypoints every :data:`WAYPOINT_STEP` along the straight push, the
    object's hull moved with the pusher, joined by a cubic spline timed by the smooth-step
    profile), ``retreat`` (back along the approach) and ``home``.  The gripper is closed
    (opening 0) throughout.

    Args:
        scene: a :class:`fliptosee.robot.planning.PlanningScene` on the cloud at its pose now.
        q_now: (6,) arm angles now.
    """
    from pydrake.trajectories import PiecewisePolynomial

    cfg, free = config, scene.free
    d = plan.direction_W
    free.set_anchor(np.eye(4))
    X_pre = _backed_off(plan.X_start, cfg.pregrasp_distance)
    q_pre = solve_ik(free, X_pre, 0.0, Q_READY, rng, cfg.ik_starts, cfg.min_distance)
    q_start = None if q_pre is None else _tcp_ik(free, plan.X_start, q_pre, rng, cfg)
    if q_start is None:
        return [], f"{NO_IK} ({'prepush' if q_pre is None else 'push start'})"
    approach = plan_segment(free, q_now, q_pre, 0.0, cfg)
    descend = plan_segment(free, q_pre, q_start, 0.0, cfg) if approach is not None else None
    if descend is None:
        return [], f"{NO_PATH} ({'approach' if approach is None else 'descend'})"
    n = max(2, int(np.ceil(plan.travel / WAYPOINT_STEP))) + 1
    tau = np.linspace(0.0, 1.0, n)
    s = plan.travel * (3 * tau ** 2 - 2 * tau ** 3)
    s_contact = plan.travel - plan.object_travel
    qs = [q_start]
    for s_k in s[1:]:
        free.set_anchor(_translated(np.eye(4), max(0.0, s_k - s_contact) * d))
        q = _tcp_ik(free, _translated(plan.X_start, s_k * d), qs[-1], rng, cfg)
        if q is None or np.abs(q - qs[-1]).max() > MAX_WAYPOINT_JUMP:
            free.set_anchor(np.eye(4))
            return [], f"{NO_IK} (push at {1e3 * s_k:.0f} mm)"
        qs.append(q)
    push = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        tau * plan.duration, np.column_stack(qs), np.zeros(6), np.zeros(6))
    free.set_anchor(plan.X_rel)
    X_end = _translated(plan.X_start, plan.travel * d)
    q_back = solve_ik(free, _backed_off(X_end, cfg.pregrasp_distance), 0.0, qs[-1], rng, cfg.ik_starts,
                      cfg.min_distance)
    retreat = None if q_back is None else plan_segment(free, qs[-1], q_back, 0.0, cfg)
    home = None if retreat is None else plan_segment(free, q_back, Q_HOME, 0.0, cfg)
    free.set_anchor(np.eye(4))
    if home is None:
        return [], (f"{NO_IK} (retreat)" if q_back is None else
                    f"{NO_PATH} ({'retreat' if retreat is None else 'home'})")
    arm = free.arm_index
    return [("approach", arm_trajectory(approach, arm)), ("descend", arm_trajectory(descend, arm)),
            ("push", push), ("retreat", arm_trajectory(retreat, arm)), ("home", arm_trajectory(home, arm))], ""


def execute_push(simulator, parts, segments: list, settle_time: float = 0.5) -> None:
    """Close the gripper, follow ``segments`` (:func:`plan_push_motion`) in the station, settle.

    Args:
        simulator: the station's Simulator.  parts: its :class:`fliptosee.robot.station.StationParts`.
    """
    context = simulator.get_mutable_context()
    ramp = parts.gripper_command.set_opening(context, 0.0, parts.opening(context))
    simulator.AdvanceTo(context.get_time() + ramp + 0.2)
    for _, trajectory in segments:
        t = context.get_time()
        parts.arm_command.set_trajectory(context, trajectory, t)
        simulator.AdvanceTo(t + trajectory.end_time() + 0.15)
    simulator.AdvanceTo(context.get_time() + settle_time)


def edge_grasps(cloud_W: np.ndarray, normals_W: np.ndarray, rng: np.random.Generator,
                edge: TableEdge | None = None, max_grasps: int = 24,
                approach_limit_deg: float = 100.0) -> list[Grasp]:
    """Antipodal grasps that pinch only the part of the object beyond ``edge``: both contacts
    beyond it, every gripper box above the table top or beyond the edge, so the lower finger
    may pass below the top (:meth:`TableEdge.clears`); none when nothing overhangs.

    Sampled by :func:`fliptosee.robot.grasps.antipodal_grasps` on the overhanging points, with
    the hull of the whole cloud completed down to the table (the overhang's unseen underside
    lies in the table's plane) and the whole cloud plus that hull's samples as obstacles.

    Args:
        cloud_W: (N, 3) the object's cloud in W (m).  normals_W: (N, 3) outward unit normals.
        rng: sampling.  edge: default :func:`station_edge`.
    Returns:
        Grasps, best first (``grasps.grasp_quality``).
    """
    edge = station_edge() if edge is None else edge
    cloud_W, normals_W = np.asarray(cloud_W, float), np.asarray(normals_W, float)
    over = edge.beyond(cloud_W) > 0.0
    if over.sum() < 4:
        return []
    hull = cloud_hull(completed_points(cloud_W), "edge_grasps")
    obstacles = np.concatenate([cloud_W, sample_hull_surface(hull, 2000, rng)[0]])
    search = antipodal_grasps(cloud_W[over], normals_W[over], rng, obstacles, max_grasps=max_grasps,
                              approach_limit_deg=approach_limit_deg, hull=hull,
                              table_clear=edge.clears)
    return [g for g in search.grasps if np.all(edge.beyond(g.contacts_W) > 0.0)]
