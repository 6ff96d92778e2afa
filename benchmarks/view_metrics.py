"""The per-view metrics of many views, per view against all views at once.

    .venv/bin/python benchmarks/view_metrics.py [--views 9108] [--repeats 5]

Recall@k: the peer is the per-view way (a sparse adjacency and ``maximum_bipartite_matching`` for
each view and k, as ``recall_at_k`` did before 2026-12-20); ours is
:func:`fliptosee.eval.metrics.recall_table`, which matches all views' disjoint graphs
at once.  Synthetic views shaped like a Table I column (K = 5 proposals near 1-6 targets,
eps = 10 deg; 9 108 views is the ID + OOD count), both run side by side on the same views
in one process; the two tables are checked equal first.  Reports medians over
``--repeats``.  A Table I evaluation does this once per (set, variant, checkpoint): 23 times.

Success@k and Checks@k: the peer calls the one-view rule per view and k (as
``evaluate_views`` did before 2026-12-21); ours is :func:`fliptosee.eval.metrics.outcome_table`
on the same synthetic outcomes (5 proposals, each verified with probability 0.3).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from fliptosee.eval.metrics import KS, _adjacency, _check_success, outcome_table, recall_table
from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.rotations import unit


def per_view(views, ks, eps_rad):
    """The peer: one sparse matrix and one matching per view and k."""
    out = np.full((len(views), len(ks)), np.nan)
    for v, (P, T) in enumerate(views):
        if not len(T):
            continue
        adj = _adjacency(unit(P), unit(T), eps_rad)
        for c, k in enumerate(ks):
            match = maximum_bipartite_matching(csr_matrix(adj[:k].astype(np.int8)), perm_type="column")
            out[v, c] = np.sum(match >= 0) / len(T)
    return out


def per_view_outcomes(successes, ks):
    """The peer: the first-success rule, one view and k at a time."""
    def checks(s, k):
        hits = np.flatnonzero(_check_success(s)[:k])
        return int(hits[0]) + 1 if len(hits) else k

    return (np.array([[bool(_check_success(s)[:k].any()) for k in ks] for s in successes], dtype=float),
            np.array([[checks(s, k) for k in ks] for s in successes], dtype=float))


def timed(pairs: dict, args, repeats: int) -> dict[str, float]:
    """Median seconds of each callable over ``repeats``, the pairs interleaved."""
    times = {name: [] for name in pairs}
    for _ in range(repeats):
        for name, fn in pairs.items():
            t0 = time.perf_counter()
            fn(*args)
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def report(med: dict[str, float], n_views: int) -> None:
    for name, t in med.items():
        print(f"  {name:16s} {t:7.3f} s  ({1e6 * t / n_views / len(KS):.2f} us per view and k)")
    peer, ours = med.values()
    print(f"  ratio {peer / ours:.1f}x")


def synthetic_views(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    views = []
    for _ in range(n):
        T = unit(rng.normal(size=(rng.integers(1, 7), 3)))
        P = unit(T[rng.integers(0, len(T), 5)] + 0.15 * rng.normal(size=(5, 3)))
        views.append((P, T))
    return views


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=9108)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    views = synthetic_views(args.views, rng)
    got = recall_table(views, KS, EPS_RAD)
    if not np.array_equal(per_view(views, KS, EPS_RAD), got, equal_nan=True):
        raise SystemExit("recall_table differs from the per-view matching")
    print(f"{args.views} views, k = {list(KS)}, medians of {args.repeats}")
    print(f"Recall@k (mean Recall@5 {np.nanmean(got[:, -1]):.3f}):")
    report(timed({"per-view (peer)": per_view, "recall_table": recall_table}, (views, KS, EPS_RAD), args.repeats),
           args.views)
    successes = [rng.random(5) < 0.3 for _ in range(args.views)]
    if not all(np.array_equal(a, b) for a, b in zip(per_view_outcomes(successes, KS), outcome_table(successes, KS))):
        raise SystemExit("outcome_table differs from the per-view rule")
    print("Success@k and Checks@k:")
    report(timed({"per-view (peer)": per_view_outcomes, "outcome_table": outcome_table}, (successes, KS),
                 args.repeats), args.views)

if __name__ == "__main__":
    main()
