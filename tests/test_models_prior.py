"""Tests for fliptosee.models.prior: config round trip and validation, proposals, a golden training step."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from fliptosee.models.pointnet2 import PointNet2Config
from fliptosee.models.prior import PlacementPriorNet, PriorConfig
from fliptosee.models.canonical import to_K
from fliptosee.models.robustness import mode_supervised_targets, robustness_bce

SMALL = PointNet2Config(npoint=(64, 16), radius=(0.3, 0.6), nsample=(16, 8), width=0.25, feature_dim=32)


def fixed_batch(B: int, N: int, T: int = 5):
    """Seeded points in the unit ball, unit targets, a ragged mask and robustness in [0, 1]."""
    g = torch.Generator().manual_seed(1234)
    points = torch.randn(B, N, 3, generator=g)
    points = points - points.mean(1, keepdim=True)
    points = points / points.norm(dim=-1).amax(1).view(B, 1, 1)
    targets = F.normalize(torch.randn(B, T, 3, generator=g), dim=-1)
    mask = torch.arange(T).unsqueeze(0) < torch.randint(1, T + 1, (B, 1), generator=g)
    robustness = torch.rand(B, T, generator=g) * mask
    return points, torch.where(mask.unsqueeze(-1), targets, 0.0), mask, robustness


def test_config_round_trip_and_validation():
    config = PriorConfig(encoder=SMALL, head="gmm", robustness=True)
    assert PriorConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="head must be one of"):
        PriorConfig(head="flow")
    with pytest.raises(ValueError, match="n_components"):
        PriorConfig(n_components=0)
    with pytest.raises(ValueError, match="kappa_init"):
        PriorConfig(kappa_init=200.0)


@pytest.mark.parametrize("head", ["vmf", "gmm"])
def test_forward_and_propose(head):
    torch.manual_seed(0)
    net = PlacementPriorNet(PriorConfig(encoder=SMALL, head=head, robustness=True)).eval()
    points, _, _, _ = fixed_batch(2, 256)
    with torch.no_grad():
        out = net(points, net.indices(points))
        assert out["h"].shape == (2, 32) and out["means"].shape == (2, 14, 3)
        for ranking in ("density", "robustness", "joint"):
            p = net.propose(out, k=5, ranking=ranking)
            assert p["normals"].shape == (2, 5, 3) and (p["scores"].diff(dim=1) <= 0).all()
            torch.testing.assert_close(p["normals"].norm(dim=-1), torch.ones(2, 5))
        joint = net.propose(out, k=14, ranking="joint")
        torch.testing.assert_close(joint["scores"], joint["density"] + joint["log_q"])
        # Reranking only reorders the k density candidates (the paper's protocol).
        dens, rer = net.propose(out, k=3, ranking="density"), net.propose(out, k=3, ranking="robustness")
        assert (dens["component"].sort(1).values == rer["component"].sort(1).values).all()
        assert (dens["density"].diff(dim=1) <= 0).all()
    no_q = PlacementPriorNet(PriorConfig(encoder=SMALL, head=head)).eval()
    with pytest.raises(ValueError, match="needs log_q"):
        no_q.propose(no_q(points), ranking="joint")


# Golden numbers of test_golden_training_step (float32; generated with torch 2.13.0 CPU, 2 threads, AVX-512).
GOLDEN_LOSS = 3.7958526611328125
GOLDEN_NLL = 3.095078468322754
GOLDEN_BCE = 0.7007741332054138
GOLDEN_GRAD_NORM = 78.4266128540039
GOLDEN_LOSS_AFTER_STEP = 3.406977653503418


def test_golden_training_step():
    """One seeded Adam step of the default PlacementPriorNet (vMF head + robustness head).

    Regenerate the GOLDEN_* numbers only when the architecture, the initialisation or
    the loss changes on purpose (say so in the commit); never to make a failing run
    pass.  To regenerate, print the five values below and paste them in.

    Tolerance: rtol 2e-4 on the loss terms and gradient norm.  Other CPUs and thread
    counts reorder float32 matmul sums (~1e-6 relative per op; BatchNorm statistics are
    cascade-summed, see fliptosee.models.batchnorm): measured drift <= 3e-5 across 1-4
    threads and the AVX-512 / AVX2 / scalar kernels.  The loss after the step gets
    rtol 1e-3: Adam's first step moves every parameter by ~lr * sign(grad), so
    parameters whose gradient is pure rounding noise (a bias in front of a train-mode
    BatchNorm) move by +-lr at random (measured drift 1e-4 on the scalar kernels).  Any
    real change (a layer width, an init scale, a loss weight) moves these numbers by
    far more.
    """
    torch.manual_seed(0)
    deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        net = PlacementPriorNet(PriorConfig(robustness=True)).train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        points, targets, mask, robustness = fixed_batch(2, 1024)

        def loss_fn():
            out = net(points)
            nll = net.nll(out, targets, mask)
            c, labels, m = mode_supervised_targets(targets, mask, robustness)
            bce = robustness_bce(net.robustness(out["h"], to_K(c, out["R_CK"])), labels, m)
            return nll + bce, nll, bce

        loss, nll, bce = loss_fn()
        opt.zero_grad()
        loss.backward()
        grad_norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in net.parameters()]))
        opt.step()
        loss_after = loss_fn()[0]
    finally:
        torch.use_deterministic_algorithms(deterministic)
    got = [loss.item(), nll.item(), bce.item(), grad_norm.item(), loss_after.item()]
    print("golden:", got)
    assert all(math.isfinite(v) for v in got)
    assert got[:4] == pytest.approx([GOLDEN_LOSS, GOLDEN_NLL, GOLDEN_BCE, GOLDEN_GRAD_NORM], rel=2e-4)
    assert got[4] == pytest.approx(GOLDEN_LOSS_AFTER_STEP, rel=1e-3)


def test_only_a_mixture_has_a_density_to_score_other_normals_by():
    """``has_density``: what PlacementPrior asks a network before the hull check, the mirror
    average, a mixture plot or a k beyond the regressor's hypotheses."""
    from fliptosee.models.regression import RegressionNet

    assert PlacementPriorNet(PriorConfig(encoder=SMALL)).has_density is True
    assert RegressionNet("lsg", SMALL).has_density is False
