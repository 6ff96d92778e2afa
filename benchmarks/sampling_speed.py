"""FPS + ball query at batch 1: the encoder's indices against per-layer sampling and the classic reference.

    .venv/bin/python benchmarks/sampling_speed.py [--weights MODEL.pt] [--repeats 300] [--threads 1 2]

The example cloud as ``PlacementPrior.propose`` hands it to the encoder (``prepare_cloud``,
then the canonical frame K), with the prior's sampling configuration (the committed vMF:
1024 points, FPS to 256 then 64 centres, balls of 32 / 64 within 0.2 / 0.4).  Three ways
to the same indices (checked first):

- ``encoder.indices``: what a prediction runs.  One FPS loop: SA2's centres are SA1's
  first 64 (``farthest_point_sample_nested``).
- per layer: ``sa1.indices(points)``, then ``sa2.indices`` of SA1's centres, each layer
  running FPS on its own input (what the encoder did before the nesting).
- reference: ``pointnet2_reference``'s classic torch FPS loop and sort-based ball query
  for both layers.

Then the stages of the per-layer path on their own.  Medians (p90) of ``--repeats``
calls, ms; every variant runs once a repeat, in a rotating order, so load from other
processes falls on all alike (5 untimed calls each first).  The ratios are of medians.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from fliptosee.examples import EXAMPLE_CLOUD
from fliptosee.geometry.cloud_files import read_cloud
from fliptosee.geometry.clouds import prepare_cloud
from fliptosee.models import pointnet2_reference as reference
from fliptosee.models.canonical import canonical_yaw, to_K
from fliptosee.models.pointnet2 import gather
from fliptosee.models.sampling import ball_query, farthest_point_sample
from fliptosee.prior import PlacementPrior
from predict_latency import timed   # benchmarks/, the script's folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    prior = PlacementPrior.load(args.weights)
    encoder = prior.net.encoder
    sa1, sa2 = encoder.sa1, encoder.sa2
    points_C = torch.from_numpy(prepare_cloud(read_cloud(EXAMPLE_CLOUD), prior.n_points))[None]
    points = to_K(points_C, canonical_yaw(points_C))

    def per_layer():
        idx1 = sa1.indices(points)
        return idx1, sa2.indices(gather(points, idx1.centres))

    def classic():
        c1 = reference.farthest_point_sample(points, sa1.npoint)
        xyz1 = reference.index_points(points, c1)
        c2 = reference.farthest_point_sample(xyz1, sa2.npoint)
        return ((c1, reference.query_ball_point(sa1.radius, sa1.nsample, points, xyz1)),
                (c2, reference.query_ball_point(sa2.radius, sa2.nsample, xyz1, reference.index_points(xyz1, c2))))

    ours = encoder.indices(points)
    for name, other in (("per layer", per_layer()), ("reference", classic())):
        if not all(torch.equal(a, b) for x, y in zip(ours, other) for a, b in zip(x, y)):
            raise SystemExit(f"the {name} indices differ from encoder.indices: not comparable")
    xyz1 = gather(points, ours[0].centres)
    xyz2 = gather(xyz1, ours[1].centres)
    print(f"weights {args.weights or 'committed'}; cloud {EXAMPLE_CLOUD.name} -> {points.shape[1]} points, "
          f"FPS {sa1.npoint} / {sa2.npoint}, balls {sa1.nsample} / {sa2.nsample} within {sa1.radius} / "
          f"{sa2.radius}; same indices all three ways; median (p90) of {args.repeats}, ms; "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        with torch.no_grad():
            t = timed({
                "encoder.indices": lambda: encoder.indices(points),
                "per layer": per_layer,
                "reference": classic,
                "  FPS SA1": lambda: farthest_point_sample(points, sa1.npoint),
                "  ball query SA1": lambda: ball_query(points, xyz1, sa1.radius, sa1.nsample),
                "  FPS SA2 (per layer)": lambda: farthest_point_sample(xyz1, sa2.npoint),
                "  ball query SA2": lambda: ball_query(xyz1, xyz2, sa2.radius, sa2.nsample),
            }, args.repeats)
        med = {name: statistics.median(v) for name, v in t.items()}
        print(f"\n{threads} thread(s)")
        for name, v in t.items():
            print(f"  {name:<24} {med[name]:7.3f} ({np.percentile(v, 90):7.3f})")
        print(f"  per layer / encoder.indices  {med['per layer'] / med['encoder.indices']:.2f}x, "
              f"reference / encoder.indices  {med['reference'] / med['encoder.indices']:.2f}x")


if __name__ == "__main__":
    main()
