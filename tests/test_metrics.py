"""Tests for fliptosee.eval.metrics: hand-built cases, bipartite recall vs brute force, hierarchy."""

from __future__ import annotations

import numpy as np
import pytest

from fliptosee.eval import metrics
from fliptosee.geometry.rotations import axis_angle_to_matrix, unit

EPS = np.deg2rad(10.0)
# Means of a handful of exact binary fractions: only float round-off separates them.
MEAN_ATOL = 1e-12

F, T = False, True


def tilted(n, deg, axis=(0.0, 0.0, 1.0)):
    """Rotate unit ``n`` by ``deg`` about an axis perpendicular to it."""
    a = unit(np.cross(n, axis)) if abs(np.dot(n, axis)) < 0.99 else unit(np.cross(n, [1.0, 0, 0]))
    return axis_angle_to_matrix(a, np.deg2rad(deg)) @ n


# ---------------------------------------------------------------- Success@k / Checks@k
def test_success_at_k_hand():
    s = np.array([F, F, T, F, F])
    assert [metrics.success_at_k(s, k) for k in range(1, 6)] == [F, F, T, T, T]
    assert not metrics.success_at_k(np.zeros(5, bool), 5)
    assert metrics.success_at_k(np.array([T]), 5)          # fewer than k proposals
    assert not metrics.success_at_k(np.zeros(0, bool), 3)  # no proposals at all


def test_checks_at_k_rank_and_cap():
    s = np.array([F, F, T, F, T])
    # First success at rank 3: charged min(3, k).
    assert [metrics.checks_at_k(s, k) for k in range(1, 6)] == [1, 2, 3, 3, 3]
    assert metrics.checks_at_k(np.array([T, F]), 5) == 1
    assert [metrics.checks_at_k(np.zeros(5, bool), k) for k in (1, 3, 5)] == [1, 3, 5]
    # A method with a single failed proposal (flip) is still charged the cap k.
    assert metrics.checks_at_k(np.array([F]), 5) == 5
    assert metrics.checks_at_k(np.zeros(0, bool), 4) == 4


def test_outcome_table_is_the_per_view_rule_by_brute_force():
    """Ragged views (0-7 proposals, some shorter than k): each cell is the first-success rule
    written out by hand."""
    rng = np.random.default_rng(0)
    views = [rng.random(rng.integers(0, 8)) < 0.3 for _ in range(300)]
    ks = [1, 2, 3, 5, 7]
    success, checks = metrics.outcome_table(views, ks)
    for v, s in enumerate(views):
        for c, k in enumerate(ks):
            first = next((r + 1 for r, ok in enumerate(s[:k]) if ok), None)
            assert success[v, c] == (first is not None)
            assert checks[v, c] == (first if first is not None else k)


@pytest.mark.parametrize("bad", [np.array([0, 1, 1]), np.zeros((2, 3), bool)])
def test_success_must_be_1d_bool(bad):
    with pytest.raises(ValueError, match="success"):
        metrics.checks_at_k(bad, 3)


@pytest.mark.parametrize("k", [0, -1, 1.5])
def test_bad_k(k):
    with pytest.raises(ValueError, match="k must be"):
        metrics.success_at_k(np.array([T]), k)


# ---------------------------------------------------------------- Recall@k
def test_recall_needs_matching_not_greedy():
    """p1 is near both targets, p2 near t1 only: greedy p1->t1 leaves t2 unmatched; the optimum is 2/2."""
    t1, t2 = np.array([1.0, 0, 0]), unit(np.array([1.0, 0.2, 0]))  # 11.3 deg apart
    p1 = unit(t1 + t2)                                               # 5.7 deg from each
    p2 = tilted(t1, 8.0, axis=(0, 1.0, 0))                           # 8 deg from t1, ~13.7 from t2
    P, Tg = np.stack([p1, p2]), np.stack([t1, t2])
    assert metrics.recall_at_k(P, Tg, 1, EPS) == 0.5
    assert metrics.recall_at_k(P, Tg, 2, EPS) == 1.0
    assert metrics.recall_at_k_naive(P, Tg, 2, EPS) == 1.0


def test_recall_one_to_one_and_tolerance():
    t = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    # Two proposals on the same target count once; one 9 deg off counts, one 11 deg off does not.
    P = np.stack([t[0], t[0], tilted(t[1], 9.0), tilted(t[2], 11.0)])
    assert metrics.recall_at_k(P, t, 5, EPS) == pytest.approx(2 / 3, abs=MEAN_ATOL)
    assert metrics.recall_at_k(P, t, 2, EPS) == pytest.approx(1 / 3, abs=MEAN_ATOL)
    assert metrics.recall_at_k(np.zeros((0, 3)), t, 5, EPS) == 0.0
    assert np.isnan(metrics.recall_at_k(P, np.zeros((0, 3)), 5, EPS))
    # Proposals are normalised before the angle test.
    assert metrics.recall_at_k(3.0 * t, t, 3, EPS) == 1.0


def test_recall_matches_brute_force_on_random_inputs():
    rng = np.random.default_rng(0)
    for trial in range(300):
        n_t, n_p = rng.integers(0, 6), rng.integers(0, 7)
        targets = unit(rng.normal(size=(n_t, 3))) if n_t else np.zeros((0, 3))
        # Proposals near random targets (plus strays), with a wide eps so the graph has
        # many competing edges.
        near = targets[rng.integers(0, n_t, n_p)] + 0.4 * rng.normal(size=(n_p, 3)) if n_t else \
            rng.normal(size=(n_p, 3))
        props = unit(near) if n_p else np.zeros((0, 3))
        eps = rng.uniform(0.1, 0.8)
        for k in (1, 3, 5):
            fast = metrics.recall_at_k(props, targets, k, eps)
            slow = metrics.recall_at_k_naive(props, targets, k, eps)
            assert (np.isnan(fast) and np.isnan(slow)) or fast == slow, (trial, k, fast, slow)


def test_recall_table_is_each_view_matched_alone():
    """One matching over many views' disjoint graphs gives every view's own recall (brute force)."""
    rng = np.random.default_rng(1)
    views, eps = [], 0.5
    for _ in range(200):
        n_t, n_p = rng.integers(0, 6), rng.integers(0, 8)
        targets = unit(rng.normal(size=(n_t, 3))) if n_t else np.zeros((0, 3))
        near = targets[rng.integers(0, n_t, n_p)] + 0.4 * rng.normal(size=(n_p, 3)) if n_t else \
            rng.normal(size=(n_p, 3))
        views.append((unit(near) if n_p else np.zeros((0, 3)), targets))
    ks = (1, 2, 3, 5, 7)
    table = metrics.recall_table(views, ks, eps)
    slow = np.array([[metrics.recall_at_k_naive(P, Tg, k, eps) for k in ks] for P, Tg in views])
    np.testing.assert_array_equal(np.isnan(table), np.isnan(slow))
    np.testing.assert_array_equal(np.nan_to_num(table), np.nan_to_num(slow))
    assert 0 < np.nanmean(table) < 1                       # neither trivially empty nor full
    with pytest.raises(ValueError, match="ks is empty"):
        metrics.recall_table(views, (), eps)


def test_recall_bad_shapes():
    with pytest.raises(ValueError, match="proposals_C"):
        metrics.recall_at_k(np.zeros((2, 2)), np.eye(3), 1)
    with pytest.raises(ValueError, match="targets_C"):
        metrics.recall_at_k(np.eye(3), np.array([[np.nan, 0, 1]]), 1)


# ---------------------------------------------------------------- hierarchy
def test_hierarchical_mean_unequal_counts():
    # object A: placement 0 has views (1, 0), placement 1 has view (1)  -> A = (0.5 + 1) / 2 = 0.75
    # object B: placement 0 has views (0, 0, 1)                         -> B = 1/3
    # Placement id 0 appears in both objects: ids are local to an object.
    values = np.array([1, 0, 1, 0, 0, 1], dtype=bool)
    obj = ["A", "A", "A", "B", "B", "B"]
    plc = [0, 0, 1, 0, 0, 0]
    expected = (0.75 + 1 / 3) / 2
    assert metrics.hierarchical_mean(values, obj, plc) == pytest.approx(expected, abs=MEAN_ATOL)
    assert values.mean() != pytest.approx(expected)  # a flat mean would differ
    # Order of views does not matter.
    perm = [5, 2, 0, 4, 1, 3]
    assert metrics.hierarchical_mean(values[perm], [obj[i] for i in perm], [plc[i] for i in perm]) \
        == pytest.approx(expected, abs=MEAN_ATOL)


def test_hierarchical_mean_columns_and_nan():
    values = np.array([[1.0, np.nan], [0.0, np.nan], [1.0, 1.0], [0.0, 0.0]])
    obj, plc = ["A", "A", "A", "B"], [0, 0, 1, 0]
    # Column 0: A = (0.5 + 1) / 2, B = 0 -> 0.375.  Column 1: A's placement 0 is all NaN and
    # skipped, so A = 1, B = 0 -> 0.5.
    np.testing.assert_allclose(metrics.hierarchical_mean(values, obj, plc), [0.375, 0.5],
                               atol=MEAN_ATOL)


def test_hierarchical_mean_bad_input():
    with pytest.raises(ValueError, match="object ids"):
        metrics.hierarchical_mean(np.ones(3), ["A", "A"], [0, 0, 0])
    with pytest.raises(ValueError, match="non-empty"):
        metrics.hierarchical_mean(np.ones(0), [], [])


# ---------------------------------------------------------------- all metrics
def test_evaluate_views():
    z, x, y = np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    records = [
        # A/0: two views.  View 1: success at rank 2, proposals hit both targets.
        metrics.ViewRecord("A", 0, np.array([F, T]), np.stack([z, x]), np.stack([x, z])),
        # View 2: nothing succeeds; one proposal, hits one of two targets.
        metrics.ViewRecord("A", 0, np.array([F]), np.stack([z]), np.stack([x, z])),
        # B/3: success at rank 1, target y missed.
        metrics.ViewRecord("B", 3, np.array([T, F, F]), np.stack([x, x, z]), np.stack([y])),
    ]
    out = metrics.evaluate_views(records, ks=(1, 2, 5))
    np.testing.assert_array_equal(out["k"], [1, 2, 5])
    # success: view1 (0, 1, 1), view2 (0, 0, 0) -> A (0, .5, .5); B (1, 1, 1).
    np.testing.assert_allclose(out["success"], [(0 + 1) / 2, (0.5 + 1) / 2, (0.5 + 1) / 2], atol=MEAN_ATOL)
    # checks: view1 (1, 2, 2), view2 (1, 2, 5) -> A (1, 2, 3.5); B (1, 1, 1).
    np.testing.assert_allclose(out["checks"], [1.0, 1.5, 2.25], atol=MEAN_ATOL)
    # recall: view1 (.5, 1, 1), view2 (.5, .5, .5) -> A (.5, .75, .75); B (0, 0, 0).
    np.testing.assert_allclose(out["recall"], [0.25, 0.375, 0.375], atol=MEAN_ATOL)


def test_view_record_length_mismatch():
    with pytest.raises(ValueError, match="success"):
        metrics.ViewRecord("A", 0, np.array([T, F]), np.eye(3), np.eye(3))
