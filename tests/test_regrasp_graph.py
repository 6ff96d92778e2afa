"""Regrasp sequences through intermediate placements: the graph search on constructed graphs, and
on the L block's planners, where turning it upside down takes two quarter turns."""

from types import SimpleNamespace

import numpy as np
import pytest

from box_clouds import box_view

from fliptosee.robot.regrasp_graph import (
    PlanningEdges,
    intermediate_candidates,
    motion_of,
    shortest_sequence,
)


def _graph(edges: dict[tuple[int, int], float]):
    """An edge test over fixed edges {(a, b): gain} that records what it was asked."""
    asked = []

    def edge(a, b, via):
        asked.append((a, b, len(via)))
        return None if (a, b) not in edges else SimpleNamespace(a=a, b=b, gain=edges[(a, b)])

    return edge, asked


def test_two_pick_and_places_reach_a_target_that_one_cannot():
    """0 = current, 1 = target, 2 = intermediate: no edge 0 -> 1, but 0 -> 2 -> 1."""
    edge, asked = _graph({(0, 2): 0.0, (2, 1): 5.0})
    sequence = shortest_sequence(edge, [1], [2], lambda hop: hop.gain, max_intermediate=2)
    assert sequence.nodes == [0, 2, 1] and sequence.intermediates == [2]
    assert [(h.a, h.b) for h in sequence.hops] == [(0, 2), (2, 1)]
    # Level 1 tries the target, level 2 the intermediate and then the target from it (with the
    # path that reached it); nothing else, nothing twice.
    assert asked == [(0, 1, 0), (0, 2, 0), (2, 1, 1)]
    # Direct only: no sequence.
    assert shortest_sequence(_graph({(0, 2): 0.0, (2, 1): 5.0})[0], [1], [2], lambda hop: hop.gain, 0) is None


def test_fewest_pick_and_places_first_then_the_largest_gain():
    # 0 -> 1 directly (gain 1) beats 0 -> 3 -> 2 (gain 9): fewer pick-and-places.
    edge, _ = _graph({(0, 1): 1.0, (0, 3): 0.0, (3, 2): 9.0})
    assert shortest_sequence(edge, [1, 2], [3], lambda hop: hop.gain, 2).nodes == [0, 1]
    # Two targets at two pick-and-places each: the larger gain at the target wins.
    edge, _ = _graph({(0, 3): 0.0, (0, 4): 0.0, (3, 1): 2.0, (4, 2): 7.0})
    assert shortest_sequence(edge, [1, 2], [3, 4], lambda hop: hop.gain, 2).nodes == [0, 4, 2]
    # Three pick-and-places, through two intermediates, only when allowed.
    chain = {(0, 2): 0.0, (2, 3): 0.0, (3, 1): 1.0}
    assert shortest_sequence(_graph(chain)[0], [1], [2, 3], lambda hop: hop.gain, 2).nodes == [0, 2, 3, 1]
    assert shortest_sequence(_graph(chain)[0], [1], [2, 3], lambda hop: hop.gain, 1) is None


def test_no_path_goes_back_to_a_reached_node_and_each_intermediate_is_reached_once():
    # 2 and 3 are reached from 0 at level 2; 2 <-> 3 are never tried, nor 0 again.
    edge, asked = _graph({(0, 2): 0.0, (0, 3): 0.0, (2, 3): 0.0, (3, 2): 0.0, (2, 0): 0.0})
    assert shortest_sequence(edge, [1], [2, 3], lambda hop: hop.gain, 3) is None
    assert sorted(asked) == [(0, 1, 0), (0, 2, 0), (0, 3, 0), (2, 1, 1), (3, 1, 1)]


def test_intermediate_candidates_drop_near_duplicates_and_put_quarter_turns_first():
    down, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
    side = np.array([1.0, 0.0, 0.0])
    tilted = np.array([np.sin(np.deg2rad(30)), 0.0, -np.cos(np.deg2rad(30))])   # 30 deg from down
    near_side = np.array([np.cos(np.deg2rad(2)), np.sin(np.deg2rad(2)), 0.0])     # within eps of side
    near_down = np.array([np.sin(np.deg2rad(3)), 0.0, -np.cos(np.deg2rad(3))])
    got = intermediate_candidates(down, [up], [tilted, side, near_side, near_down, up], cap=4)
    # side splits the half turn into 90 + 90 deg; tilted into 30 + 150 deg.
    np.testing.assert_array_equal(got, [side, tilted])
    assert len(intermediate_candidates(down, [up], [tilted, side], cap=1)) == 1
    assert intermediate_candidates(down, [], [side], cap=4) == []


def test_planning_edges_check_each_edge_once_on_the_planner_at_the_predicted_pose():
    """Node 2 is reached by a quarter turn about x; from there, b's normal is checked moved with it."""
    quarter = np.eye(4)
    quarter[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    built, checks = [], []

    class Planner:
        def __init__(self, name):
            self.name = name

        def check(self, support, visibility):
            checks.append((self.name, support.node, np.round(support.normal_C, 12).tolist(), visibility))
            plan = SimpleNamespace(X_rel=quarter, visibility=1.0)
            return SimpleNamespace(feasible=True, plan=plan, proposal=support)

    def planner_at(X_a):
        built.append(X_a)
        return Planner(f"at {len(built)}"), "vis"

    normals_W = [[0, 0, -1], [0, 0, 1], [0, 1, 0]]
    edges = PlanningEdges(normals_W, Planner("now"), "vis now", planner_at,
                          {(0, 1): SimpleNamespace(feasible=False)})
    assert edges(0, 1, []) is None                       # known: not checked again
    hop = edges(0, 2, [])
    assert hop is not None and checks == [("now", 2, [0, 1, 0], "vis now")]
    np.testing.assert_array_equal(motion_of([hop, hop]), quarter @ quarter)
    assert edges(2, 1, [hop]) is not None and edges(2, 1, [hop]) is not None
    assert len(built) == 1 and len(checks) == 2
    np.testing.assert_array_equal(built[0], quarter)
    # (0, 0, 1) turned a quarter about x is (0, -1, 0): the target's normal where the object is then.
    assert checks[1] == ("at 1", 1, [0.0, -1.0, 0.0], "vis")


def test_a_flat_box_turns_upside_down_in_two_quarter_turns_but_not_in_one():
    """Drake: a 5 cm flat box cannot be turned over in one pick-and-place (a side grasp of a
    box that low would put the gripper into the table), but a quarter turn onto a side face,
    then another onto its top, gets there: the planned motions take +z onto gravity."""
    pytest.importorskip("pydrake")
    from fliptosee.robot.config import CameraConfig, PlannerConfig
    from fliptosee.robot.planning import NO_REACH_AFTER_TURN, TABLE_AT_PLACE
    from fliptosee.robot.regrasp import make_planner, transform
    from fliptosee.robot.regrasp_graph import Support

    cloud, normals = box_view((0.14, 0.10, 0.05), n=1500)
    config, rng = PlannerConfig(), np.random.default_rng(0)
    camera = np.asarray(CameraConfig().position_W, float)
    planner, visibility = make_planner(cloud, normals, [], camera, config, rng)
    down, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
    direct = planner.check(Support(up, 1), visibility)
    # A half turn makes a top grasp approach from below and puts a side grasp into the table.
    assert not direct.feasible and direct.constraint in (NO_REACH_AFTER_TURN, TABLE_AT_PLACE)
    mids = intermediate_candidates(down, [up], list(planner.rest_normals), cap=2)
    # The hull's stable faces less the current one and the target: the four sides, quarter turns.
    assert len(mids) == 2 and all(abs(m[2]) < 1e-6 for m in mids)

    def planner_at(X_a):
        return make_planner(transform(X_a, cloud), normals @ X_a[:3, :3].T, [], camera, config, rng)

    edges = PlanningEdges(np.array([down, up, *mids]), planner, visibility, planner_at, {(0, 1): direct})
    assert shortest_sequence(edges, [1], [2, 3], lambda f: f.plan.visibility, max_intermediate=0) is None
    sequence = shortest_sequence(edges, [1], [2, 3], lambda f: f.plan.visibility, max_intermediate=1)
    assert sequence is not None and len(sequence.hops) == 2 and sequence.intermediates[0] in (2, 3)
    R = motion_of(sequence.hops)[:3, :3]
    # Each hop turns the face it plans for exactly onto gravity (placement_motion is exact).
    np.testing.assert_allclose(R @ up, down, atol=1e-9)
    np.testing.assert_allclose(sequence.hops[0].plan.X_rel[:3, :3] @ mids[sequence.intermediates[0] - 2], down,
                               atol=1e-9)


def test_a_step_executes_the_intermediate_then_the_target_and_reports_both(monkeypatch):
    """Explorer.step with no proposal feasible at once: it executes the sequence's first
    pick-and-place (an intermediate, not a try), observes again, re-plans with the target
    among the proposals and executes it; the report and the printed table show both."""
    pytest.importorskip("pydrake")
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot import regrasp
    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.demo import step_table
    from fliptosee.robot.planning import Feasibility
    from fliptosee.robot.prior_system import PlacementPriorSystem
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.regrasp_graph import Support
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small"), prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    explorer = Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0),
                        max_tries=1, use_simulator_pose=True)
    explorer.observe(StepReport(0), np.eye(4))
    proposals = [p.normal_C for p in explorer.proposals]
    assert len(proposals) >= 3
    side = np.array([1.0, 0.0, 0.0])                    # the intermediate: some stable side face
    target = proposals[1]                               # reachable only from it
    built, executed = [], []

    class Planner:
        grasps = [object()]
        rest_normals = np.array([side])

        def __init__(self):
            self.index = len(built)
            built.append(self)

        def check(self, p, visibility):
            n = np.asarray(p.normal_C)
            # 0 -> side; side -> target (X_rel is the identity: the normal is unchanged); and the
            # target re-planned after the intermediate's view.
            ok = ((self.index == 0 and isinstance(p, Support) and np.allclose(n, side))
                  or (self.index == 1 and isinstance(p, Support) and np.allclose(n, target))
                  or (self.index == 2 and np.allclose(n, target)))
            plan = SimpleNamespace(X_rel=np.eye(4), visibility=1.0, n_rest_C=n, support_area=0.0)
            return Feasibility(p, ok, "ok" if ok else "no", plan if ok else None)

    monkeypatch.setattr(regrasp, "make_planner", lambda *args, **kwargs: (Planner(), None))
    monkeypatch.setattr(Explorer, "execute", lambda self, planner, plan: executed.append(plan.n_rest_C) or "ok")
    monkeypatch.setattr(Explorer, "_plan_slide", lambda *args: pytest.fail("a slide planned where a sequence exists"))
    report = explorer.step(1)
    # Planners: now, at the side (the search), and after the intermediate's new view.
    assert len(built) == 3
    np.testing.assert_array_equal(executed, [side, target])
    assert [v["normal_C"] for v in report.intermediate] == [side.tolist()]
    assert report.intermediate[0]["outcome"] == "ok"
    # execute moved nothing: the block still rests on its start face, 90 deg from the side face.
    assert report.intermediate[0]["settle_error_deg"] == pytest.approx(90.0, abs=1e-6)
    assert report.executed.startswith("via (+1.00, +0.00, +0.00): ok; #") and report.executed.endswith(": ok")
    assert report.chosen is not None
    np.testing.assert_array_equal(report.proposals[report.chosen].normal_C, target)
    assert "via n_C = (+1.00, +0.00, +0.00)  intermediate placement: ok" in step_table([report])


def test_an_unlikely_face_with_a_large_view_loses_to_a_likely_one_with_a_smaller_view():
    pytest.importorskip("pydrake")
    from fliptosee.robot.regrasp import expected_gain

    def verdict(visibility, p_stable):
        return SimpleNamespace(proposal=SimpleNamespace(p_stable=p_stable), plan=SimpleNamespace(visibility=visibility))

    unlikely, likely, unknown = verdict(0.030, 0.2), verdict(0.020, 0.9), verdict(0.030, None)
    assert expected_gain(unlikely) == pytest.approx(0.006)
    assert expected_gain(likely) == pytest.approx(0.018)
    assert max([unlikely, likely], key=expected_gain) is likely
    assert expected_gain(unknown) == 0.030              # a baseline without a calibration: the gain alone
    assert expected_gain(SimpleNamespace(proposal=object(), plan=SimpleNamespace(visibility=0.01))) == 0.01
    assert expected_gain(unlikely, weighted=False) == 0.030  # PlannerConfig.weight_by_p_stable off: the gain


def test_a_plan_on_a_large_hull_face_goes_before_a_larger_view_on_a_small_one():
    from fliptosee.robot.config import PlannerConfig
    from fliptosee.robot.regrasp import choice_key

    def verdict(visibility, support_area):
        return SimpleNamespace(proposal=SimpleNamespace(p_stable=None),
                               plan=SimpleNamespace(visibility=visibility, support_area=support_area))

    narrow, broad, broader_view = verdict(0.030, 1e-4), verdict(0.010, 5e-4), verdict(0.020, 4e-4)
    config = PlannerConfig()                                    # min_support_area 4 cm^2
    assert sorted([narrow, broad, broader_view], key=lambda f: choice_key(f, config)) == [broader_view, broad, narrow]
    gain_only = PlannerConfig(min_support_area=0.0)
    assert sorted([narrow, broad, broader_view], key=lambda f: choice_key(f, gain_only)) == [narrow, broader_view, broad]


def test_a_diverged_simulation_ends_the_run_with_its_reason_and_later_steps_are_not_run():
    pytest.importorskip("pydrake")
    from fliptosee.robot.regrasp import Explorer

    explorer = Explorer.__new__(Explorer)          # no station: the step's bookkeeping only
    explorer.coverage_now, explorer.cloud_M, explorer.diverged = 0.5, np.zeros((7, 3)), ""

    def diverge(report):
        raise RuntimeError("The SAP solver failed to converge at simulation time = 31.052. Reasons for "
                           "divergence and possible solutions include:\n  1. ...")

    explorer._step = diverge
    first = explorer.step(1)
    assert first.executed == "the simulation diverged (The SAP solver failed to converge at simulation time = 31.052)"
    assert (first.coverage, first.n_points, first.chosen) == (0.5, 7, None)
    explorer._step = lambda report: pytest.fail("a step ran on a diverged simulation")
    assert explorer.step(2).executed == f"not run: {first.executed}"

    def other(report):
        raise RuntimeError("something else")

    def nan(report):
        raise RuntimeError("SceneGraph encountered a non-finite value (e.g., NaN or infinity) on a pose input port. "
                           "It came from the input associated with source id 126851 and name 'plant'.")

    explorer.diverged, explorer._step = "", nan
    assert explorer.step(3).executed == ("the simulation diverged (SceneGraph encountered a non-finite value "
                                         "(e.g., NaN or infinity) on a pose input port)")
    explorer.diverged, explorer._step = "", other
    with pytest.raises(RuntimeError, match="something else"):    # only divergence is a reported outcome
        explorer.step(4)


def test_an_object_that_fell_off_the_table_stops_the_simulation_and_ends_the_run():
    """The explorer's monitor fails the simulation once the object is below the table top and off
    its footprint (Drake raises with its message, before free fall makes SAP diverge), not while it
    is under the top but over the table; the step reports it and the run ends."""
    pytest.importorskip("pydrake")
    from functools import partial

    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.regrasp import FELL_OFF, FELL_OFF_Z, Explorer
    from fliptosee.robot.station import StationParts, make_station

    diagram = make_station(StationConfig(object="l_small"))
    parts = StationParts.of(diagram)
    simulator = Simulator(diagram)
    watcher = SimpleNamespace(parts=parts)
    simulator.set_monitor(partial(Explorer.fell_off, watcher))
    simulator.AdvanceTo(0.05)   # on the table: nothing to report
    plant_context = parts.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    parts.plant.SetFreeBodyPose(plant_context, parts.object_body, RigidTransform([0.65, 0.0, FELL_OFF_Z - 0.01]))
    simulator.AdvanceTo(0.06)   # under the table top, but over it (a contact glitch): goes on
    parts.plant.SetFreeBodyPose(plant_context, parts.object_body, RigidTransform([0.65, -0.6, FELL_OFF_Z - 0.01]))
    with pytest.raises(RuntimeError, match=FELL_OFF) as stopped:
        simulator.AdvanceTo(0.1)

    explorer = Explorer.__new__(Explorer)
    explorer.coverage_now, explorer.cloud_M, explorer.diverged = 0.5, np.zeros((7, 3)), ""

    def fall(report):
        raise stopped.value   # what Drake raised

    explorer._step = fall
    assert explorer.step(1).executed == FELL_OFF
    assert explorer.step(2).executed == f"not run: {FELL_OFF}"


def test_with_no_sequence_the_step_slides_pushes_again_when_short_then_pinches(monkeypatch):
    """No prehensile plan and no sequence (no grasps): the step pushes, observes, pushes again
    (the first push fell short: the next one is planned from what is seen), and after
    MAX_PUSHES pinches the overhang from where the object is, as its try."""
    pytest.importorskip("pydrake")
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot import regrasp
    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.demo import step_table
    from fliptosee.robot.planning import Feasibility
    from fliptosee.robot.prior_system import PlacementPriorSystem
    from fliptosee.robot.push import PushPlan
    from fliptosee.robot.regrasp import MAX_PUSHES, MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small"), prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    explorer = Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0),
                        max_tries=1, use_simulator_pose=True)
    explorer.observe(StepReport(0), np.eye(4))
    pushes, edges, executed = [], [], []

    class Planner:
        grasps = []                                     # no sequence can be searched
        rest_normals = np.zeros((0, 3))
        scene = None

        def __init__(self, edge):
            self.edge = edge
            edges.append(edge is not None)

        def check(self, p, visibility):
            plan = SimpleNamespace(X_rel=np.eye(4), visibility=1.0, n_rest_C=np.asarray(p.normal_C), support_area=0.0)
            ok = self.edge is not None                  # only a pinch of the overhang is feasible
            return Feasibility(p, ok, "ok" if ok else "no", plan if ok else None)

    def plan_push(cloud_W, config, mu, rng, edge=None):
        return PushPlan(direction_W=np.array([0.0, -1.0, 0.0]), X_start=np.eye(4), travel=0.1, object_travel=0.1,
                        overhang=0.07)

    monkeypatch.setattr(regrasp, "make_planner", lambda *args, edge=None: (Planner(edge), None))
    monkeypatch.setattr(regrasp, "plan_push", plan_push)
    monkeypatch.setattr(regrasp, "plan_push_motion", lambda *args: (["the push's motion"], ""))
    monkeypatch.setattr(regrasp, "execute_push", lambda simulator, parts, segments: pushes.append(segments))
    monkeypatch.setattr(Explorer, "execute", lambda self, planner, plan: executed.append(planner.edge) or "ok")
    report = explorer.step(1)
    assert MAX_PUSHES == 2 and pushes == [["the push's motion"]] * 2
    # Planners: at the start (prehensile) and at the first push's predicted pose; after each push,
    # the observed pose and the next push's pose; after the second, the pinch from the observed pose.
    assert edges == [False, True, False, True, False, True]
    assert len(executed) == 1 and executed[0] is not None
    assert report.executed.startswith("slid 100 mm to the table edge; slid 100 mm more to the table edge; #")
    assert report.executed.endswith(": ok")
    assert report.slide["pushes"] == 2 and report.slide["outcome"] == "ok"
    assert report.proposals[report.chosen].after_slide
    assert "slide to the table edge: pushed 100 mm to a 70 mm overhang" in step_table([report])
