"""The von Mises-Fisher distribution on S^2: normalising constant, log-density, sampling.

    p(n | mu, kappa) = C3(kappa) exp(kappa mu.n),   C3(kappa) = kappa / (4 pi sinh kappa)

Stable for kappa in [1e-6, 150] in float32 and float64 (the MDN head keeps kappa in
[kappa_min, kappa_max], by default [1e-3, 150]), with finite gradients everywhere in
that range (the closed form below has no overflow, so larger kappa stays finite too).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

LOG_4PI = math.log(4.0 * math.pi)
SERIES_BELOW = 1e-2   # kappa below which log(kappa / sinh kappa) uses its Taylor series


def log_c3(kappa: Tensor) -> Tensor:
    """log C3(kappa) = log kappa - log 4 pi - log sinh kappa, elementwise.

    Uses log sinh k = k + log(-expm1(-2k)) - log 2 (no overflow, no cancellation
    in 1 - e^{-2k}), and below ``SERIES_BELOW`` the series
    log(k / sinh k) = -k^2/6 + k^4/180 - ...  (truncation error < k^6/2835 < 4e-16),
    so log_c3(0) = -log 4 pi exactly.  Each branch sees a clamped kappa, so the
    branch not taken has finite gradients too.

    Args:
        kappa: (...) >= 0.
    Returns:
        (...) same shape and dtype.
    """
    k_big = kappa.clamp(min=SERIES_BELOW)
    closed = torch.log(k_big) - k_big - torch.log(-torch.expm1(-2.0 * k_big)) + math.log(2.0)
    k2 = kappa.clamp(max=SERIES_BELOW).square()
    series = k2 * (k2 / 180.0 - 1.0 / 6.0)
    return torch.where(kappa < SERIES_BELOW, series, closed) - LOG_4PI


def vmf_log_density(n: Tensor, mu: Tensor, kappa: Tensor) -> Tensor:
    """log C3(kappa) + kappa mu.n for every (target, component) pair.

    Args:
        n: (B, T, 3) unit vectors.  mu: (B, M, 3) unit means.  kappa: (B, M) > 0.
    Returns:
        (B, T, M) log-densities w.r.t. the area measure on S^2.
    """
    cos = torch.einsum("btd,bmd->btm", n, mu)
    return log_c3(kappa).unsqueeze(1) + kappa.unsqueeze(1) * cos


def _orthonormal_basis(mu: Tensor) -> tuple[Tensor, Tensor]:
    """Two unit vectors completing unit mu (..., 3) to a right-handed frame."""
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=mu.dtype, device=mu.device)
    ez = torch.tensor([0.0, 0.0, 1.0], dtype=mu.dtype, device=mu.device)
    helper = torch.where(mu[..., 2:].abs() < 0.9, ez, ex)                 # never near-parallel to mu
    e1 = torch.linalg.cross(helper.expand_as(mu), mu)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    return e1, torch.linalg.cross(mu, e1)


def vmf_sample(mu: Tensor, kappa: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
    """Exact samples by Wood's algorithm, which on S^2 needs no rejection.

    The cosine to the mean is w = 1 + log(u + (1 - u) e^{-2k}) / k with u ~ U(0, 1],
    evaluated as 1 + log1p((1 - u) expm1(-2k)) / k (uniform w as k -> 0, no log 0 at
    k = 150); the azimuth about mu is uniform.

    Args:
        mu: (..., 3) unit means.  kappa: (...) > 0.  n: samples per distribution.
        generator: torch.Generator for the uniforms (randomness is an argument).
    Returns:
        (..., n, 3) unit vectors.
    """
    shape = (*kappa.shape, n)
    u = 1.0 - torch.rand(shape, generator=generator, dtype=mu.dtype, device=mu.device)      # (0, 1]
    phi = 2.0 * math.pi * torch.rand(shape, generator=generator, dtype=mu.dtype, device=mu.device)
    k = kappa.unsqueeze(-1)
    w = (1.0 + torch.log1p((1.0 - u) * torch.expm1(-2.0 * k)) / k).clamp(-1.0, 1.0)
    r = torch.sqrt((1.0 - w * w).clamp(min=0.0))
    e1, e2 = _orthonormal_basis(mu)
    tangent = torch.cos(phi).unsqueeze(-1) * e1.unsqueeze(-2) + torch.sin(phi).unsqueeze(-1) * e2.unsqueeze(-2)
    return w.unsqueeze(-1) * mu.unsqueeze(-2) + r.unsqueeze(-1) * tangent
