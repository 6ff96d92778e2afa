"""Exact stable-face analysis of a rigid object on a flat table.

Only the convex hull can touch a flat table.  Each hull face (coplanar hull
triangles merged) is a candidate support; it is *stable* when the centre of
mass projects inside it by at least ``margin``.  Its outward normal is then a
support normal ``n_O``: the body-frame direction that points along gravity
while the object rests on that face.

Quasi-static landing probabilities follow the classic rolling model: an
object released with gravity pointing along a random body direction d first
rests on the hull face hit by the ray from the centre of mass along d (so a
face's prior is its solid angle / 4 pi), and an unstable face tips over the
edge its centre-of-mass projection lies beyond (always to a lower face, so it
ends), until a stable face is reached.
Everything here is deterministic (no sampling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from fliptosee.geometry.rotations import unit


@dataclass(frozen=True)
class HullFace:
    """One merged face of the convex hull, in the object frame O (COM at origin).

    Attributes:
        normal_O: (3,) outward unit normal = the support normal when resting on it.
        area: m^2.
        margin: signed distance (m) from the COM projection to the face boundary
            (positive inside).
        stable: ``margin >= margin threshold``.
        probability: quasi-static landing probability (sums to 1 over stable faces).
        height: distance (m) from the COM to the face plane.
    """

    normal_O: np.ndarray
    area: float
    margin: float
    stable: bool
    probability: float
    height: float


def _triangle_solid_angles(tri: np.ndarray) -> np.ndarray:
    """Solid angles (T,) subtended at the origin by triangles (T, 3, 3) (Van Oosterom-Strackee)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb
           + np.einsum("ij,ij->i", b, c) * la)
    return np.abs(2.0 * np.arctan2(num, den))


def _merged_faces(normals: np.ndarray, areas: np.ndarray, adjacency: np.ndarray,
                  coplanar_tol_rad: float) -> list[np.ndarray]:
    """Triangle index groups of hull faces, merged by region growing.

    Seeds are taken largest triangle first; a group grows over adjacent
    triangles whose normal is within ``coplanar_tol_rad`` of the seed's normal.
    Comparing with the seed, not the neighbour, stops a group creeping round
    the rounded edges of a scanned object.

    Args:
        normals, areas: (T, 3) and (T,) of the hull triangles.  adjacency: (A, 2) pairs
            of triangles sharing an edge.
    """
    neighbours = [[] for _ in range(len(normals))]
    for i, j in adjacency.tolist():
        neighbours[i].append(j)
        neighbours[j].append(i)
    cos_tol = np.cos(coplanar_tol_rad)
    group_of = np.full(len(normals), -1)
    groups = []
    for seed in np.argsort(-areas, kind="stable"):
        if group_of[seed] >= 0:
            continue
        near = (normals @ normals[seed] >= cos_tol).tolist()
        group_of[seed] = len(groups)
        members, frontier = [seed], [seed]
        while frontier:
            f = frontier.pop()
            for g in neighbours[f]:
                if group_of[g] < 0 and near[g]:
                    group_of[g] = len(groups)
                    members.append(g)
                    frontier.append(g)
        groups.append(np.sort(members))
    return groups


class _Edges:
    """The triangle edges of a closed hull: (3T, 2) sorted vertex pairs (triangle t's are rows
    3t..3t+2), each with the group of its triangle and of the triangle across it."""

    def __init__(self, faces: np.ndarray, tri_to_group: np.ndarray, n_vertices: int):
        self.pairs = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]], axis=2).reshape(-1, 2)
        self.keys = self.pairs[:, 0] * n_vertices + self.pairs[:, 1]      # lexicographic order of pairs
        order = np.argsort(self.keys, kind="stable")
        first, second = order[0::2], order[1::2]
        if len(order) % 2 or not np.array_equal(self.keys[first], self.keys[second]):
            raise ValueError("the convex hull is not closed (an edge is not shared by two triangles)")
        across = np.empty_like(order)
        across[first], across[second] = second, first
        self.group = np.repeat(tri_to_group, 3)
        self.other = self.group[across]

    def boundaries(self, n_groups: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every group's boundary edges, grouped: group k's are rows ``start[k]:start[k + 1]``,
        sorted like ``np.unique(axis=0)``.

        Returns:
            pairs (E, 2) vertex pairs, group (E,) of each edge, other (E,) the group across
            it, start (n_groups + 1,).
        """
        sel = np.flatnonzero(self.group != self.other)
        sel = sel[np.lexsort((self.keys[sel], self.group[sel]))]
        group = self.group[sel]
        start = np.searchsorted(group, np.arange(n_groups + 1))
        return self.pairs[sel], group, self.other[sel], start


def stable_faces(vertices_O: np.ndarray, margin: float = 1e-3,
                 coplanar_tol_deg: float = 1.0) -> list[HullFace]:
    """All merged hull faces of a point set, with stability and quasi-static probabilities.

    Args:
        vertices_O: (V, 3) points in the object frame O; the centre of mass is the origin.
        margin: minimum inside distance (m) of the COM projection for a stable face.
        coplanar_tol_deg: adjacent hull triangles closer than this in normal angle are one face.
    Returns:
        Faces sorted by decreasing probability, then decreasing area.
    Raises:
        ValueError: if the points are degenerate (no 3-D hull) or the COM is outside the hull.
    """
    vertices_O = np.asarray(vertices_O, dtype=float)
    if vertices_O.ndim != 2 or vertices_O.shape[1] != 3 or len(vertices_O) < 4:
        raise ValueError(f"need (V>=4, 3) points, got shape {vertices_O.shape}")
    try:
        hull = trimesh.convex.convex_hull(vertices_O, qhull_options="QbB Pp Qt")
    except Exception as exc:  # qhull raises a bare QhullError for flat inputs
        raise ValueError(f"points have no 3-D convex hull: {exc}") from exc
    if not hull.volume > 0:  # qhull returns a zero-volume hull for flat or collinear points
        raise ValueError("points have no 3-D convex hull (zero volume: flat or collinear)")
    # Plain arrays: trimesh re-validates its cache on every attribute access.
    V, F = np.asarray(hull.vertices), np.asarray(hull.faces)
    tri_normals, tri_areas = np.asarray(hull.face_normals), np.asarray(hull.area_faces)
    # Inside a convex hull = inside every face plane; within 1e-6 of the size is on the boundary
    # (a flat cloud's hull is a slab ~1e-7 thick).
    depth = np.einsum("ij,ij->i", tri_normals, V[F[:, 0]]).min()
    if not depth > 1e-6 * np.linalg.norm(V, axis=1).max():
        raise ValueError("the centre of mass (origin) must lie inside the convex hull")

    groups = _merged_faces(tri_normals, tri_areas, np.asarray(hull.face_adjacency), np.deg2rad(coplanar_tol_deg))
    tri_to_group = np.empty(len(F), dtype=int)
    for k, g in enumerate(groups):
        tri_to_group[g] = k
    edges = _Edges(F, tri_to_group, len(V))

    solid = _triangle_solid_angles(V[F])
    n_groups = len(groups)
    areas = np.array([tri_areas[g].sum() for g in groups])
    normals = np.array([unit(tri_areas[g] @ tri_normals[g]) for g in groups])
    corners = [V[np.unique(F[g])] for g in groups]
    # Supporting plane of each merged face: its outermost vertex along the normal.
    heights = np.array([float((c @ normals[k]).max()) for k, c in enumerate(corners)])
    centroids = np.array([c.mean(axis=0) for c in corners])
    projections = heights[:, None] * normals                     # the COM projected onto each face plane
    # Every group's boundary edges at once (each face's rows start[k]:start[k + 1]).
    boundary, group, across, start = edges.boundaries(n_groups)
    a, b = V[boundary[:, 0]], V[boundary[:, 1]]
    n, p, centroid = normals[group], projections[group], centroids[group]
    # In-plane inward normal of each boundary edge.
    d = b - a
    inward = np.stack([n[:, 1] * d[:, 2] - n[:, 2] * d[:, 1], n[:, 2] * d[:, 0] - n[:, 0] * d[:, 2],
                       n[:, 0] * d[:, 1] - n[:, 1] * d[:, 0]], axis=1)            # n x (b - a)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", centroid - a, inward) < 0
    inward[flip] *= -1
    margins = np.minimum.reduceat(np.einsum("ij,ij->i", p - a, inward), start[:-1])
    tip_to = np.full(n_groups, -1)
    for k in np.flatnonzero(margins < margin):
        # Tip over the edge crossed first by the segment centroid -> p, to a lower face.
        rows = slice(start[k], start[k + 1])
        denom = inward[rows] @ (projections[k] - centroids[k])
        with np.errstate(divide="ignore", invalid="ignore"):
            t_cross = np.where(denom < 0, np.einsum("ij,ij->i", a[rows] - centroids[k], inward[rows]) / denom,
                               np.inf)
        for q in across[rows][np.argsort(t_cross, kind="stable")]:
            if heights[q] < heights[k]:
                tip_to[k] = q
                break
    stable = margins >= margin
    if not stable.any():
        raise ValueError("no stable face: every COM projection falls outside its face")

    prior = np.array([solid[g].sum() for g in groups]) / (4.0 * np.pi)
    prob = np.zeros(n_groups)
    stable_idx = np.flatnonzero(stable)
    for k in range(n_groups):
        q = k
        while not stable[q] and tip_to[q] >= 0:  # heights strictly decrease, so this ends
            q = tip_to[q]
        if not stable[q]:
            # Numerically flat neighbourhood (merged scan facets): no lower neighbour.
            # Hand the mass to the closest stable face by normal.
            q = stable_idx[np.argmax(normals[stable_idx] @ normals[q])]
        prob[q] += prior[k]
    faces = [HullFace(normals[k], float(areas[k]), float(margins[k]), bool(stable[k]),
                      float(prob[k]), float(heights[k])) for k in range(n_groups)]
    return sorted(faces, key=lambda f: (-f.probability, -f.area))


def support_area(points_O: np.ndarray, n_O: np.ndarray, tol: float = 2e-3) -> float:
    """Area (m^2) of the support polygon when resting with support normal ``n_O``.

    The support polygon is the 2-D convex hull of the points within ``tol`` of the
    supporting plane (the plane normal to ``n_O`` through the farthest point along
    it).  Unlike a merged hull face, it does not depend on how near-coplanar scan
    facets were merged, so it measures a drop mode directly.

    Args:
        points_O: (V, 3) hull (or contact) points in O.  n_O: (3,) unit support normal.
    """
    n = unit(np.asarray(n_O, dtype=float))
    points_O = np.asarray(points_O, dtype=float)
    height = points_O @ n
    touching = points_O[height >= height.max() - tol]
    if len(touching) < 3:
        return 0.0
    u = unit(np.cross(n, np.eye(3)[np.argmin(np.abs(n))]))
    uv = np.stack([touching @ u, touching @ np.cross(n, u)], axis=1)
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(uv).volume)  # in 2-D, "volume" is the area
    except QhullError:  # collinear contacts: a line support
        return 0.0


def observed_hull_faces(points: np.ndarray, margin: float = 1e-3, coplanar_tol_deg: float = 1.0) -> list[HullFace]:
    """The stable faces (probability > 0) of a point cloud's hull, its centroid standing in for the COM.

    What CHSA and the prior's hull check read from one observed view: the true COM is
    unknown, and the centroid of a partial view is biased toward the visible surfaces.

    Args:
        points: (N, 3) in any frame; faces come back in that frame.  margin,
            coplanar_tol_deg: as :func:`stable_faces` (in the cloud's length units).
    Returns:
        The faces in :func:`stable_faces` order; [] for a degenerate (flat, < 4 points) cloud.
    """
    points = np.asarray(points, dtype=float)
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # trimesh divides by a flat hull's 0 volume
            faces = stable_faces(points - points.mean(axis=0), margin, coplanar_tol_deg)
    except ValueError:  # < 4 points, flat cloud, or no stable face
        return []
    return [f for f in faces if f.stable and f.probability > 0]


def landing_probability(faces: list[HullFace], normals_O: np.ndarray, tol_rad: float,
                        exclude_O: np.ndarray | None = None) -> np.ndarray:
    """Quasi-static probability of landing on a stable face within ``tol_rad`` of each normal.

    Args:
        faces: :func:`stable_faces` of a body.  normals_O: (K, 3) unit normals.
        tol_rad: angular match radius.  exclude_O: a (3,) normal whose faces within
            ``tol_rad`` never count (e.g. the support the object rests on now).
    Returns:
        (K,) summed probabilities of the matching stable faces, in [0, 1].
    """
    normals_O = np.asarray(normals_O, dtype=float).reshape(-1, 3)
    kept = [f for f in faces if f.stable and f.probability > 0
            and (exclude_O is None or float(f.normal_O @ exclude_O) < np.cos(tol_rad))]
    if not kept:
        return np.zeros(len(normals_O))
    F = np.array([f.normal_O for f in kept])
    p = np.array([f.probability for f in kept])
    return ((normals_O @ F.T >= np.cos(tol_rad)) * p).sum(axis=1)
