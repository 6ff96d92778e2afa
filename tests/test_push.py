"""Pre-grasp sliding: a push slides a plate to the table edge without tipping it, a push too high
on a tall box is refused, and only an overhanging plate gets edge grasps."""

from dataclasses import replace
from types import SimpleNamespace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pydrake")

from box_clouds import box_view

from fliptosee.robot.config import PlannerConfig
from fliptosee.robot.planning import EDGE_COM_MARGIN
from fliptosee.robot.push import (
    TIP_MARGIN,
    TIPS_WHEN_PUSHED,
    edge_grasps,
    plan_push,
    pusher_pose,
    station_edge,
    support_friction,
    sweep_distance,
)


def test_the_pusher_sweep_meets_a_point_ahead_after_its_distance_and_misses_one_beside_it():
    """The closed fingers' leading edge is 32 mm across the push: a point level with it 5 cm
    ahead is met after 5 cm, whatever the tilt; one 3 cm to the side never."""
    d = np.array([0.0, -1.0, 0.0])
    p_lead = np.array([0.65, -0.20, 0.011])
    side = np.cross([0.0, 0.0, 1.0], d)
    for tilt_deg in (0.0, 10.0, 30.0):
        X = pusher_pose(p_lead, d, np.deg2rad(tilt_deg))
        np.testing.assert_allclose(X[:3, :3].T @ X[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(X[:3, :3]) == pytest.approx(1.0)
        s = sweep_distance(X, d, np.array([p_lead + 0.05 * d, p_lead + 0.05 * d + 0.03 * side]))
        assert s[0] == pytest.approx(0.05, abs=1e-9)
        assert s[1] == np.inf


def test_push_config_names_the_bad_field():
    with pytest.raises(ValueError, match="push_tilt_deg"):
        PlannerConfig(push_tilt_deg=60.0)
    with pytest.raises(ValueError, match="push_overhang"):
        PlannerConfig(push_overhang=0.0)


def test_a_push_too_high_on_a_box_is_refused_and_a_low_one_is_not():
    """A 16 x 16 x 8 cm box 22 cm from the edge, mu 2/3: after a 4 cm overhang its COM is 4 cm
    inside the edge (the lever a).  Pushed at the fingers' default 11 mm (the patch reaches about
    16 mm), mu h / a is about 0.27; pushed at 60 mm it is about 1.0 > TIP_MARGIN."""
    from fliptosee.robot.config import StationConfig

    cloud, _ = box_view((0.16, 0.16, 0.08), (0.65, 0.0))
    mu = support_friction(StationConfig())
    assert mu == pytest.approx(2.0 / 3.0)   # Drake's 2 ab / (a + b) of the object's 0.5 and the table's 1.0
    config = PlannerConfig(push_overhang=0.04)
    low = plan_push(cloud, config, mu, np.random.default_rng(0))
    assert low.refused == ""
    assert low.lever == pytest.approx(0.04, abs=2e-3)           # 2 mm: hull samples at the faces
    assert low.tipping_ratio < 0.4
    np.testing.assert_allclose(low.direction_W, [0.0, -1.0, 0.0])
    assert low.contact_W[0] == pytest.approx(0.65, abs=0.005)   # on the line through the COM
    # 30 cm to the edge less the 8 cm half width, plus the 4 cm overhang
    assert low.overhang == pytest.approx(0.04, abs=1e-4) and low.object_travel == pytest.approx(0.26, abs=2e-3)
    high = plan_push(cloud, replace(config, push_height=0.06), mu, np.random.default_rng(0))
    assert high.refused.startswith(TIPS_WHEN_PUSHED), high.refused
    assert high.tipping_ratio > TIP_MARGIN
    assert high.contact_height >= 0.06


def test_an_overhanging_plate_gets_edge_grasps_and_one_on_the_table_none():
    """A 20 x 20 x 1.5 cm plate: 5 cm beyond the -y edge it gets pinches of the overhang with the
    lower finger below the table top; 5 cm inside the edge it gets none (it gets no ordinary grasp
    either: test_robot_grasps' plate)."""
    edge = station_edge()
    cloud, normals = box_view((0.20, 0.20, 0.015), (0.65, -edge.offset + 0.10 - 0.05))
    grasps = edge_grasps(cloud, normals, np.random.default_rng(0), edge)
    assert grasps
    for g in grasps:
        assert np.all(edge.beyond(g.contacts_W) > 0.0)
        assert abs(g.X_WT[2, 1]) > 0.99                            # closing vertical: top and bottom faces
        assert g.width == pytest.approx(0.015, abs=1e-3)           # 1 mm: sampled face points
        assert g.X_WT[2, 3] - g.opening / 2 < 0.0                  # the lower finger's inner face below the top
        assert edge.clears(g.X_WT, g.opening)                      # ... and clear of the table: past the edge
    inside, normals_in = box_view((0.20, 0.20, 0.015), (0.65, -edge.offset + 0.10 + 0.05))
    assert edge_grasps(inside, normals_in, np.random.default_rng(0), edge) == []


def test_a_push_slides_a_plate_to_the_edge_without_tipping_it(tmp_path):
    """A 24-sided disc, 16 cm across and 2 cm thick (a plate), pushed 26 cm in the station from
    its camera cloud: it ends where planned and overhangs the edge by the planned 4 cm, flat.

    Yawed 7.5 deg, a facet faces the pusher (a line contact).  Pushed at a vertex instead, the
    disc turned 8 deg and drifted 7.7 mm sideways: a point contact through the COM is unstable."""
    import trimesh
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import StationConfig
    from fliptosee.robot.planning import PlanningScene
    from fliptosee.robot.push import execute_push, plan_push_motion
    from fliptosee.robot.station import StationParts, make_station

    mesh_path = tmp_path / "plate.stl"
    trimesh.creation.cylinder(radius=0.08, height=0.02, sections=24).export(mesh_path)
    station = StationConfig(object=str(mesh_path), object_xy=(0.65, 0.0), start_yaw_deg=7.5)
    config = PlannerConfig()
    diagram = make_station(station)
    parts = StationParts.of(diagram)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    cloud = diagram.GetOutputPort("object_cloud").Eval(context).xyzs().T.astype(float)
    rng = np.random.default_rng(0)
    plan = plan_push(cloud, config, support_friction(station), rng)
    assert plan.refused == "", plan.refused
    # The default 7 cm overhang would leave the disc's COM 1 cm inside the edge: EDGE_COM_MARGIN keeps 4 cm.
    assert plan.overhang == pytest.approx(0.08 - EDGE_COM_MARGIN, abs=2e-3)
    assert plan.object_travel == pytest.approx(0.30 - 0.08 + plan.overhang, abs=2e-3)
    segments, reason = plan_push_motion(PlanningScene.build(cloud, config), plan, parts.arm_q(context), config, rng)
    assert reason == "", reason
    X_WO0 = parts.object_pose(context).GetAsMatrix4()
    execute_push(simulator, parts, segments)
    X_WO = parts.object_pose(context).GetAsMatrix4()
    planned = plan.X_rel @ X_WO0
    # 5 mm: the one-view hull's COM and extent, the contact's compliance, sideways slip on the
    # pusher (measured 2.4 mm: 1.9 across, 1.4 along the push).
    assert np.linalg.norm(X_WO[:2, 3] - planned[:2, 3]) < 0.005
    up = (X_WO[:3, :3] @ X_WO0[:3, :3].T)[:, 2]
    assert np.rad2deg(np.arccos(np.clip(up[2], -1.0, 1.0))) < 2.0   # flat (tipping 2 deg lifts an edge 2 mm)
    vertices_W = np.asarray(parts.obj.mesh_O.vertices) @ X_WO[:3, :3].T + X_WO[:3, 3]
    # 5 mm, as the position: the overhang is planned on the hull of the camera's cloud.
    assert station_edge().beyond(vertices_W).max() == pytest.approx(plan.overhang, abs=0.005)
    assert X_WO[2, 3] > 0.0                                        # still on the table


def test_the_demo_turns_a_plate_over_by_sliding_it_to_the_edge(tmp_path):
    """The example plate (a 32-sided disc, 18 cm across and 2 cm thick) at the table's middle: no grasp from any
    side keeps the lower finger out of the table, and no regrasp sequence exists, so the step
    slides it to the edge (a 5 cm overhang keeps its COM 4 cm inside), observes it there, pinches
    the overhang, turns it over and puts it down at the edge on its top face.  Its underside,
    unseen before, is then in view."""
    from fliptosee.config import load_config
    from fliptosee.examples import EXAMPLE_PLATE, write_plate
    from fliptosee.robot.config import DemoConfig
    from fliptosee.robot.demo import run, step_table

    assert write_plate(tmp_path / "plate.stl").read_bytes() == EXAMPLE_PLATE.read_bytes()   # the committed one
    config = load_config(DemoConfig, Path(__file__).parents[1] / "configs" / "demo_tiny.yaml",
                         [f"station.object={EXAMPLE_PLATE}", "method=vmf", f"out_dir={tmp_path / 'out'}"])
    first, step = run(config, progress=False).steps
    assert all(p.status.startswith("infeasible") for p in step.proposals if not p.after_slide)
    assert step.executed.startswith("slid 2")                          # 30 cm - 9 + 5: 26 cm
    assert step.slide["overhang_mm"] == pytest.approx(50.0, abs=1.0)
    assert step.slide["outcome"] == "ok"
    assert step.proposals[step.chosen].after_slide
    np.testing.assert_allclose(step.proposals[step.chosen].normal_C, [0.0, 0.0, 1.0], atol=0.05)   # turned over
    assert step.settled_as_predicted and step.settle_error_deg < 2.0
    assert first.coverage < 0.6 < 0.9 < step.coverage                  # the top, then the underside too
    assert "slide to the table edge: pushed 2" in step_table([step])


def test_a_narrow_face_is_not_put_down_at_the_table_edge():
    """At the edge a face under ``min_support_area`` is refused before any placement is sampled
    (there it would tip off the table); a larger one goes on to the placements (here all with the
    centre of mass beyond the edge)."""
    from fliptosee.robot.planning import COM_OFF_EDGE, NARROW_AT_EDGE, RegraspPlanner

    edge = station_edge()
    planner = RegraspPlanner.__new__(RegraspPlanner)   # the check's first gates only
    planner.config, planner.grasps, planner.edge = PlannerConfig(min_support_area=4e-4), [object()], edge
    planner.rng = np.random.default_rng(0)
    planner.cloud_W = box_view((0.1, 0.1, 0.02), (0.65, -edge.offset - 0.10))[0]   # wholly beyond the edge
    planner._com = planner.cloud_W.mean(axis=0)
    for area, constraint in ((3e-4, NARROW_AT_EDGE), (5e-4, COM_OFF_EDGE)):
        planner.resting_normal = lambda n, a=area: (np.array([0.0, 0.0, -1.0]), True, a)
        verdict = planner.check(SimpleNamespace(normal_C=np.array([0.0, 0.0, -1.0])))
        assert (verdict.feasible, verdict.constraint) == (False, constraint)
