"""Where a trained prior's top-1 goes wrong, on cached Block ID views (an accuracy probe, no timing).

    .venv/bin/python benchmarks/prior_errors.py [--weights MODEL.pt] [--clouds 1500] [--json out.json]

On a seeded subset of val clouds (the 4 eval views) and of train clouds (the cached
training views, un-augmented), it reports:

- the Success@1 proxy (top-1 within 10 deg of a valid alternative) for the density
  score, the mixture weight alone, the full-mixture log density at each mean, the
  robustness and joint rankings of each robustness head, and each of those with the
  observed hull check (``PlacementPrior.propose(hull=True)``), the mirror average
  (``mirror=True``) and both, and CHSA's for reference;
- how often any of the top 5 is right (the ceiling for reranking);
- the angle from the density top-1 to the nearest valid alternative: is a miss a
  slightly-off mean (10-20 deg) or another face (> 20 deg)?

Train close to val means the prior underfits rather than overfits.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from fliptosee.baselines.geometric import chsa
from fliptosee.data.cache import ViewCache, build_view_cache
from fliptosee.data.table import GroundTruthTable
from fliptosee.models.vmf import log_c3
from fliptosee.prior import PlacementPrior
from json_report import emit          # benchmarks/, the script's folder

COS_EPS = math.cos(math.radians(10.0))


def nearest_angle_deg(normals: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, K) angle from each normal (B, K, 3) to its nearest valid target (B, T, 3)."""
    cos = torch.einsum("bkc,btc->bkt", normals, targets).masked_fill(~mask[:, None], -2.0)
    return torch.rad2deg(torch.arccos(cos.max(-1).values.clamp(-1.0, 1.0)))


@torch.no_grad()
def probe(priors: dict[str, PlacementPrior], cache: ViewCache, rows: np.ndarray, batch: int = 128) -> dict:
    net = priors["density"].net
    hits: dict[str, list] = {}
    top1_err, any5 = [], []
    for i in range(0, len(rows), batch):
        idx = rows[i:i + batch]
        e = cache.entry[idx]
        T, M = torch.from_numpy(cache.targets_C[e]), torch.from_numpy(cache.target_mask[e])
        out = net(torch.from_numpy(cache.points_C[idx]))
        mix = net.mixture_C(out)
        mu, lw = mix["means"], mix["log_weights"]
        scores = {"density score": net.head.scores(out)[1], "weight alone": lw}
        if "kappa" in mix:   # vMF: the mixture's log density at each component mean
            k = mix["kappa"]
            logf = lw[:, None] + log_c3(k)[:, None] + k[:, None] * torch.einsum("bic,bjc->bij", mu, mu)
            scores["mixture density at mean"] = torch.logsumexp(logf, -1)
        for name, s in scores.items():
            top = mu.gather(1, s.argmax(1)[:, None, None].expand(-1, 1, 3))
            hits.setdefault(name, []).append(nearest_angle_deg(top, T, M)[:, 0] <= 10.0)
        p = net.propose(out, k=5, ranking="density")
        err = nearest_angle_deg(p["normals"], T, M)
        top1_err.append(err[:, 0])
        any5.append(err.min(1).values <= 10.0)
        for kind, prior in priors.items():
            if kind == "density":
                continue
            o = prior.net(torch.from_numpy(cache.points_C[idx]))
            for ranking in ("robustness", "joint"):
                n = prior.net.propose(o, k=5, ranking=ranking)["normals"][:, :1]
                hits.setdefault(f"{ranking} ({kind})", []).append(nearest_angle_deg(n, T, M)[:, 0] <= 10.0)
        for kind, prior in priors.items():   # the hull check and the mirror average on each ranking
            ranking = "density" if kind == "density" else "joint"
            name = f"{ranking}{'' if kind == 'density' else f' ({kind})'}"
            for hull, mirror in ((True, False), (False, True), (True, True)):
                props = prior.propose_batch(list(cache.points_C[idx]), 5, ranking, hull=hull, keep_order=True,
                                            mirror=mirror)
                n = torch.tensor(np.array([[p[0].normal_C] for p in props]), dtype=T.dtype)
                extension = " + ".join(e for e, on in (("hull check", hull), ("mirror average", mirror)) if on)
                hits.setdefault(f"{name} + {extension}", []).append(nearest_angle_deg(n, T, M)[:, 0] <= 10.0)
        for b, row in enumerate(idx):   # the geometric baseline on the same clouds, for reference
            n = chsa(cache.points_C[row].astype(float), 1)[0]
            hit = len(n) > 0 and bool(nearest_angle_deg(torch.tensor(n[None], dtype=T.dtype), T[b:b + 1],
                                                        M[b:b + 1])[0, 0] <= 10.0)
            hits.setdefault("CHSA (observed hull alone)", []).append(torch.tensor([hit]))
    err = torch.cat(top1_err).numpy()
    return {
        "clouds": len(rows),
        "success1_proxy": {k: round(float(torch.cat(v).float().mean()), 4) for k, v in hits.items()},
        "any_of_top5": round(float(torch.cat(any5).float().mean()), 4),
        "top1_error_share": {"<=10": round(float((err <= 10).mean()), 4),
                             "10-20": round(float(((err > 10) & (err <= 20)).mean()), 4),
                             "20-45": round(float(((err > 20) & (err <= 45)).mean()), 4),
                             ">45": round(float((err > 45).mean()), 4)},
        "top1_error_quantiles_deg": dict(zip(("50", "75", "90"), np.percentile(err, [50, 75, 90]).round(1).tolist())),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--data", default="data/blocks")
    parser.add_argument("--cache-dir", default="cache")
    parser.add_argument("--clouds", type=int, default=1500, help="clouds per split (seeded subset)")
    parser.add_argument("--train-views", type=int, default=4, help="cached views per training placement")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the report here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    priors = {"density": PlacementPrior.load(args.weights, robustness=None)}
    for kind in priors["density"].checkpoint.get("robustness_heads", {}):
        priors[kind] = PlacementPrior.load(args.weights, robustness=kind)
    table = GroundTruthTable.load(args.data)
    report = {"weights": args.weights or "committed"}
    for split, views in (("val", None), ("train", args.train_views)):
        cache = build_view_cache(table, [split], views, 1024, 0, args.cache_dir, 1, progress=False)
        rng = np.random.default_rng(np.random.SeedSequence([args.seed, len(cache)]))
        rows = np.sort(rng.choice(len(cache), min(args.clouds, len(cache)), replace=False))
        report[split] = probe(priors, cache, rows)
    emit(report, args.json)


if __name__ == "__main__":
    main()
