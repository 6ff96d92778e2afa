"""How much the prior's top-1 depends on the order and sampling of the input points.

    .venv/bin/python benchmarks/point_order.py [--objects 180] [--views 2] [--split val] [--weights W]

The encoder's ball query takes the first neighbours by index and its FPS starts at index 0,
and the training clouds come farthest-point sampled in random order.  This renders ``--views``
eval views of one random placement per object at the dataset's resolution (all ray hits, in ray
order: a raster, as a depth camera gives them) and scores the top-1 (joint ranking) with
the Success@1 proxy (within 10 deg of a true alternative) for:

- the training pipeline's cloud (FPS to 1 024 points, random order), as is and under three
  more random orders, and the same points sorted lexicographically (a raster-like order);
- every ray hit through ``prepare_cloud``: the default (a random subset in a seeded random
  order) and ``keep_order=True`` (the random subset in ray order).

Also reported: how often a re-ordered copy keeps the top-1 within 1 deg, and the top-1 of
the joint score averaged over 2, 4 and 8 random orders of the FPS cloud (each order's
top 5 pooled, every pooled normal scored under every order by
``PlacementPriorNet.score_normals``), without and with the hull check (``hull=True`` on
single orders; for the average, the hull's extra faces join the pool and log(p + floor)
is added to the mean score, as ``PlacementPrior`` does for one order).  The package does
not average over orders (BUILD-NOTES, "Point order").  Accuracy, not speed.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from fliptosee.data.table import GroundTruthTable
from fliptosee.data.views import EVAL_VIEWS, RESOLUTION, camera_positions, downsample, normalise, render_points_W, \
    resting_position_W
from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.stable_faces import observed_hull_faces
from fliptosee.prior import PlacementPrior
from fliptosee.rescoring import HULL_FLOOR, hull_candidates, hull_face_probability


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="data/blocks")
    parser.add_argument("--split", default="val")
    parser.add_argument("--objects", type=int, default=180, help="first n objects of the split")
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--views", type=int, default=2, help="eval views per placement (at most 4)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    table = GroundTruthTable.load(args.data)
    prior = PlacementPrior.load(args.weights)
    rng = np.random.default_rng(args.seed)

    def top1(cloud: np.ndarray, **kw) -> np.ndarray:   # the best of the 5 candidates, reranked jointly
        return prior.propose(cloud, k=5, ranking="joint", **kw)[0].normal_C

    def averaged_top1(clouds: list[np.ndarray], hull: bool = False) -> np.ndarray:
        """Top-1 of the joint score averaged over ``clouds`` (orders of one cloud); with ``hull``,
        the hull check's extra faces join the pool and log(p + floor) is added to the mean."""
        with torch.no_grad():
            out = prior._forward(torch.from_numpy(np.stack(clouds).astype(np.float32)))
            pooled = prior.net.propose(out, k=5, ranking="joint")["normals"].reshape(-1, 3).numpy()
            if hull:
                faces = observed_hull_faces(clouds[0].astype(float))   # the hull does not depend on the order
                pooled = np.vstack([pooled, hull_candidates(faces, pooled, 5)])
            U = torch.from_numpy(pooled).float().expand(len(clouds), -1, -1).contiguous()
            scores = prior.net.score_normals(out, U, "joint")["scores"].mean(0).numpy()
            if hull:
                scores = scores + np.log(hull_face_probability(faces, pooled) + HULL_FLOOR)
            return pooled[int(np.argmax(scores))]

    hits: dict[str, list[bool]] = {}
    kept, hit_counts = [], []
    for oi, record in enumerate(tqdm(table.split(args.split)[:args.objects], desc="objects")):
        obj = table.rigid_object(record.id)
        placement = record.placement(int(rng.integers(len(record.modes_O))))
        if len(placement.targets_C) == 0:
            continue
        for view in EVAL_VIEWS[:args.views]:
            p_WK = resting_position_W(obj, placement.R_WO) + camera_positions()[view]
            rays, _ = render_points_W(obj, placement.R_WO, p_WK, RESOLUTION)
            hit_counts.append(len(rays))
            fps = normalise(downsample(rays, prior.n_points, np.random.default_rng([args.seed, oi, view])))[0]
            orders = [fps[np.random.default_rng([args.seed, oi, view, s]).permutation(len(fps))] for s in (1, 2, 3)]
            more = [fps[np.random.default_rng([args.seed, oi, view, s]).permutation(len(fps))] for s in range(4, 8)]
            normals = {
                "FPS, random order (as trained)": top1(fps, keep_order=True),
                **{f"FPS, another random order ({s})": top1(o, keep_order=True) for s, o in enumerate(orders, 1)},
                "FPS, sorted (raster-like order)": top1(fps[np.lexsort(fps.T[::-1])], keep_order=True),
                "all hits, prepare_cloud default": top1(rays),
                "all hits, keep_order=True (ray order)": top1(rays, keep_order=True),
                **{f"FPS, joint averaged over {m} orders": averaged_top1([fps, *orders, *more][:m])
                   for m in (2, 4, 8)},
                "FPS, + hull check": top1(fps, keep_order=True, hull=True),
                **{f"FPS, + hull check, another order ({s})": top1(o, keep_order=True, hull=True)
                   for s, o in enumerate(orders, 1)},
                **{f"FPS, + hull check, averaged over {m} orders": averaged_top1([fps, *orders, *more][:m], hull=True)
                   for m in (2, 4, 8)},
            }
            for name, n in normals.items():
                hits.setdefault(name, []).append(bool(np.any(placement.targets_C @ n >= np.cos(EPS_RAD))))
            ref = normals["FPS, random order (as trained)"]
            kept += [float(ref @ normals[f"FPS, another random order ({s})"]) >= np.cos(np.radians(1.0))
                     for s in (1, 2, 3)]
    print(f"{args.data} {args.split}: {len(hit_counts)} views of {args.objects} objects; ray hits per view: "
          f"median {np.median(hit_counts):.0f} (min {min(hit_counts)}, max {max(hit_counts)})")
    for name, h in hits.items():
        print(f"  {name:<46} Success@1 proxy {np.mean(h):.3f}")
    print(f"  a re-ordered FPS cloud keeps the top-1 within 1 deg on {np.mean(kept):.1%} of views")


if __name__ == "__main__":
    main()
