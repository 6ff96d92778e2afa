"""Farthest point sampling and ball query, the two index ops of PointNet++.

Both return integer indices and are not differentiable, so the fast versions run
under ``torch.no_grad()``.  Each has a ``*_naive`` twin written as Python loops
over the definition; ``tests/test_models_sampling.py`` checks that they agree.

Conventions (those of the PointNet++ CUDA kernels of Qi et al.):

- FPS starts from a fixed index (0 unless ``start`` says otherwise) and then
  repeatedly takes the point farthest (squared Euclidean distance) from the
  chosen set; ties go to the lowest index.  FPS of the samples of an FPS
  (PointNet++'s second layer) is the first samples again
  (:func:`farthest_point_sample_nested`), so it is not run a second time.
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

from collections.abc import Sequence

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
    d = torch.bmm(a, b.transpose(1, 2)).mul_(-2.0)                      # in place: one (B, S, N) buffer
    d += (a * a).sum(-1, keepdim=True)
    d += (b * b).sum(-1).unsqueeze(1)
    return d


@torch.no_grad()
def farthest_point_sample(points: Tensor, n: int, start: Tensor | int | None = None) -> Tensor:
    """Farthest point sampling.

    On the CPU each cloud runs as a numpy loop over its coordinate rows (the vectorised
    torch loop pays per-op dispatch at batch 1); elsewhere the loop is vectorised over
    the batch in torch.  Both compute ``(dx**2 + dy**2) + dz**2`` in the input dtype, so
    they pick the same indices.

    Args:
        points: (B, N, 3).  n: number of samples, 1 <= n <= N.
        start: first index, an int or a (B,) long tensor; default 0 (deterministic).
    Returns:
        (B, n) long indices into ``points``; ``idx[:, 0] == start``.
    """
    return _fps(points, n, start)[0]


def _fps(points: Tensor, n: int, start: Tensor | int | None) -> tuple[Tensor, Tensor]:
    """:func:`farthest_point_sample`, and per cloud (B,) the largest squared distance of a
    point to its nearest sample once all n are taken (NaN for a non-finite cloud)."""
    B, N, _ = points.shape
    if not 1 <= n <= N:
        raise ValueError(f"n must be in [1, N={N}], got {n}")
    first = torch.zeros(B, dtype=torch.long) + torch.as_tensor(0 if start is None else start, dtype=torch.long)
    if points.device.type == "cpu" and points.dtype in (torch.float32, torch.float64):
        pts = points.detach().numpy()
        idx, left = zip(*(_fps_one(pts[b], n, int(first[b])) for b in range(B)))
        return torch.from_numpy(np.stack(idx)), torch.from_numpy(np.array(left))
    return _fps_batched(points, n, first.to(points.device))


@torch.no_grad()
def farthest_point_sample_nested(points: Tensor, n: Sequence[int]) -> list[Tensor]:
    """FPS of ``points`` to ``n[0]``, then FPS of those samples to ``n[1]``, and so on, each from index 0.

    Only the first level runs an FPS loop.  FPS is prefix-closed: let c_0, c_1, ... be
    the samples of P and Q = P[c].  FPS of Q from Q[0] = c_0 takes Q-indices 0, 1, 2, ...,
    because after c_0..c_{i-1} every point of Q has the same nearest distance in both runs
    (the same points, the same formula, an exact min), c_i attains its maximum over P
    and hence over Q, and every other point of Q that attains it has a larger Q-index
    (the smaller ones are taken, at distance 0).  That needs the maximum above 0 at every
    step: at 0 (a cloud with no more distinct points than ``n[0]``) P's ``argmax`` falls
    back to P's index 0 and Q's to Q's, and NaN (a non-finite cloud) is an ``argmax`` of
    its own.  The first level's loop ends with the maximum after its last sample, the
    smallest of them; where that is not above 0, every level runs its FPS.  Either way
    the result is that of :func:`farthest_point_sample` level by level.

    Args:
        points: (B, N, 3).  n: sample counts per level, N >= n[0] >= n[1] >= ... >= 1.
    Returns:
        One (B, n[l]) long tensor per level: level 0's indices into ``points``, level l's
        into level l-1's samples.
    """
    if len(n) == 0 or any(b > a for a, b in zip(n, n[1:])):
        raise ValueError(f"n must be one or more sample counts that do not increase, got {list(n)}")
    idx, left = _fps(points, n[0], None)
    B = points.shape[0]
    if float(left.min()) > 0:                                             # min is NaN with a NaN, not > 0
        return [idx] + [torch.arange(k, device=points.device).expand(B, k).contiguous() for k in n[1:]]
    levels, batch = [idx], torch.arange(B, device=points.device).unsqueeze(1)
    for k in n[1:]:
        points = points[batch, levels[-1]]
        levels.append(farthest_point_sample(points, k))
    return levels


def _fps_batched(points: Tensor, n: int, first: Tensor) -> tuple[Tensor, Tensor]:
    """FPS vectorised over the batch in torch (any device); the non-CPU path of :func:`_fps`."""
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
    return idx, nearest[batch, last]


def _fps_one(points: np.ndarray, n: int, start: int) -> tuple[np.ndarray, float]:
    """FPS of one (N, 3) cloud; the CPU path of :func:`_fps`.

    Five ufunc calls and an ``argmax`` a step on the (3, N) coordinate rows, into
    preallocated buffers (a step's cost is the calls' dispatch, not the arithmetic on N
    floats)."""
    P = np.ascontiguousarray(points.T)                                    # (3, N)
    idx = np.empty(n, np.int64)
    nearest = np.full(P.shape[1], np.inf, points.dtype)
    D, d = np.empty_like(P), np.empty_like(nearest)                       # no allocation per step
    dx2, dy2, dz2 = D
    last = start
    for i in range(n):
        idx[i] = last
        np.subtract(P, P[:, last, None], out=D)
        np.multiply(D, D, out=D)
        np.add(dx2, dy2, out=d)
        np.add(d, dz2, out=d)
        np.minimum(nearest, d, out=nearest)
        last = nearest.argmax()                                           # first max on ties
    return idx, nearest[last]


@torch.no_grad()
def ball_query(points: Tensor, centres: Tensor, radius: float, nsample: int) -> Tensor:
    """The first ``nsample`` points (by index) within ``radius`` of each centre.

    The in-ball points of each row, in index order, are ranked by their position among the
    row's hits, and rank < nsample goes to slot rank: work on the ~S*45 hits, not the S*N
    mask (1.6x faster than a top-k of index keys at batch 1).  On the CPU the ranking runs
    in numpy, on the flat hit list, whose rows' runs a binary search finds (in probes,
    torch's and numpy's 2-D ``nonzero`` were most of the time at batch 1); on other devices
    and dtypes in torch.  Both read the same :func:`square_distance`, so they pick the
    same indices.

    Args:
        points: (B, N, 3).  centres: (B, S, 3).  radius: > 0.  nsample: >= 1.
    Returns:
        (B, S, nsample) long indices into ``points``; short rows padded with their first index.
    """
    B, S = centres.shape[:2]
    d2 = square_distance(centres, points).view(B * S, -1)               # (B*S, N)
    if points.device.type == "cpu" and d2.dtype in (torch.float32, torch.float64):
        return torch.from_numpy(_rank_hits_numpy(d2.numpy(), radius * radius, nsample)).view(B, S, nsample)
    return _rank_hits_torch(d2, radius * radius, nsample).view(B, S, nsample)


def _rank_hits_numpy(d2: np.ndarray, r2: float, nsample: int) -> np.ndarray:
    """Ball-query slots from squared distances (rows, N); the CPU path of :func:`ball_query`.

    The hits come row-major, so each row's are one ascending run: slot t of a row reads
    its run's t-th hit, or the first where the run is shorter (an empty row reads a 0
    appended after the last run)."""
    rows, N = d2.shape
    flat = np.flatnonzero(d2 < r2)
    row = flat // N
    start = np.searchsorted(row, np.arange(rows + 1))                    # each row's run
    begin, count = start[:-1, None], np.diff(start)[:, None]
    slot = np.arange(nsample)
    take = np.where(slot < count, begin + slot, np.where(count > 0, begin, len(flat)))
    return np.append(flat - row * N, 0)[take]


def _rank_hits_torch(d2: Tensor, r2: float, nsample: int) -> Tensor:
    """:func:`_rank_hits_numpy` in torch; :func:`ball_query`'s path off the CPU and for bf16 / fp16."""
    rows = d2.shape[0]
    row, j = (d2 < r2).nonzero(as_tuple=True)                            # row-major: j ascending
    counts = torch.bincount(row, minlength=rows)
    rank = torch.arange(len(row), device=d2.device) - (counts.cumsum(0) - counts)[row]
    keep = rank < nsample
    out = torch.full((rows * nsample,), -1, dtype=torch.long, device=d2.device)
    out[row[keep] * nsample + rank[keep]] = j[keep]
    out = out.view(rows, nsample)
    out = torch.where(out < 0, out[:, :1], out)                          # pad with the first found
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
