"""Seed spread of the robustness heads on a frozen prior (an accuracy probe, no timing).

    .venv/bin/python benchmarks/head_seeds.py [--weights MODEL.pt] [--seeds 0 1 2] [--json out.json]

Retrains both robustness heads of a trained vMF/GMM prior (``candidate_aligned`` and
``mode_supervised``, exactly as ``fliptosee train`` does, with the prior frozen) once per
seed, and reports for each: the best val BCE and the Success@1 proxy (top-1 within 10 deg of
a valid alternative) of the robustness and joint rankings on every val cloud, with the
mean and standard deviation over seeds.  It measures how much of a Table II gap between
rankings or supervisions one head seed can move; the prior's own seed is not varied (one
prior run is ~3.5 h of both cores).  The committed heads are seed 0 of the same recipe.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics

import numpy as np
import torch

from fliptosee.config import TrainConfig, from_dict
from fliptosee.models.train import (ROBUSTNESS_TARGETS, cache_indices, head_features, success_at_1, take_indices,
                                    train_robustness_head, training_tables, view_caches)
from fliptosee.prior import PlacementPrior
from json_report import emit          # benchmarks/, the script's folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the report here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    prior = PlacementPrior.load(args.weights, robustness=None)
    net, ck = prior.net, prior.checkpoint
    cfg = from_dict(TrainConfig, ck["train_config"])
    caches = view_caches(cfg, training_tables(cfg))
    features = head_features(cfg, net, caches)
    val = caches["val"]
    val_idx = cache_indices(net, val.points_C, root=cfg.cache_dir)
    with torch.no_grad():                     # the prior's outputs on every val cloud, once
        batches = []
        for start in range(0, len(val), 256):
            rows = np.arange(start, min(start + 256, len(val)))
            e = val.entry[rows]
            batches.append((net(torch.from_numpy(val.points_C[rows]), take_indices(val_idx, rows)),
                            torch.from_numpy(val.targets_C[e]), torch.from_numpy(val.target_mask[e])))
    eps = math.radians(cfg.eps_deg)
    report = {"weights": args.weights or "committed", "val_clouds": len(val), "runs": []}
    for seed in args.seeds:
        for kind in ROBUSTNESS_TARGETS:
            head, metrics = train_robustness_head(dataclasses.replace(cfg, seed=seed), net, caches["train"], val,
                                                  kind, features)
            net.robustness = head.eval()
            run = {"seed": seed, "targets": kind, "val_bce": round(metrics["val_bce"], 4)}
            with torch.no_grad():
                for ranking in ("robustness", "joint"):
                    hits = torch.cat([success_at_1(net, out, T, M, eps, ranking, candidates=cfg.top_k) for out, T, M in batches])
                    run[ranking] = round(float(hits.float().mean()), 4)
            print(json.dumps(run), flush=True)
            report["runs"].append(run)
    net.robustness = None
    summary = {}
    for kind in ROBUSTNESS_TARGETS:
        runs = [r for r in report["runs"] if r["targets"] == kind]
        for key in ("val_bce", "robustness", "joint"):
            values = [r[key] for r in runs]
            summary[f"{kind} {key}"] = {"mean": round(statistics.mean(values), 4),
                                        "std": round(statistics.stdev(values), 4) if len(values) > 1 else None}
    report["summary"] = summary
    emit(report, args.json)


if __name__ == "__main__":
    main()
