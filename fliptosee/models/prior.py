"""PlacementPriorNet: points in C -> a mixture over the support normal n_C, plus optional robustness.

    points_C (B, N, 3) --PointNet++--> h (B, 512) --MDN head--> {log_weights, means, kappa | sigma}
                                          \\--robustness head on [h; c]--> q(c)

The network works in the cloud's canonical yaw frame K (:mod:`fliptosee.models.canonical`):
the encoder sees ``points_K``, the mixture parameters are in K, and targets (in the loss)
and proposals (out of :meth:`PlacementPriorNet.propose`) are mapped between K and C
by the ``R_CK`` each output carries, so predictions rotate exactly with the input's yaw.

The support normal n_C is the body direction, in the observation frame C of the
points, that must point along gravity g = [0, 0, -1] for the object to rest on
another face.  ``PriorConfig`` holds every constructor argument so a checkpoint can
carry it (``PriorConfig.to_dict`` / ``from_dict``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from torch import Tensor, nn

from fliptosee.models.candidates import top_k_candidates
from fliptosee.models.canonical import encode_in_K, to_C, to_K
from fliptosee.models.mdn import GmmMdnHead, VmfMdnHead
from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder, SAIndices
from fliptosee.models.robustness import RANKINGS, RobustnessHead, rank

HEADS = ("vmf", "gmm")


@dataclass(frozen=True)
class PriorConfig:
    """Model arguments of :class:`PlacementPriorNet` (everything a checkpoint needs to rebuild it)."""

    encoder: PointNet2Config = field(default_factory=PointNet2Config)
    head: str = "vmf"                 # "vmf" (mixture on S^2) or "gmm" (mixture in R^3)
    n_components: int = 14
    head_hidden: int = 256
    kappa_max: float = 150.0          # vmf
    kappa_min: float = 1e-3           # vmf
    kappa_init: float = 10.0          # vmf, concentration of every component at init
    sigma_min: float = 0.01           # gmm
    robustness: bool = False          # add a RobustnessHead
    robustness_hidden: int = 128

    def __post_init__(self):
        if isinstance(self.encoder, dict):
            object.__setattr__(self, "encoder", PointNet2Config(**self.encoder))
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        for name in ("n_components", "head_hidden", "robustness_hidden"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not 0 < self.kappa_min < self.kappa_init < self.kappa_max:
            raise ValueError(f"need 0 < kappa_min < kappa_init < kappa_max, got kappa_min={self.kappa_min!r}, "
                             f"kappa_init={self.kappa_init!r}, kappa_max={self.kappa_max!r}")
        if not self.sigma_min > 0:
            raise ValueError(f"sigma_min must be > 0, got {self.sigma_min!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PriorConfig:
        return cls(**d)


class PlacementPriorNet(nn.Module):
    """Encoder + mixture head (+ robustness head)."""

    # A mixture density over the support normal: any normal can be scored (score_normals),
    # which the hull check and the mirror average need; a regressor (RegressionNet) has none.
    has_density = True

    def __init__(self, config: PriorConfig | None = None):
        super().__init__()
        self.config = config = config or PriorConfig()
        self.encoder = PointNet2Encoder(config.encoder)
        D = config.encoder.feature_dim
        if config.head == "vmf":
            self.head = VmfMdnHead(D, config.n_components, config.head_hidden,
                                   config.kappa_max, config.kappa_min, config.kappa_init)
        else:
            self.head = GmmMdnHead(D, config.n_components, config.head_hidden, config.sigma_min)
        self.robustness = RobustnessHead(D, config.robustness_hidden) if config.robustness else None

    def indices(self, points: Tensor) -> tuple[SAIndices, SAIndices]:
        """Encoder FPS / ball-query indices of points (B, N, 3), to cache per view."""
        return self.encoder.indices(points)

    def forward(self, points: Tensor, indices: Sequence[SAIndices] | None = None) -> dict[str, Tensor]:
        """
        Args:
            points: (B, N, 3) in C.  indices: cached :meth:`indices` of these points, or None.
        Returns:
            h: (B, D), R_CK: (B, 3, 3) and the head's parameters, in K: log_weights (B, M),
            means (B, M, 3), and kappa (B, M) (vmf) or sigma (B, M, 3) (gmm).
        """
        return self.decode(*encode_in_K(self.encoder, points, indices))

    def decode(self, h: Tensor, R_CK: Tensor) -> dict[str, Tensor]:
        """The outputs of :meth:`forward` from the feature h (B, D) of ``points_K``."""
        return {"h": h, "R_CK": R_CK, **self.head(h)}

    def nll(self, out: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
        """Mixture NLL over the valid targets (B, T, 3) in C with mask (B, T) -> () scalar."""
        return self.head.nll(out, to_K(targets, out["R_CK"]), mask)

    def mixture_C(self, out: dict[str, Tensor]) -> dict[str, Tensor]:
        """The mixture weights, means (in C) and concentrations (vmf) of :meth:`forward`'s output."""
        params = {k: v for k, v in out.items() if k not in ("h", "R_CK")}
        params["means"] = to_C(out["means"], out["R_CK"])
        return params

    def propose(self, out: dict[str, Tensor], k: int = 5, ranking: str = "density",
                candidates: int | None = None) -> dict[str, Tensor]:
        """Top-k candidate support normals of every sample, reranked.

        As in the paper: the ``candidates`` (default k) component means with the highest
        density score (log pi + log C3(kappa) + kappa for the vMF) are the candidates; they
        are ordered by density, by robustness (log q of the robustness head) or jointly
        (density + log q), see :func:`fliptosee.models.robustness.rank`, and the first k
        are returned.  With candidates = k, a reranking only reorders the density top-k
        (k = 1 is always the density top-1); :class:`~fliptosee.prior.PlacementPrior`
        reranks the K candidates the heads were trained on and cuts to k.

        Returns:
            normals: (B, k, 3) unit, in C (the robustness head reads them in K).  scores: (B, k) descending ranking scores.
            density: (B, k) density scores.  log_q: (B, k) (only with a robustness head).
            component: (B, k) long component indices.
        """
        if ranking not in RANKINGS:
            raise ValueError(f"ranking must be one of {RANKINGS}, got {ranking!r}")
        candidates = k if candidates is None else candidates
        if not 1 <= k <= candidates:
            raise ValueError(f"k must be in [1, candidates={candidates}], got {k}")
        means_K, density = self.head.scores(out)
        normals_K, dens, comp = top_k_candidates(means_K, density, candidates)
        log_q = self.robustness.log_q(out["h"], normals_K) if self.robustness is not None else None
        normals = to_C(normals_K, out["R_CK"])
        score, order = rank(dens, log_q, ranking)
        order = order[:, :k]

        def take(x: Tensor) -> Tensor:
            return x.gather(1, order) if x.dim() == 2 else x.gather(1, order.unsqueeze(-1).expand(-1, -1, x.shape[-1]))

        result = {"normals": take(normals), "scores": take(score), "density": take(dens), "component": take(comp)}
        if log_q is not None:
            result["log_q"] = take(log_q)
        return result

    def score_normals(self, out: dict[str, Tensor], normals_C: Tensor, ranking: str = "density") -> dict[str, Tensor]:
        """Score any unit normals (B, K, 3) in C, not only component means.

        ``density`` is the mixture's log density at each normal (the head's ``log_prob``:
        on S^2 for the vMF, where at a sharp component's mean it is that component's
        density score plus the other components' small share; in R^3 for the GMM),
        ``log_q`` the robustness head's, and ``scores`` their ranking as in
        :meth:`propose`.  All (B, K), in input order.
        """
        normals_K = to_K(normals_C, out["R_CK"])
        density = self.head.log_prob(out, normals_K)
        log_q = self.robustness.log_q(out["h"], normals_K) if self.robustness is not None else None
        result = {"density": density, "scores": rank(density, log_q, ranking)[0]}
        if log_q is not None:
            result["log_q"] = log_q
        return result
