"""Geometric baselines: support-normal proposals from the observed cloud alone.

Every method has one interface::

    propose(points_C: (N, 3), k: int = 5, rng: np.random.Generator | None = None)
        -> (normals_C (k', 3), scores (k',))

``points_C`` is one partial view in the observation frame C (world-aligned, +z
up, so gravity is ``g_C = [0, 0, -1]``).  ``normals_C`` are unit support-normal
proposals in rank order (best first), ``k' <= k``, with the method's score of
each (higher is better).  ``rng`` is used only by randomised methods; the
deterministic ones accept and ignore it, except RPF, which draws its RANSAC
seed from it (a fixed seed when it is None).

Shared post-processing (:func:`finalise_proposals`), applied by CHSA, BBF and RPF:

1. Rank by score, descending.  Scores equal to 1e-9 (relative) are ties, broken
   by the normal itself (larger z first, then y, then x; each rounded to 1e-6),
   so exactly symmetric shapes rank the same way every run.
2. Drop proposals within ``exclude_rad`` (10 deg) of g_C: that is the face the
   object rests on now, and physics verification counts "same face" as a failure,
   so it can never be a useful proposal.
3. Drop proposals within ``min_separation_rad`` (10 deg) of a better-ranked kept
   one: at the evaluation tolerance they name the same mode and would waste a
   check.  (Their score is dropped, not merged.)
4. Keep the top k.

Valid but degenerate clouds (too few points, flat, no stable face) give an empty
proposal list (a method that cannot propose just fails the view); malformed
input (wrong shape, empty, NaN/inf, bad k) raises ``ValueError``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import open3d as o3d
import trimesh

from fliptosee.geometry.modes import EPS_RAD, pick_distinct
from fliptosee.geometry.rotations import GRAVITY_C, unit
from fliptosee.geometry.stable_faces import observed_hull_faces

_TIE_REL = 1e-9     # relative score difference below which two scores tie
_TIE_DECIMALS = 6   # normals rounded to 1e-6 for tie-breaking (float noise is ~1e-15)

Proposer = Callable[..., tuple[np.ndarray, np.ndarray]]


def check_points_C(points_C: np.ndarray, k: int, method: str) -> np.ndarray:
    """Validate a (N >= 1, 3) finite cloud and a positive integer k; return the cloud as float."""
    points_C = np.asarray(points_C, dtype=float)
    if points_C.ndim != 2 or points_C.shape[1] != 3:
        raise ValueError(f"{method}: points_C must be an (N, 3) array, got shape {points_C.shape}")
    if len(points_C) == 0:
        raise ValueError(f"{method}: points_C is empty (N = 0)")
    if not np.all(np.isfinite(points_C)):
        raise ValueError(f"{method}: points_C contains {int(np.sum(~np.isfinite(points_C)))} "
                         f"NaN/inf entries")
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f"{method}: k must be a positive integer, got {k!r}")
    return points_C


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3)), np.zeros(0)


def finalise_proposals(normals_C: np.ndarray, scores: np.ndarray, k: int,
                       exclude_rad: float = EPS_RAD,
                       min_separation_rad: float = EPS_RAD) -> tuple[np.ndarray, np.ndarray]:
    """Rank, drop the current support and near-duplicates, keep the top k (see module docstring).

    Args:
        normals_C: (M, 3) candidate normals (normalised here).  scores: (M,) higher is better.
        exclude_rad: drop normals within this angle of g_C (< 0 keeps all).
        min_separation_rad: drop normals within this angle of a kept one (< 0 keeps all).
    Returns:
        normals_C (k', 3) unit, scores (k',), best first, k' <= min(k, M).
    """
    if len(normals_C) == 0:
        return _empty()
    n = unit(np.asarray(normals_C, dtype=float))
    s = np.asarray(scores, dtype=float)
    scale = max(float(np.abs(s).max()), 1e-300)
    r = np.round(n, _TIE_DECIMALS)
    # np.lexsort sorts by the last key first.
    order = np.lexsort((-r[:, 0], -r[:, 1], -r[:, 2], -np.round(s / scale / _TIE_REL)))
    kept = order[pick_distinct(n[order], k, GRAVITY_C, exclude_rad, min_separation_rad)]
    return n[kept].reshape(-1, 3), s[kept]


# ---------------------------------------------------------------- CHSA
def chsa(points_C: np.ndarray, k: int = 5, rng: np.random.Generator | None = None, *,
         margin: float = 1e-3, coplanar_tol_deg: float = 1.0,
         exclude_rad: float = EPS_RAD,
         min_separation_rad: float = EPS_RAD) -> tuple[np.ndarray, np.ndarray]:
    """Convex-hull stability analysis: stable hull faces ranked by quasi-static landing probability.

    The observed cloud's convex hull stands in for the object, and the cloud's
    centroid for its centre of mass: the true COM is unknown from one view (and
    the centroid of a partial view is biased toward the visible surfaces).
    Probabilities are the deterministic rolling model of
    :func:`fliptosee.geometry.stable_faces.stable_faces`, not trimesh's sampled
    ``compute_stable_poses``.

    Args:
        points_C: (N, 3).  k: max proposals.  rng: ignored.
        margin: COM-projection margin of a stable face, in the cloud's length units
            (1e-3 = 0.1 % of the radius of a normalised view).
        coplanar_tol_deg: hull triangles within this angle are one face.
    Returns:
        normals_C (k', 3), scores (k',) = landing probabilities (not renormalised
        after the exclusions).
    """
    points_C = check_points_C(points_C, k, "chsa")
    faces = observed_hull_faces(points_C, margin, coplanar_tol_deg)
    if not faces:
        return _empty()
    return finalise_proposals(np.array([f.normal_O for f in faces]),
                              np.array([f.probability for f in faces]), k,
                              exclude_rad, min_separation_rad)


# ---------------------------------------------------------------- BBF
def _box_axes(points_C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axes (3, 3) (rows, unit, in C) and extents (3,) of an oriented bounding box.

    Minimum-volume box (trimesh, deterministic; a flat cloud gets its minimum-area
    rectangle); collinear or coincident points (which trimesh cannot box) take the
    principal axes with their extents.
    """
    centred = points_C - points_C.mean(axis=0)
    _, spread, axes = np.linalg.svd(centred, full_matrices=False)
    if len(spread) == 3 and spread[1] > 1e-9 * spread[0]:
        with np.errstate(divide="ignore", invalid="ignore"):   # a flat cloud's hull has no volume
            to_box, extents = trimesh.bounds.oriented_bounds(points_C)
        return np.asarray(to_box)[:3, :3], np.asarray(extents, dtype=float)
    axes = axes if len(spread) == 3 else np.eye(3)
    proj = centred @ axes.T
    return axes, proj.max(axis=0) - proj.min(axis=0)


def bbf(points_C: np.ndarray, k: int = 5, rng: np.random.Generator | None = None, *,
        exclude_rad: float = EPS_RAD,
        min_separation_rad: float = EPS_RAD) -> tuple[np.ndarray, np.ndarray]:
    """Bounding-box faces: the 6 face normals of the cloud's oriented bounding box, by face area.

    Args:
        points_C: (N, 3).  k: max proposals.  rng: ignored.
    Returns:
        normals_C (k', 3), scores (k',) = face areas (cloud units squared).
        Equal-area faces (the +/- pair of an axis) tie-break by the normal (see module doc).
    """
    points_C = check_points_C(points_C, k, "bbf")
    axes, extents = _box_axes(points_C)
    area = np.array([extents[1] * extents[2], extents[0] * extents[2], extents[0] * extents[1]])
    normals = np.concatenate([axes, -axes])
    return finalise_proposals(normals, np.concatenate([area, area]), k,
                              exclude_rad, min_separation_rad)


# ---------------------------------------------------------------- RPF
def rpf(points_C: np.ndarray, k: int = 5, rng: np.random.Generator | None = None, *,
        distance_threshold: float = 0.02, num_iterations: int = 1000,
        min_inlier_fraction: float = 0.05, max_planes: int = 10,
        exclude_rad: float = EPS_RAD,
        min_separation_rad: float = EPS_RAD) -> tuple[np.ndarray, np.ndarray]:
    """RANSAC plane fitting: planes peeled off one at a time, outward normals ranked by inlier count.

    Each round runs open3d ``segment_plane`` on the points not yet explained,
    refits the plane to its inliers by least squares (SVD), and removes them;
    it stops after ``max_planes`` planes or when a plane has fewer than
    ``min_inlier_fraction * N`` inliers.

    Outward: the normal is oriented away from the centroid of the whole cloud,
    ``n . (centroid - p) < 0`` with p the inliers' mean.  Limitations: on a
    partial cloud the centroid is pulled toward the visible side; a plane through
    (or nearly through) the centroid, e.g. of a thin object, has an arbitrary
    sign; faces of concavities (inner walls of an L) point inward by this rule;
    and the never-observed bottom is never proposed (which is no loss here, since
    it is the current support).

    Determinism: open3d's RANSAC draws its hypotheses from a process-global
    generator; it is reseeded here with ``rng.integers(2**31 - 1)`` (seed 0 when
    rng is None), which resets open3d's global random state as a side effect.
    Its hypotheses are scored on several threads, and with the default
    ``probability`` < 1 the adaptive early stop depends on thread timing (about
    40 % of repeated calls differed by an inlier); ``probability=1.0`` scores all
    ``num_iterations`` hypotheses, so the result is a function of (points, rng state).

    Args:
        points_C: (N, 3).  k: max proposals.  rng: source of the RANSAC seed.
        distance_threshold: inlier distance, cloud units (0.02 = 2 % of a
            normalised view's radius: above float/render noise, below a voxel face).
        num_iterations: RANSAC hypotheses per plane.
    Returns:
        normals_C (k', 3), scores (k',) = inlier counts.
    """
    points_C = check_points_C(points_C, k, "rpf")
    if not distance_threshold > 0 or not 0 < min_inlier_fraction <= 1 or max_planes < 1:
        raise ValueError(f"rpf: need distance_threshold > 0, 0 < min_inlier_fraction <= 1, "
                         f"max_planes >= 1; got {distance_threshold}, {min_inlier_fraction}, "
                         f"{max_planes}")
    seed = 0 if rng is None else int(rng.integers(2**31 - 1))
    o3d.utility.random.seed(seed)
    min_inliers = max(3, int(np.ceil(min_inlier_fraction * len(points_C))))
    centroid_C = points_C.mean(axis=0)
    remaining = points_C
    normals, counts = [], []
    for _ in range(int(max_planes)):
        if len(remaining) < min_inliers:
            break
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(remaining))
        _, inliers = cloud.segment_plane(float(distance_threshold), 3, int(num_iterations),
                                         probability=1.0)
        if len(inliers) < min_inliers:
            break
        plane = remaining[np.asarray(inliers)]
        p_C = plane.mean(axis=0)
        n = np.linalg.svd(plane - p_C, full_matrices=False)[2][-1]
        if n @ (centroid_C - p_C) > 0:
            n = -n
        normals.append(n)
        counts.append(len(inliers))
        remaining = np.delete(remaining, np.asarray(inliers), axis=0)
    if not normals:
        return _empty()
    return finalise_proposals(np.array(normals), np.array(counts, dtype=float), k,
                              exclude_rad, min_separation_rad)


# ---------------------------------------------------------------- floors
def flip(points_C: np.ndarray, k: int = 5,
         rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Turn it upside down: the single proposal n_C = +z, whatever k (so Success@k = Success@1).

    Returns:
        normals_C (1, 3) = [[0, 0, 1]], scores (1,) = [1].
    """
    check_points_C(points_C, k, "flip")
    return -GRAVITY_C.reshape(1, 3).copy(), np.ones(1)


def random_normals(points_C: np.ndarray, k: int = 5,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """k independent uniform unit normals on S^2 (normalised Gaussians); the cloud is ignored.

    Nothing is excluded, not even normals near g_C: this is the chance floor.

    Returns:
        normals_C (k, 3), scores (k,) all equal to 1 / k.
    Raises:
        ValueError: if rng is None (randomness must be explicit).
    """
    check_points_C(points_C, k, "random")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"random: rng must be an np.random.Generator, got {type(rng).__name__}")
    while True:
        g = rng.normal(size=(int(k), 3))
        if np.all(np.linalg.norm(g, axis=1) > 1e-12):  # zero draws have probability 0
            return unit(g), np.full(int(k), 1.0 / k)


GEOMETRIC_METHODS: dict[str, Proposer] = {
    "chsa": chsa,
    "bbf": bbf,
    "rpf": rpf,
    "flip": flip,
    "random": random_normals,
}
