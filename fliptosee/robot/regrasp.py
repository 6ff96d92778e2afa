"""Sequential exploratory regrasps: observe, propose, filter by feasibility, choose, execute, merge.

One step (:meth:`Explorer.step`):
  1. the cumulative cloud (map frame M, fixed to the object) is brought into W with
     the current registration ``X_MW``;
  2. the station's ``placement_prior`` system ranks support normals on the *latest* view
     (the prior is trained on single views): its ``proposals`` port is evaluated in the
     diagram context right after each capture, on the segmented cloud in W (+z against
     gravity), voxel-downsampled exactly as the capture; proposals already visited
     (within 10 deg in M) are dropped;
  3. antipodal grasps from every reachable side on the cumulative cloud
     (:func:`fliptosee.robot.grasps.antipodal_grasps`), whose normals are oriented as at capture
     time (each view's towards its own camera, carried with the points into M: a surface
     an earlier view saw may face away from the camera now); each proposal is checked by the
     :class:`RegraspPlanner`, whose placement samples are ranked by the visibility
     objective (:class:`VisibilityObjective`); an infeasible one names the failed
     constraint (:data:`fliptosee.robot.planning.CONSTRAINTS`);
  4. the feasible proposal with the largest expected newly observed area (the visibility
     gain; with ``PlannerConfig.weight_by_p_stable``, times the prior's calibrated
     probability that it is a stable face, :func:`expected_gain`), among those placed on a
     hull face of at least ``PlannerConfig.min_support_area`` where there are any
     (:func:`choice_key`), is executed
     in the station simulator: the object is carried physically by friction between
     the finger pads and the object with its predicted resting face parallel to the
     table, lowered until that face is ``place_gap`` above it (placed by contact, not
     dropped), released, and left to settle;
  5. a new cloud is captured, registered by ICP seeded with the planned motion, and
     merged.  A failed execution is reported; the loop goes home, observes again and
     plans afresh (the object may have moved), never retrying a normal that failed.
When no unvisited proposal is feasible in one pick-and-place, the step plans a regrasp
sequence through intermediate placements (:mod:`fliptosee.robot.regrasp_graph`: placements
seen before and the cumulative hull's stable faces), executes its first pick-and-place,
re-observes as after any placement, and plans again from there with the sequence's target
carried among the proposals; at most ``PlannerConfig.max_intermediate``
intermediate placements per step, reported in ``StepReport.intermediate``.
When no sequence exists either (a plate, whose lower finger would go into the table from
any side), the object is slid to the table edge and the part that overhangs it is pinched,
turned and put down at the edge again (:mod:`fliptosee.robot.push`, ``PlannerConfig.slide``),
reported in ``StepReport.slide``.
Ground truth (simulator poses) is used only for reporting: settled-where-predicted
and coverage of the true surface.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
from pydrake.systems.framework import EventStatus
from scipy.spatial import ConvexHull, cKDTree

from fliptosee.geometry.clouds import voxel_down, voxel_down_oriented
from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.rotations import GRAVITY_W, angle_between
from fliptosee.robot.grasps import antipodal_grasps, cloud_hull, sample_hull_surface
from fliptosee.robot.perception import (
    DepthView,
    carved,
    consistency_cost,
    coverage,
    estimate_normals,
    oriented_normals,
    register_view,
    surface_samples,
)
from fliptosee.robot.planning import (
    NO_EDGE_GRASP,
    Feasibility,
    PlanningScene,
    RegraspPlanner,
    arm_trajectory,
    far_away,
    plan_segment,
)
from fliptosee.robot.push import (
    ALREADY_OVERHANGS,
    PushPlan,
    TableEdge,
    edge_grasps,
    execute_push,
    plan_push,
    plan_push_motion,
    station_edge,
    support_friction,
)
from fliptosee.robot.regrasp_graph import (
    PlanningEdges,
    RegraspSequence,
    intermediate_candidates,
    shortest_sequence,
)
from fliptosee.robot.station import Q_HOME, TABLE_TOP_W, StationParts, camera_pose_W

COVERAGE_TOL = 0.005         # m, a true-surface point is covered if a cloud point is this close
MERGE_VOXEL = 0.0025         # m, cumulative cloud resolution
# A registration is trusted when its free-space inconsistency (perception.consistency_cost)
# is at most this.  At the true pose it measured -0.42 to -0.03 (L block, seeds 0 and 1);
# alignments from a plan whose object fell onto another face scored 0.5-0.9.
MAX_REGISTRATION_COST = 0.0
# How Drake reports a simulation that blew up: SAP stopped converging, or a pose became NaN
# (the YCB wrench, dropped from the gripper at the table's edge, fell past it).
DIVERGED = ("failed to converge", "encountered a non-finite value")
# An object whose origin is this far below the table top (m) and outside its footprint
# (station.TABLE_TOP_W) has left the table (the YCB plate, put down edge-on at the edge, fell past
# it): the simulation stops (:meth:`Explorer.fell_off`), before a body in free fall makes SAP
# diverge, and the run ends with that reason.  Below the top but over the table is a glitch the
# simulation recovers from: the pusher pressed the YCB hammer's handle, which touches the table at
# hull-vertex spheres only, 10 cm into the table, and it came back up.
FELL_OFF_Z = -0.10
FELL_OFF = "the object fell off the table"
# Pushes per step: a push can fall short (the scissors moved 213 of 270 mm, the pusher meeting
# their loops later than their hull predicts), so a second one from the observed pose completes it.
MAX_PUSHES = 2
AT_THE_EDGE = "slid to the table edge: only a pinch of the overhang is planned"
# Below this opening (m) the fingers hold nothing: closed on nothing they read 0.  The YCB plate's
# rim, pinched and turned over, read 3.6-3.8 mm (at 4 mm, the old bound, it was taken for dropped).
EMPTY_OPENING = 0.001


def transform(X: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to points (N, 3)."""
    return p @ X[:3, :3].T + X[:3, 3]


class VisibilityObjective:
    """Expected newly observed surface (m^2) if the object moves by X_rel.

    The object is approximated by the convex hull of the cumulative cloud (in W now).
    Hull samples farther than 5 mm from every observed point, and not in carved free
    space, are *unobserved*; after the motion, those whose outward normal faces the
    camera and that are above the table count, each weighing hull area / samples.

    ``hull``: the cloud's convex hull, if the caller has built it (default: built here).

    Raises:
        ValueError: a flat or degenerate cloud (no convex hull).
    """

    def __init__(self, cloud_W: np.ndarray, views_W: list[DepthView], camera_W: np.ndarray,
                 rng: np.random.Generator, n_samples: int = 3000, hull: ConvexHull | None = None):
        if hull is None:
            hull = cloud_hull(cloud_W, "VisibilityObjective")
        points, normals, _ = sample_hull_surface(hull, n_samples, rng)
        seen = cKDTree(cloud_W).query(points, distance_upper_bound=COVERAGE_TOL)[0] < np.inf
        free = carved(points, views_W)
        keep = ~seen & ~free
        self.points, self.normals = points[keep], normals[keep]
        self.area_each = hull.area / n_samples
        self.camera_W = np.asarray(camera_W, float)

    def __call__(self, X_rel: np.ndarray) -> float:
        p = transform(X_rel, self.points)
        n = self.normals @ X_rel[:3, :3].T
        facing = np.einsum("ij,ij->i", n, self.camera_W - p) > 0
        return float(np.sum(facing & (p[:, 2] > 0.005)) * self.area_each)


def make_planner(cloud_W: np.ndarray, outward_W: np.ndarray, views_W: list[DepthView], camera_W: np.ndarray,
                 config, rng: np.random.Generator, edge: TableEdge | None = None
                 ) -> tuple[RegraspPlanner, VisibilityObjective]:
    """Everything one step plans with: grasps on the cumulative cloud, the two planning
    plants, the planner and the visibility objective.

    Args:
        cloud_W: (N, 3) cumulative cloud at the object's current pose (m).
        outward_W: (N, 3) its normals as captured (each view's oriented towards its camera),
            at the current pose: they orient the normals estimated on the merged cloud.
        views_W: past depth views expressed at the current pose (for free-space carving).
        camera_W: (3,) camera position.  config: PlannerConfig.
        edge: plan only pinches of the part beyond this table edge
            (:func:`fliptosee.robot.push.edge_grasps`), put down at the edge again
            (:class:`RegraspPlanner`); None: grasps from every side.
    Raises:
        ValueError: a flat or degenerate cloud (no convex hull to grasp or plan on).
    """
    hull = cloud_hull(cloud_W, "make_planner")
    normals_W = oriented_normals(cloud_W, outward_W)
    scene = PlanningScene.build(cloud_W, config)
    if edge is not None:
        grasps = edge_grasps(cloud_W, normals_W, rng, edge, config.max_grasps, config.approach_limit_deg)
        planner = RegraspPlanner(scene, cloud_W, grasps, rng, NO_EDGE_GRASP, edge)
    else:
        hull_points, _, _ = sample_hull_surface(hull, 2000, rng)
        obstacles = np.concatenate([cloud_W, hull_points[~carved(hull_points, views_W)]])
        search = antipodal_grasps(cloud_W, normals_W, rng, obstacles, max_grasps=config.max_grasps,
                                  approach_limit_deg=config.approach_limit_deg, hull=hull)
        planner = RegraspPlanner(scene, cloud_W, search.grasps, rng, search.failure)
    return planner, VisibilityObjective(cloud_W, views_W, camera_W, rng, hull=hull)


def expected_gain(f: Feasibility, weighted: bool = True) -> float:
    """A feasible proposal's expected new surface: its plan's visibility gain, ``weighted`` by
    the calibrated probability that the proposal is a stable face (``RankedNormal.p_stable``);
    where the method has none (the geometric baselines), the gain alone."""
    p = getattr(f.proposal, "p_stable", None) if weighted else None   # an intermediate is no proposal
    return f.plan.visibility * (1.0 if p is None else p)


def choice_key(f: Feasibility, config) -> tuple[bool, float]:
    """Sort key of a feasible proposal (smallest first): plans that rest the object on a hull face
    of at least ``config.min_support_area`` before those that do not, then the larger
    :func:`expected_gain`."""
    return f.plan.support_area < config.min_support_area, -expected_gain(f, config.weight_by_p_stable)


@dataclass
class ProposalReport:
    normal_C: np.ndarray
    score: float
    status: str          # "feasible", "infeasible: <reason>", "visited", "failed this step"
    visibility: float = 0.0
    method: str = ""     # who proposed it (RankedNormal.method)
    constraint: str = ""  # infeasible: the failed one of planning.CONSTRAINTS
    p_stable: float | None = None   # the prior's calibrated P(stable face), None where unknown
    support_area: float = 0.0   # feasible: the hull face it is placed on (m^2; 0 for none)
    after_slide: bool = False   # checked from the table edge, after a planned push (StepReport.slide)

    @classmethod
    def of(cls, f: Feasibility, after_slide: bool = False) -> ProposalReport:
        """The report of a checked proposal's verdict ``f``."""
        p = f.proposal
        return cls(p.normal_C, p.score, "feasible" if f.feasible else f"infeasible: {f.reason}",
                   f.plan.visibility if f.feasible else 0.0, p.method, f.constraint, p.p_stable,
                   f.plan.support_area if f.feasible else 0.0, after_slide)


@dataclass
class StepReport:
    """One exploration step (step 0 is the first observation, no regrasp).

    ``settle_error_deg``: the settled support normal's angle from the executed proposal;
    ``rest_error_deg``: from the resting normal the plan predicted (a hull face near the
    proposal, or the proposal); ``release_gap_mm``: the object's lowest point above the
    table when the gripper opened (simulator truth, for the report only).
    ``intermediate``: the intermediate pick-and-places executed on the way (a regrasp
    sequence), in order, each ``{"normal_C": [x, y, z] (at the pose it was planned from),
    "outcome": "ok" or what went wrong, "settle_error_deg": float or None}``.
    ``slide``: the push to the table edge a step planned when no prehensile sequence existed
    (``{"travel_mm", "object_travel_mm", "overhang_mm", "tipping_ratio", "outcome"}`` of its
    first push, and after the pushes ``"pushes"`` and ``"observed_travel_mm"``, how far the
    registered cloud moved along them in all;
    ``outcome`` "ok", what went wrong, or why no slide was planned), None if none was needed;
    the proposals checked from the edge are reported with ``after_slide``.
    ``plan_seconds`` includes the search for a sequence and for a slide.
    """

    step: int
    proposals: list = field(default_factory=list)
    chosen: int | None = None
    executed: str = ""
    settled_as_predicted: bool | None = None
    settle_error_deg: float | None = None
    rest_error_deg: float | None = None
    release_gap_mm: float | None = None
    coverage: float = 0.0
    registration_error_deg: float | None = None
    registration_error_mm: float | None = None
    icp_fitness: float | None = None
    registration: str = ""
    registration_cost: float | None = None
    registration_cost_at_truth: float | None = None
    n_points: int = 0
    plan_seconds: float = 0.0
    intermediate: list = field(default_factory=list)
    slide: dict | None = None


@dataclass
class SlidePlan:
    """A slide to the table edge and the pick-and-place of the overhang it leads to.

    Attributes:
        push: the push, None when the object already overhangs (then it is picked).
        segments: the arm's motion for the push (:func:`plan_push_motion`).
        planner: the edge-grasp planner on the object at the pose the push predicts (before it)
            or where it is seen at the edge (after it).
        verdict: the chosen proposal's feasible pick-and-place from there.
        index: its report's index in ``StepReport.proposals``.
    """

    push: PushPlan | None
    segments: list
    planner: RegraspPlanner
    verdict: Feasibility
    index: int


@dataclass
class StepPlan:
    """One plan of a step: the planner and visibility objective at the current estimate, the
    proposals it checked (the prior's, then any carried target) and a verdict per proposal
    (None: skipped, visited or failed this step)."""

    planner: RegraspPlanner
    visibility: VisibilityObjective
    proposals: list
    verdicts: list


class Explorer:
    """State of an exploration run over a station simulator (see the module docstring)."""

    def __init__(self, diagram, simulator, planner_config, rng: np.random.Generator,
                 settle_time: float = 1.5, max_tries: int = 3, use_simulator_pose: bool = False):
        """``diagram``: a station built with a prior whose ``voxel`` is :data:`MERGE_VOXEL`
        (``make_station(config, meshcat, PlacementPriorSystem(..., voxel=MERGE_VOXEL))``), so
        the prior sees exactly the cloud :meth:`capture` returns."""
        if not diagram.HasOutputPort("proposals"):
            raise ValueError("Explorer needs a station with a placement prior: "
                             "make_station(config, meshcat, prior=PlacementPriorSystem(..., voxel=MERGE_VOXEL))")
        voxel = diagram.GetSubsystemByName("placement_prior").voxel
        if voxel != MERGE_VOXEL:
            raise ValueError(f"the station's placement_prior downsamples with voxel={voxel!r}; the regrasp "
                             f"loop captures at MERGE_VOXEL={MERGE_VOXEL}, so the prior would see another cloud")
        self.diagram, self.simulator = diagram, simulator
        self.parts = StationParts.of(diagram)
        self.context = simulator.get_mutable_context()
        self.config, self.rng = planner_config, rng
        self.settle_time, self.max_tries = settle_time, max_tries
        self.use_simulator_pose = use_simulator_pose
        camera = diagram.station_config.camera
        self.X_WK = camera_pose_W(camera).GetAsMatrix4()
        self.fov_y = np.deg2rad(camera.fov_y_deg)
        obj = self.parts.obj
        self.surface_O = surface_samples(obj.mesh_O, 4000, seed=0)
        self.hull_O = obj.hull_vertices_O()
        self.release_gap_mm: float | None = None
        self.X_WO0 = self.parts.object_pose(self.context).GetAsMatrix4()   # truth, for reports only
        self.X_MW = np.eye(4)           # estimated; M = W at the first observation
        self.cloud_M = np.zeros((0, 3))
        self.normals_M = np.zeros((0, 3))   # per point, oriented towards the camera that saw it
        self.views: list[DepthView] = []
        self.visited_M: list[np.ndarray] = []
        self.latest_W = np.zeros((0, 3))
        self.proposals: list = []       # the prior's ranked proposals on latest_W
        self.coverage_now = 0.0
        self.diverged = ""              # why the simulation stopped (SAP did not converge, the object fell), if it did
        simulator.set_monitor(self.fell_off)

    # ---------------------------------------------------------------- perception
    def capture(self) -> tuple[np.ndarray, np.ndarray]:
        """(object cloud in W (N, 3), voxel-downsampled at MERGE_VOXEL; depth image (H, W))."""
        cloud = self.diagram.GetOutputPort("object_cloud").Eval(self.context).xyzs().T
        depth = np.array(self.diagram.GetOutputPort("depth_image").Eval(self.context).data)[:, :, 0]
        return voxel_down(cloud, MERGE_VOXEL), depth

    def propose(self) -> list:
        """The ``proposals`` port in the current context: the prior on the cloud :meth:`capture` returns."""
        return list(self.diagram.GetOutputPort("proposals").Eval(self.context))

    def observe(self, report: StepReport, X_MW_guess: np.ndarray) -> None:
        """Capture, register (ICP from the guess; the first view defines M), merge, evaluate."""
        cloud_W, depth = self.capture()
        if len(cloud_W) < 32:
            if len(self.cloud_M) == 0:
                station = self.diagram.station_config
                raise ValueError(f"the first capture saw {len(cloud_W)} object points (< 32): is the object "
                                 f"at {station.object_xy} inside the crop box {station.crop_min_W} .. "
                                 f"{station.crop_max_W} and the camera's view?")
            report.executed += " | capture saw < 32 points"
            self.proposals = []   # none on a view that saw nothing (the last ones were for another pose)
            return
        if len(self.cloud_M) == 0:
            X_MW = np.eye(4)
        else:
            reg, cost = register_view(cloud_W, self.cloud_M, X_MW_guess, self.views,
                                      DepthView(depth, self.X_WK, self.fov_y))
            X_MW_true = self.X_WO0 @ np.linalg.inv(self.parts.object_pose(self.context).GetAsMatrix4())
            report.icp_fitness = reg.fitness
            report.registration_cost = cost
            report.registration_cost_at_truth = consistency_cost(X_MW_true, cloud_W, self.cloud_M, self.views,
                                                                 DepthView(depth, self.X_WK, self.fov_y))
            if cost <= MAX_REGISTRATION_COST and not self.use_simulator_pose:
                X_MW = reg.X_MW
                report.registration = f"registered (cost {cost:.3f})"
            else:   # documented fallback: the simulator's pose (as the issue allows)
                X_MW = X_MW_true
                report.registration = ("simulator pose (by config)" if self.use_simulator_pose else
                                       f"simulator pose (registration cost {cost:.2f} > {MAX_REGISTRATION_COST})")
            E = np.linalg.inv(X_MW_true) @ reg.X_MW   # the ICP estimate's error, used or not
            report.registration_error_deg = float(np.rad2deg(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))))
            # Translation error where it matters: the mean displacement of the object's points.
            report.registration_error_mm = float(1e3 * np.mean(np.linalg.norm(transform(E, cloud_W) - cloud_W, axis=1)))
        self.X_MW = X_MW
        self.latest_W = cloud_W
        self.proposals = self.propose()   # same context as the capture: the prior sees latest_W
        # Normals are oriented now, towards the camera that sees these points, and carried into M.
        normals_M = estimate_normals(cloud_W, self.X_WK[:3, 3]) @ X_MW[:3, :3].T
        self.cloud_M, self.normals_M = voxel_down_oriented(
            np.concatenate([self.cloud_M, transform(X_MW, cloud_W)]),
            np.concatenate([self.normals_M, normals_M]), MERGE_VOXEL)
        self.views.append(DepthView(depth, X_MW @ self.X_WK, self.fov_y))
        self.visited_M.append(X_MW[:3, :3] @ GRAVITY_W)
        cloud_O = transform(np.linalg.inv(self.X_WO0), self.cloud_M)
        report.coverage = self.coverage_now = coverage(self.surface_O, cloud_O, COVERAGE_TOL)
        report.n_points = len(self.cloud_M)

    def views_W(self, X_WM: np.ndarray | None = None) -> list[DepthView]:
        """The past depth views with the object at ``X_WM`` (4, 4) (default: the current estimate)."""
        if X_WM is None:
            X_WM = np.linalg.inv(self.X_MW)
        return [DepthView(v.depth, X_WM @ v.X_MK, v.fov_y) for v in self.views]

    # ---------------------------------------------------------------- one step
    def step(self, index: int) -> StepReport:
        """One regrasp: plan on the current estimate, execute the feasible proposal that
        reveals the most.  A failed execution may have moved the object, so the loop goes
        home, observes again and plans afresh on the new estimate, up to ``max_tries``
        executions; a normal whose execution failed (in M) is not tried again this step.

        With no feasible proposal, the first pick-and-place of the shortest regrasp sequence
        (:meth:`_plan_sequence`) is executed as an intermediate (not a try), the object is
        observed again, and the loop plans afresh with the sequence's target carried.

        With no sequence either, the object is slid to the table edge (:meth:`_plan_slide`:
        only when a pinch of the overhang is feasible at the pose the push predicts), observed
        there, and the pinch is planned afresh on what is seen and executed as a try.

        A simulation whose contact solver stops converging (a thin, light object pinched
        between the pads, say), or whose poses become NaN (:data:`DIVERGED`), or whose object
        fell off the table (:data:`FELL_OFF`), ends the run: this step reports it, and later
        steps report that they were not run, rather than the run raising."""
        report = StepReport(index)
        report.coverage, report.n_points = self.coverage_now, len(self.cloud_M)   # until a new view
        if self.diverged:
            self._log(report, f"not run: {self.diverged}")
            return report
        try:
            return self._step(report)
        except RuntimeError as exc:
            if FELL_OFF in str(exc):
                self.diverged = FELL_OFF
            elif any(sign in str(exc) for sign in DIVERGED):
                self.diverged = f"the simulation diverged ({str(exc).split('. Reasons')[0].split('. It came')[0]})"
            else:
                raise
            self._log(report, self.diverged)
            return report

    def fell_off(self, root_context):
        """The simulator's monitor: fails the simulation once the object is :data:`FELL_OFF_Z` below
        the table top, off its footprint (a Drake ``EventStatus``); called every simulation step."""
        x, y, z = self.parts.object_pose(root_context).translation()
        (x0, y0), (x1, y1) = TABLE_TOP_W
        if z < FELL_OFF_Z and not (x0 <= x <= x1 and y0 <= y <= y1):
            return EventStatus.Failed(None, FELL_OFF)
        return EventStatus.Succeeded()

    def _step(self, report: StepReport) -> StepReport:
        """:meth:`step` on a live simulation."""
        failed_M: list[np.ndarray] = []
        pending: list = []   # [(proposal, n_M)]: the target of the sequence under way
        tries, pushes = 0, 0
        while tries < self.max_tries:
            plan = self._plan(report, failed_M, pending, prehensile=pushes == 0)
            verdicts = plan.verdicts
            order = sorted((i for i, f in enumerate(verdicts) if f is not None and f.feasible),
                           key=lambda i: choice_key(verdicts[i], self.config))
            slide = None
            if not order:
                found = None if pushes else self._plan_sequence(report, plan, failed_M)
                if found is not None:
                    sequence, target = found
                    pending = [(target, self.X_MW[:3, :3] @ np.asarray(target.normal_C))]
                    self._execute_intermediate(report, plan.planner, sequence.hops[0], failed_M)
                    continue
                slide = self._plan_slide(report, plan, pushes)
                if slide is None:
                    self._log(report, "no feasible proposal")
                    return report
                if slide.push is not None:   # push, observe at the edge, plan the pinch afresh
                    pushes += 1
                    centre_M, X_WM_before = self.cloud_M.mean(axis=0), np.linalg.inv(self.X_MW)
                    execute_push(self.simulator, self.parts, slide.segments)
                    more = " more" if pushes > 1 else ""
                    self._log(report, f"slid {1e3 * slide.push.object_travel:.0f} mm{more} to the table edge")
                    self.observe(report, self.X_MW @ np.linalg.inv(slide.push.X_rel))
                    moved_W = transform(np.linalg.inv(self.X_MW), centre_M) - transform(X_WM_before, centre_M)
                    report.slide["observed_travel_mm"] = (report.slide.get("observed_travel_mm", 0.0)
                                                          + 1e3 * float(moved_W @ slide.push.direction_W))
                    report.slide["pushes"] = pushes
                    continue
            tries += 1
            f = verdicts[order[0]] if slide is None else slide.verdict
            i = order[0] if slide is None else slide.index
            X_WO_before = self.parts.object_pose(self.context).GetAsMatrix4()
            outcome = self.execute(plan.planner if slide is None else slide.planner, f.plan)
            if slide is not None:
                report.slide["outcome"] = outcome
            n = np.asarray(f.proposal.normal_C)   # named too: a re-plan numbers its proposals afresh
            self._log(report, f"#{i + 1} ({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}): {outcome}")
            if outcome == "ok":
                report.chosen = i
                report.settle_error_deg, report.rest_error_deg = self._settle_errors(X_WO_before, n, f.plan.n_rest_C)
                report.release_gap_mm = self.release_gap_mm
                report.settled_as_predicted = bool(report.settle_error_deg <= np.rad2deg(EPS_RAD))
                self.observe(report, self.X_MW @ np.linalg.inv(f.plan.X_rel))
                return report
            failed_M.append(self.X_MW[:3, :3] @ n)
            self.go_home(plan.planner)
            self.observe(report, self.X_MW)   # the object may have been disturbed: re-plan on what is seen
        return report

    @staticmethod
    def _log(report: StepReport, what: str) -> None:
        report.executed = (report.executed + "; " if report.executed else "") + what

    def _settle_errors(self, X_WO_before: np.ndarray, n_C: np.ndarray, n_rest_C: np.ndarray) -> tuple[float, float]:
        """(deg) the settled support normal's angle from the executed proposal ``n_C`` (3,) and
        from the predicted resting normal ``n_rest_C`` (3,), both in the frame planned in
        (simulator truth, for the report only)."""
        R_OW = X_WO_before[:3, :3].T
        n_now_O = self.parts.object_pose(self.context).GetAsMatrix4()[:3, :3].T @ GRAVITY_W
        return (float(np.rad2deg(angle_between(R_OW @ n_C, n_now_O))),
                float(np.rad2deg(angle_between(R_OW @ n_rest_C, n_now_O))))

    def _execute_intermediate(self, report: StepReport, planner: RegraspPlanner, hop: Feasibility,
                              failed_M: list[np.ndarray]) -> None:
        """Execute one intermediate pick-and-place (``hop``, planned at the current estimate),
        report it, and observe again (after a failure, from home; its normal is not tried again)."""
        n = np.asarray(hop.proposal.normal_C)
        X_WO_before = self.parts.object_pose(self.context).GetAsMatrix4()
        outcome = self.execute(planner, hop.plan)
        self._log(report, f"via ({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}): {outcome}")
        entry = {"normal_C": n.tolist(), "outcome": outcome, "settle_error_deg": None}
        report.intermediate.append(entry)
        if outcome == "ok":
            entry["settle_error_deg"] = self._settle_errors(X_WO_before, n, hop.plan.n_rest_C)[0]
            self.observe(report, self.X_MW @ np.linalg.inv(hop.plan.X_rel))
            return
        failed_M.append(self.X_MW[:3, :3] @ n)
        self.go_home(planner)
        self.observe(report, self.X_MW)

    def _planner_at(self, X_a: np.ndarray, edge: TableEdge | None = None
                    ) -> tuple[RegraspPlanner, VisibilityObjective]:
        """:func:`make_planner` on the cumulative cloud (its normals, its views) with the object
        moved by ``X_a`` (4, 4) from the current estimate (identity: where it is now);
        ``edge``: pinches of the part beyond it only."""
        X_WM = X_a @ np.linalg.inv(self.X_MW)
        return make_planner(transform(X_WM, self.cloud_M), self.normals_M @ X_WM[:3, :3].T, self.views_W(X_WM),
                            self.X_WK[:3, 3], self.config, self.rng, edge=edge)

    def _plan(self, report: StepReport, failed_M: list[np.ndarray], pending: list = (),
              prehensile: bool = True) -> StepPlan:
        """Planner on the current estimate and a verdict per current proposal (None: skipped).

        ``pending``: [(proposal, n_M)] targets carried from a sequence under way, checked after
        the prior's proposals unless one of those is within eps of it.  ``prehensile`` False
        (the object was slid to the edge for a pinch): no proposal is checked, each unvisited
        one is infeasible with :data:`AT_THE_EDGE`; a grasp from the middle of the table
        there pressed the overhang and tipped a disc off the edge.  Fills
        ``report.proposals`` afresh (the last plan's are the ones reported) and adds to
        ``report.plan_seconds``."""
        t0 = time.perf_counter()
        planner, visibility = self._planner_at(np.eye(4))
        R_MW = self.X_MW[:3, :3]
        proposals = list(self.proposals)
        for p, n_M in pending:
            if not any(angle_between(n_M, R_MW @ np.asarray(q.normal_C)) <= EPS_RAD for q in proposals):
                proposals.append(replace(p, normal_C=R_MW.T @ n_M))
        report.proposals = []
        verdicts: list[Feasibility | None] = []
        for p in proposals:
            n_M = R_MW @ np.asarray(p.normal_C)
            skip = ("visited" if any(angle_between(n_M, v) <= EPS_RAD for v in self.visited_M) else
                    "failed this step" if any(angle_between(n_M, v) <= EPS_RAD for v in failed_M) else None)
            if skip:
                report.proposals.append(ProposalReport(p.normal_C, p.score, skip, method=p.method,
                                                       p_stable=p.p_stable))
                verdicts.append(None)
                continue
            f = planner.check(p, visibility) if prehensile else Feasibility(p, False, AT_THE_EDGE)
            verdicts.append(f)
            report.proposals.append(ProposalReport.of(f))
        report.plan_seconds += time.perf_counter() - t0
        return StepPlan(planner, visibility, proposals, verdicts)

    def _plan_sequence(self, report: StepReport, plan: StepPlan,
                       failed_M: list[np.ndarray]) -> tuple[RegraspSequence, object] | None:
        """The shortest regrasp sequence (fewest pick-and-places, then the most new area) from
        the current placement to an unvisited proposal of ``plan``, or None.

        Intermediate candidates: the placements seen before and the cumulative hull's stable
        faces, none that failed this step (:func:`intermediate_candidates`); at most
        ``PlannerConfig.max_intermediate`` intermediates per step in all.  Searched only when ``plan``
        has grasps; adds to ``report.plan_seconds``.
        Returns:
            (the sequence, its target proposal) or None.
        """
        targets = [i for i, f in enumerate(plan.verdicts) if f is not None]   # unvisited, all infeasible
        budget = self.config.max_intermediate - len(report.intermediate)
        if budget <= 0 or not targets or not plan.planner.grasps:
            return None
        t0 = time.perf_counter()
        R_MW = self.X_MW[:3, :3]
        targets_W = [np.asarray(plan.proposals[i].normal_C, float) for i in targets]
        candidates_W = [n for n in [*(R_MW.T @ v for v in self.visited_M), *plan.planner.rest_normals]
                        if not any(angle_between(R_MW @ n, f) <= EPS_RAD for f in failed_M)]
        mids_W = intermediate_candidates(GRAVITY_W, targets_W, candidates_W, self.config.max_intermediate_nodes)
        edges = PlanningEdges(np.array([GRAVITY_W, *targets_W, *mids_W]), plan.planner, plan.visibility,
                              self._planner_at, {(0, 1 + k): plan.verdicts[i] for k, i in enumerate(targets)})
        first_mid = 1 + len(targets)
        sequence = shortest_sequence(edges, range(1, first_mid), range(first_mid, first_mid + len(mids_W)),
                                     partial(expected_gain, weighted=self.config.weight_by_p_stable), budget)
        report.plan_seconds += time.perf_counter() - t0
        if sequence is None:
            return None
        return sequence, plan.proposals[targets[sequence.nodes[-1] - 1]]

    def _plan_slide(self, report: StepReport, plan: StepPlan, pushes: int) -> SlidePlan | None:
        """The slide to the table edge (:func:`plan_push`) and the pick-and-place of the
        overhang from there that reaches an unvisited proposal of ``plan`` (the most new area
        first, :func:`choice_key`), or None (``PlannerConfig.slide`` off, or why not in
        ``report.slide["outcome"]``).

        While the object does not yet overhang as planned and fewer than :data:`MAX_PUSHES`
        pushes were made this step (``pushes``), the pick is checked at the pose the next push
        predicts, and ``SlidePlan.segments`` is that push's motion; otherwise at the observed
        pose, with no push (``segments`` empty).  Each proposal checked
        from the edge is reported again, with ``after_slide``.  Adds to ``report.plan_seconds``."""
        targets = [i for i, f in enumerate(plan.verdicts) if f is not None]   # unvisited, all infeasible
        if not self.config.slide or not targets:
            return None
        t0 = time.perf_counter()
        try:
            return self._slide_for(report, plan, targets, pushes)
        finally:
            report.plan_seconds += time.perf_counter() - t0

    def _slide_for(self, report: StepReport, plan: StepPlan, targets: list[int], pushes: int) -> SlidePlan | None:
        push = None
        if pushes < MAX_PUSHES:
            cloud_W = transform(np.linalg.inv(self.X_MW), self.cloud_M)
            push = plan_push(cloud_W, self.config, support_friction(self.diagram.station_config), self.rng)
            if push.refused.startswith(ALREADY_OVERHANGS) or (push.refused and pushes):
                push = None   # over the edge as planned, or as far as a push goes: pinch it there
            elif push.refused:
                report.slide = {"outcome": f"no slide: {push.refused}"}
                return None
            elif not pushes:
                report.slide = {"travel_mm": 1e3 * push.travel, "object_travel_mm": 1e3 * push.object_travel,
                                "overhang_mm": 1e3 * push.overhang, "tipping_ratio": push.tipping_ratio,
                                "outcome": ""}
        report.slide = report.slide or {"outcome": ""}
        planner, visibility = self._planner_at(np.eye(4) if push is None else push.X_rel, edge=station_edge())
        first = len(report.proposals)   # the edge's verdicts are reported after the step's own
        checked = [(first + k, planner.check(plan.proposals[i], visibility)) for k, i in enumerate(targets)]
        report.proposals.extend(ProposalReport.of(f, after_slide=True) for _, f in checked)
        feasible = sorted((c for c in checked if c[1].feasible), key=lambda c: choice_key(c[1], self.config))
        if not feasible:
            seen = report.slide.get("observed_travel_mm")
            short = ("" if seen is None or seen >= 0.8 * report.slide["object_travel_mm"] else
                     f" (the push moved it {seen:.0f} of {report.slide['object_travel_mm']:.0f} mm)")
            report.slide["outcome"] = f"no slide: no proposal is feasible from the edge{short}"
            return None
        segments = []
        if push is not None:
            segments, reason = plan_push_motion(plan.planner.scene, push, self.parts.arm_q(self.context),
                                                self.config, self.rng)
            if reason:
                report.slide["outcome"] = f"no slide: the push's motion: {reason}"
                return None
        i, f = feasible[0]
        return SlidePlan(push, segments, planner, f, i)

    # ---------------------------------------------------------------- execution
    def follow(self, trajectory) -> None:
        t = self.context.get_time()
        self.parts.arm_command.set_trajectory(self.context, trajectory, t)
        self.simulator.AdvanceTo(t + trajectory.end_time() + 0.15)

    def gripper(self, opening: float, wait: float = 0.3) -> None:
        duration = self.parts.gripper_command.set_opening(self.context, opening, self.parts.opening(self.context))
        self.simulator.AdvanceTo(self.context.get_time() + duration + wait)

    def squeeze(self, wait: float = 0.4) -> None:
        """Close on the object with the station's grip force (``GripperCommand.close``)."""
        duration = self.parts.gripper_command.close(self.context, self.parts.opening(self.context))
        self.simulator.AdvanceTo(self.context.get_time() + duration + wait)

    def execute(self, planner: RegraspPlanner, plan) -> str:
        """Run one planned regrasp in the simulator; returns "ok" or what went wrong."""
        arm = planner.scene.free.arm_index
        approach = planner.approach_from(self.parts.arm_q(self.context), plan)
        if approach is None:
            return "no path from the current pose to the pre-grasp"
        self.gripper(plan.grasp.opening, 0.0)
        self.follow(arm_trajectory(approach, arm))
        for name, segment, _ in plan.segments:
            if name == "lift":
                self.squeeze(0.4)   # the target goes through the object; force = effort limit
                if self.parts.opening(self.context) < EMPTY_OPENING:
                    return "grasp missed (fingers closed on nothing)"
            self.follow(arm_trajectory(segment, arm))
            if name == "carry" and self.parts.opening(self.context) < EMPTY_OPENING:
                return "object dropped while carried"
        self.release_gap_mm = self._lowest_point_mm()
        self.gripper(plan.grasp.opening, 0.2)
        for name, segment, _ in planner.retreat(plan):
            self.follow(arm_trajectory(segment, arm))
        self.go_home(planner, obstacle=plan.X_rel)   # the placed object where it was put
        self.simulator.AdvanceTo(self.context.get_time() + self.settle_time)
        return "ok"

    def _lowest_point_mm(self) -> float:
        """The object's lowest hull vertex above the table (mm), from the simulator (report only)."""
        X_WO = self.parts.object_pose(self.context).GetAsMatrix4()
        return float(1e3 * transform(X_WO, self.hull_O)[:, 2].min())

    def go_home(self, planner: RegraspPlanner, obstacle: np.ndarray | None = None) -> None:
        """Back to Q_HOME: a planned path if one exists, else a slow joint-space move.

        ``obstacle``: (4, 4) the planning object's anchor (the object's motion since planning)
        to plan around; None plans for the arm alone (where the object is is not known)."""
        q = self.parts.arm_q(self.context)
        if np.abs(q - Q_HOME).max() < 1e-2:
            return
        from pydrake.trajectories import PiecewisePolynomial

        planner.scene.free.set_anchor(far_away() if obstacle is None else obstacle)
        seg = plan_segment(planner.scene.free, q, Q_HOME, max(self.parts.opening(self.context) / 2, 0.0), self.config)
        planner.scene.free.set_anchor(np.eye(4))
        if seg is not None:
            self.follow(arm_trajectory(seg, planner.scene.free.arm_index))
        else:
            T = max(1.0, np.abs(q - Q_HOME).max() / 0.5)
            self.follow(PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
                [0.0, T], np.column_stack([q, Q_HOME]), np.zeros(6), np.zeros(6)))
