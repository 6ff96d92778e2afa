"""Batch-1 latency of the prior plus rerank: ``PlacementPrior.propose`` on the example cloud.

    .venv/bin/python benchmarks/predict_latency.py [--weights MODEL.pt] [--repeats 200] [--threads 1 2]
                                                   [--glibc-defaults]

Reports the median (and 90th percentile) wall time of one ``propose(cloud, k=5,
ranking="joint")`` call, end to end (clean + resample + normalise, canonical yaw,
FPS / ball query, encoder, mixture head, top-k, robustness head, rerank), and the
median of each stage on its own, with the encoder in float32 and under bf16 autocast
(``PlacementPrior.load(bf16=True)``, as trained); then float32 with the observed hull
check (``hull=True``) and with the mirror average (``mirror=True``), the four interleaved
(rotating order), as are the stages.
Goal (issue 4): <= 10 ms on this CPU (prior plus rerank, no hull).

``PlacementPrior.load`` lets glibc keep freed memory (:mod:`fliptosee.memory`);
``--glibc-defaults`` loads without that, for an A/B of alternated runs.  The header
of each end-to-end table gives the minor page faults per call, averaged over its
variants.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import torch

from fliptosee.geometry.cloud_files import read_cloud
from fliptosee.examples import EXAMPLE_CLOUD
from fliptosee.models.canonical import canonical_yaw, to_K
from fliptosee.models.precision import native_bf16
from fliptosee.geometry.clouds import prepare_cloud
from fliptosee.prior import PlacementPrior
from fliptosee.rescoring import hull_probability


def timed(fns: dict, repeats: int) -> dict[str, list[float]]:
    """Wall times (ms) of each function, ``repeats`` each, run in a rotating order so that
    load from other processes falls on all of them alike; 5 untimed calls each first."""
    for fn in fns.values():
        for _ in range(5):
            fn()
    out = {name: [] for name in fns}
    names = list(fns)
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:
            t = time.perf_counter()
            fns[name]()
            out[name].append(1e3 * (time.perf_counter() - t))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--glibc-defaults", action="store_true",
                        help="load with retain_memory=False (glibc's own malloc thresholds)")
    args = parser.parse_args()
    prior = PlacementPrior.load(args.weights, retain_memory=not args.glibc_defaults)
    prior16 = PlacementPrior(prior.net, prior.checkpoint, prior.robustness, bf16=True)
    net = prior.net
    cloud = read_cloud(EXAMPLE_CLOUD)
    print(f"weights {args.weights or 'committed'}; cloud {EXAMPLE_CLOUD.name} ({len(cloud)} points); "
          f"median (p90) of {args.repeats}, ms; the variants of each table are interleaved; "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}, native bf16: {native_bf16()}; "
          f"malloc: {'glibc defaults' if args.glibc_defaults else 'retain freed memory'}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        points = torch.from_numpy(prepare_cloud(cloud, prior.n_points))[None]
        R_CK = canonical_yaw(points)
        points_K = to_K(points, R_CK)
        normals = np.array([p.normal_C for p in prior.propose(cloud, k=5)])
        with torch.no_grad():
            idx = net.indices(points_K)
            h = net.encoder(points_K, idx)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        end_to_end = timed({
            "float32": lambda: prior.propose(cloud, k=5, ranking="joint"),
            "bf16 encoder": lambda: prior16.propose(cloud, k=5, ranking="joint"),
            "float32 + hull check": lambda: prior.propose(cloud, k=5, ranking="joint", hull=True),
            "float32 + mirror average": lambda: prior.propose(cloud, k=5, ranking="joint", mirror=True),
        }, args.repeats)
        calls = len(end_to_end) * (args.repeats + 5)
        faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / calls
        print(f"\n{threads} thread(s), propose(k=5, ranking='joint') end to end ({faults:.0f} minor faults a call, "
              f"mean of the {len(end_to_end)})")
        for name, t in end_to_end.items():
            print(f"  {name:<26} {statistics.median(t):6.2f} ({np.percentile(t, 90):6.2f})")

        def encoder(bf16: bool):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                net.encoder(points_K, idx)

        with torch.no_grad():
            stages = timed({
                "prepare_cloud": lambda: prepare_cloud(cloud, prior.n_points),
                "FPS + ball query": lambda: net.indices(points_K),
                "encoder float32": lambda: encoder(False),
                "encoder bf16": lambda: encoder(True),
                "heads + top-k + rerank": lambda: net.propose(net.decode(h, R_CK), k=5, ranking="joint"),
                "hull check": lambda: hull_probability(points[0].numpy(), normals),
            }, args.repeats)
        print(f"{threads} thread(s), stages")
        for name, t in stages.items():
            print(f"  {name:<26} {statistics.median(t):6.2f} ({np.percentile(t, 90):6.2f})")


if __name__ == "__main__":
    main()
