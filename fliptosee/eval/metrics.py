"""Ranking metrics for support-normal proposals, and their hierarchical average.

Per view a method returns ranked proposals ``n_C`` (K, 3); physics verifies each
one (``success`` (K,) bool, computed elsewhere), and the dataset gives the
view's ground-truth target modes ``targets_C`` (T, 3): the support normals, in
the observation frame C, of the *other* stable placements.

- Success@k: at least one of the top k proposals verifies.
- Checks@k: verifications spent until the first success, capped at k: first
  success at 1-based rank r <= k gives r, none in the top k gives k.  A method
  that proposes fewer than k normals and never succeeds is still charged k.
- Recall@k: share of the T targets recovered by the top k proposals under a
  maximum bipartite matching (each proposal matches at most one target and
  vice versa; an edge where the angle is <= eps).  Undefined (NaN) when T = 0.

Views are averaged hierarchically (views of a placement, then placements of an
object, then objects), so objects with many placements or views do not dominate.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.rotations import angle_between, unit

KS = (1, 2, 3, 4, 5)


def _check_k(k: int) -> int:
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k}")
    return int(k)


def _check_success(success: np.ndarray) -> np.ndarray:
    success = np.asarray(success)
    if success.ndim != 1 or (success.size and success.dtype != bool):
        raise ValueError(f"success must be a (K,) bool array, got dtype {success.dtype} "
                         f"shape {success.shape}")
    return success.astype(bool)


def _check_normals(name: str, n: np.ndarray) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"{name} must be (M, 3), got shape {n.shape}")
    if not np.all(np.isfinite(n)):
        raise ValueError(f"{name} contains NaN or inf")
    return unit(n) if len(n) else n


def success_at_k(success: np.ndarray, k: int) -> bool:
    """Whether any of the top k verification outcomes succeeded.

    Args:
        success: (K,) bool, in proposal rank order; K may be smaller than k.
    """
    return bool(outcome_table([success], [k])[0][0, 0])


def checks_at_k(success: np.ndarray, k: int) -> int:
    """1-based rank of the first success if it is <= k, else k.

    Args:
        success: (K,) bool, in proposal rank order; K may be smaller than k.
    """
    return int(outcome_table([success], [k])[1][0, 0])


def outcome_table(successes: Sequence[np.ndarray], ks: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`success_at_k` and :func:`checks_at_k` of many views at several k, in one pass.

    Args:
        successes: (K_v,) bool outcomes per view, in rank order (K_v may differ, and be < k).
        ks: the k of each column.
    Returns:
        (success, checks), each (V, len(ks)) float.
    """
    ks = np.array([_check_k(k) for k in ks])
    rows = [_check_success(s) for s in successes]
    width = max([int(ks.max()), *map(len, rows)])
    padded = np.zeros((len(rows), width), dtype=bool)   # never-proposed ranks fail
    for v, s in enumerate(rows):
        padded[v, :len(s)] = s
    first = np.where(padded.any(1), padded.argmax(1) + 1, width + 1)   # 1-based rank of the first success
    hit = first[:, None] <= ks[None, :]
    return hit.astype(float), np.where(hit, first[:, None], ks[None, :]).astype(float)


def _adjacency(proposals_C: np.ndarray, targets_C: np.ndarray, eps_rad: float) -> np.ndarray:
    """(K, T) bool: proposal i within ``eps_rad`` of target j."""
    return angle_between(proposals_C[:, None, :], targets_C[None, :, :]) <= eps_rad


def recall_table(views: Sequence[tuple[np.ndarray, np.ndarray]], ks: Sequence[int],
                 eps_rad: float = EPS_RAD) -> np.ndarray:
    """:func:`recall_at_k` of many views at several k, one scipy matching per k for them all.

    The views' graphs are disjoint blocks of one bipartite graph (a view's proposals
    have edges to its own targets only), so a maximum matching of the whole is a
    maximum matching of every view, and its size per view is each view's recall.
    A matching per view and k, mostly spent building small sparse matrices, was most of
    the parent's time after a warm Table I evaluation; this is ~10x faster
    (``benchmarks/view_metrics.py``).

    Args:
        views: (proposals_C (K_v, 3) ranked, normalised here; targets_C (T_v, 3)) per view.
        ks: use each view's first k proposals.  eps_rad: edge where the angle is <= eps_rad.
    Returns:
        (V, len(ks)): matched / T_v in [0, 1]; NaN where T_v = 0.
    """
    ks = [_check_k(k) for k in ks]
    if not ks:
        raise ValueError("ks is empty")
    rank, view, col = [], [], []                       # per edge: proposal rank, view, global target
    n_targets = np.zeros(len(views), dtype=int)
    first = 0                                          # the view's first global target
    for v, (proposals_C, targets_C) in enumerate(views):
        P = _check_normals("proposals_C", proposals_C)
        T = _check_normals("targets_C", targets_C)
        n_targets[v] = len(T)
        if len(P) and len(T):
            i, j = np.nonzero(_adjacency(P, T, eps_rad))
            rank.append(i)
            view.append(np.full(len(i), v))
            col.append(first + j)
        first += len(T)
    rank, view, col = (np.concatenate(a) if a else np.zeros(0, dtype=int) for a in (rank, view, col))
    out = np.zeros((len(views), len(ks)))
    base = max(ks)                                     # row key view * base + rank, rank < k <= base
    for c, k in enumerate(ks):
        keep = rank < k
        # One row per (view, rank) with an edge; proposals without edges never match.
        rows, row_of_edge = np.unique(view[keep] * base + rank[keep], return_inverse=True)
        if len(rows):
            adj = csr_matrix((np.ones(len(row_of_edge), dtype=np.int8), (row_of_edge, col[keep])),
                             shape=(len(rows), first))
            # perm_type="column": for each row (proposal) the matched target, or -1.
            match = maximum_bipartite_matching(adj, perm_type="column")
            out[:, c] = np.bincount(rows[match >= 0] // base, minlength=len(views))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_targets[:, None] > 0, out / np.maximum(n_targets, 1)[:, None], np.nan)


def recall_at_k(proposals_C: np.ndarray, targets_C: np.ndarray, k: int,
                eps_rad: float = EPS_RAD) -> float:
    """Share of targets matched by the top k proposals (maximum bipartite matching).

    Args:
        proposals_C: (K, 3) ranked proposals (normalised here).  targets_C: (T, 3).
        k: use proposals[:k].  eps_rad: edge where the angle is <= eps_rad.
    Returns:
        matched / T in [0, 1]; NaN when T = 0.
    """
    return float(recall_table([(proposals_C, targets_C)], [k], eps_rad)[0, 0])


def recall_at_k_naive(proposals_C: np.ndarray, targets_C: np.ndarray, k: int,
                      eps_rad: float = EPS_RAD) -> float:
    """Reference :func:`recall_at_k`: exhaustive search over all assignments (exponential; tests only)."""
    k = _check_k(k)
    P = _check_normals("proposals_C", proposals_C)[:k]
    T = _check_normals("targets_C", targets_C)
    if len(T) == 0:
        return float("nan")
    adj = _adjacency(P, T, eps_rad) if len(P) else np.zeros((0, len(T)), dtype=bool)

    def best(j: int, used: frozenset) -> int:
        # Target j either stays unmatched or takes any free adjacent proposal.
        if j == len(T):
            return 0
        out = best(j + 1, used)
        for i in range(len(P)):
            if adj[i, j] and i not in used:
                out = max(out, 1 + best(j + 1, used | {i}))
        return out

    return best(0, frozenset()) / len(T)


def hierarchical_mean(values: np.ndarray, object_ids: Sequence[Hashable],
                      placement_ids: Sequence[Hashable]) -> np.ndarray | float:
    """Mean over views of each placement, then placements of each object, then objects.

    Placement ids are local to an object: (object, placement) pairs name a placement.
    NaN values (undefined metrics) are skipped at every level; a group that is
    all NaN is NaN itself and skipped one level up.

    Args:
        values: (V,) or (V, ...) per-view metric values (bool is fine).
        object_ids, placement_ids: (V,) hashable ids.
    Returns:
        a float for (V,) values, else a (...) array.
    """
    values = np.asarray(values, dtype=float)
    if values.ndim == 0 or len(values) == 0:
        raise ValueError(f"values must be a non-empty (V, ...) array, got shape {values.shape}")
    if len(object_ids) != len(values) or len(placement_ids) != len(values):
        raise ValueError(f"got {len(values)} values, {len(object_ids)} object ids and "
                         f"{len(placement_ids)} placement ids")
    tree: dict[Hashable, dict[Hashable, list[int]]] = {}
    for v, (obj, plc) in enumerate(zip(object_ids, placement_ids)):
        tree.setdefault(obj, {}).setdefault(plc, []).append(v)

    def nanmean(x: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):  # all-NaN group -> NaN, silently
            n = np.sum(~np.isnan(x), axis=0)
            return np.where(n > 0, np.nansum(x, axis=0) / np.maximum(n, 1), np.nan)

    per_object = [nanmean(np.stack([nanmean(values[idx]) for idx in placements.values()]))
                  for placements in tree.values()]
    out = nanmean(np.stack(per_object))
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class ViewRecord:
    """One evaluated view of one method.

    Attributes:
        object_id, placement_id: the placement the view was taken of.
        success: (K,) bool physics outcome of each ranked proposal.
        proposals_C: (K, 3) ranked proposals in the view's frame C.
        targets_C: (T, 3) ground-truth target modes in C.
    """

    object_id: Hashable
    placement_id: Hashable
    success: np.ndarray
    proposals_C: np.ndarray
    targets_C: np.ndarray

    def __post_init__(self):
        s, p = np.asarray(self.success), np.asarray(self.proposals_C)
        if s.ndim != 1 or p.ndim != 2 or len(s) != len(p):
            raise ValueError(f"view ({self.object_id!r}, {self.placement_id!r}): success "
                             f"{s.shape} must be (K,) with proposals_C (K, 3), got {p.shape}")


def evaluate_views(records: Sequence[ViewRecord], ks: Sequence[int] = KS,
                   eps_rad: float = EPS_RAD) -> dict[str, np.ndarray]:
    """Success@k, Checks@k and Recall@k for each k, hierarchically averaged.

    Returns:
        {"k": (len(ks),) int, "success": (len(ks),), "checks": (len(ks),), "recall": (len(ks),)}.
    """
    if len(records) == 0:
        raise ValueError("no view records to evaluate")
    ks = [_check_k(k) for k in ks]
    success, checks = outcome_table([r.success for r in records], ks)
    per_view = {"success": success, "checks": checks,
                "recall": recall_table([(r.proposals_C, r.targets_C) for r in records], ks, eps_rad)}
    obj = [r.object_id for r in records]
    plc = [r.placement_id for r in records]
    out = {"k": np.array(ks)}
    out.update({name: np.atleast_1d(hierarchical_mean(v, obj, plc)) for name, v in per_view.items()})
    return out
