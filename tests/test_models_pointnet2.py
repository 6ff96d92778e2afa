"""Tests for the channels-last PointNet++ encoder, its classic reference twin, and BatchNormReLU."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from fliptosee.models.batchnorm import BatchNormReLU, batch_norm_relu, batch_norm_relu_max, batch_norm_relu_naive
from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder, gather
from fliptosee.models.pointnet2_reference import PointNet2Reference, copy_weights

# A small configuration for the slow (train-mode, float64) checks: same code paths.
SMALL = PointNet2Config(npoint=(64, 16), radius=(0.3, 0.6), nsample=(16, 8), width=0.25, feature_dim=32)


def cloud(B: int, N: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    """Zero-mean points inside the unit ball, like a normalised view."""
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(B, N, 3, generator=g, dtype=dtype)
    p = p - p.mean(1, keepdim=True)
    return p / p.norm(dim=-1).amax(1).view(B, 1, 1)


def randomise_batchnorm(model: torch.nn.Module, seed: int) -> None:
    """Non-trivial affine parameters and running statistics, so eval mode tests them."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                for t, lo, hi in ((m.weight, 0.5, 1.5), (m.bias, -0.2, 0.2), (m.running_mean, -0.3, 0.3),
                                  (m.running_var, 0.5, 2.0)):
                    t.copy_(torch.rand(t.shape, generator=g) * (hi - lo) + lo)


# ---------------------------------------------------------------- BatchNormReLU

def test_batch_norm_relu_matches_naive_in_float64():
    g = torch.Generator().manual_seed(0)
    x = (torch.randn(300, 7, generator=g, dtype=torch.float64) * 0.2 + 1.0).requires_grad_()
    w = torch.rand(7, generator=g, dtype=torch.float64).add(0.5).requires_grad_()
    b = torch.randn(7, generator=g, dtype=torch.float64).requires_grad_()
    dy = torch.randn(300, 7, generator=g, dtype=torch.float64)
    outs = []
    for fn in (batch_norm_relu, batch_norm_relu_naive):
        y, mean, var = fn(x, w, b)
        grads = torch.autograd.grad(y, (x, w, b), dy)
        outs.append((y, mean, var, *grads))
    for fast, naive in zip(*outs):
        torch.testing.assert_close(fast, naive, rtol=1e-12, atol=1e-12)   # float64 rounding only
    assert torch.autograd.gradcheck(lambda x, w, b: batch_norm_relu(x, w, b)[0],
                                    (x[:20].detach().requires_grad_(), w, b))


@pytest.mark.parametrize("fused", [False, True])
def test_batch_norm_relu_module_is_batchnorm1d_plus_relu(fused):
    g = torch.Generator().manual_seed(1)
    ours, ref = BatchNormReLU(5, fused=fused), torch.nn.BatchNorm1d(5)
    randomise_batchnorm(ref, 2)
    ours.load_state_dict(ref.state_dict())                    # interchangeable state dicts
    for _ in range(3):                                        # running-stat updates (momentum 0.1)
        x = torch.randn(4, 6, 5, generator=g, dtype=torch.float64) + 2.0
        ours.double(), ref.double()
        torch.testing.assert_close(ours(x), F.relu(ref(x.reshape(-1, 5))).reshape(x.shape))  # float64
    for name, buf in ref.state_dict().items():
        torch.testing.assert_close(ours.state_dict()[name], buf, rtol=1e-12, atol=0)
    ours.eval(), ref.eval()
    x = torch.randn(9, 5, generator=g, dtype=torch.float64)
    torch.testing.assert_close(ours(x), F.relu(ref(x)))
    with pytest.raises(ValueError, match=">= 2 rows"):
        ours.train()(torch.randn(1, 5, dtype=torch.float64))


def test_batch_norm_relu_max_pools_before_normalising_with_the_same_values_and_gradients():
    """max over K of relu(BN(x)) == relu(BN) of the max (scale >= 0) or of the min (scale < 0)."""
    g = torch.Generator().manual_seed(5)
    x = (torch.randn(6, 4, 9, 7, generator=g, dtype=torch.float64) * 0.3 + 1.0).requires_grad_()
    w = (torch.rand(7, generator=g, dtype=torch.float64) + 0.5) * torch.tensor([1, -1, 1, -1, -1, 1, 1.0])
    w.requires_grad_()
    b = torch.randn(7, generator=g, dtype=torch.float64).requires_grad_()
    dy = torch.randn(6, 4, 7, generator=g, dtype=torch.float64)
    y, mean, var = batch_norm_relu_max(x, w, b, dim=2)
    rows, mean_n, var_n = batch_norm_relu_naive(x.reshape(-1, 7), w, b)
    y_n = rows.reshape(x.shape).max(dim=2).values
    assert (y_n > 0).float().mean() > 0.3                     # the ReLU passes some, stops others
    torch.testing.assert_close(y, y_n, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close((mean, var), (mean_n, var_n), rtol=1e-12, atol=1e-12)
    for fast, naive in zip(torch.autograd.grad(y, (x, w, b), dy), torch.autograd.grad(y_n, (x, w, b), dy)):
        torch.testing.assert_close(fast, naive, rtol=1e-10, atol=1e-12)
    assert torch.autograd.gradcheck(lambda x, w, b: batch_norm_relu_max(x, w, b, dim=1)[0],
                                    (x[:2, :2].detach().requires_grad_(), w, b))
    with pytest.raises(ValueError, match=">= 2 rows"):
        batch_norm_relu_max(torch.randn(1, 1, 3), torch.ones(3), torch.zeros(3), dim=1)


def test_batch_norm_relu_float32_accuracy():
    """Much closer to float64 than the fused CPU kernel on long rows with a large mean.

    The rows (R = 262,144 as in SA1 at batch 16, mean/std = 17) make nn.BatchNorm1d's
    sequential float32 accumulation lose ~1e-4; the two-pass statistics keep ~1e-5.
    """
    g = torch.Generator().manual_seed(3)
    x = torch.randn(262_144, 8, generator=g) * 0.03 + 0.5
    w, b = torch.ones(8), torch.zeros(8)
    exact = batch_norm_relu_naive(x.double(), w.double(), b.double())[0]
    err = (batch_norm_relu(x, w, b)[0].double() - exact).abs().max().item()
    assert err < 2e-5                                          # measured ~4e-6
    # bf16 in (autocast), bf16 out; statistics in float32, so the only error is the
    # rounding of y to bf16 (8 significant bits): at most 2^-8 relative, plus float32 noise.
    x16 = x.bfloat16()
    y16 = batch_norm_relu(x16, w, b)[0]
    assert y16.dtype == torch.bfloat16
    exact16 = batch_norm_relu_naive(x16.double(), w.double(), b.double())[0]
    assert ((y16.double() - exact16).abs() <= 2.0 ** -8 * exact16.abs() + 1e-5).all()


# ---------------------------------------------------------------- encoder

def test_config_widths_and_validation():
    assert PointNet2Config().mlps() == ((64, 64, 128), (128, 128, 256), (256, 512, 512))
    assert PointNet2Config.lite().mlps() == ((32, 32, 64), (64, 64, 128), (128, 256, 512))
    assert PointNet2Config(npoint=[256, 64]).npoint == (256, 64)          # lists from YAML
    with pytest.raises(ValueError, match="radius"):
        PointNet2Config(radius=(0.2, -1.0))
    with pytest.raises(ValueError, match="npoint"):
        PointNet2Config(npoint=(128, 512))


def test_encoder_matches_reference_eval_mode():
    torch.manual_seed(0)
    enc = PointNet2Encoder()
    randomise_batchnorm(enc, 0)
    ref = PointNet2Reference()
    copy_weights(enc, ref)
    enc.eval(), ref.eval()
    points = cloud(1, 1024, 0)
    with torch.no_grad():
        h, h_ref = enc(points), ref(points)
    assert h.shape == (1, 512)
    # Same indices, same maths; float32 rounding differs (per-point first layer, Linear vs
    # Conv2d blocking): measured <= 3e-7 absolute on |h| ~ 1, so 1e-5 is a wide margin.
    torch.testing.assert_close(h, h_ref, rtol=1e-5, atol=1e-5)


def eval_encoder(seed: int) -> PointNet2Encoder:
    """A float64 lite encoder with random BatchNorm statistics, in eval mode."""
    enc = PointNet2Encoder(PointNet2Config.lite()).double()
    randomise_batchnorm(enc, seed)
    return enc.eval()


def test_inference_folds_batchnorm_without_changing_the_result():
    # Eval mode without autograd folds each BatchNorm into its Linear; with autograd the
    # layers run as trained.  Same function: float64 agrees to rounding.
    enc = eval_encoder(1)
    points = cloud(2, 1024, 1, torch.float64)
    with torch.no_grad():
        folded = enc(points)
    unfolded = enc(points)
    assert unfolded.requires_grad and not folded.requires_grad
    torch.testing.assert_close(folded, unfolded.detach(), rtol=1e-12, atol=1e-12)


def test_folded_weights_follow_every_change_to_the_layers():
    # The folded pairs are cached; an in-place step, a load_state_dict, a replaced parameter
    # or layer and a dtype move must each be seen by the next inference call.
    enc = eval_encoder(1)
    points = cloud(2, 1024, 3, torch.float64)
    with torch.no_grad():
        before = enc(points)
        enc.sa2.norms[1].running_var.mul_(3.0)                       # in place (an optimiser step)
        enc.sa1.linears[0].weight.add_(0.1)
        after_step = enc(points)
    assert not torch.allclose(before, after_step)
    torch.testing.assert_close(after_step, enc(points).detach(), rtol=1e-12, atol=1e-12)
    enc.load_state_dict(eval_encoder(2).state_dict())
    with torch.no_grad():
        loaded = enc(points)
    torch.testing.assert_close(loaded, enc(points).detach(), rtol=1e-12, atol=1e-12)
    # A new Parameter, and a new Linear in a layer's ModuleList.
    enc.sa3.linears[2].weight = torch.nn.Parameter(enc.sa3.linears[2].weight * 2.0)
    enc.sa1.linears[1] = torch.nn.Linear(*enc.sa1.linears[1].weight.shape[::-1]).double()
    with torch.no_grad():
        replaced = enc(points)
    assert not torch.allclose(replaced, loaded)
    torch.testing.assert_close(replaced, enc(points).detach(), rtol=1e-12, atol=1e-12)
    enc.float()
    with torch.no_grad():
        moved = enc(points.float())
    assert moved.dtype == torch.float32
    torch.testing.assert_close(moved, replaced.float(), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("compiling", [False, True])
def test_encoder_matches_reference_train_mode_float64(compiling, monkeypatch):
    """Train mode (batch statistics) and gradients agree to float64 rounding, on the eager path
    and on the one a compiled graph takes (each SA's last BatchNorm after its max-pool)."""
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: compiling)
    torch.manual_seed(0)
    enc = PointNet2Encoder(SMALL).double()
    ref = PointNet2Reference(SMALL).double()
    with torch.no_grad():                                     # scales of both signs: max and min pools
        for norm in (m for m in enc.modules() if isinstance(m, BatchNormReLU)):
            norm.weight.mul_(torch.where(torch.rand(norm.weight.shape) < 0.3, -1.0, 1.0))
    copy_weights(enc, ref)
    points = cloud(3, 256, 1, torch.float64)
    r = torch.randn(3, 32, dtype=torch.float64)
    (enc(points) * r).sum().backward()
    (ref(points) * r).sum().backward()
    torch.testing.assert_close(enc(points), ref(points), rtol=1e-10, atol=1e-10)
    for (name, p), (_, q) in zip(enc.named_parameters(), ref.named_parameters()):
        if name.endswith("bias") and ".linears." in name:
            continue            # a bias in front of train-mode BN has zero gradient: pure rounding
        torch.testing.assert_close(p.grad, q.grad.reshape(p.shape), rtol=1e-8, atol=1e-10, msg=name)
    for name, buf in ref.state_dict().items():               # running statistics updated alike
        if "running" in name:
            torch.testing.assert_close(enc.state_dict()[name.replace("mlp_bns", "norms")], buf)


def test_compiled_training_step_matches_float64():
    """The compiled graph, as training runs it (fused BN), computes the encoder and its
    gradients to float32 accuracy: relative errors against float64 measured ~1e-4, the
    fused BatchNorm's (eager float32 is the same)."""
    torch.manual_seed(0)
    config = replace(SMALL, fused_batchnorm=True)
    compiled, exact = PointNet2Encoder(config), PointNet2Encoder(config).double()
    exact.load_state_dict(compiled.state_dict())
    points = cloud(3, 256, 2)
    indices = compiled.indices(points)
    r = torch.randn(3, 32)
    h = torch.compile(compiled)(points, indices)
    h_exact = exact(points.double(), indices)
    (h * r).sum().backward()
    (h_exact * r.double()).sum().backward()

    def rel(a, b):
        return ((a.double() - b).norm() / b.norm()).item()
    assert rel(h, h_exact) < 1e-3
    for (name, p), (_, q) in zip(compiled.named_parameters(), exact.named_parameters()):
        if name.endswith("bias") and ".linears." in name:
            continue            # zero gradient in front of train-mode BN: pure rounding
        assert rel(p.grad, q.grad) < 2e-3, name
    for name, buf in exact.state_dict().items():
        if "running" in name:
            assert rel(compiled.state_dict()[name], buf) < 1e-4, name


def test_copy_weights_round_trip_and_mismatch():
    torch.manual_seed(0)
    a, b, c = PointNet2Encoder(SMALL), PointNet2Encoder(SMALL), PointNet2Reference(SMALL)
    copy_weights(a, c)
    copy_weights(c, b)
    for (n, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(p, q), n
    with pytest.raises(ValueError, match=r"sa1\.mlp_convs\.0\.weight: \(16, 3\) vs \(64, 3, 1, 1\)"):
        copy_weights(a, PointNet2Reference())


def test_cached_indices_give_the_same_features():
    torch.manual_seed(0)
    enc = PointNet2Encoder(SMALL).eval()
    points = cloud(2, 256, 2)
    idx = enc.indices(points)
    assert idx[0].centres.shape == (2, 64) and idx[0].neighbours.shape == (2, 64, 16)
    assert idx[1].centres.shape == (2, 16) and idx[1].neighbours.shape == (2, 16, 8)
    with torch.no_grad():
        assert torch.equal(enc(points, idx), enc(points))
    # Per-view caches stack like a DataLoader batch (NamedTuples of tensors).
    one = [enc.indices(points[i:i + 1]) for i in range(2)]
    stacked = torch.utils.data.default_collate([tuple(type(s)(*(t[0] for t in s)) for s in o) for o in one])
    with torch.no_grad():
        assert torch.equal(enc(points, stacked), enc(points))


def test_encoder_indices_are_those_of_each_layer():
    # The encoder samples SA2's centres by the nested FPS; each layer's own indices (FPS of its
    # input) are the same, on a cloud of the prior's sizes, one with too few distinct points for
    # the prefix rule (level by level), and bf16 points (sampled in float32).
    enc = PointNet2Encoder(PointNet2Config(npoint=(256, 64), width=0.25))
    few = cloud(1, 40, 7).repeat(1, 26, 1)[:, :1024]                      # 40 distinct points
    for points in (cloud(2, 1024, 6), few, cloud(2, 1024, 8).bfloat16()):
        idx1, idx2 = enc.indices(points)
        layer1 = enc.sa1.indices(points)
        layer2 = enc.sa2.indices(gather(points.float(), layer1.centres))
        for a, b in ((idx1, layer1), (idx2, layer2)):
            assert torch.equal(a.centres, b.centres) and torch.equal(a.neighbours, b.neighbours)
    assert not torch.equal(enc.indices(few)[1].centres[0], torch.arange(64))


def test_indices_ignore_autocast():
    enc = PointNet2Encoder(SMALL)
    points = cloud(2, 256, 3)
    fp32 = enc.indices(points)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = enc.indices(points)
    for a, b in zip(fp32, bf16):
        assert torch.equal(a.centres, b.centres) and torch.equal(a.neighbours, b.neighbours)


def test_encoder_indices_invariant_to_rotation_about_z():
    """Rotating the view about gravity leaves every FPS / ball-query index unchanged (float64)."""
    enc = PointNet2Encoder()
    points = cloud(1, 1024, 4, torch.float64)
    c, s = math.cos(1.1), math.sin(1.1)
    R_AC = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)
    for a, b in zip(enc.indices(points), enc.indices(points @ R_AC.T)):
        assert torch.equal(a.centres, b.centres) and torch.equal(a.neighbours, b.neighbours)
