"""Farthest point sampling and ball query, the two index ops of PointNet++.

Both return integer indices and are not differentiable, so the fast versions run
under ``torch.no_grad()``.  Each has a ``*_naive`` twin written as Python loops
over the definition; ``tests/test_models_sampling.py`` checks that they agree.

Conventions (those of the PointNet++ CUDA kernels of Qi et al.):

- FPS starts from a fixed index (0 unless ``start`` says otherwise) and then
  repeatedly takes the point farthest (squared Euclidean distance) from the
  chosen set; ties go to the lowest index.
- Ball query takes, for each centre, the first ``nsample`` points *by index*
  with squared distance strictly below ``radius**2``, and pads the rest of the
  row with the first index found.  A ball with no point in it (impossible when
  the centres come from FPS on the same cloud) is filled with index 0, as the
  zero-initialised CUDA output is.

Distances.  FPS uses ``(dx**2 + dy**2) + dz**2``; ball query uses the expanded form
``|c|^2 + |p|^2 - 2 c.p`` (:func:`square_distance`), which is one matmul instead of
a (B, S, N, 3) temporary.  The naive twins use the same formulas, so the twins
agree exactly rather than up to rounding at the ball boundary.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Squared Euclidean distances by ``|a|^2 + |b|^2 - 2 a.b``.

    Args:
        a: (B, S, 3).  b: (B, N, 3).
    Returns:
        (B, S, N).  May be slightly negative (rounding) for coincident points.
    """
    d = -2.0 * torch.bmm(a, b.transpose(1, 2))
    d += (a * a).sum(-1, keepdim=True)
    d += (b * b).sum(-1).unsqueeze(1)
    return d


@torch.no_grad()
def farthest_point_sample(points: Tensor, n: int, start: Tensor | int | None = None) -> Tensor:
    """Farthest point sampling.

    On the CPU each cloud runs as a numpy loop over its coordinate columns (about 5 us
    per step, 9x the vectorised torch loop at batch 1, whose cost is per-op dispatch);
    elsewhere the loop is vectorised over the batch in torch.  Both compute
    ``(dx**2 + dy**2) + dz**2`` in the input dtype, so they pick the same indices.

    Args:
        points: (B, N, 3).  n: number of samples, 1 <= n <= N.
        start: first index, an int or a (B,) long tensor; default 0 (deterministic).
    Returns:
        (B, n) long indices into ``points``; ``idx[:, 0] == start``.
    """
    B, N, _ = points.shape
    if not 1 <= n <= N:
        raise ValueError(f"n must be in [1, N={N}], got {n}")
    first = torch.zeros(B, dtype=torch.long) + torch.as_tensor(0 if start is None else start, dtype=torch.long)
    if points.device.type == "cpu" and points.dtype in (torch.float32, torch.float64):
        pts = points.detach().numpy()
        return torch.from_numpy(np.stack([_fps_one(pts[b], n, int(first[b])) for b in range(B)]))
    return _fps_batched(points, n, first.to(points.device))


def _fps_batched(points: Tensor, n: int, first: Tensor) -> Tensor:
    """FPS vectorised over the batch in torch (any device); the non-CPU path."""
    B, N, _ = points.shape
    idx = torch.empty(B, n, dtype=torch.long, device=points.device)
    last = first
    nearest = torch.full((B, N), float("inf"), dtype=points.dtype, device=points.device)
    batch = torch.arange(B, device=points.device)
    for i in range(n):
        idx[:, i] = last
        d = points - points[batch, last][:, None, :]                      # (B, N, 3)
        d = (d[..., 0] ** 2 + d[..., 1] ** 2) + d[..., 2] ** 2            # (B, N)
        torch.minimum(nearest, d, out=nearest)
        last = nearest.argmax(dim=1)                                      # first max on ties
    return idx


def _fps_one(points: np.ndarray, n: int, start: int) -> np.ndarray:
    """FPS of one (N, 3) cloud; the CPU path of :func:`farthest_point_sample`."""
    x, y, z = (np.ascontiguousarray(points[:, k]) for k in range(3))
    idx = np.empty(n, np.int64)
    nearest = np.full(len(points), np.inf, points.dtype)
    d, e = np.empty_like(x), np.empty_like(x)                             # no allocation per step
    last = start
    for i in range(n):
        idx[i] = last
        np.subtract(x, x[last], out=d)
        d *= d
        for c in (y, z):
            np.subtract(c, c[last], out=e)
            e *= e
            d += e
        np.minimum(nearest, d, out=nearest)
        last = int(nearest.argmax())                                      # first max on ties
    return idx


@torch.no_grad()
def ball_query(points: Tensor, centres: Tensor, radius: float, nsample: int) -> Tensor:
    """The first ``nsample`` points (by index) within ``radius`` of each centre.

    Args:
        points: (B, N, 3).  centres: (B, S, 3).  radius: > 0.  nsample: >= 1.
    Returns:
        (B, S, nsample) long indices into ``points``; short rows padded with their first index.
    """
    B, S = centres.shape[:2]
    inside = square_distance(centres, points) < radius * radius          # (B, S, N)
    # The in-ball points of each row in index order, ranked by their position among
    # the row's hits; rank < nsample goes to slot rank.  Works on the ~S*45 hits, not
    # the S*N mask (1.6x faster than a top-k of index keys at batch 1).
    row, j = inside.view(B * S, -1).nonzero(as_tuple=True)               # row-major: j ascending
    counts = torch.bincount(row, minlength=B * S)
    rank = torch.arange(len(row), device=points.device) - (counts.cumsum(0) - counts)[row]
    keep = rank < nsample
    out = torch.full((B * S * nsample,), -1, dtype=torch.long, device=points.device)
    out[row[keep] * nsample + rank[keep]] = j[keep]
    out = out.view(B, S, nsample)
    out = torch.where(out < 0, out[..., :1], out)                        # pad with the first found
    return out.clamp_(min=0)                                             # empty ball -> 0


def farthest_point_sample_naive(points: Tensor, n: int, start: Tensor | int | None = None) -> Tensor:
    """Loop twin of :func:`farthest_point_sample` (same arguments, same (B, n) result)."""
    B, N, _ = points.shape
    if not 1 <= n <= N:
        raise ValueError(f"n must be in [1, N={N}], got {n}")
    starts = torch.zeros(B, dtype=torch.long) + torch.as_tensor(0 if start is None else start)
    out = torch.empty(B, n, dtype=torch.long)
    for b in range(B):
        nearest = [float("inf")] * N
        last = int(starts[b])
        for i in range(n):
            out[b, i] = last
            best, best_j = -1.0, 0
            for j in range(N):
                diff = points[b, j] - points[b, last]
                d = float((diff[0] ** 2 + diff[1] ** 2) + diff[2] ** 2)
                nearest[j] = min(nearest[j], d)
                if nearest[j] > best:                                     # strict: first max wins
                    best, best_j = nearest[j], j
            last = best_j
    return out


def ball_query_naive(points: Tensor, centres: Tensor, radius: float, nsample: int) -> Tensor:
    """Loop twin of :func:`ball_query` (same arguments, same (B, S, nsample) result)."""
    B, N, _ = points.shape
    S = centres.shape[1]
    d2 = square_distance(centres, points)
    out = torch.zeros(B, S, nsample, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            found = []
            for j in range(N):
                if d2[b, s, j] < radius * radius:
                    found.append(j)
                    if len(found) == nsample:
                        break
            if found:
                out[b, s] = torch.tensor(found + [found[0]] * (nsample - len(found)))
    return out
