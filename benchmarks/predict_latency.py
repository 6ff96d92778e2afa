"""Batch-1 latency of the prior plus rerank: ``PlacementPrior.propose`` on the example cloud.

    .venv/bin/python benchmarks/predict_latency.py [--weights MODEL.pt] [--repeats 200] [--threads 1 2]

Reports the median (and 90th percentile) wall time of one ``propose(cloud, k=5,
ranking="joint")`` call, end to end (clean + resample + normalise, canonical yaw,
FPS / ball query, encoder, mixture head, top-k, robustness head, rerank), and the
median of each stage on its own, with the encoder in float32 and under bf16 autocast
(``PlacementPrior.load(bf16=True)``, as trained); then float32 with the observed hull
check (``hull=True``).  Goal (issue 4): <= 10 ms on this CPU (prior plus rerank, no hull).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from fliptosee.cli import read_cloud
from fliptosee.examples import EXAMPLE_CLOUD
from fliptosee.models.canonical import canonical_yaw, to_K
from fliptosee.prior import PlacementPrior, hull_probability, prepare_cloud


def timed(fn, repeats: int) -> list[float]:
    for _ in range(5):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(1e3 * (time.perf_counter() - t))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    prior = PlacementPrior.load(args.weights)
    net = prior.net
    cloud = read_cloud(EXAMPLE_CLOUD)
    print(f"weights {args.weights or 'committed'}; cloud {EXAMPLE_CLOUD.name} ({len(cloud)} points); "
          f"median of {args.repeats} (ms)")
    for threads in args.threads:
        torch.set_num_threads(threads)
        points = torch.from_numpy(prepare_cloud(cloud, prior.n_points))[None]
        R_CK = canonical_yaw(points)
        points_K = to_K(points, R_CK)
        with torch.no_grad():
            idx = net.indices(points_K)
            h = net.encoder(points_K, idx)
        for bf16 in (False, True):
            prior.bf16 = bf16

            def encoder():
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    net.encoder(points_K, idx)

            stages = {
                "prepare_cloud": lambda: prepare_cloud(cloud, prior.n_points),
                "FPS + ball query": lambda: net.indices(points_K),
                "encoder (given indices)": encoder,
                "heads + top-k + rerank": lambda: net.propose(net.decode(h, R_CK), k=5, ranking="joint"),
            }
            end_to_end = timed(lambda: prior.propose(cloud, k=5, ranking="joint"), args.repeats)
            print(f"\n{threads} thread(s), encoder {'bf16' if bf16 else 'float32'}: propose end to end  "
                  f"median {statistics.median(end_to_end):6.2f}  p90 {np.percentile(end_to_end, 90):6.2f}")
            with torch.no_grad():
                for name, fn in stages.items():
                    print(f"  {name:<26} {statistics.median(timed(fn, args.repeats)):6.2f}")
        prior.bf16 = False
        with_hull = timed(lambda: prior.propose(cloud, k=5, ranking="joint", hull=True), args.repeats)
        normals = np.array([p.normal_C for p in prior.propose(cloud, k=5)])
        hull = timed(lambda: hull_probability(points[0].numpy(), normals), args.repeats)
        print(f"\n{threads} thread(s), float32 + hull check: propose end to end  median "
              f"{statistics.median(with_hull):6.2f}  p90 {np.percentile(with_hull, 90):6.2f}\n"
              f"  {'hull check':<26} {statistics.median(hull):6.2f}")


if __name__ == "__main__":
    main()
