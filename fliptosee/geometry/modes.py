"""Clustering support normals into stable modes at an angular tolerance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fliptosee.geometry.rotations import angle_between, unit

EPS_DEG = 10.0                        # the paper's epsilon: modes are clustered at it, and two support
EPS_RAD = float(np.deg2rad(EPS_DEG))  # normals within it are "the same face" everywhere in the package


@dataclass(frozen=True)
class Modes:
    """Clusters of unit normals.

    Attributes:
        normals: (M, 3) unit representative of each mode (normalised member mean).
        counts: (M,) members per mode, in decreasing order.
        labels: (S,) mode index of each input normal.
    """

    normals: np.ndarray
    counts: np.ndarray
    labels: np.ndarray


def cluster_normals(normals: np.ndarray, eps_rad: float) -> Modes:
    """Greedy density clustering of unit vectors at angular radius ``eps_rad``.

    Repeatedly take the unassigned normal with the most unassigned neighbours
    within ``eps_rad`` (ties: lowest index), and assign those neighbours to a new
    mode.  Deterministic; modes come out in decreasing size.

    Args:
        normals: (S, 3) unit vectors.
    """
    normals = np.asarray(normals, dtype=float)
    if normals.ndim != 2 or normals.shape[1] != 3:
        raise ValueError(f"normals must be (S, 3), got shape {normals.shape}")
    if len(normals) == 0:
        return Modes(np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros(0, dtype=int))
    norms = np.linalg.norm(normals, axis=1)
    if not np.all(np.abs(norms - 1.0) < 1e-6):   # also catches NaN and inf rows
        bad = int(np.flatnonzero(~(np.abs(norms - 1.0) < 1e-6))[0])
        raise ValueError(f"normals must be finite unit vectors; row {bad} is {normals[bad]} (norm {norms[bad]})")
    near = normals @ normals.T >= np.cos(eps_rad)
    labels = np.full(len(normals), -1)
    reps, counts = [], []
    while (free := labels < 0).any():
        degree = (near & free[None, :]).sum(axis=1) * free
        seed = int(np.argmax(degree))
        members = near[seed] & free
        labels[members] = len(reps)
        reps.append(unit(normals[members].sum(axis=0)))
        counts.append(int(members.sum()))
    return Modes(np.array(reps), np.array(counts), labels)


def match_normals(a: np.ndarray, b: np.ndarray, eps_rad: float) -> np.ndarray:
    """(A,) index of the nearest row of ``b`` within ``eps_rad`` for each row of ``a``, else -1."""
    if len(a) == 0 or len(b) == 0:
        return np.full(len(a), -1)
    cos = np.asarray(a) @ np.asarray(b).T
    best = cos.argmax(axis=1)
    return np.where(cos[np.arange(len(a)), best] >= np.cos(eps_rad), best, -1)


def pick_distinct(normals: np.ndarray, k: int, avoid: np.ndarray | None = None,
                  avoid_rad: float = EPS_RAD, separation_rad: float = EPS_RAD) -> list[int]:
    """Greedy, in the given order: up to k normals that name different faces.

    A normal is skipped when it lies within ``avoid_rad`` of a row of ``avoid`` or within
    ``separation_rad`` of an earlier pick (a negative angle skips nothing).

    Args:
        normals: (M, 3) unit normals, best first.  avoid: (A, 3) unit normals or None.
    Returns:
        Indices into ``normals`` of the picks, in order.
    """
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    avoid = np.zeros((0, 3)) if avoid is None else np.asarray(avoid, dtype=float).reshape(-1, 3)
    picks: list[int] = []
    for i, n in enumerate(normals):
        if len(picks) == k:
            break
        if (angle_between(avoid, n) <= avoid_rad).any():
            continue
        if (angle_between(normals[picks], n) <= separation_rad).any():
            continue
        picks.append(i)
    return picks
