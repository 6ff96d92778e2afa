"""``PlacementPriorSystem``: ranked support-normal proposals from a point cloud, as a LeafSystem.

Input port ``point_cloud``: a pydrake ``PointCloud`` of the object (any world-aligned
frame with +z against gravity; the station's is W, fed by its segmenter).  Output port
``proposals``: an ``AbstractValue`` holding a ``list[RankedNormal]``, best first.  With
``voxel`` set, the cloud is first voxel-downsampled exactly as the regrasp loop's capture
(:func:`fliptosee.geometry.clouds.voxel_down`, float64), so the prior sees the same points.

The method is chosen by name: ``vmf`` loads the learned prior
(:class:`fliptosee.prior.PlacementPrior`, committed weights by default; torch is
imported only then), any other name is a geometric baseline from
:data:`fliptosee.baselines.geometric.GEOMETRIC_METHODS`.  Both go through
:func:`make_proposer`, so the regrasp loop can also call them without a diagram.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud
from pydrake.systems.framework import LeafSystem

from fliptosee.geometry.clouds import MIN_POINTS, normalise, voxel_down


@dataclass(frozen=True)
class RankedNormal:
    """One proposal: rotate the object so that ``normal_C`` points along gravity [0, 0, -1].

    Attributes:
        normal_C: (3,) unit support normal in the cloud's frame.
        score: the method's ranking score (higher is better).
        rank: 0 for the best.
        method: who proposed it.
        density, robustness: the learned prior's terms (None for geometric methods).
        p_stable: the probability that ``normal_C`` is a stable face of the object
            (:attr:`fliptosee.prior.Proposal.p_stable`, calibrated on the blocks val split), for
            the regrasp loop to weigh a proposal's view by.  None where it is not known: the
            geometric methods (CHSA, BBF, RPF, flip, random) have no calibration, nor has the
            learned prior with the mirror average or weights whose model card has none.
    """

    normal_C: np.ndarray
    score: float
    rank: int
    method: str
    density: float | None = None
    robustness: float | None = None
    p_stable: float | None = None


Proposer = Callable[[np.ndarray], list[RankedNormal]]


def make_proposer(method: str, k: int = 5, ranking: str = "joint", weights: str | None = None,
                  seed: int = 0, hull: bool = False, mirror: bool = False) -> Proposer:
    """A function points_C (N, 3) -> ranked proposals, for ``method``.

    ``hull`` and ``mirror`` (vmf only) apply the observed hull check and the mirror average of
    :meth:`fliptosee.prior.PlacementPrior.propose_batch` to the prior's candidates.

    A geometric method draws its rng from ``seed`` and the cloud's bytes, so a proposal is a
    function of its input alone (no state outside the Context of a system that wraps it).
    It sees the cloud normalised as the evaluation's views are (zero mean, unit max radius:
    :func:`fliptosee.geometry.clouds.normalise`), since its thresholds are in those units (RPF's
    2 % inlier distance, CHSA's margin); support normals are invariant to that, so the
    proposals are for the metric cloud as given.

    Raises:
        ValueError: unknown method, or a ranking that needs the robustness head ``vmf``'s
            weights lack.  FileNotFoundError: ``vmf`` whose weights file is missing
            (``weights=None`` means the committed ``fliptosee/weights/vmf_blocks.pt``).
    """
    from fliptosee.baselines.geometric import GEOMETRIC_METHODS

    for name, on in (("hull", hull), ("mirror", mirror)):
        if on and method in GEOMETRIC_METHODS:
            raise ValueError(f"{name}=True rescores a learned prior's candidates; method {method!r} is geometric")
    if method == "vmf":
        from fliptosee.named_weights import weights_path
        from fliptosee.prior import DEFAULT_WEIGHTS, PlacementPrior

        path = DEFAULT_WEIGHTS if weights is None else weights_path(weights)
        if not path.is_file():
            which = "the committed learned prior" if weights is None else "weights"
            raise FileNotFoundError(
                f"method vmf: {which} not found at {path}; pass a checkpoint (`weights: runs/<x>/model.pt` "
                f"in the config, or `fliptosee demo --weights MODEL.pt`; train one with `fliptosee train "
                f"--config configs/train_vmf.yaml`) or use a geometric method (`--method chsa`)")
        prior = PlacementPrior.load(path)
        if ranking != "density" and prior.robustness is None:
            raise ValueError(f"method vmf: ranking {ranking!r} needs a robustness head and {path} has none "
                             f"(use ranking density)")

        def propose_vmf(points_C: np.ndarray) -> list[RankedNormal]:
            return [RankedNormal(np.asarray(p.normal_C, float), float(p.score), r, "vmf", float(p.density),
                                 p.robustness, p.p_stable)
                    for r, p in enumerate(prior.propose(points_C, k=k, ranking=ranking, seed=seed,
                                                                hull=hull, mirror=mirror))]

        return propose_vmf
    if method not in GEOMETRIC_METHODS:
        raise ValueError(f"unknown proposal method {method!r}: use vmf or one of {sorted(GEOMETRIC_METHODS)}")
    fn = GEOMETRIC_METHODS[method]

    def propose_geometric(points_C: np.ndarray) -> list[RankedNormal]:
        points_C = np.ascontiguousarray(points_C, dtype=float)
        rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(points_C.tobytes())]))
        normals, scores = fn(normalise(points_C)[0], k, rng)
        return [RankedNormal(np.asarray(n, float), float(s), r, method) for r, (n, s) in enumerate(zip(normals, scores))]

    return propose_geometric


class PlacementPriorSystem(LeafSystem):
    """Point cloud in, ranked proposals out (see the module docstring).

    A cloud with fewer than 32 finite points (after downsampling) gives an empty list
    rather than an error, so a failed capture never stops a simulation.

    Args:
        method, k, ranking, weights, seed, hull, mirror: as :func:`make_proposer`.
        voxel: voxel-grid edge (m) to downsample the input with first; None: use it as is.

    Drake caches the output, so the proposer runs once per new input (per capture in
    the regrasp loop); the output depends on the input cloud and ``seed`` only.
    """

    def __init__(self, method: str = "chsa", k: int = 5, ranking: str = "joint", weights: str | None = None,
                 seed: int = 0, voxel: float | None = None, hull: bool = False, mirror: bool = False):
        super().__init__()
        self.method, self.voxel = method, voxel
        self._propose = make_proposer(method, k, ranking, weights, seed, hull, mirror)
        self._cloud = self.DeclareAbstractInputPort("point_cloud", AbstractValue.Make(PointCloud(0)))
        self.DeclareAbstractOutputPort("proposals", lambda: AbstractValue.Make([]), self._calc)

    def points(self, context) -> np.ndarray:
        """(N, 3) the points the proposer sees: finite input points, downsampled if ``voxel``."""
        xyz = self._cloud.Eval(context).xyzs().T
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
        if self.voxel is not None and len(xyz):
            xyz = voxel_down(xyz, self.voxel)
        return xyz

    def _calc(self, context, output) -> None:
        xyz = self.points(context)
        output.set_value([] if len(xyz) < MIN_POINTS else self._propose(xyz))
