"""Single-view partial point clouds of an object resting on a table.

Scene.  The object rests on the table plane z = 0 of world W with rotation
``R_WO``; :func:`resting_position_W` translates it so its lowest vertex touches
z = 0 and its centre of mass (the origin of O) lies above the world origin.

Cameras.  ``camera_positions`` puts ``n`` cameras on a spherical Fibonacci
lattice over the upper hemisphere (z > 0), ``radius`` metres from the object's
centre of mass ``p_WO`` (the COM rather than the bounding-box centre, because
O's bounding sphere, ``RigidObject.scale``, is centred there).  Every camera K
looks at ``p_WO``.

Rendering.  A square pinhole camera of ``resolution`` x ``resolution`` pixels
whose half field of view is the half-angle of the cone tangent to the COM-centred
bounding sphere (times 1.02), so the whole object is in view from every camera
at any object size.  Rays are cast at the mesh alone with open3d's
``RaycastingScene`` (the table is not rendered, so every hit is an object point),
and only first hits on front-facing triangles (ray . face normal < 0) are kept.

Observation frame C.  C is world-aligned (``R_WC = I``, +z against gravity) with
its origin at the centroid of the sampled points, and lengths divided by
``scale``, the largest centred point radius: ``p_C = (p_W - centroid_W) / scale``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from fliptosee.geometry.clouds import normalise
from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.patterns import DenseView
from fliptosee.geometry.rotations import fibonacci_sphere, rot_z

N_VIEWS = 32
CAMERA_RADIUS = 0.5  # m, camera distance from the object's centre of mass
RESOLUTION = 128     # pixels per side; see module docstring for the field of view
MIN_HITS = 64        # fewer ray hits than this cannot describe a view: raise
_FOV_MARGIN = 1.02   # widen the tangent cone slightly so silhouette pixels are not clipped
# Every constant above that shapes a default observation: view caches are keyed by it.
RENDER_SETTINGS = {"n_views": N_VIEWS, "camera_radius": CAMERA_RADIUS, "resolution": RESOLUTION,
                   "min_hits": MIN_HITS, "fov_margin": _FOV_MARGIN, "method": "fps"}


def camera_positions(n: int = N_VIEWS, radius: float = CAMERA_RADIUS) -> np.ndarray:
    """Camera positions on the upper hemisphere, relative to the look-at centre.

    The first ``n`` points of a ``2n``-point spherical Fibonacci lattice are
    exactly a hemispherical Fibonacci lattice: z_i = 1 - (i + 1/2)/n in (0, 1).

    Returns:
        (n, 3) offsets in W (m), each of norm ``radius``; index 0 is near the zenith.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n}")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    return radius * fibonacci_sphere(2 * int(n))[: int(n)]


def _eval_view_indices(n: int = N_VIEWS, elevation_deg: float = 45.0) -> tuple[int, ...]:
    """Lattice indices nearest to azimuths 0, 90, 180, 270 deg (about +z, from +x) at ``elevation_deg``."""
    d = camera_positions(n, 1.0)
    el = np.radians(elevation_deg)
    targets = [np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
               for a in np.radians([0.0, 90.0, 180.0, 270.0])]
    return tuple(int(np.argmax(d @ t)) for t in targets)


# Four fixed evaluation views per placement: the lattice cameras nearest to mid
# elevation (45 deg) at azimuths 0/90/180/270 deg.  For the 32-view lattice these
# are (10, 8, 6, 12), at (azimuth, elevation) ~ (4, 42), (89, 47), (174, 53), (279, 38) deg.
EVAL_VIEWS: tuple[int, ...] = _eval_view_indices()


@dataclass(frozen=True)
class Observation:
    """One normalised partial view.

    Attributes:
        points_C: (N, 3) points in the observation frame C (dimensionless, zero
            mean, max radius 1).
        centroid_W: (3,) origin of C in W (m).
        scale: metres per unit of C.
        camera_W: (3,) camera position p_WK in W (m).
    """

    points_C: np.ndarray
    centroid_W: np.ndarray
    scale: float
    camera_W: np.ndarray

    def to_W(self, p_C: np.ndarray) -> np.ndarray:
        """Map (..., 3) points in C back to W (m); C is world-aligned, so no rotation."""
        return np.asarray(p_C) * self.scale + self.centroid_W


def _check_rotation(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"R_WO must be a (3, 3) proper rotation, got {R!r}")
    return R


def resting_position_W(obj: RigidObject, R_WO: np.ndarray) -> np.ndarray:
    """p_WO (3,): COM above the world origin, lowest vertex at z = 0 (m)."""
    v_W = np.asarray(obj.mesh_O.vertices) @ _check_rotation(R_WO).T
    return np.array([0.0, 0.0, -v_W[:, 2].min()])


def _pinhole_rays_W(p_WK: np.ndarray, p_Wtarget: np.ndarray, half_fov: float,
                    resolution: int) -> np.ndarray:
    """Unit ray directions (resolution**2, 3) in W through the pixel centres of a look-at camera."""
    f = p_Wtarget - p_WK
    f = f / np.linalg.norm(f)
    helper = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    right = np.cross(f, helper)
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    s = np.tan(half_fov) * ((np.arange(resolution) + 0.5) * (2.0 / resolution) - 1.0)
    u, v = np.meshgrid(s, s, indexing="xy")
    d = f + u.reshape(-1, 1) * right + v.reshape(-1, 1) * up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def render_points_W(obj: RigidObject, R_WO: np.ndarray, p_WK: np.ndarray,
                    resolution: int = RESOLUTION) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the resting object from a camera at ``p_WK`` aimed at its COM.

    Args:
        obj: the object; R_WO: (3, 3) its resting rotation; p_WK: (3,) camera position in W (m).
        resolution: pixels per side of the square image.
    Returns:
        points_W: (K, 3) first hits on front-facing triangles, in W (m), K <= resolution**2.
        face_ids: (K,) index of the hit triangle in ``obj.mesh_O.faces``.
    Raises:
        ValueError: if the camera is inside the object's bounding sphere or args are malformed.
    """
    R_WO = _check_rotation(R_WO)
    p_WK = np.asarray(p_WK, dtype=float).reshape(3)
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution}")
    p_WO = resting_position_W(obj, R_WO)
    dist = np.linalg.norm(p_WK - p_WO)
    if dist <= obj.scale:
        raise ValueError(f"camera at distance {dist:.4f} m is inside the bounding sphere "
                         f"(radius {obj.scale:.4f} m) of {obj.name}")
    half_fov = min(np.arcsin(obj.scale / dist) * _FOV_MARGIN, np.radians(80.0))
    d_W = _pinhole_rays_W(p_WK, p_WO, half_fov, int(resolution))

    mesh = obj.mesh_O
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((np.asarray(mesh.vertices) @ R_WO.T + p_WO).astype(np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    rays = np.hstack([np.broadcast_to(p_WK, d_W.shape), d_W]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(float)
    face_ids = hit["primitive_ids"].numpy().astype(np.int64)
    ok = np.isfinite(t)
    # Front-facing only: a closed mesh seen from outside is always hit on a front face
    # first, so this only discards numerically grazing or degenerate hits.
    n_W = np.asarray(mesh.face_normals)[face_ids[ok]] @ R_WO.T
    front = np.einsum("ij,ij->i", d_W[ok], n_W) < 0.0
    idx = np.flatnonzero(ok)[front]
    return p_WK + t[idx, None] * d_W[idx], face_ids[idx]


def render_dense(obj: RigidObject, R_WO: np.ndarray, p_WK: np.ndarray, resolution: int = RESOLUTION) -> DenseView:
    """Every hit of :func:`render_points_W` with its triangle's outward normal, for the sampling
    patterns of :mod:`fliptosee.geometry.patterns`."""
    R_WO = _check_rotation(R_WO)
    points_W, face_ids = render_points_W(obj, R_WO, p_WK, resolution)
    normals_W = np.asarray(obj.mesh_O.face_normals)[face_ids] @ R_WO.T
    return DenseView(points_W, normals_W, np.asarray(p_WK, float), float(obj.scale))


def lattice_view(obj: RigidObject, R_WO: np.ndarray, view_index: int) -> DenseView:
    """:func:`render_dense` from lattice camera ``view_index``, aimed as :func:`observe` aims it."""
    return render_dense(obj, R_WO, resting_position_W(obj, R_WO) + camera_positions()[int(view_index)])


def farthest_point_sample_naive(points: np.ndarray, n: int, start: int) -> np.ndarray:
    """Reference farthest point sampling (looped numpy; slow). Returns (n,) indices into (K, 3) points."""
    idx = [int(start)]
    d2 = np.sum((points - points[start]) ** 2, axis=1)
    for _ in range(n - 1):
        idx.append(int(np.argmax(d2)))
        d2 = np.minimum(d2, np.sum((points - points[idx[-1]]) ** 2, axis=1))
    return np.array(idx)


def downsample(points: np.ndarray, n: int, rng: np.random.Generator, method: str = "fps") -> np.ndarray:
    """Pick ``n`` of the (K, 3) ``points``.

    ``"fps"``: farthest point sampling (open3d, C++) from an rng-chosen start;
    it evens out the perspective and foreshortening density of ray hits.
    ``"random"``: uniform choice without replacement.  If K < n, every point is
    kept once and the n - K extra points are drawn uniformly with replacement.

    Returns:
        (n, 3) points in random order (never the raster order of the hits).
    """
    points = np.asarray(points, dtype=float)
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n}")
    if method not in ("fps", "random"):
        raise ValueError(f"method must be 'fps' or 'random', got {method!r}")
    k = len(points)
    if k < n:
        return points[rng.permutation(np.concatenate([np.arange(k), rng.integers(0, k, n - k)]))]
    if method == "random":
        return points[rng.choice(k, size=int(n), replace=False)]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    picked = np.asarray(cloud.farthest_point_down_sample(int(n), int(rng.integers(k))).points)
    return picked[rng.permutation(len(picked))]  # open3d returns them in input (raster) order


def observe(obj: RigidObject, R_WO: np.ndarray, view_index: int, n_points: int = 1024,
            rng: np.random.Generator | None = None, *, resolution: int = RESOLUTION,
            min_hits: int = MIN_HITS, method: str = RENDER_SETTINGS["method"]) -> Observation:
    """Render lattice view ``view_index`` of the object resting with ``R_WO``, sample and normalise.

    Args:
        obj: the object.  R_WO: (3, 3) resting rotation.  view_index: in [0, N_VIEWS).
        n_points: N, points per observation.  rng: required; seeds the downsampling.
        resolution, method: see :func:`render_points_W` and :func:`downsample`.
        min_hits: raise if the view yields fewer ray hits than this.
    Returns:
        an :class:`Observation` with points_C (N, 3).
    Raises:
        ValueError: on a bad view index, rotation, rng or too few hits.
    """
    if rng is None:
        raise ValueError("rng (np.random.Generator) is required")
    if int(view_index) != view_index or not 0 <= view_index < N_VIEWS:
        raise ValueError(f"view_index must be an integer in [0, {N_VIEWS}), got {view_index}")
    p_WK = resting_position_W(obj, R_WO) + camera_positions()[int(view_index)]
    points_W, _ = render_points_W(obj, R_WO, p_WK, resolution)
    if len(points_W) < min_hits:
        raise ValueError(f"view {view_index} of {obj.name} has {len(points_W)} ray hits, "
                         f"fewer than min_hits={min_hits} (raise resolution)")
    points_C, centroid_W, scale = normalise(downsample(points_W, n_points, rng, method))
    return Observation(points_C=points_C, centroid_W=centroid_W, scale=scale, camera_W=p_WK)


def augment(points_C: np.ndarray, normals_C: np.ndarray, rng: np.random.Generator,
            jitter_sigma: float = 0.01, rotate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Training augmentation: one random yaw about gravity for points and normals, then point jitter.

    The rotation R = rot_z(theta), theta ~ U[0, 2 pi), maps C to a yawed copy of
    C, still world-aligned in z, so support-normal targets stay consistent:
    p' = R p + e, n' = R n, with e ~ N(0, jitter_sigma^2 I) (units of C, i.e.
    fractions of the view's max radius; not clipped).  Normals are not jittered.

    Args:
        points_C: (N, 3).  normals_C: (T, 3) target normals in C.
    Returns:
        new (N, 3) points and (T, 3) normals.
    """
    points_C = np.asarray(points_C, dtype=float)
    normals_C = np.asarray(normals_C, dtype=float)
    if points_C.ndim != 2 or points_C.shape[1] != 3 or normals_C.ndim != 2 or normals_C.shape[1] != 3:
        raise ValueError(f"points_C and normals_C must be (N, 3) and (T, 3), got "
                         f"{points_C.shape} and {normals_C.shape}")
    if not jitter_sigma >= 0:
        raise ValueError(f"jitter_sigma must be >= 0, got {jitter_sigma}")
    R = rot_z(rng.uniform(0.0, 2.0 * np.pi)) if rotate else np.eye(3)
    jitter = rng.normal(0.0, jitter_sigma, size=points_C.shape) if jitter_sigma > 0 else 0.0
    return points_C @ R.T + jitter, normals_C @ R.T
