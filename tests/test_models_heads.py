"""Tests for the mixture heads, top-k candidates, robustness targets / ranking and the learned baselines."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from fliptosee.models.baselines import (LatentSetGenerator, MlpRegressor, cosine_chamfer_loss,
                                        cosine_chamfer_loss_naive, cosine_to_all_loss)
from fliptosee.models.candidates import top_k_candidates
from fliptosee.models.mdn import (GmmMdnHead, VmfMdnHead, gmm_mixture_nll_naive, mixture_nll,
                                  vmf_mixture_nll_naive)
from fliptosee.models.robustness import (RobustnessHead, candidate_aligned_targets,
                                         candidate_aligned_targets_naive, mode_supervised_targets,
                                         rank, robustness_bce)
from fliptosee.models.vmf import log_c3

B, T, D = 4, 6, 32


def unit(*shape, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(*shape, 3, generator=g, dtype=dtype), dim=-1)


@pytest.fixture
def batch():
    """Features h, targets (B, T, 3) and a mask with 3, 6, 1 and 0 valid targets."""
    g = torch.Generator().manual_seed(0)
    h = torch.randn(B, D, generator=g)
    mask = torch.arange(T).unsqueeze(0) < torch.tensor([[3], [6], [1], [0]])
    targets = torch.where(mask.unsqueeze(-1), unit(B, T, seed=1), 0.0)
    return h, targets, mask


@pytest.mark.parametrize("head_cls", [VmfMdnHead, GmmMdnHead])
def test_mixture_nll_matches_naive(head_cls, batch):
    h, targets, mask = batch
    torch.manual_seed(0)
    head = head_cls(D, n_components=5, hidden=16)
    params = head(h)
    naive = vmf_mixture_nll_naive if head_cls is VmfMdnHead else gmm_mixture_nll_naive
    # float32 head against a float64 closed-form loop: ~1e-6 relative rounding.
    torch.testing.assert_close(head.nll(params, targets, mask).double(), naive(params, targets, mask),
                               rtol=1e-5, atol=1e-5)
    # Mode-balanced: sample 1 (6 targets) counts as much as sample 2 (1 target); sample 3 is left out.
    log_p = head.log_prob(params, targets)
    per_sample = [-(log_p[b][mask[b]]).mean() for b in range(3)]
    torch.testing.assert_close(head.nll(params, targets, mask), torch.stack(per_sample).mean())


def test_vmf_mixture_nll_at_the_kappa_bounds():
    """Fast and naive agree with components at kappa ~ kappa_min and kappa_max."""
    params = {"log_weights": F.log_softmax(torch.tensor([[0.0, 1.0, -1.0]], dtype=torch.float64), -1),
              "means": unit(1, 3, seed=2, dtype=torch.float64),
              "kappa": torch.tensor([[1e-3, 150.0, 20.0]], dtype=torch.float64)}
    targets, mask = unit(1, 4, seed=3, dtype=torch.float64), torch.ones(1, 4, dtype=torch.bool)
    torch.testing.assert_close(VmfMdnHead.log_prob(params, targets).neg().mean(),
                               vmf_mixture_nll_naive(params, targets, mask), rtol=1e-12, atol=1e-12)


def test_mixture_nll_empty_batch_is_zero_with_grad():
    log_p = torch.randn(2, 3, requires_grad=True)
    loss = mixture_nll(log_p, torch.zeros(2, 3, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0.0 and torch.equal(log_p.grad, torch.zeros(2, 3))


def test_vmf_head_outputs_and_scores(batch):
    h, _, _ = batch
    torch.manual_seed(0)
    head = VmfMdnHead(D, n_components=14, hidden=16)
    p = head(h)
    assert p["means"].shape == (B, 14, 3) and p["kappa"].shape == (B, 14)
    torch.testing.assert_close(p["means"].norm(dim=-1), torch.ones(B, 14))
    torch.testing.assert_close(p["log_weights"].exp().sum(-1), torch.ones(B))
    assert ((p["kappa"] >= 1e-3) & (p["kappa"] <= 150.0)).all()
    # kappa_init = 10: the pre-activations are small at init, so kappa stays within a factor 2.
    assert ((p["kappa"] > 5.0) & (p["kappa"] < 20.0)).all()
    means, scores = head.scores(p)
    assert torch.equal(means, p["means"])
    # Score = log pi + log of the component's density at its own mean.
    torch.testing.assert_close(scores, p["log_weights"] + log_c3(p["kappa"]) + p["kappa"])
    for m in (0, 7):
        single = {"log_weights": torch.zeros(B, 1), "means": means[:, m:m + 1], "kappa": p["kappa"][:, m:m + 1]}
        peak = head.log_prob(single, means[:, m:m + 1])[:, 0]
        torch.testing.assert_close(scores[:, m], p["log_weights"][:, m] + peak)


def test_gmm_head_scores_are_peak_log_densities(batch):
    h, _, _ = batch
    torch.manual_seed(0)
    head = GmmMdnHead(D, n_components=3, hidden=16)
    p = head(h)
    assert (p["sigma"] >= 0.01).all()
    normals, scores = head.scores(p)
    torch.testing.assert_close(normals.norm(dim=-1), torch.ones(B, 3))
    for m in range(3):                                      # one component alone, evaluated at its mean
        single = {"log_weights": torch.zeros(B, 1), "means": p["means"][:, m:m + 1], "sigma": p["sigma"][:, m:m + 1]}
        peak = head.log_prob(single, p["means"][:, m:m + 1])[:, 0]
        torch.testing.assert_close(scores[:, m], p["log_weights"][:, m] + peak)


def test_top_k_candidates_order():
    means = unit(2, 6, seed=4)
    scores = torch.tensor([[0.1, 3.0, -1.0, 2.0, 2.0, 0.5],
                           [5.0, 4.0, 3.0, 2.0, 1.0, 0.0]])
    normals, top, idx = top_k_candidates(means, scores, k=4)
    assert idx.tolist() == [[1, 3, 4, 5], [0, 1, 2, 3]]     # ties (2.0, 2.0) keep index order
    assert top.tolist() == [[3.0, 2.0, 2.0, 0.5], [5.0, 4.0, 3.0, 2.0]]
    assert torch.equal(normals[0, 0], means[0, 1]) and torch.equal(normals[1, 3], means[1, 3])
    with pytest.raises(ValueError, match="k must be"):
        top_k_candidates(means, scores, k=7)


def test_candidate_aligned_targets_hand_built():
    deg = math.radians
    z = [0.0, 0.0, 1.0]
    targets = torch.tensor([[z, [1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]])   # last one padded out
    mask = torch.tensor([[True, True, True, False]])
    robustness = torch.tensor([[0.9, 0.4, 0.7, 1.0]])
    a = deg(5.0)
    candidates = torch.tensor([[[math.sin(a), 0.0, math.cos(a)],   # 5 deg from z     -> 0.9
                                [math.cos(deg(15)), math.sin(deg(15)), 0.0],  # 15 deg from x -> 0 (outside 10 deg)
                                [0.0, math.cos(deg(8)), math.sin(deg(8))],    # 8 deg from y   -> 0.7
                                [0.0, 0.0, -1.0]]])                           # only near a padded target -> 0
    got = candidate_aligned_targets(candidates, targets, mask, robustness, eps_rad=deg(10))
    torch.testing.assert_close(got, torch.tensor([[0.9, 0.0, 0.7, 0.0]]))
    torch.testing.assert_close(got, candidate_aligned_targets_naive(candidates, targets, mask, robustness, deg(10)))
    # Nearest wins: a candidate 6 deg from x and 4 deg from another valid target takes the nearer one.
    targets2 = torch.tensor([[[1.0, 0, 0], [math.cos(deg(10)), math.sin(deg(10)), 0.0]]])
    c2 = torch.tensor([[[math.cos(deg(6)), math.sin(deg(6)), 0.0]]])
    got2 = candidate_aligned_targets(c2, targets2, torch.ones(1, 2, dtype=torch.bool), torch.tensor([[0.2, 0.6]]))
    assert got2.tolist() == [[pytest.approx(0.6)]]


def test_candidate_aligned_targets_matches_naive_on_random(batch):
    _, targets, mask = batch
    candidates = unit(B, 8, seed=5)
    robustness = torch.rand(B, T, generator=torch.Generator().manual_seed(6)) * mask
    eps = math.radians(40.0)                                  # wide, so many candidates match
    torch.testing.assert_close(candidate_aligned_targets(candidates, targets, mask, robustness, eps),
                               candidate_aligned_targets_naive(candidates, targets, mask, robustness, eps))


def test_mode_supervised_targets_and_bce(batch):
    h, targets, mask = batch
    robustness = torch.where(mask, torch.linspace(0, 1, T).expand(B, T), 0.7)  # junk in padded rows
    c, labels, m = mode_supervised_targets(targets, mask, robustness)
    assert torch.equal(m, mask) and torch.equal(c[~mask], torch.zeros(int((~mask).sum()), 3))
    assert torch.equal(labels[mask], robustness[mask]) and (labels[~mask] == 0).all()
    torch.manual_seed(0)
    head = RobustnessHead(D, hidden=8)
    logits = head(h, c)
    assert logits.shape == (B, T)
    torch.testing.assert_close(head.log_q(h, c), torch.log(torch.sigmoid(logits)))
    loss = robustness_bce(logits, labels, m)
    expected = F.binary_cross_entropy(torch.sigmoid(logits[mask]), labels[mask])
    torch.testing.assert_close(loss, expected)


def test_rank_modes():
    density = torch.tensor([[1.0, 3.0, 2.0]])
    log_q = torch.log(torch.tensor([[0.9, 0.01, 0.5]]))
    assert rank(density, None, "density")[1].tolist() == [[1, 2, 0]]
    assert rank(density, log_q, "robustness")[1].tolist() == [[0, 2, 1]]
    score, order = rank(density, log_q, "joint")            # 0.895, -1.605, 1.307
    assert order.tolist() == [[2, 0, 1]]
    torch.testing.assert_close(score, density + log_q)
    with pytest.raises(ValueError, match="needs log_q"):
        rank(density, None, "joint")
    with pytest.raises(ValueError, match="ranking must be"):
        rank(density, log_q, "best")


def test_cosine_chamfer_matches_naive(batch):
    h, targets, mask = batch
    torch.manual_seed(0)
    lsg = LatentSetGenerator(D, n_hypotheses=5, latent_dim=4, hidden=16)
    hyps = lsg(h)
    assert hyps.shape == (B, 5, 3)
    torch.testing.assert_close(lsg.loss(hyps, targets, mask).double(),
                               cosine_chamfer_loss_naive(hyps, targets, mask), rtol=1e-5, atol=1e-6)
    # Hypotheses equal to the targets give zero loss.
    exact = targets[1:2]                                     # sample 1: all 6 targets valid
    assert cosine_chamfer_loss(exact, targets[1:2], mask[1:2]).abs() < 1e-6
    lsg.loss(hyps, targets, mask).backward()
    assert torch.isfinite(lsg.latents.grad).all()


def test_mlp_regressor_loss(batch):
    h, targets, mask = batch
    torch.manual_seed(0)
    reg = MlpRegressor(D, hidden=16)
    pred = reg(h)
    torch.testing.assert_close(pred.norm(dim=-1), torch.ones(B))
    expected = torch.stack([(1 - targets[b][mask[b]] @ pred[b]).mean() for b in range(3)]).mean()
    torch.testing.assert_close(reg.loss(pred, targets, mask), expected)
    # Minimiser check: for two orthogonal targets the best single normal bisects them.
    t2 = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]])
    bis = F.normalize(torch.tensor([[1.0, 1.0, 0]]), dim=-1)
    off = F.normalize(torch.tensor([[1.0, 0.8, 0]]), dim=-1)
    m2 = torch.ones(1, 2, dtype=torch.bool)
    assert cosine_to_all_loss(bis, t2, m2) < cosine_to_all_loss(off, t2, m2)
