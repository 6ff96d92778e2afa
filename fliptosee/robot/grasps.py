"""Antipodal RG6 grasps from an observed point cloud.

Gripper frame and TCP convention (matches ``drake_models/rg6.urdf``):
  * G is the RG6 base frame, bolted to the UR10e flange ``tool0``: +z_G is the
    approach direction (out of the flange), +y_G the closing axis (left finger on +y).
  * The tool centre point frame T is G translated by :data:`TCP_OFFSET_G` = 0.215 m
    along +z_G: midway between the finger pads, at the middle of their 40 mm height.
    ``X_GT = Translation([0, 0, 0.215])``.
  * A :class:`Grasp` is the pose ``X_WT`` plus the distance between its contacts;
    the fingers close along +-y_T onto contacts at ``p_WT +- width/2 * y_W``.

Candidates come from the convex hull of the (cumulative) cloud: a single view sees
only one side of most objects, so a contact on a visible face is paired with the
point where the ray along its inward normal leaves the hull (for convex objects that
is the true opposite face; for non-convex ones the hull over-approximates, which the
physical simulation then judges).  A pair is antipodal when the exit face's normal is
within the friction cone of the closing direction.  Candidates are scored (antipodal
quality, distance of the grasp axis from the cloud centroid, verticality of the approach,
contacts actually observed) and filtered against the table and the object with a box
model of the gripper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from fliptosee.robot.models import RG6_STROKE

TCP_OFFSET_G = 0.215      # m, TCP along +z_G (pad centre)
FINGER_CLEARANCE = 0.010  # m, open each finger this far beyond its contact before closing
FRICTION_CONE_MU = 0.3    # conservative mu for the antipodal test (pads are given 1.0 in simulation)
TABLE_CLEARANCE = 0.004   # m, every gripper box must stay this far above the table (z = 0)

# Gripper collision boxes in T: (centre_T, half extents); finger boxes depend on the opening.
_HOUSING_T = (np.array([0.0, 0.0, 0.085 - TCP_OFFSET_G]), np.array([0.0355, 0.055, 0.060]))
_BAR_T = (np.array([0.0, 0.0, 0.1475 - TCP_OFFSET_G]), np.array([0.025, 0.100, 0.0075]))
_FINGER_HALF = np.array([0.015, 0.008, 0.040])
_FINGER_Z_T = 0.195 - TCP_OFFSET_G  # finger box centre along z_T (joint frame 0.155 + 0.04)


@dataclass(frozen=True)
class Grasp:
    """An RG6 grasp in W.

    Attributes:
        X_WT: (4, 4) homogeneous pose of the TCP frame T in W.
        width: distance between the two contacts (m); the gripper opens to width + 2 cm.
        score: higher is better.
        contacts_W: (2, 3) the contact points (m).
    """

    X_WT: np.ndarray
    width: float
    score: float
    contacts_W: np.ndarray

    @property
    def approach_W(self) -> np.ndarray:
        return self.X_WT[:3, 2]

    @property
    def opening(self) -> float:
        """Pre-grasp opening (m), within the 160 mm stroke."""
        return min(self.width + 2 * FINGER_CLEARANCE, RG6_STROKE)


def gripper_boxes_T(opening: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Box model of the RG6 in T: [(centre (3,), half extents (3,))], axis-aligned in T."""
    half = opening / 2.0
    return [_HOUSING_T, _BAR_T,
            (np.array([0.0, half + _FINGER_HALF[1], _FINGER_Z_T]), _FINGER_HALF),
            (np.array([0.0, -half - _FINGER_HALF[1], _FINGER_Z_T]), _FINGER_HALF)]


def box_corners_W(X_WT: np.ndarray, opening: float) -> np.ndarray:
    """(4 boxes * 8, 3) corners of the gripper boxes in W."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners_T = np.concatenate([c + signs * h for c, h in gripper_boxes_T(opening)])
    return corners_T @ X_WT[:3, :3].T + X_WT[:3, 3]


def gripper_hits_points(X_WT: np.ndarray, opening: float, points_W: np.ndarray, margin: float = 0.002) -> bool:
    """True if any point (N, 3) lies inside a gripper box inflated by ``margin``."""
    p_T = (points_W - X_WT[:3, 3]) @ X_WT[:3, :3]
    for c, h in gripper_boxes_T(opening):
        if np.any(np.all(np.abs(p_T - c) <= h + margin, axis=1)):
            return True
    return False


def gripper_above_table(X_WT: np.ndarray, opening: float, clearance: float = TABLE_CLEARANCE) -> bool:
    return bool(box_corners_W(X_WT, opening)[:, 2].min() >= clearance)


def cloud_hull(cloud: np.ndarray, who: str) -> ConvexHull:
    """The convex hull of a cloud (N, 3), or a ValueError naming ``who`` needed it.

    Raises:
        ValueError: fewer than 4 points, or a flat / degenerate cloud (all points on a
            plane or a line, e.g. a view that saw one face only), which has no 3-D hull.
    """
    cloud = np.asarray(cloud, float)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) < 4:
        raise ValueError(f"{who}: need an (N >= 4, 3) cloud for a convex hull, got shape {cloud.shape}")
    try:
        return ConvexHull(cloud)
    except QhullError as err:
        raise ValueError(f"{who}: the cloud of {len(cloud)} points is flat or degenerate (it spans no "
                         f"volume), so it has no convex hull to plan on") from err


def sample_hull_surface(hull: ConvexHull, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform samples on a hull: points (n, 3), outward normals (n, 3), facet index (n,)."""
    tri = hull.points[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    facet = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    points = np.einsum("nk,nkd->nd", w, tri[facet])
    return points, hull.equations[facet, :3], facet


def _ray_exit(hull: ConvexHull, p: np.ndarray, u: np.ndarray) -> tuple[float, int]:
    """Distance along unit ``u`` from ``p`` (on or in the hull) to where the ray leaves it."""
    n, d = hull.equations[:, :3], hull.equations[:, 3]
    nu = n @ u
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(nu > 1e-9, -(n @ p + d) / nu, np.inf)
    t = np.where(t > 1e-6, t, np.inf)  # skip the entry facet itself
    k = int(np.argmin(t))
    return float(t[k]), k


def _frame(closing: np.ndarray, approach: np.ndarray, centre: np.ndarray) -> np.ndarray:
    y = closing / np.linalg.norm(closing)
    z = approach - (approach @ y) * y
    z /= np.linalg.norm(z)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    X[:3, 3] = centre
    return X


def antipodal_grasps(cloud_W: np.ndarray, normals_W: np.ndarray, rng: np.random.Generator,
                     obstacles_W: np.ndarray | None = None, max_grasps: int = 24, n_samples: int = 250,
                     approach_cone_deg: float = 60.0,
                     tilts_deg: tuple = (0.0, 25.0, -25.0, 50.0, -50.0),
                     hull: ConvexHull | None = None) -> list[Grasp]:
    """Scored, table- and object-collision-free antipodal grasps, best first.

    Contacts: ``n_samples`` hull-surface samples plus ``n_samples`` observed points.  The
    partner of a contact p1 (inward direction u = -n1) is the nearest observed point within
    2.5 mm of the ray whose normal is inside the friction cone of u (an observed opposite
    face, possibly inside a concavity); failing that, the point where the ray leaves the
    convex hull (an unobserved back face), if that hull facet is inside the cone.

    Args:
        cloud_W: (N, 3) object points in W (m), N >= 4 and not flat (else ValueError).
        normals_W: (N, 3) their outward unit normals.
        rng: sampling generator.
        obstacles_W: (K, 3) points the gripper must not touch (default: the cloud plus the
            hull samples; pass the hull samples minus carved free space for concave objects).
        max_grasps: kept after de-duplication.
        approach_cone_deg: keep approaches within this angle of straight down.
        tilts_deg: approach rotations about the closing axis, from the most downward one.
        hull: the cloud's convex hull, if the caller has built it (default: built here).
    Returns:
        Up to ``max_grasps`` grasps sorted by score (empty if none is found).
    """
    cloud_W = np.asarray(cloud_W, float)
    normals_W = np.asarray(normals_W, float)
    if cloud_W.ndim != 2 or cloud_W.shape[1] != 3 or len(cloud_W) < 4 or normals_W.shape != cloud_W.shape:
        raise ValueError(f"antipodal_grasps: need an (N >= 4, 3) cloud and matching normals, "
                         f"got {cloud_W.shape} and {normals_W.shape}")
    if hull is None:
        hull = cloud_hull(cloud_W, "antipodal_grasps")
    tree = cKDTree(cloud_W)
    h_points, h_normals, _ = sample_hull_surface(hull, n_samples, rng)
    pick = rng.choice(len(cloud_W), size=min(n_samples, len(cloud_W)), replace=False)
    seeds = np.concatenate([cloud_W[pick], h_points])
    seed_normals = np.concatenate([normals_W[pick], h_normals])
    if obstacles_W is None:
        obstacles_W = np.concatenate([cloud_W, h_points])
    centroid = cloud_W.mean(axis=0)
    scale = float(np.linalg.norm(cloud_W - centroid, axis=1).max())
    cos_cone = np.cos(np.deg2rad(approach_cone_deg))
    cos_friction = np.cos(np.arctan(FRICTION_CONE_MU))
    down = np.array([0.0, 0.0, -1.0])
    max_width = RG6_STROKE - 2 * FINGER_CLEARANCE
    candidates = []
    for p1, n1 in zip(seeds, seed_normals):
        u = -n1
        rel = cloud_W - p1
        t = rel @ u
        perp = np.linalg.norm(rel - t[:, None] * u, axis=1)
        facing = normals_W @ u
        hits = np.flatnonzero((t > 0.005) & (t <= max_width) & (perp < 0.0025) & (facing > cos_friction))
        if len(hits):
            j = hits[np.argmin(t[hits])]
            width, cos_anti, p2 = float(t[j]), float(facing[j]), p1 + t[j] * u
        else:
            width, k = _ray_exit(hull, p1, u)
            cos_anti, p2 = float(hull.equations[k, :3] @ u), p1 + width * u
            if not (0.005 <= width <= max_width) or cos_anti < cos_friction:
                continue
        centre = 0.5 * (p1 + p2)
        base = down - (down @ u) * u
        if np.linalg.norm(base) < 0.3:   # closing axis near vertical: no downward approach
            continue
        base /= np.linalg.norm(base)
        observed = float(np.mean(tree.query(np.stack([p1, p2]))[0] < 0.003))
        axis_offset = np.linalg.norm(np.cross(centroid - centre, u))
        opening = min(width + 2 * FINGER_CLEARANCE, RG6_STROKE)
        for tilt in np.deg2rad(tilts_deg):
            approach = np.cos(tilt) * base + np.sin(tilt) * np.cross(u, base)   # base rotated about u
            if approach @ down < cos_cone:
                continue
            for depth in (0.0, -0.01, 0.01, -0.015):
                X = _frame(u, approach, centre + depth * approach)
                if not gripper_above_table(X, opening) or _blocked(X, opening, obstacles_W):
                    continue
                score = (cos_anti + (1.0 - min(axis_offset / max(scale, 1e-6), 1.0))
                         + 0.5 * float(approach @ down) + 0.5 * observed - 2.0 * abs(depth))
                candidates.append(Grasp(X, float(width), float(score), np.stack([p1, p2])))
                break
    candidates.sort(key=lambda g: -g.score)
    kept: list[Grasp] = []
    for g in candidates:
        if all(np.linalg.norm(g.X_WT[:3, 3] - h.X_WT[:3, 3]) > 0.01
               or g.approach_W @ h.approach_W < np.cos(np.deg2rad(15))
               or abs(g.X_WT[:3, 1] @ h.X_WT[:3, 1]) < np.cos(np.deg2rad(15)) for h in kept):
            kept.append(g)
            if len(kept) == max_grasps:
                break
    return kept


def _blocked(X_WT: np.ndarray, opening: float, obstacles_W: np.ndarray,
             sweep: tuple = (0.0, 0.03, 0.06, 0.09)) -> bool:
    """True if the open gripper, at the grasp or backed off along its approach, touches an obstacle.

    Points between the fingers are the object being grasped; they can only meet the
    housing and the cross bar, which the same box test covers.
    """
    for back in sweep:
        X = X_WT.copy()
        X[:3, 3] -= back * X[:3, 2]
        if gripper_hits_points(X, opening, obstacles_W):
            return True
    return False
