"""PlacementPriorSystem under FixValue/Eval and wired into the station; the Rodrigues alignment
that turns a normal into a placement."""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pydrake")

from pydrake.perception import PointCloud

from fliptosee.geometry.rotations import GRAVITY_W, rotation_aligning
from fliptosee.robot.planning import placement_motion
from fliptosee.robot.prior_system import PlacementPriorSystem, make_proposer


def _box_cloud(size=(0.12, 0.06, 0.04), n=2000, seed=0) -> np.ndarray:
    """Points on the five faces of a box resting on z = 0 that a camera above could see."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size) / 2
    pts = rng.uniform(-half, half, (n, 3))
    axis = rng.integers(0, 3, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    sign[axis == 2] = 1.0                                      # the bottom is never seen
    pts[np.arange(n), axis] = sign * half[axis]
    return pts + [0.65, 0.0, half[2]]


def _eval(system, cloud: np.ndarray):
    context = system.CreateDefaultContext()
    pc = PointCloud(len(cloud))
    pc.mutable_xyzs()[:] = cloud.T
    system.get_input_port(0).FixValue(context, pc)
    return system.get_output_port(0).Eval(context)


def test_chsa_system_ranks_the_box_side_faces():
    proposals = _eval(PlacementPriorSystem("chsa", k=5), _box_cloud())
    assert 1 <= len(proposals) <= 5
    assert [p.rank for p in proposals] == list(range(len(proposals)))
    assert all(a.score >= b.score for a, b in itertools.pairwise(proposals))
    for p in proposals:
        assert np.linalg.norm(p.normal_C) == pytest.approx(1.0)
        # An axis-aligned box rests on axis-aligned faces; the current one (-z) is excluded.
        assert np.max(np.abs(p.normal_C)) == pytest.approx(1.0, abs=1e-6)
        assert p.normal_C[2] > -0.99


def test_system_gives_no_proposals_for_a_tiny_cloud():
    assert _eval(PlacementPriorSystem("chsa"), _box_cloud(n=10)) == []


def test_random_method_is_a_function_of_seed_and_cloud():
    propose = make_proposer("random", k=3, seed=7)
    a, again = propose(_box_cloud()), propose(_box_cloud())          # no hidden call counter
    b = make_proposer("random", k=3, seed=7)(_box_cloud())
    other_seed = make_proposer("random", k=3, seed=8)(_box_cloud())
    other_cloud = propose(_box_cloud(seed=1))
    normals = [np.array([p.normal_C for p in x]) for x in (a, again, b, other_seed, other_cloud)]
    np.testing.assert_array_equal(normals[0], normals[1])
    np.testing.assert_array_equal(normals[0], normals[2])
    assert not np.allclose(normals[0], normals[3]) and not np.allclose(normals[0], normals[4])


def test_unknown_method_and_missing_weights_are_clear_errors(monkeypatch, tmp_path):
    with pytest.raises(ValueError, match="unknown proposal method"):
        make_proposer("nope")
    with pytest.raises(FileNotFoundError, match="method vmf: weights not found at /nonexistent/model.pt"):
        make_proposer("vmf", weights="/nonexistent/model.pt")
    with pytest.raises(ValueError, match="geometric"):
        make_proposer("chsa", hull=True)
    with pytest.raises(ValueError, match="mirror=True rescores a learned prior's candidates; method 'rpf' is geometric"):
        make_proposer("rpf", mirror=True)
    monkeypatch.setattr("fliptosee.prior.DEFAULT_WEIGHTS", tmp_path / "vmf_blocks.pt")   # a clone without them
    with pytest.raises(FileNotFoundError, match="committed learned prior not found"):
        make_proposer("vmf")


def test_a_ranking_the_weights_cannot_give_is_an_error_before_the_demo_starts(tiny_checkpoint, tmp_path):
    from fliptosee.models.checkpoint import load_checkpoint, save_checkpoint

    ck = load_checkpoint(tiny_checkpoint)
    del ck["robustness_heads"]
    bare = tmp_path / "no_heads.pt"
    save_checkpoint(bare, ck)
    for ranking in ("joint", "robustness"):
        with pytest.raises(ValueError, match=f"ranking '{ranking}' needs a robustness head"):
            make_proposer("vmf", ranking=ranking, weights=str(bare))
    assert len(make_proposer("vmf", k=3, ranking="density", weights=str(bare))(_box_cloud())) == 3


def test_voxel_option_downsamples_the_input_as_the_capture_does():
    from fliptosee.geometry.clouds import voxel_down

    cloud = _box_cloud(n=4000)
    system = PlacementPriorSystem("chsa", k=5, voxel=0.01)
    context = system.CreateDefaultContext()
    pc = PointCloud(len(cloud))
    pc.mutable_xyzs()[:] = cloud.T
    system.get_input_port(0).FixValue(context, pc)
    expected = voxel_down(pc.xyzs().T, 0.01)    # from the float32 cloud, as Explorer.capture
    np.testing.assert_array_equal(system.points(context), expected)
    got = system.get_output_port(0).Eval(context)
    direct = make_proposer("chsa", k=5)(expected)
    np.testing.assert_array_equal([p.normal_C for p in got], [p.normal_C for p in direct])


def test_regrasp_loop_takes_its_proposals_from_the_station_port(monkeypatch):
    """segmenter -> placement_prior in the diagram; Explorer ranks what the port gives, in the capture's context."""
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot import regrasp
    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.grasps import NO_ANTIPODAL_PAIR, GraspSearch
    from fliptosee.robot.planning import RegraspPlanner
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small"), prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    wires = {(dst.get_name(), dst.get_input_port(int(i)).get_name()): (src.get_name(), src.get_output_port(int(o)).get_name())
             for (dst, i), (src, o) in diagram.connection_map().items()}
    assert wires[("placement_prior", "point_cloud")] == ("segmenter", "object_cloud")
    simulator = Simulator(diagram)   # t = 0: the object rests 1 mm above the table, in view
    # No slide: its checks from the table edge would be reported after the port's proposals.
    explorer = Explorer(diagram, simulator, PlannerConfig(slide=False), np.random.default_rng(0))
    explorer.observe(StepReport(0), np.eye(4))
    port = diagram.GetOutputPort("proposals").Eval(explorer.context)
    # The captured cloud is world-aligned (+z up), as the prior expects; calling CHSA on it directly
    # gives exactly the port's value (bitwise: same points, same deterministic method).
    direct = make_proposer("chsa", k=5)(explorer.latest_W)
    assert len(direct) >= 2 and all(p.method == "chsa" for p in port)
    np.testing.assert_array_equal([p.normal_C for p in port], [p.normal_C for p in direct])
    assert [p.score for p in port] == [p.score for p in direct]
    assert [p.normal_C.tolist() for p in explorer.proposals] == [p.normal_C.tolist() for p in port]

    # One step with no grasps: every proposal is reported (nothing is executed), in the port's order,
    # each naming the constraint the grasp search failed on.
    search = GraspSearch()   # what antipodal_grasps returns when no contact pair is antipodal

    def make_planner(cloud_W, outward_W, views_W, camera_W, config, rng, edge=None):
        return RegraspPlanner(SimpleNamespace(config=config), cloud_W, search.grasps, rng, search.failure), None

    monkeypatch.setattr(regrasp, "make_planner", make_planner)
    report = explorer.step(1)
    assert report.executed == "no feasible proposal"
    np.testing.assert_array_equal([p.normal_C for p in report.proposals], [p.normal_C for p in port])
    assert {p.status for p in report.proposals} <= {f"infeasible: {NO_ANTIPODAL_PAIR}", "visited"}
    assert {p.constraint for p in report.proposals if p.status != "visited"} == {NO_ANTIPODAL_PAIR}
    assert {p.method for p in report.proposals} == {"chsa"}


def test_a_failed_execution_replans_on_the_new_view_and_never_retries_that_normal(monkeypatch):
    """A failed try may have moved the object: the loop observes again, builds a new planner on
    the new estimate and skips the normal that failed; at most ``max_tries`` executions."""
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot import regrasp
    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.planning import Feasibility
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small"), prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    explorer = Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0), max_tries=2)
    explorer.observe(StepReport(0), np.eye(4))
    assert len(explorer.proposals) >= 3
    planned_on, executed = [], []

    class Planner:   # every proposal feasible; a higher-ranked one reveals more
        grasps = [object()]

        def check(self, p, visibility):
            rank = [q.normal_C.tolist() for q in explorer.proposals].index(p.normal_C.tolist())
            return Feasibility(p, True, "", SimpleNamespace(visibility=-rank, support_area=0.0))

    def make_planner(cloud_W, *args, **kwargs):
        planned_on.append(len(explorer.views))
        return Planner(), None

    def execute(planner, plan):
        executed.append(plan)
        return "grasp missed (fingers closed on nothing)"

    monkeypatch.setattr(regrasp, "make_planner", make_planner)
    monkeypatch.setattr(Explorer, "execute", lambda self, planner, plan: execute(planner, plan))
    monkeypatch.setattr(Explorer, "go_home", lambda self, planner: None)
    first = explorer.proposals[0].normal_C
    report = explorer.step(1)
    assert planned_on == [1, 2]            # the second plan saw the view taken after the failure
    assert len(executed) == 2 and report.chosen is None
    assert report.executed.count("grasp missed") == 2
    status = {tuple(p.normal_C): p.status for p in report.proposals}
    assert status[tuple(first)] == "failed this step"   # same object, same pose: the same normal
    assert list(status.values()).count("failed this step") == 1


def test_a_first_capture_that_sees_no_object_is_an_error_naming_the_crop_box():
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    config = StationConfig(object="l_small", crop_min_W=(0.3, 0.2, 0.004), crop_max_W=(1.0, 0.4, 0.4))
    diagram = make_station(config, prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    explorer = Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"first capture saw 0 object points .* crop box \(0.3, 0.2, 0.004\)"):
        explorer.observe(StepReport(0), np.eye(4))


def test_explorer_refuses_a_station_without_a_prior():
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.regrasp import Explorer
    from fliptosee.robot.station import make_station

    for prior, match in ((None, "needs a station with a placement prior"),
                         (PlacementPriorSystem("chsa", voxel=0.01), "placement_prior downsamples with voxel=0.01")):
        diagram = make_station(StationConfig(object="l_small"), prior=prior)
        with pytest.raises(ValueError, match=match):
            Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0))


@pytest.mark.parametrize("n", [[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0],   # +z: antiparallel to g
                               [0.0, 0.0, -1.0], [0.3, -0.5, 0.81]])
def test_rodrigues_alignment_takes_the_normal_onto_gravity(n):
    n = np.asarray(n) / np.linalg.norm(n)
    R = rotation_aligning(n, GRAVITY_W)
    np.testing.assert_allclose(R @ n, GRAVITY_W, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Minimal: the rotation angle equals the angle between n and g (pi when antiparallel).
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    assert angle == pytest.approx(np.arccos(np.clip(n @ GRAVITY_W, -1, 1)), abs=1e-7)


def test_placement_motion_puts_the_proposed_face_down_at_the_sampled_spot():
    cloud = _box_cloud()
    n_C = np.array([1.0, 0.0, 0.0])
    X = placement_motion(cloud, n_C, yaw=0.7, xy=np.array([0.6, 0.1]), clearance=0.01)
    np.testing.assert_allclose(X[:3, :3] @ n_C, GRAVITY_W, atol=1e-12)   # yaw keeps it on g
    moved = cloud @ X[:3, :3].T + X[:3, 3]
    assert moved[:, 2].min() == pytest.approx(0.01)
    np.testing.assert_allclose(moved.mean(axis=0)[:2], [0.6, 0.1], atol=1e-12)


@pytest.mark.parametrize("option", ["hull", "mirror"])
def test_vmf_system_with_hull_check_or_mirror_average_matches_the_prior(tiny_checkpoint, option):
    """The system's hull and mirror options are PlacementPrior.propose's, point for point."""
    from fliptosee.prior import PlacementPrior

    cloud = _box_cloud()
    system = PlacementPriorSystem("vmf", k=5, weights=str(tiny_checkpoint), **{option: True})
    context = system.CreateDefaultContext()
    pc = PointCloud(len(cloud))
    pc.mutable_xyzs()[:] = cloud.T
    system.get_input_port(0).FixValue(context, pc)
    got = system.get_output_port(0).Eval(context)
    want = PlacementPrior.load(tiny_checkpoint).propose(system.points(context), k=5, ranking="joint", **{option: True})
    np.testing.assert_array_equal([p.normal_C for p in got], [p.normal_C for p in want])
    assert [p.score for p in got] == [p.score for p in want]


@pytest.mark.parametrize("method", ["chsa", "rpf"])
def test_geometric_proposer_sees_the_cloud_normalised_as_the_baselines_expect(method):
    """The baselines' thresholds are in units of a normalised view (RPF: 2 % of the unit radius);
    the station's clouds are metric.  On the raw 12 x 6 x 4 cm box, RPF's 0.02 m gate would swallow
    the whole box into one plane."""
    import zlib

    from fliptosee.baselines.geometric import GEOMETRIC_METHODS
    from fliptosee.geometry.clouds import normalise

    cloud = _box_cloud()
    got = make_proposer(method, k=5, seed=3)(cloud)
    # The proposer's documented rng: seed and the bytes of the cloud it is given.
    rng = np.random.default_rng(np.random.SeedSequence([3, zlib.crc32(np.ascontiguousarray(cloud).tobytes())]))
    normals, scores = GEOMETRIC_METHODS[method](normalise(cloud)[0], 5, rng)
    assert len(got) == len(normals) >= 4          # the box's side faces and its top
    np.testing.assert_array_equal([p.normal_C for p in got], normals)
    assert [p.score for p in got] == list(scores)


def test_cumulative_cloud_normals_point_outward_where_an_earlier_view_saw_them(monkeypatch):
    """The faces the first view saw face away from the camera after a half turn; the grasps of
    the next step must still get their outward normals (the antipodal test rejects inward ones)."""
    import trimesh
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.systems.analysis import Simulator

    from fliptosee.robot import regrasp
    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    diagram = make_station(StationConfig(object="l_small"), prior=PlacementPriorSystem("chsa", k=5, voxel=MERGE_VOXEL))
    explorer = Explorer(diagram, Simulator(diagram), PlannerConfig(), np.random.default_rng(0),
                        use_simulator_pose=True)
    explorer.observe(StepReport(0), np.eye(4))
    parts, context = explorer.parts, explorer.context
    X_WO0 = parts.object_pose(context)
    half_turn = RotationMatrix.MakeZRotation(np.pi)   # about the vertical through the COM (O's origin)
    X_WO = RigidTransform(half_turn @ X_WO0.rotation(), X_WO0.translation())
    parts.plant.SetFreeBodyPose(parts.plant.GetMyMutableContextFromRoot(context), parts.object_body, X_WO)
    explorer.observe(StepReport(1), X_WO0.GetAsMatrix4() @ X_WO.inverse().GetAsMatrix4())

    class Seen(Exception):
        pass

    def spy(cloud_W, normals_W, *args, **kwargs):
        raise Seen(cloud_W, normals_W)

    monkeypatch.setattr(regrasp, "antipodal_grasps", spy)
    with pytest.raises(Seen) as seen:
        explorer._plan(StepReport(1), [])
    cloud_W, normals_W = seen.value.args
    assert len(cloud_W) == len(explorer.cloud_M)
    # Truth: the normal of the nearest mesh triangle, in W.
    X_OW = X_WO.inverse().GetAsMatrix4()
    _, _, triangle = trimesh.proximity.closest_point(parts.obj.mesh_O, cloud_W @ X_OW[:3, :3].T + X_OW[:3, 3])
    true_W = parts.obj.mesh_O.face_normals[triangle] @ X_WO.rotation().matrix().T
    outward = np.einsum("ij,ij->i", normals_W, true_W) > 0
    # Every estimate within 90 deg of the truth (edge blends of two faces stay outward) but for
    # faces a view grazes at ~85 deg, whose strips of points give poor normals in a single view
    # too (2.5 % of them here).  Oriented towards the current camera, the faces the first view
    # saw came out inward: 69 % outward.
    assert outward.mean() > 0.95, outward.mean()
