"""``PlacementPriorSystem``: ranked support-normal proposals from a point cloud, as a LeafSystem.

Input port ``point_cloud``: a pydrake ``PointCloud`` of the object (any world-aligned
frame with +z against gravity; the station's is W).  Output port ``proposals``: an
``AbstractValue`` holding a ``list[RankedNormal]``, best first.

The method is chosen by name: ``vmf`` loads the learned prior
(:class:`fliptosee.prior.PlacementPrior`, committed weights by default; torch is
imported only then), any other name is a geometric baseline from
:data:`fliptosee.baselines.geometric.GEOMETRIC_METHODS`.  Both go through
:func:`make_proposer`, so the regrasp loop can also call them without a diagram.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud
from pydrake.systems.framework import LeafSystem

MIN_CLOUD_POINTS = 32  # fewer points cannot describe a view (fliptosee.prior.MIN_POINTS)


@dataclass(frozen=True)
class RankedNormal:
    """One proposal: rotate the object so that ``normal_C`` points along gravity [0, 0, -1].

    Attributes:
        normal_C: (3,) unit support normal in the cloud's frame.
        score: the method's ranking score (higher is better).
        rank: 0 for the best.
        method: who proposed it.
        density, robustness: the learned prior's terms (None for geometric methods).
    """

    normal_C: np.ndarray
    score: float
    rank: int
    method: str
    density: float | None = None
    robustness: float | None = None


Proposer = Callable[[np.ndarray], list[RankedNormal]]


def make_proposer(method: str, k: int = 5, ranking: str = "joint", weights: str | None = None,
                  seed: int = 0) -> Proposer:
    """A function points_C (N, 3) -> ranked proposals, for ``method``.

    Raises:
        ValueError: unknown method.  FileNotFoundError: ``vmf`` without weights.
    """
    from fliptosee.baselines.geometric import GEOMETRIC_METHODS

    if method == "vmf":
        from fliptosee.prior import PlacementPrior

        prior = PlacementPrior.load(weights)
        use_ranking = ranking if prior.robustness is not None else "density"

        def propose_vmf(points_C: np.ndarray) -> list[RankedNormal]:
            return [RankedNormal(np.asarray(p.normal_C, float), float(p.score), r, "vmf", float(p.density),
                                 p.robustness)
                    for r, p in enumerate(prior.propose(points_C, k=k, ranking=use_ranking, seed=seed))]

        return propose_vmf
    if method not in GEOMETRIC_METHODS:
        raise ValueError(f"unknown proposal method {method!r}: use vmf or one of {sorted(GEOMETRIC_METHODS)}")
    fn = GEOMETRIC_METHODS[method]
    calls = [0]

    def propose_geometric(points_C: np.ndarray) -> list[RankedNormal]:
        rng = np.random.default_rng(np.random.SeedSequence([seed, calls[0]]))
        calls[0] += 1
        normals, scores = fn(points_C, k, rng)
        return [RankedNormal(np.asarray(n, float), float(s), r, method) for r, (n, s) in enumerate(zip(normals, scores))]

    return propose_geometric


class PlacementPriorSystem(LeafSystem):
    """Point cloud in, ranked proposals out (see the module docstring).

    A cloud with fewer than 32 finite points gives an empty list rather than an error,
    so a failed capture never stops a simulation.
    """

    def __init__(self, method: str = "chsa", k: int = 5, ranking: str = "joint", weights: str | None = None,
                 seed: int = 0):
        super().__init__()
        self._propose = make_proposer(method, k, ranking, weights, seed)
        self._cloud = self.DeclareAbstractInputPort("point_cloud", AbstractValue.Make(PointCloud(0)))
        self.DeclareAbstractOutputPort("proposals", lambda: AbstractValue.Make([]), self._calc)

    def _calc(self, context, output) -> None:
        xyz = self._cloud.Eval(context).xyzs().T
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
        output.set_value([] if len(xyz) < MIN_CLOUD_POINTS else self._propose(xyz))
