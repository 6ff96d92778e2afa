"""Feasibility checking of 5 ranked proposals, end to end (issue 5 goal: <= 2 s on this CPU).

The station's first view of the default L block gives the cloud; CHSA gives 5 proposals.
Each repeat starts from scratch (fresh planner, same seed) and times two things:

  * ``check``: the 5 calls of ``RegraspPlanner.check`` (grasp IK at pre-grasp, grasp,
    lift, pre-place, place; KTO between them; placement samples ranked by visibility),
    with nothing cached from an earlier repeat;
  * ``end to end``: that plus normals, free-space carving, antipodal grasps, the two
    planning plants and the visibility objective (everything after the capture).

Medians over ``--repeats``.  A measurement, not a test.

    .venv/bin/python benchmarks/feasibility.py --repeats 5
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--object", default="l_block")
    parser.add_argument("--method", default="chsa")
    args = parser.parse_args()

    from pydrake.systems.analysis import Simulator

    from fliptosee.robot.config import PlannerConfig, StationConfig
    from fliptosee.robot.perception import DepthView, estimate_normals
    from fliptosee.robot.prior_system import make_proposer
    from fliptosee.robot.regrasp import make_planner
    from fliptosee.robot.station import camera_pose_W, make_station

    station = StationConfig(object=args.object)
    diagram = make_station(station)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.5)
    context = simulator.get_mutable_context()
    from fliptosee.geometry.clouds import voxel_down

    cloud = voxel_down(diagram.GetOutputPort("object_cloud").Eval(context).xyzs().T, 0.0025)
    depth = np.array(diagram.GetOutputPort("depth_image").Eval(context).data)[:, :, 0]
    X_WK = camera_pose_W(station.camera).GetAsMatrix4()
    views = [DepthView(depth, X_WK, np.deg2rad(station.camera.fov_y_deg))]
    proposals = make_proposer(args.method, k=5)(cloud)
    print(f"{args.object}: {len(cloud)} points, {len(proposals)} {args.method} proposals")

    config = PlannerConfig()
    end_to_end, checks, feasible = [], [], []
    for r in range(args.repeats):
        rng = np.random.default_rng(np.random.SeedSequence([0, 1]))
        t0 = time.perf_counter()
        planner, visibility = make_planner(cloud, estimate_normals(cloud, X_WK[:3, 3]), views, X_WK[:3, 3],
                                           config, rng)
        t1 = time.perf_counter()
        verdicts = [planner.check(p, visibility) for p in proposals]
        t2 = time.perf_counter()
        end_to_end.append(t2 - t0)
        checks.append(t2 - t1)
        feasible.append(sum(v.feasible for v in verdicts))
        if r == 0:
            for i, v in enumerate(verdicts, 1):
                print(f"  #{i} n_C = {np.round(v.proposal.normal_C, 2)}: "
                      f"{'feasible' if v.feasible else 'infeasible: ' + v.reason} ({v.seconds:.3f} s, "
                      f"{v.attempts} IK attempts)")
            print(f"  grasps: {len(planner.grasps)}")
    print(f"5 proposals, median of {args.repeats}: check {np.median(checks):.3f} s "
          f"(min {min(checks):.3f}, max {max(checks):.3f}); end to end {np.median(end_to_end):.3f} s "
          f"(min {min(end_to_end):.3f}, max {max(end_to_end):.3f}); feasible {feasible[0]}/5; "
          f"goal <= 2 s: {'met' if np.median(end_to_end) <= 2.0 else 'NOT met'}")


if __name__ == "__main__":
    main()
