"""Learned baselines on the same global feature h: a single-normal regressor and a latent set generator.

Both predict unit normals n_C in the frame of the points and are trained against the
padded valid target set (targets (B, T, 3), mask (B, T)).

- :class:`MlpRegressor`: h -> one normal; loss = mean over valid targets of (1 - cos) to
  *all* of them, so it learns the (normalised) mean of the alternative normals.
- :class:`LatentSetGenerator` (after Cheng et al.): K learned latent codes z_k, each
  concatenated with h and passed through a shared MLP, give K hypotheses; the loss is
  the symmetric cosine Chamfer distance between the hypothesis set and the valid targets.
  The hypotheses are unordered (no scores): rank them by index if a ranking is needed.

The losses have loop twins (``*_naive``) for the tests.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def cosine_to_all_loss(pred: Tensor, targets: Tensor, mask: Tensor) -> Tensor:
    """mean_b mean_{t valid} (1 - pred_b . n_t); samples without targets are left out.

    Args:
        pred: (B, 3) unit.  targets: (B, T, 3) unit.  mask: (B, T) bool.
    Returns:
        () scalar.
    """
    m = mask.to(pred.dtype)
    cost = 1.0 - torch.einsum("bd,btd->bt", pred, targets)
    count = m.sum(1)
    per_sample = (cost * m).sum(1) / count.clamp(min=1.0)
    has = (count > 0).to(pred.dtype)
    return (per_sample * has).sum() / has.sum().clamp(min=1.0)


def cosine_chamfer_loss(hyps: Tensor, targets: Tensor, mask: Tensor) -> Tensor:
    """Symmetric cosine Chamfer distance, averaged over samples with >= 1 valid target.

    Per sample: mean_k min_{t valid} (1 - h_k.n_t) + mean_{t valid} min_k (1 - h_k.n_t).

    Args:
        hyps: (B, K, 3) unit.  targets: (B, T, 3) unit.  mask: (B, T) bool.
    Returns:
        () scalar.
    """
    cost = 1.0 - torch.einsum("bkd,btd->bkt", hyps, targets)                 # (B, K, T)
    valid = mask.unsqueeze(1)                                                # (B, 1, T)
    hyp_to_target = cost.masked_fill(~valid, float("inf")).amin(dim=2)      # (B, K)
    target_to_hyp = cost.amin(dim=1)                                         # (B, T)
    m = mask.to(hyps.dtype)
    count = m.sum(1)
    has = count > 0
    forward = torch.where(has.unsqueeze(1), hyp_to_target, 0.0).mean(1)
    backward = (target_to_hyp * m).sum(1) / count.clamp(min=1.0)
    h = has.to(hyps.dtype)
    return ((forward + backward) * h).sum() / h.sum().clamp(min=1.0)


def cosine_chamfer_loss_naive(hyps: Tensor, targets: Tensor, mask: Tensor) -> Tensor:
    """Loop twin of :func:`cosine_chamfer_loss` -> () float64 tensor."""
    hyps = hyps.detach()
    B, K, _ = hyps.shape
    per_sample = []
    for b in range(B):
        valid = [t for t in range(targets.shape[1]) if bool(mask[b, t])]
        if not valid:
            continue
        cost = [[1.0 - sum(float(hyps[b, k, d]) * float(targets[b, t, d]) for d in range(3)) for t in valid]
                for k in range(K)]
        forward = sum(min(row) for row in cost) / K
        backward = sum(min(cost[k][j] for k in range(K)) for j in range(len(valid))) / len(valid)
        per_sample.append(forward + backward)
    return torch.tensor(sum(per_sample) / len(per_sample) if per_sample else 0.0, dtype=torch.float64)


class MlpRegressor(nn.Module):
    """h (B, D) -> one unit normal (B, 3)."""

    def __init__(self, in_dim: int = 512, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, 3))

    def forward(self, h: Tensor) -> Tensor:
        """(B, D) -> (B, 3) unit."""
        return F.normalize(self.net(h), dim=-1)

    @staticmethod
    def loss(pred: Tensor, targets: Tensor, mask: Tensor) -> Tensor:
        """:func:`cosine_to_all_loss`."""
        return cosine_to_all_loss(pred, targets, mask)


class LatentSetGenerator(nn.Module):
    """h (B, D) -> K unit normal hypotheses (B, K, 3) from K learned latent codes."""

    def __init__(self, in_dim: int = 512, n_hypotheses: int = 5, latent_dim: int = 32, hidden: int = 256):
        super().__init__()
        self.latents = nn.Parameter(torch.randn(n_hypotheses, latent_dim))
        self.net = nn.Sequential(nn.Linear(in_dim + latent_dim, hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 3))

    def forward(self, h: Tensor) -> Tensor:
        """(B, D) -> (B, K, 3) unit."""
        B, K = h.shape[0], self.latents.shape[0]
        z = torch.cat([h.unsqueeze(1).expand(B, K, -1), self.latents.unsqueeze(0).expand(B, K, -1)], dim=-1)
        return F.normalize(self.net(z), dim=-1)

    @staticmethod
    def loss(hyps: Tensor, targets: Tensor, mask: Tensor) -> Tensor:
        """:func:`cosine_chamfer_loss`."""
        return cosine_chamfer_loss(hyps, targets, mask)
