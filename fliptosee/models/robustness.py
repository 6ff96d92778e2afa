"""Robustness head: q(c | h) in [0, 1], how robust the placement with support normal c is.

The head is an MLP on [h; c] (D + 3 -> hidden -> 1) trained with binary cross-entropy
against soft targets in [0, 1].  Its training pairs are built one of two ways:

- :func:`candidate_aligned_targets`: on the prior's own candidates; a candidate takes
  the robustness of its nearest valid ground-truth normal if that lies within
  ``eps_rad`` (default 10 deg), else 0 (a candidate that is no stable mode is not robust).
- :func:`mode_supervised_targets`: on the ground-truth normals themselves, with their
  robustness.

:func:`rank` orders candidates by density score, by log q, or jointly by their sum.
All normals are in the frame of the points.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fliptosee.geometry.modes import EPS_RAD

RANKINGS = ("density", "robustness", "joint")


class RobustnessHead(nn.Module):
    """[h; c] -> robustness logit: h (B, D), c (B, K, 3) -> (B, K)."""

    def __init__(self, in_dim: int = 512, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim + 3, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, h: Tensor, c: Tensor) -> Tensor:
        """Logits (B, K); q = sigmoid(logits), log q = logsigmoid(logits)."""
        x = torch.cat([h.unsqueeze(1).expand(-1, c.shape[1], -1), c], dim=-1)
        return self.net(x).squeeze(-1)

    def log_q(self, h: Tensor, c: Tensor) -> Tensor:
        """log q (B, K), computed stably from the logits."""
        return F.logsigmoid(self(h, c))


def robustness_bce(logits: Tensor, labels: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean BCE-with-logits over the entries where ``mask`` (default: all).

    Args:
        logits, labels: (B, K), labels in [0, 1].  mask: (B, K) bool or None.
    Returns:
        () scalar (0 if no entry is valid).
    """
    loss = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    if mask is None:
        return loss.mean()
    m = mask.to(loss.dtype)
    return (loss * m).sum() / m.sum().clamp(min=1.0)


def candidate_aligned_targets(candidates: Tensor, targets: Tensor, mask: Tensor, robustness: Tensor,
                              eps_rad: float = EPS_RAD) -> Tensor:
    """Robustness label of each candidate: that of its nearest valid target within eps, else 0.

    Args:
        candidates: (B, K, 3) unit.  targets: (B, T, 3) unit.  mask: (B, T) bool.
        robustness: (B, T) in [0, 1].  eps_rad: angular match radius.
    Returns:
        (B, K) labels in [0, 1].
    """
    cos = torch.einsum("bkd,btd->bkt", candidates, targets).masked_fill(~mask.unsqueeze(1), -2.0)
    best_cos, best = cos.max(dim=2)                                          # (B, K); first on ties
    label = robustness.gather(1, best)
    return torch.where(best_cos >= math.cos(eps_rad), label, torch.zeros_like(label))


def candidate_aligned_targets_naive(candidates: Tensor, targets: Tensor, mask: Tensor, robustness: Tensor,
                                    eps_rad: float = EPS_RAD) -> Tensor:
    """Loop twin of :func:`candidate_aligned_targets` (angles by acos in float64)."""
    B, K, _ = candidates.shape
    out = torch.zeros(B, K, dtype=robustness.dtype)
    for b in range(B):
        for k in range(K):
            best_angle, best_t = math.inf, None
            for t in range(targets.shape[1]):
                if not bool(mask[b, t]):
                    continue
                cos = sum(float(candidates[b, k, d]) * float(targets[b, t, d]) for d in range(3))
                angle = math.acos(max(-1.0, min(1.0, cos)))
                if angle < best_angle:
                    best_angle, best_t = angle, t
            if best_t is not None and best_angle <= eps_rad:
                out[b, k] = robustness[b, best_t]
    return out


def mode_supervised_targets(targets: Tensor, mask: Tensor, robustness: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Training pairs on the ground-truth normals: (inputs c (B, T, 3), labels (B, T), mask (B, T)).

    Padded rows are zeroed in c and labels and masked out.
    """
    m = mask.unsqueeze(-1)
    return torch.where(m, targets, 0.0), torch.where(mask, robustness, 0.0), mask


def rank(density_scores: Tensor, log_q: Tensor | None, ranking: str = "density") -> tuple[Tensor, Tensor]:
    """Order candidates by density, by robustness (log q) or jointly (density + log q).

    Args:
        density_scores: (B, K).  log_q: (B, K) or None (only for ``ranking="density"``).
    Returns:
        scores: (B, K) ranking score of each candidate (input order).
        order: (B, K) long, candidate indices best first (ties: lower index first).
    """
    if ranking not in RANKINGS:
        raise ValueError(f"ranking must be one of {RANKINGS}, got {ranking!r}")
    if ranking != "density" and log_q is None:
        raise ValueError(f"ranking={ranking!r} needs log_q (a robustness head)")
    score = {"density": lambda: density_scores, "robustness": lambda: log_q,
             "joint": lambda: density_scores + log_q}[ranking]()
    return score, score.sort(dim=1, descending=True, stable=True).indices
