"""Tests for fliptosee.models.vmf: normalisation, the kappa -> 0 limit, stability and sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fliptosee.models.vmf import SERIES_BELOW, log_c3, vmf_log_density, vmf_sample

KAPPAS = [1e-6, 1.0, 10.0, 150.0]


def sphere_quadrature(n_theta: int = 200, n_phi: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Nodes (Q, 3) and weights (Q,) on S^2: Gauss-Legendre in z = cos(theta) x uniform in phi.

    Exact for polynomials of degree < 2 n_theta in z and spectrally accurate in phi, so
    it integrates exp(kappa mu.n) to near machine precision even at kappa = 150 (peak
    width ~ 1/sqrt(150) = 0.08 rad, against a 0.025 rad phi spacing); measured error <= 1e-12 at kappa = 150.
    """
    z, wz = np.polynomial.legendre.leggauss(n_theta)
    phi = np.arange(n_phi) * 2 * np.pi / n_phi
    Z, P = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - Z ** 2)
    nodes = np.stack([r * np.cos(P), r * np.sin(P), Z], -1).reshape(-1, 3)
    weights = np.repeat(wz, n_phi) * (2 * np.pi / n_phi)
    return torch.from_numpy(nodes), torch.from_numpy(weights)


@pytest.mark.parametrize("kappa", KAPPAS)
def test_density_integrates_to_one(kappa):
    nodes, weights = sphere_quadrature()
    mu = torch.nn.functional.normalize(torch.tensor([[[0.3, -0.5, 0.8], [0.0, 0.0, 1.0]]], dtype=torch.float64), dim=-1)
    log_p = vmf_log_density(nodes.unsqueeze(0), mu, torch.full((1, 2), kappa, dtype=torch.float64))
    integral = (weights.unsqueeze(-1) * log_p[0].exp()).sum(0)
    # float64 quadrature error is <= 1e-12 here; 1e-9 leaves margin and still catches
    # any error in C3 (a wrong log 2 alone would be off by a factor 2).
    torch.testing.assert_close(integral, torch.ones(2, dtype=torch.float64), rtol=0, atol=1e-9)


def test_kappa_to_zero_limit_is_uniform():
    for dtype in (torch.float32, torch.float64):
        k = torch.tensor([0.0, 1e-6, 1e-4], dtype=dtype)
        # log C3 -> -log 4 pi, i.e. density 1 / (4 pi); the series error at 1e-4 is k^2/6 ~ 2e-9.
        torch.testing.assert_close(log_c3(k), torch.full_like(k, -math.log(4 * math.pi)), rtol=0, atol=1e-8)


@pytest.mark.parametrize("kappa", [0.005, SERIES_BELOW, 0.05, 1.0, 3.0, 10.0, 50.0, 150.0])
def test_log_c3_matches_closed_form(kappa):
    expected = math.log(kappa / (4 * math.pi * math.sinh(kappa)))       # float64, no overflow below 700
    got64 = log_c3(torch.tensor(kappa, dtype=torch.float64)).item()
    assert abs(got64 - expected) <= 1e-13 * max(1.0, abs(expected))    # float64 rounding of the formula
    got32 = log_c3(torch.tensor(kappa, dtype=torch.float32)).item()
    assert abs(got32 - expected) <= 2e-6 * max(1.0, abs(expected))     # ~10 float32 ulps


def test_log_c3_finite_and_continuous_across_the_series_switch():
    k = torch.logspace(-6, math.log10(150.0), 2000, dtype=torch.float32)
    assert torch.isfinite(log_c3(k)).all()
    dk = SERIES_BELOW * 1e-6
    below = log_c3(torch.tensor(SERIES_BELOW - dk, dtype=torch.float64)).item()    # series branch
    above = log_c3(torch.tensor(SERIES_BELOW + dk, dtype=torch.float64)).item()    # closed form
    slope = 1 / SERIES_BELOW - 1 / math.tanh(SERIES_BELOW)                          # d log C3 / dk
    assert abs(above - below - 2 * dk * slope) < 1e-14   # no jump: both branches agree to ~1e-16


@pytest.mark.parametrize("kappa", [1e-6, SERIES_BELOW, 150.0])
def test_gradients_finite_at_the_bounds(kappa):
    for dtype in (torch.float32, torch.float64):
        k = torch.tensor([kappa], dtype=dtype, requires_grad=True)
        mu = torch.tensor([[[0.0, 0.0, 1.0]]], dtype=dtype, requires_grad=True)
        n = torch.tensor([[[0.0, 0.6, 0.8], [0.0, 0.0, -1.0]]], dtype=dtype)
        vmf_log_density(n, mu, k.view(1, 1)).sum().backward()
        assert torch.isfinite(k.grad).all() and torch.isfinite(mu.grad).all()
    # d/dk log C3 = 1/k - coth k -> -k/3 as k -> 0 (no 1/k blow-up from the clamped branch).
    k = torch.tensor(1e-6, dtype=torch.float64, requires_grad=True)
    log_c3(k).backward()
    assert abs(k.grad.item() + 1e-6 / 3) < 1e-12


@pytest.mark.parametrize("kappa", [0.5, 5.0, 50.0, 150.0])
def test_sample_mean_resultant_length(kappa):
    g = torch.Generator().manual_seed(0)
    mu = torch.nn.functional.normalize(torch.tensor([0.2, -0.9, 0.4], dtype=torch.float64), dim=0)
    x = vmf_sample(mu, torch.tensor(kappa, dtype=torch.float64), 100_000, g)
    assert x.shape == (100_000, 3)
    torch.testing.assert_close(x.norm(dim=-1), torch.ones(100_000, dtype=torch.float64), rtol=0, atol=1e-12)
    w = x @ mu
    expected = 1 / math.tanh(kappa) - 1 / kappa                          # A3(kappa) = coth k - 1/k
    # 5 standard errors of the sample mean: flakes with probability < 1e-6 (seeded anyway).
    assert abs(w.mean().item() - expected) < 5 * w.std().item() / math.sqrt(len(w))
    # The azimuth is uniform: the tangential part averages to zero.
    tangential = (x - w.unsqueeze(-1) * mu).mean(0)
    assert tangential.norm() < 5 * math.sqrt(max(1 - expected, 1e-6) / len(w))


def test_sample_near_zero_kappa_is_uniform_and_shapes_broadcast():
    g = torch.Generator().manual_seed(1)
    mu = torch.nn.functional.normalize(torch.randn(2, 3, 3, generator=g), dim=-1)
    kappa = torch.tensor([[1e-6, 1.0, 150.0], [2.0, 20.0, 100.0]])
    x = vmf_sample(mu, kappa, 7, g)
    assert x.shape == (2, 3, 7, 3) and torch.isfinite(x).all()
    w = (vmf_sample(mu[0, 0], kappa[0, 0], 50_000, g) @ mu[0, 0]).double()
    assert abs(w.mean().item()) < 5 / math.sqrt(3 * 50_000)             # uniform w on [-1, 1]: var 1/3
