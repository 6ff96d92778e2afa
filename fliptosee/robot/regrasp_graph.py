"""Regrasp sequences through intermediate placements: the shortest path in a placement graph.

When no single pick-and-place reaches a target support normal, the object may get there
through intermediate stable placements: a flat box cannot be turned over in one (a side grasp
that low puts the gripper into the table, a top grasp turned over approaches from below), but
a quarter turn onto a side face, then another, turns it over.

The graph:
  * nodes are placements, each a support normal (the normal that points along gravity while
    the object rests on it): node 0 the current placement, then the targets (the ranked
    proposals not yet visited), then the intermediate candidates (placements already seen and
    the stable faces of the cumulative hull, :func:`fliptosee.robot.planning.resting_faces`,
    chosen by :func:`intermediate_candidates`);
  * an edge a -> b is a grasp feasible (IK plus trajectory) at the pick in placement a and at
    the place in placement b.  The edge test is a callable ``edge(a, b, via)``: ``via`` lists
    the edges of the path that reached ``a`` (empty for node 0), from which the caller predicts
    the object's pose at ``a``; it returns the edge (anything) or None.

:func:`shortest_sequence` is pure (no Drake): a breadth-first search by levels that tests each
edge lazily and at most once.  :class:`PlanningEdges` is its edge test on
:class:`fliptosee.robot.planning.RegraspPlanner`: one planner per placement, built by the
caller's factory on the cumulative cloud moved to the placement's predicted pose.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fliptosee.geometry.modes import EPS_RAD
from fliptosee.geometry.rotations import angle_between

@dataclass
class RegraspSequence:
    """A path from the current placement (node 0) to a target.

    Attributes:
        nodes: node indices, 0 first, the target last (len(hops) + 1 of them).
        hops: what the edge test returned for each hop, in order.
    """

    nodes: list[int]
    hops: list

    @property
    def intermediates(self) -> list[int]:
        return self.nodes[1:-1]


def shortest_sequence(edge: Callable[[int, int, list], object | None], targets: Sequence[int],
                      intermediates: Sequence[int], gain: Callable[[object], float],
                      max_intermediate: int) -> RegraspSequence | None:
    """Fewest pick-and-places from node 0 to any target; ties broken by the largest ``gain``
    of the final hop (the visibility gain at the target), then by the order of ``targets``.

    Level d of the search holds the paths of d pick-and-places.  Each intermediate is reached
    once, by the first path that reaches it (its predicted pose is that path's), and no path
    goes back to a node already reached; a target ends a path, never continues one.

    Args:
        edge: ``edge(a, b, via) -> hop | None`` (module docstring).
        targets: target node indices (not 0).  intermediates: candidate intermediate nodes.
        gain: the value of a hop into a target (higher is better).
        max_intermediate: intermediate placements a path may pass through (0: direct only).
    Returns:
        The sequence, or None when no path of at most ``max_intermediate + 1`` hops exists.
    """
    via: dict[int, list] = {0: []}      # node -> the hops of the path that reached it
    path: dict[int, list[int]] = {0: [0]}
    frontier = [0]
    for depth in range(max_intermediate + 1):
        best = None
        for a in frontier:
            for t in targets:
                hop = edge(a, t, via[a])
                if hop is not None and (best is None or gain(hop) > best[0]):
                    best = (gain(hop), a, t, hop)
        if best is not None:
            _, a, t, hop = best
            return RegraspSequence(path[a] + [t], via[a] + [hop])
        if depth == max_intermediate:
            break
        reached = []
        for a in frontier:
            for m in intermediates:
                if m in via:
                    continue
                hop = edge(a, m, via[a])
                if hop is not None:
                    via[m], path[m] = via[a] + [hop], path[a] + [m]
                    reached.append(m)
        frontier = reached
        if not frontier:
            break
    return None


def intermediate_candidates(current: np.ndarray, targets: Sequence[np.ndarray], candidates: Sequence[np.ndarray],
                            cap: int) -> list[np.ndarray]:
    """Up to ``cap`` intermediate placements among ``candidates``.

    A candidate is kept when it is more than eps from the current placement, from every target
    and from each candidate kept before it.  They are ordered by the larger of the two turns
    they split the way into (current -> m, m -> the nearest target), smallest first: a quarter
    turn keeps a top grasp's approach reachable (it ends horizontal); the order is stable.

    Args:
        current: (3,) the current placement's support normal.  targets: (3,) each.
        candidates: (3,) unit normals, all in the frame of ``current``.
    Returns:
        The kept normals, at most ``cap`` (none without targets).
    """
    if not len(targets):
        return []
    current = np.asarray(current, float)
    kept: list[np.ndarray] = []
    for n in candidates:
        n = np.asarray(n, float)
        if not any(angle_between(n, o) <= EPS_RAD for o in [current, *targets, *kept]):
            kept.append(n)

    def larger_turn(m: np.ndarray) -> float:
        return min(max(angle_between(current, m), angle_between(m, t)) for t in targets)

    return sorted(kept, key=larger_turn)[:cap]


@dataclass(frozen=True)
class Support:
    """A placement as :meth:`RegraspPlanner.check` reads it: ``normal_C`` (3,) its support normal
    at the pose planned from; ``node`` its index in the graph."""

    normal_C: np.ndarray
    node: int


def motion_of(via: list) -> np.ndarray:
    """(4, 4) the predicted motion of a path of feasible hops (each ``plan.X_rel``, applied in
    order): the object's pose at its end is this times its pose now."""
    X = np.eye(4)
    for hop in via:
        X = hop.plan.X_rel @ X
    return X


@dataclass
class PlanningEdges:
    """The edge test on planners: ``edge(a, b, via)`` checks placement b from placement a.

    The planner at a (built once, by ``planner_at``) plans on the cumulative cloud moved by a's
    predicted motion X_a (:func:`motion_of` ``via``), and b's normal is moved with it.  Each
    edge is checked once; ``checked`` keeps every verdict (a Feasibility) for the report.

    Attributes:
        normals_W: (N, 3) the nodes' support normals at the current pose (W), node 0 first.
        planner, visibility: the current placement's planner and its visibility objective.
        planner_at: ``planner_at(X_a) -> (planner, visibility)`` on the object moved by X_a (4, 4).
        checked: {(a, b): Feasibility}; pass the checks already made at node 0.
    """

    normals_W: np.ndarray
    planner: object
    visibility: object
    planner_at: Callable[[np.ndarray], tuple]
    checked: dict = field(default_factory=dict)

    def __post_init__(self):
        self.normals_W = np.asarray(self.normals_W, float)
        self._planners = {0: (self.planner, self.visibility)}

    def __call__(self, a: int, b: int, via: list):
        if (a, b) not in self.checked:
            X_a = motion_of(via)
            if a not in self._planners:
                self._planners[a] = self.planner_at(X_a)
            planner, visibility = self._planners[a]
            self.checked[(a, b)] = planner.check(Support(X_a[:3, :3] @ self.normals_W[b], b), visibility)
        verdict = self.checked[(a, b)]
        return verdict if verdict.feasible else None
