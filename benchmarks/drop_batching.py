"""Drop batching: the cost of one simulated step per body when one Drake plant holds N bodies.

    PYTHONPATH=. .venv/bin/python benchmarks/drop_batching.py [--bodies 1 2 4 8 16] [--repeats 5]

Our drops run one object per plant (``fliptosee.sim.plant.make_drop_scene``), and a
drop costs 4.6x a PyBullet drop (``benchmarks/drop_throughput.py``).  Batching several
objects into one plant is one lever left: a plant's per-step overhead (the SAP solve's
set-up, geometry queries, the simulator loop) is then shared.  This measures its
ceiling: N distinct 8-voxel blocks (``--voxels``) built with the same
``add_table_plant`` / ``add_drop_body`` as a drop scene, 1 m apart on one table, all
released from seeded random orientations 1 cm up and simulated for ``--seconds`` in the
drops' 40 ms checks.  It reports the median (over ``--repeats`` fresh releases) wall time
per body per step, and its ratio to N = 1.  A batched drop generator would also pay for
bodies that settled while others fall and for the resets: the ratio is an upper bound on
its gain.  Nothing here changes how the tables are generated.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from scipy.spatial.transform import Rotation

from fliptosee.config import DatasetConfig, PhysicsConfig, SettleCriteria
from fliptosee.geometry.polycubes import polycube_object, unique_polycubes
from fliptosee.sim.drops import release_height
from fliptosee.sim.plant import add_drop_body, add_table_plant


def batch_step_cost(objects: list, physics: PhysicsConfig, seconds: float, check_dt: float,
                    repeats: int, seed: int, clearance: float) -> list[float]:
    """Wall seconds per body per step, one value per repeat (each a fresh release, after an untimed one)."""
    builder = DiagramBuilder()
    plant = add_table_plant(builder, physics)
    bodies = [add_drop_body(plant, obj, physics, prefix=f"{k}_") for k, obj in enumerate(objects)]
    plant.Finalize()
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    steps = round(seconds / physics.time_step)
    costs = []
    for r in range(repeats + 1):   # release 0 warms the plant's caches up and is not timed
        rng = np.random.default_rng(np.random.SeedSequence([seed, r]))
        for k, (body, hull_O) in enumerate(bodies):
            R_WO = Rotation.random(random_state=rng).as_matrix()
            z = release_height(hull_O, R_WO, physics.sphere_radius, clearance)
            plant.SetFreeBodyPose(plant_context, body, RigidTransform(RotationMatrix(R_WO), [1.0 * k, 0.0, z]))
        plant.SetVelocities(plant_context, np.zeros(plant.num_velocities()))
        context.SetTime(0.0)
        simulator.Initialize()
        t0 = time.perf_counter()
        for i in range(1, round(seconds / check_dt) + 1):
            simulator.AdvanceTo(i * check_dt)
        costs.append((time.perf_counter() - t0) / (steps * len(objects)))
    return costs[1:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bodies", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--voxels", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per release")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    physics, dataset = PhysicsConfig(), DatasetConfig()
    check_dt = physics.time_step * SettleCriteria().check_every
    shapes = unique_polycubes(args.voxels, max(args.bodies), np.random.default_rng(args.seed))
    objects = [polycube_object(v, dataset.voxel_edge, dataset.density, f"block_{k}") for k, v in enumerate(shapes)]
    print(f"{args.voxels}-voxel blocks, dt {physics.time_step * 1e3:g} ms, {args.seconds:g} s per release, "
          f"median of {args.repeats}")
    print(f"bodies  us per body-step  vs {args.bodies[0]} bodies")
    base = None
    for n in args.bodies:
        cost = statistics.median(batch_step_cost(objects[:n], physics, args.seconds, check_dt, args.repeats, args.seed,
                                                   dataset.clearance))
        base = cost if base is None else base
        print(f"{n:6d}  {cost * 1e6:16.1f}  {base / cost:8.2f}x")


if __name__ == "__main__":
    main()
