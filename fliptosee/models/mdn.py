"""Mixture density heads over the support normal n_C: a vMF mixture on S^2 and a Gaussian mixture in R^3.

Both heads map the global feature h (B, D) to M = 14 components and share one loss,
the mixture NLL averaged over the mode-balanced valid target set:

    loss = mean_b [ mean_{t valid in b} -log p(n_t | h_b) ]

Every valid target (one per alternative stable mode) counts once, however often the
mode occurred in the drops.  Samples with no valid target are left out of the batch
mean.  Targets are unit normals in the frame of the points (C, or its yawed copy A).

Density scores for mode extraction (the height of a component's peak):
    vMF  s_m = log pi_m + log C3(kappa_m) + kappa_m
    GMM  s_m = log pi_m + log N(mu_m; mu_m, Sigma_m) = log pi_m - 0.5 sum_d log(2 pi sigma_md^2)

``vmf_mixture_nll_naive`` and ``gmm_mixture_nll_naive`` are Python-loop twins of
``head.nll`` (float64 closed forms per component), used by the tests.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fliptosee.models.vmf import log_c3, vmf_log_density

LOG_2PI = math.log(2.0 * math.pi)


def mixture_nll(log_prob: Tensor, mask: Tensor) -> Tensor:
    """Mean over samples (with >= 1 valid target) of the mean over valid targets of -log p.

    Args:
        log_prob: (B, T) log-densities of the targets.  mask: (B, T) bool, True = valid.
    Returns:
        () scalar; 0 (still attached to the graph) if no sample has a valid target.
    """
    mask = mask.to(log_prob.dtype)
    count = mask.sum(1)
    per_sample = -(log_prob * mask).sum(1) / count.clamp(min=1.0)
    has_target = (count > 0).to(log_prob.dtype)
    return (per_sample * has_target).sum() / has_target.sum().clamp(min=1.0)


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))


class VmfMdnHead(nn.Module):
    """h (B, D) -> an M-component vMF mixture on S^2.

    Weights by softmax, means L2-normalised, kappa = kappa_min + (kappa_max - kappa_min) sigmoid(x),
    so kappa stays inside [kappa_min, kappa_max], the range ``log_c3`` is built for.
    The bias of x starts at logit((kappa_init - kappa_min) / (kappa_max - kappa_min)), so
    components start broad (kappa ~ 10, ~20 deg) rather than at the midpoint kappa ~ 75 (~7 deg).
    """

    def __init__(self, in_dim: int = 512, n_components: int = 14, hidden: int = 256,
                 kappa_max: float = 150.0, kappa_min: float = 1e-3, kappa_init: float = 10.0):
        super().__init__()
        if not 0 < kappa_min < kappa_init < kappa_max:
            raise ValueError(f"need 0 < kappa_min < kappa_init < kappa_max, got kappa_min={kappa_min}, "
                             f"kappa_init={kappa_init}, kappa_max={kappa_max}")
        self.n_components, self.kappa_max, self.kappa_min = n_components, kappa_max, kappa_min
        self.net = _mlp(in_dim, hidden, n_components * 5)
        with torch.no_grad():
            p = (kappa_init - kappa_min) / (kappa_max - kappa_min)
            self.net[-1].bias.view(n_components, 5)[:, 4] = math.log(p / (1.0 - p))

    def forward(self, h: Tensor) -> dict[str, Tensor]:
        """
        Returns:
            log_weights: (B, M) log-softmax.  means: (B, M, 3) unit, in the frame of the points.
            kappa: (B, M) in [kappa_min, kappa_max].
        """
        out = self.net(h).view(h.shape[0], self.n_components, 5)
        return {"log_weights": F.log_softmax(out[..., 0], dim=-1),
                "means": F.normalize(out[..., 1:4], dim=-1),
                "kappa": self.kappa_min + (self.kappa_max - self.kappa_min) * torch.sigmoid(out[..., 4])}

    @staticmethod
    def log_prob(params: dict[str, Tensor], targets: Tensor) -> Tensor:
        """log p(n_t): targets (B, T, 3) unit -> (B, T)."""
        log_pdf = vmf_log_density(targets, params["means"], params["kappa"])          # (B, T, M)
        return torch.logsumexp(params["log_weights"].unsqueeze(1) + log_pdf, dim=-1)

    def nll(self, params: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
        """:func:`mixture_nll` of (B, T, 3) targets with (B, T) mask -> () scalar."""
        return mixture_nll(self.log_prob(params, targets), mask)

    @staticmethod
    def scores(params: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Component normals (B, M, 3) and density scores (B, M) for mode extraction."""
        kappa = params["kappa"]
        return params["means"], params["log_weights"] + log_c3(kappa) + kappa


class GmmMdnHead(nn.Module):
    """h (B, D) -> an M-component Gaussian mixture in R^3 with diagonal covariances.

    Trained as a density in R^3 (means free, not on the sphere); sigma = sigma_min + softplus(x)
    >= sigma_min per axis.  Means are normalised onto S^2 only in :meth:`scores`.
    """

    def __init__(self, in_dim: int = 512, n_components: int = 14, hidden: int = 256, sigma_min: float = 0.01):
        super().__init__()
        if not sigma_min > 0:
            raise ValueError(f"sigma_min must be > 0, got {sigma_min}")
        self.n_components, self.sigma_min = n_components, sigma_min
        self.net = _mlp(in_dim, hidden, n_components * 7)

    def forward(self, h: Tensor) -> dict[str, Tensor]:
        """
        Returns:
            log_weights: (B, M).  means: (B, M, 3) in R^3 (not unit).  sigma: (B, M, 3) >= sigma_min.
        """
        out = self.net(h).view(h.shape[0], self.n_components, 7)
        return {"log_weights": F.log_softmax(out[..., 0], dim=-1),
                "means": out[..., 1:4],
                "sigma": self.sigma_min + F.softplus(out[..., 4:7])}

    @staticmethod
    def log_prob(params: dict[str, Tensor], targets: Tensor) -> Tensor:
        """log p(n_t) in R^3: targets (B, T, 3) -> (B, T)."""
        mu, sigma = params["means"].unsqueeze(1), params["sigma"].unsqueeze(1)         # (B, 1, M, 3)
        z = (targets.unsqueeze(2) - mu) / sigma                                        # (B, T, M, 3)
        log_pdf = -0.5 * (z.square() + LOG_2PI).sum(-1) - torch.log(sigma).sum(-1)   # (B, T, M)
        return torch.logsumexp(params["log_weights"].unsqueeze(1) + log_pdf, dim=-1)

    def nll(self, params: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
        """:func:`mixture_nll` of (B, T, 3) targets with (B, T) mask -> () scalar."""
        return mixture_nll(self.log_prob(params, targets), mask)

    @staticmethod
    def scores(params: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Unit component normals (B, M, 3) and density scores (B, M) for mode extraction."""
        sigma = params["sigma"]
        score = params["log_weights"] - 0.5 * torch.log(2.0 * math.pi * sigma.square()).sum(-1)
        return F.normalize(params["means"], dim=-1), score


def _naive_nll(log_pdf_fn, params: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
    """Loop over samples, targets and components; logsumexp by hand; float64."""
    per_sample = []
    B, T, _ = targets.shape
    M = params["log_weights"].shape[1]
    for b in range(B):
        nlls = []
        for t in range(T):
            if not bool(mask[b, t]):
                continue
            terms = [float(params["log_weights"][b, m]) + log_pdf_fn(b, t, m) for m in range(M)]
            top = max(terms)
            nlls.append(-(top + math.log(sum(math.exp(v - top) for v in terms))))
        if nlls:
            per_sample.append(sum(nlls) / len(nlls))
    return torch.tensor(sum(per_sample) / len(per_sample) if per_sample else 0.0, dtype=torch.float64)


def vmf_mixture_nll_naive(params: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
    """Loop twin of ``VmfMdnHead.nll`` from log C3 = log(k / (4 pi sinh k)) in float64 -> () tensor."""
    params = {k: v.detach() for k, v in params.items()}

    def log_pdf(b: int, t: int, m: int) -> float:
        k = float(params["kappa"][b, m])
        cos = sum(float(targets[b, t, d]) * float(params["means"][b, m, d]) for d in range(3))
        return math.log(k / (4.0 * math.pi * math.sinh(k))) + k * cos

    return _naive_nll(log_pdf, params, targets, mask)


def gmm_mixture_nll_naive(params: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
    """Loop twin of ``GmmMdnHead.nll`` (product of 1-D normal densities) in float64 -> () tensor."""
    params = {k: v.detach() for k, v in params.items()}

    def log_pdf(b: int, t: int, m: int) -> float:
        total = 0.0
        for d in range(3):
            s = float(params["sigma"][b, m, d])
            x, mu = float(targets[b, t, d]), float(params["means"][b, m, d])
            total += -0.5 * math.log(2.0 * math.pi * s * s) - 0.5 * ((x - mu) / s) ** 2
        return total

    return _naive_nll(log_pdf, params, targets, mask)
