"""BatchNorm + ReLU over the channel (last) dim of channels-last tensors, accurate on CPUs.

Why not ``nn.BatchNorm1d`` on the flattened (R, C) rows?  PyTorch's CPU kernel for
that layout (2-D or channels-last input) accumulates the per-channel statistics
sequentially in float32.  PointNet++ layers have R = B*S*K = 262,144 rows at batch
16, and pre-BN activations carry a large mean (the Linear bias) relative to their
spread, so the batch variance comes out with relative errors of ~1e-4 (measured:
max output error 1.7e-4 against float64 for R = 262,144, C = 64, mean/std = 17,
versus 2e-6 for the NCHW kernel).  Through nine such layers the encoder's float32
train-mode gradients at init were ~10% (relative norm) away from float64, against
0.1-0.3% for the classic NCHW implementation.

This op computes the statistics in two passes with PyTorch's cascade-summed
reductions (``mean`` of the rows, then ``mean`` of the squared deviations), which
brings it back to ~1e-6, and fuses the ReLU so the backward pass needs no extra
tensor.  Parameters, buffers and running-statistics updates are those of
``nn.BatchNorm1d`` (state dicts are interchangeable).

``batch_norm_relu_max`` is the same op followed by a max-pool, normalising after the
pooling (the compiled training graph's form of each set-abstraction layer's last layer).

``batch_norm_relu_naive`` is the float64-capable definition (autograd through
``mean`` and ``var``), used by the tests as the twin.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class _BatchNormReLURows(torch.autograd.Function):
    """Train-mode relu(BN(x)) over rows: x (R, C) -> (y (R, C), mean (C,), biased var (C,))."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, eps: float):
        # Work in at least float32: for bf16 input (autocast) the statistics, the centring
        # and the affine map run in float32 and only y is rounded back, as in ATen's kernel.
        acc = torch.promote_types(x.dtype, torch.float32)
        xc = x.to(acc)
        mean = xc.mean(0)
        xc = xc - mean
        var = xc.square().mean(0)
        invstd = torch.rsqrt(var + eps)
        y = torch.addcmul(bias.to(acc), xc, weight.to(acc) * invstd).relu_()
        ctx.save_for_backward(xc, y, weight, invstd)
        ctx.mark_non_differentiable(mean, var)
        ctx.x_dtype = x.dtype
        return y.to(x.dtype), mean, var

    @staticmethod
    def backward(ctx, dy: Tensor, _dmean: Tensor, _dvar: Tensor):
        xc, y, weight, invstd = ctx.saved_tensors
        R = xc.shape[0]
        dz = torch.where(y > 0, dy.to(xc.dtype), 0.0)           # through the ReLU
        sum_dz = dz.sum(0)                                      # = d bias
        sum_dz_xc = (dz * xc).sum(0)                            # = d weight / invstd
        a = weight.to(xc.dtype) * invstd
        # dx = a * (dz - mean(dz) - xhat * mean(dz * xhat)),  xhat = xc * invstd
        dx = torch.addcmul(-a * sum_dz / R, dz, a)
        dx.addcmul_(xc, -a * invstd.square() * sum_dz_xc / R)
        return dx.to(ctx.x_dtype), (sum_dz_xc * invstd).to(weight.dtype), sum_dz.to(weight.dtype), None


def batch_norm_relu(x: Tensor, weight: Tensor, bias: Tensor, eps: float = 1e-5) -> tuple[Tensor, Tensor, Tensor]:
    """Train-mode ``relu(batch_norm(x))`` with batch statistics over the rows.

    Args:
        x: (R, C), R >= 2.  weight, bias: (C,).
    Returns:
        y: (R, C).  mean: (C,) batch mean.  var: (C,) biased batch variance (no grad).
    """
    return _BatchNormReLURows.apply(x, weight, bias, eps)


def batch_norm_relu_max(x: Tensor, weight: Tensor, bias: Tensor, dim: int,
                        eps: float = 1e-5) -> tuple[Tensor, Tensor, Tensor]:
    """Train-mode ``relu(batch_norm(x)).max(dim).values``, normalising after the pooling.

    relu(a x + b) rises with x where a >= 0 and falls where a < 0, so its maximum over
    ``dim`` is the normalised maximum of x on the first channels and of its minimum on the
    others: the same values and gradients (up to rounding and ties), with S rows to
    normalise instead of S*K and a backward that writes one dense tensor (the batch
    statistics' gradient plus the pooled rows' scatter).  Statistics in at least float32.

    Args:
        x: (..., C) with >= 2 rows (elements per channel).  weight, bias: (C,).
        dim: the dim to pool (not the last).
    Returns:
        y: x's shape without ``dim``.  mean: (C,) batch mean.  var: (C,) biased batch variance.
    """
    rows = x.reshape(-1, x.shape[-1])
    if rows.shape[0] < 2:
        raise ValueError(f"batch statistics need >= 2 rows per channel, got {rows.shape[0]}")
    acc = torch.promote_types(x.dtype, torch.float32)
    var, mean = torch.var_mean(rows.to(acc), dim=0, correction=0)
    scale = weight.to(acc) * torch.rsqrt(var + eps)
    sign = torch.where(scale.detach() >= 0, 1.0, -1.0).to(x.dtype)
    peak = (x * sign).max(dim=dim).values * sign             # max where scale >= 0, else min
    y = torch.relu((peak.to(acc) - mean) * scale + bias.to(acc)).to(x.dtype)
    return y, mean.detach(), var.detach()


def batch_norm_relu_naive(x: Tensor, weight: Tensor, bias: Tensor, eps: float = 1e-5) -> tuple[Tensor, Tensor, Tensor]:
    """Twin of :func:`batch_norm_relu` by definition, differentiated by autograd."""
    mean = x.mean(0)
    var = x.var(0, unbiased=False)
    y = F.relu((x - mean) / torch.sqrt(var + eps) * weight + bias)
    return y, mean.detach(), var.detach()


class BatchNormReLU(nn.BatchNorm1d):
    """``relu(BatchNorm1d(x))`` over the last dim of a channels-last tensor (..., C).

    Same parameters, buffers and running-statistics rule as ``nn.BatchNorm1d``
    (running_var gets the unbiased variance); affine and tracked stats only.
    ``fused=True`` uses ATen's fused kernel in training instead (``F.batch_norm`` then
    ReLU): encoder training steps measured 1.4x faster (batch 16, 2 loaded cores,
    benchmarks/encoder_throughput.py), at ~1e-4 relative error in the batch variance.  Eval mode is the same either way.
    """

    def __init__(self, num_features: int, eps: float = 1e-5, momentum: float | None = 0.1, fused: bool = False):
        super().__init__(num_features, eps=eps, momentum=momentum, affine=True, track_running_stats=True)
        self.fused = fused

    def fold(self, weight: Tensor, bias: Tensor) -> tuple[Tensor, Tensor]:
        """The preceding Linear (``weight`` (C, C_in), ``bias`` (C,)) with this layer's eval-mode
        affine folded in: ``relu(fold) == forward(linear)`` in eval mode, up to rounding."""
        scale = self.weight * torch.rsqrt(self.running_var + self.eps)
        return weight * scale[:, None], (bias - self.running_mean) * scale + self.bias

    def max_pool(self, x: Tensor, dim: int) -> Tensor:
        """``forward(x).max(dim).values`` for (..., C) pre-normalisation activations.

        Compiled in training, the pooling comes first (:func:`batch_norm_relu_max`): the
        same function, and inductor fuses it into fewer passes over the rows.  Eager,
        ``forward`` then ``max`` is faster: ATen's BatchNorm kernels beat the unfused ops.
        ``max``, not ``amax``, both ways: its backward scatters to one index, 2.5x faster
        than amax's tie-splitting one, with the same weight gradients.
        """
        if not (self.training and torch.compiler.is_compiling()):
            return self(x).max(dim=dim).values
        y, mean, var = batch_norm_relu_max(x, self.weight, self.bias, dim, self.eps)
        self._track(mean, var, x.numel() // x.shape[-1])
        return y

    def _track(self, mean: Tensor, var: Tensor, R: int) -> None:
        """Running-statistics update of ``nn.BatchNorm1d`` from a batch of R rows."""
        with torch.no_grad():
            self.num_batches_tracked += 1
            m = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
            self.running_mean.lerp_(mean.to(self.running_mean.dtype), m)
            self.running_var.lerp_((var * (R / (R - 1))).to(self.running_var.dtype), m)

    def forward(self, x: Tensor) -> Tensor:
        """(..., C) -> (..., C)."""
        rows = x.reshape(-1, x.shape[-1])
        if not self.training:
            y = F.batch_norm(rows, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps)
            return F.relu(y).reshape(x.shape)
        R = rows.shape[0]
        if R < 2:
            raise ValueError(f"BatchNormReLU in training mode needs >= 2 rows per channel, got {R}")
        if self.fused:
            return F.relu(super().forward(rows)).reshape(x.shape)
        y, mean, var = batch_norm_relu(rows, self.weight, self.bias, self.eps)
        self._track(mean, var, R)
        return y.reshape(x.shape)
