"""Depth views of the object: normals, free-space carving, ICP registration, coverage.

Frames: W world; K a camera (Drake sensor convention: +z forward, +x right, +y down);
M the *map* frame, fixed to the object and equal to W at the first observation.
The cumulative cloud lives in M.  After the object has moved, ``X_WM`` (estimated by
registration) maps it back to the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class DepthView:
    """One capture: the depth image and where the camera was relative to the object.

    Attributes:
        depth: (H, W) float32 metres (inf / 0 where invalid).
        X_MK: (4, 4) camera pose in the map frame M.
        fov_y: vertical field of view (rad).
    """

    depth: np.ndarray
    X_MK: np.ndarray
    fov_y: float

    def project(self, p_M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel (u, v) integer arrays and depth z_K of points (N, 3) in M; u = -1 if off-image."""
        X_KM = np.linalg.inv(self.X_MK)
        p_K = p_M @ X_KM[:3, :3].T + X_KM[:3, 3]
        h, w = self.depth.shape
        f = 0.5 * h / np.tan(0.5 * self.fov_y)
        z = p_K[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(f * p_K[:, 0] / z + 0.5 * w).astype(np.int64, copy=False)
            v = np.floor(f * p_K[:, 1] / z + 0.5 * h).astype(np.int64, copy=False)
        bad = (z <= 0) | (u < 0) | (u >= w) | (v < 0) | (v >= h)
        u[bad] = -1
        return u, v, z


def carved(p_M: np.ndarray, views: list[DepthView], margin: float = 0.01) -> np.ndarray:
    """(N,) bool: points some camera saw through (observed depth beyond the point by ``margin``).

    Such points are known empty space (e.g. the notch of an L-shaped block), even when
    they lie inside the convex hull of the cloud.
    """
    free = np.zeros(len(p_M), bool)
    for view in views:
        u, v, z = view.project(p_M)
        ok = u >= 0
        d = np.full(len(p_M), -np.inf)
        d[ok] = view.depth[v[ok], u[ok]]
        d[ok & (d == 0)] = -np.inf   # Drake's "too close": something is in front, not free
        free |= ok & (d > z + margin)  # inf ("too far") means the ray saw nothing: free
    return free


def _pca_normals(points: np.ndarray, radius: float) -> np.ndarray:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    return np.asarray(pcd.normals)


def estimate_normals(points: np.ndarray, towards: np.ndarray, radius: float = 0.01) -> np.ndarray:
    """(N, 3) unit normals of a cloud (N, 3), each flipped to face the point ``towards`` (3,).

    Right for a single view with ``towards`` its camera (every seen surface faces it); wrong
    for a cumulative cloud, whose earlier views saw surfaces that may now face away: use
    :func:`oriented_normals` with the normals carried from capture time instead.
    """
    n = _pca_normals(points, radius)
    flip = np.einsum("ij,ij->i", n, np.asarray(towards)[None] - points) < 0
    n[flip] *= -1
    return n


def oriented_normals(points: np.ndarray, reference: np.ndarray, radius: float = 0.01) -> np.ndarray:
    """(N, 3) unit normals of a cloud (N, 3), each flipped to agree with ``reference`` (N, 3).

    For a cumulative cloud: the directions are estimated on the merged points, the sign
    comes from the per-view normals carried with them (each oriented towards the camera
    that captured it, see :func:`fliptosee.geometry.clouds.voxel_down_oriented`).
    """
    n = _pca_normals(points, radius)
    n[np.einsum("ij,ij->i", n, reference) < 0] *= -1
    return n


@dataclass(frozen=True)
class Registration:
    """Result of aligning a new cloud to the map: ``X_MW`` (4, 4) and its ICP fitness."""

    X_MW: np.ndarray
    fitness: float


def register(source_W: np.ndarray, target_M: np.ndarray, X_MW_guess: np.ndarray,
             max_distance: float = 0.008) -> Registration:
    """Point-to-point ICP of a new cloud (in W) onto the cumulative cloud (in M).

    Two short passes (``max_distance``, then half) from ``X_MW_guess``.  Small gates and
    few iterations matter: a new view shows surfaces the map has never seen, and ICP run
    to convergence slides them along the old ones (on a 4 cm block, from the true pose,
    point-to-plane ICP drifted 77 deg in 30 iterations and point-to-point 2.7 deg).
    """
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source_W))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target_M))
    X = np.asarray(X_MW_guess, float)
    result = None
    for d in (max_distance, 0.5 * max_distance):
        result = o3d.pipelines.registration.registration_icp(
            src, tgt, d, X, o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=8))
        X = np.asarray(result.transformation)
    return Registration(X, float(result.fitness))


def consistency_cost(X_MW: np.ndarray, source_W: np.ndarray, target_M: np.ndarray, views_M: list[DepthView],
                     view_W: DepthView, gate: float = 0.004, tree: cKDTree | None = None) -> float:
    """Free-space inconsistency of an alignment (lower is better).

    Share of new points that land where an earlier camera saw through, plus share of
    map points that land where the new camera saw through, minus half the share of new
    points within ``gate`` of the map.  A flipped block's new view overlaps the old map by
    only ~10 % (it shows the faces that were hidden), too little for ICP alone; free
    space seen by either camera constrains the alignment from both sides.
    """
    mapped_src = source_W @ X_MW[:3, :3].T + X_MW[:3, 3]
    X_WM = np.linalg.inv(X_MW)
    mapped_tgt = target_M @ X_WM[:3, :3].T + X_WM[:3, 3]
    tree = cKDTree(target_M) if tree is None else tree
    overlap = float(np.mean(tree.query(mapped_src, distance_upper_bound=gate)[0] < np.inf))
    return (float(np.mean(carved(mapped_src, views_M, margin=gate)))
            + float(np.mean(carved(mapped_tgt, [view_W], margin=gate))) - 0.5 * overlap)


def register_view(source_W: np.ndarray, target_M: np.ndarray, X_MW_guess: np.ndarray,
                  views_M: list[DepthView], view_W: DepthView) -> tuple[Registration, float]:
    """Align a new view to the map around the planned motion by free-space consistency, then ICP.

    The object may slide and turn a little on release, so the planned motion (the
    guess) is searched over yaw about the vertical through the new cloud's centroid
    (+-20 deg), table position (+-3 cm) and height (+-1 cm), coarse then fine, minimising
    :func:`consistency_cost`; a short ICP is kept only if it lowers the cost.

    Returns:
        (registration, its consistency cost); the caller decides whether to trust it.
    """
    from fliptosee.geometry.rotations import rot_z

    c = source_W.mean(axis=0)

    tree = cKDTree(target_M)

    def perturbed(X0, yaw, dx, dy, dz):
        P = np.eye(4)
        P[:3, :3] = rot_z(yaw)
        P[:3, 3] = c - rot_z(yaw) @ c + np.array([dx, dy, dz])
        return X0 @ P

    best, best_cost = np.asarray(X_MW_guess, float), np.inf
    stages = ((np.deg2rad(np.arange(-20, 21, 5)), np.arange(-0.03, 0.031, 0.01), (-0.01, 0.0, 0.01)),
              (np.deg2rad(np.arange(-4, 5, 2)), np.arange(-0.005, 0.0051, 0.0025), (-0.004, 0.0, 0.004)))
    for yaws, shifts, heights in stages:
        base = best.copy()
        for yaw in yaws:
            for dx in shifts:
                for dy in shifts:
                    for dz in heights:
                        X = perturbed(base, yaw, dx, dy, dz)
                        cost = consistency_cost(X, source_W, target_M, views_M, view_W, tree=tree)
                        if cost < best_cost:
                            best, best_cost = X, cost
    icp = register(source_W, target_M, best, max_distance=0.004)
    icp_cost = consistency_cost(icp.X_MW, source_W, target_M, views_M, view_W, tree=tree)
    if icp_cost < best_cost:
        return icp, icp_cost
    fit = o3d.pipelines.registration.evaluate_registration(   # of the pose kept, at ICP's last gate
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source_W)),
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target_M)), 0.002, best)
    return Registration(best, float(fit.fitness)), best_cost


def surface_samples(mesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) area-uniform samples of a trimesh surface (deterministic for a seed)."""
    import trimesh

    points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points)


def coverage(surface_O: np.ndarray, cloud_O: np.ndarray, tol: float = 0.005) -> float:
    """Fraction of true-surface samples (N, 3) within ``tol`` (m) of some cloud point (M, 3)."""
    if len(cloud_O) == 0:
        return 0.0
    d, _ = cKDTree(cloud_O).query(surface_O, distance_upper_bound=tol)
    return float(np.mean(np.isfinite(d)))
