"""Recall@k of many views: one scipy matching per view and k against one per k for all views.

    .venv/bin/python benchmarks/recall_matching.py [--views 9108] [--repeats 5]

The peer is the per-view way (a sparse adjacency and ``maximum_bipartite_matching`` for
each view and k, as ``recall_at_k`` did before 2026-12-20); ours is
:func:`fliptosee.eval.metrics.recall_table`, which matches all views' disjoint graphs
at once.  Synthetic views shaped like a Table I column (K = 5 proposals near 1-6 targets,
eps = 10 deg; 9 108 views is the ID + OOD count), both run side by side on the same views
in one process; the two tables are checked equal first.  Reports medians over
``--repeats``.  A Table I evaluation does this once per (set, variant, checkpoint): 23 times.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from fliptosee.eval.metrics import KS, _adjacency, recall_table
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
    views = synthetic_views(args.views, np.random.default_rng(args.seed))
    want = per_view(views, KS, EPS_RAD)
    got = recall_table(views, KS, EPS_RAD)
    if not np.array_equal(want, got, equal_nan=True):
        raise SystemExit("recall_table differs from the per-view matching")
    times = {"per-view (peer)": [], "recall_table": []}
    for _ in range(args.repeats):
        for name, fn in (("per-view (peer)", per_view), ("recall_table", recall_table)):
            t0 = time.perf_counter()
            fn(views, KS, EPS_RAD)
            times[name].append(time.perf_counter() - t0)
    med = {name: statistics.median(t) for name, t in times.items()}
    print(f"{args.views} views, k = {list(KS)}, mean Recall@5 {np.nanmean(got[:, -1]):.3f}; "
          f"median of {args.repeats}:")
    for name, t in med.items():
        print(f"  {name:16s} {t:7.3f} s  ({1e6 * t / args.views / len(KS):.1f} us per view and k)")
    print(f"  ratio {med['per-view (peer)'] / med['recall_table']:.1f}x")


if __name__ == "__main__":
    main()
