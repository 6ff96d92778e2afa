"""Antipodal RG6 grasps from an observed point cloud, from every reachable side.

Gripper frame and TCP convention (matches ``drake_models/rg6.urdf``):
  * G is the RG6 base frame, bolted to the UR10e flange ``tool0``: +z_G is the
    approach direction (out of the flange), +y_G the closing axis (left finger on +y).
  * The tool centre point frame T is G translated by :data:`TCP_OFFSET_G` = 0.215 m
    along +z_G: midway between the finger pads, at the middle of their 40 mm height.
    ``X_GT = Translation([0, 0, 0.215])``; x_T = y_T x z_T spans the pads' 30 mm width.
  * A :class:`Grasp` is the pose ``X_WT`` plus the distance between its contacts;
    the fingers close along +-y_T onto contacts at ``p_WT +- width/2 * y_T``.

Candidates come from the convex hull of the (cumulative) cloud: a single view sees
only one side of most objects, so a contact on a visible face is paired with the
point where the ray along its inward normal leaves the hull (for convex objects that
is the true opposite face; for non-convex ones the hull over-approximates, which the
physical simulation then judges).  A pair is antipodal when the exit face's normal is
within the friction cone of the closing direction.

Approach directions: for each pair, :data:`APPROACH_STEPS` directions around the
closing axis (the whole circle perpendicular to it), kept when within
``approach_limit_deg`` of straight down (90 = horizontal: side grasps).  A side grasp
is what turns an object upside down: rotating the object about the (horizontal)
approach axis keeps the approach horizontal, while a top-down grasp rotated by 180 deg
about any horizontal axis would have to approach from below the table.  Every
candidate is checked against a box model of the RG6 (housing, cross bar, two fingers,
swept back along the approach) and the table.  Quality (:func:`grasp_quality`, in
[0, 3]): friction-cone alignment + closeness of the grasp axis to the estimated COM
(the hull's centroid) + contact extent (the share of the two pads that lies on the
object).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from fliptosee.robot.models import RG6_STROKE

TCP_OFFSET_G = 0.215      # m, TCP along +z_G (pad centre)
FINGER_CLEARANCE = 0.010  # m, open each finger this far beyond its contact before closing
FRICTION_CONE_MU = 0.3    # conservative mu for the antipodal test (pads are given 1.0 in simulation)
TABLE_CLEARANCE = 0.004   # m, every gripper box must stay this far above the table (z = 0)
APPROACH_STEPS = 12       # approach directions around each closing axis (30 deg apart)
# Offsets (m) of the TCP along the approach tried per direction, in order: deeper is +.
# Up to 18 mm shallower keeps the pads' 40 mm on a thin object while the tips clear the table.
DEPTHS = (0.0, -0.01, 0.01, -0.018)
RETREAT_SWEEP = 0.09      # m, the open gripper must also be clear this far back along the approach
# Pad probe grid in T (x across the pad, z along it) for the contact extent.
_PAD_PROBE_X = (-0.010, 0.0, 0.010)
_PAD_PROBE_Z = (-0.015, 0.0, 0.015)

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


@dataclass
class GraspSearch:
    """What :func:`antipodal_grasps` found: the grasps, and what each constraint rejected.

    Attributes:
        grasps: kept grasps, best first.
        pairs: antipodal contact pairs within the stroke.
        table: (pair, approach) candidates whose every depth put the gripper into the table.
        object: candidates clear of the table at some depth but colliding with the object there.
    """

    grasps: list = field(default_factory=list)
    pairs: int = 0
    table: int = 0
    object: int = 0

    @property
    def failure(self) -> str:
        """The constraint that left no grasp ("" when there are grasps)."""
        if self.grasps:
            return ""
        if self.pairs == 0:
            return NO_ANTIPODAL_PAIR
        return TABLE_AT_PICK if self.table >= self.object else OBJECT_AT_PICK


NO_ANTIPODAL_PAIR = "no antipodal pair within the stroke"
TABLE_AT_PICK = "every grasp collides with the table at the pick"
OBJECT_AT_PICK = "every grasp collides with the object (fingers or palm)"


def grasp_quality(cos_anti: float, axis_offset: float, scale: float, extent: float) -> float:
    """Grasp quality in [0, 3] (higher is better), the sum of three terms in [0, 1]:

    * friction-cone alignment: (cos_anti - cos atan mu) / (1 - cos atan mu), 1 when the
      exit face's normal is along the closing axis, 0 on the cone's edge;
    * COM closeness: 1 - (distance of the COM from the grasp axis) / (object radius);
    * contact extent: the share of the pads' probe points on the object.
    """
    cos_friction = np.cos(np.arctan(FRICTION_CONE_MU))
    return float((cos_anti - cos_friction) / (1.0 - cos_friction)
                 + (1.0 - min(axis_offset / max(scale, 1e-6), 1.0)) + extent)


def _pad_extent(hull: ConvexHull, X_WT: np.ndarray, width: float) -> float:
    """Share of a 3 x 3 probe grid on each pad, 2 mm inside the contact plane, that is inside the hull."""
    x, z = np.meshgrid(_PAD_PROBE_X, _PAD_PROBE_Z)
    grid = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    half = width / 2 - 0.002
    probes_T = np.concatenate([grid + [0.0, half, 0.0], grid - [0.0, half, 0.0]])
    probes_W = probes_T @ X_WT[:3, :3].T + X_WT[:3, 3]
    inside = np.all(probes_W @ hull.equations[:, :3].T + hull.equations[:, 3] <= 1e-9, axis=1)
    return float(inside.mean())


def hull_centroid(hull: ConvexHull) -> np.ndarray:
    """(3,) volume centroid of a convex hull: the COM estimate of a uniform object."""
    c0 = hull.points[hull.vertices].mean(axis=0)
    tri = hull.points[hull.simplices]
    vol = np.abs(np.einsum("ij,ij->i", tri[:, 0] - c0, np.cross(tri[:, 1] - c0, tri[:, 2] - c0))) / 6.0
    return (vol[:, None] * (tri.sum(axis=1) + c0) / 4.0).sum(axis=0) / vol.sum()


def antipodal_grasps(cloud_W: np.ndarray, normals_W: np.ndarray, rng: np.random.Generator,
                 obstacles_W: np.ndarray | None = None, max_grasps: int = 24, n_samples: int = 200,
                 approach_limit_deg: float = 100.0, hull: ConvexHull | None = None,
                 table_clear: Callable[[np.ndarray, float], bool] = gripper_above_table) -> GraspSearch:
    """Scored, table- and object-collision-free antipodal grasps from every reachable side.

    Contacts: ``n_samples`` hull-surface samples plus ``n_samples`` observed points.  The
    partner of a contact p1 (inward direction u = -n1) is the nearest observed point within
    2.5 mm of the ray whose normal is inside the friction cone of u (an observed opposite
    face, possibly inside a concavity); failing that, the point where the ray leaves the
    convex hull (an unobserved back face), if that hull facet is inside the cone.  Each
    pair is tried from :data:`APPROACH_STEPS` directions around u (the module docstring),
    each at the first of :data:`DEPTHS` that clears the table and the obstacles.

    Args:
        cloud_W: (N, 3) object points in W (m), N >= 4 and not flat (else ValueError).
        normals_W: (N, 3) their outward unit normals.
        rng: sampling generator.
        obstacles_W: (K, 3) points the gripper must not touch (default: the cloud plus the
            hull samples; pass the hull samples minus carved free space for concave objects).
        max_grasps: kept after de-duplication.
        approach_limit_deg: keep approaches within this angle of straight down (deg).
        hull: the cloud's convex hull, if the caller has built it (default: built here).
        table_clear: ``(X_WT, opening) -> bool``, whether the gripper is clear of the table
            (default: every box above the table top; an edge grasp passes
            :meth:`fliptosee.robot.push.TableEdge.clears`, which lets boxes pass below the
            top beyond the edge).
    Returns:
        Up to ``max_grasps`` grasps sorted by :func:`grasp_quality`, with rejection counts.
    """
    cloud_W = np.asarray(cloud_W, float)
    normals_W = np.asarray(normals_W, float)
    if cloud_W.ndim != 2 or cloud_W.shape[1] != 3 or len(cloud_W) < 4 or normals_W.shape != cloud_W.shape:
        raise ValueError(f"antipodal_grasps: need an (N >= 4, 3) cloud and matching normals, "
                         f"got {cloud_W.shape} and {normals_W.shape}")
    if hull is None:
        hull = cloud_hull(cloud_W, "antipodal_grasps")
    h_points, h_normals, _ = sample_hull_surface(hull, n_samples, rng)
    pick = rng.choice(len(cloud_W), size=min(n_samples, len(cloud_W)), replace=False)
    seeds = np.concatenate([cloud_W[pick], h_points])
    seed_normals = np.concatenate([normals_W[pick], h_normals])
    if obstacles_W is None:
        obstacles_W = np.concatenate([cloud_W, h_points])
    com = hull_centroid(hull)
    scale = float(np.linalg.norm(hull.points[hull.vertices] - com, axis=1).max())
    cos_limit = np.cos(np.deg2rad(approach_limit_deg))
    cos_friction = np.cos(np.arctan(FRICTION_CONE_MU))
    down = np.array([0.0, 0.0, -1.0])
    max_width = RG6_STROKE - 2 * FINGER_CLEARANCE
    angles = 2 * np.pi * np.arange(APPROACH_STEPS) / APPROACH_STEPS
    out = GraspSearch()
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
        out.pairs += 1
        centre = 0.5 * (p1 + p2)
        # The circle of approaches perpendicular to u, from its most downward direction.
        base = down - (down @ u) * u
        if np.linalg.norm(base) < 1e-6:   # u vertical: every approach is horizontal
            base = np.cross(u, [1.0, 0.0, 0.0])
        base /= np.linalg.norm(base)
        side = np.cross(u, base)
        axis_offset = float(np.linalg.norm(np.cross(com - centre, u)))
        opening = min(width + 2 * FINGER_CLEARANCE, RG6_STROKE)
        for angle in angles:
            approach = np.cos(angle) * base + np.sin(angle) * side
            if approach @ down < cos_limit - 1e-9:
                continue
            clear_of_table = False
            for depth in DEPTHS:
                X = _frame(u, approach, centre + depth * approach)
                if not table_clear(X, opening):
                    continue
                clear_of_table = True
                if _blocked(X, opening, obstacles_W):
                    continue
                score = grasp_quality(cos_anti, axis_offset, scale, _pad_extent(hull, X, width))
                candidates.append(Grasp(X, float(width), score, np.stack([p1, p2])))
                break
            else:
                if clear_of_table:
                    out.object += 1
                else:
                    out.table += 1
    candidates.sort(key=lambda g: -g.score)
    for g in candidates:
        if all(np.linalg.norm(g.X_WT[:3, 3] - h.X_WT[:3, 3]) > 0.01
               or g.approach_W @ h.approach_W < np.cos(np.deg2rad(15))
               or abs(g.X_WT[:3, 1] @ h.X_WT[:3, 1]) < np.cos(np.deg2rad(15)) for h in out.grasps):
            out.grasps.append(g)
            if len(out.grasps) == max_grasps:
                break
    return out


def _blocked(X_WT: np.ndarray, opening: float, obstacles_W: np.ndarray, sweep: float = RETREAT_SWEEP) -> bool:
    """True if the open gripper, at the grasp or backed off along its approach by up to
    ``sweep`` (m), touches an obstacle (N, 3).

    The boxes are axis-aligned in T and the retreat is along z_T, so the swept volume of
    each box is the box stretched backwards along z_T.  Points between the fingers are the
    object being grasped; they can only meet the housing and the cross bar, which the same
    box test covers.
    """
    p_T = (obstacles_W - X_WT[:3, 3]) @ X_WT[:3, :3]
    margin = 0.002
    for c, h in gripper_boxes_T(opening):
        c_swept = c - np.array([0.0, 0.0, sweep / 2])
        h_swept = h + np.array([0.0, 0.0, sweep / 2])
        if np.any(np.all(np.abs(p_T - c_swept) <= h_swept + margin, axis=1)):
            return True
    return False
