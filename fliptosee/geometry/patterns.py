"""How a camera's cloud of one view can look: sampling patterns and sensor corruptions.

The training views are farthest-point samples of a 128-px render whose field of view fits
the object (:mod:`fliptosee.data.views`).  A user's cloud is not: a depth camera's density
follows its pixels, a voxel filter evens it on a grid, and real depth has noise, holes and
no returns at grazing angles.  This module turns one rendered view (:class:`DenseView`,
every ray hit with its surface normal; :func:`fliptosee.data.views.render_dense` renders one)
into such clouds, for measuring how the prior copes (``benchmarks/view_robustness.py``) and for
training on them (:mod:`fliptosee.data.cache`).

Samplers (``n`` points of the hits):
  * ``fps``: farthest-point sampling, as the training views (even over the surface);
  * ``pixels``: uniform over the hits, i.e. over pixels: dense where the surface faces
    the camera and is near it, sparse where it is foreshortened;
  * ``voxel``: one centroid per occupied voxel of edge ``VOXEL_FRACTION`` x the object's
    bounding radius, then ``n`` of them uniformly (repeats where fewer).

Corruptions (applied to the hits before sampling, each drawn from ``rng``):
  * ``noise``: depth noise along each ray, sigma = ``DEPTH_SIGMA_M`` x (depth / 0.5 m)^2,
    the quadratic growth of a stereo or structured-light camera;
  * ``holes``: no returns inside ``HOLES`` balls of radius ``HOLE_FRACTION`` x the
    object's bounding radius, centred on random hits (specular or dark patches);
  * ``grazing``: a hit is lost with probability rising linearly from 0 at an incidence of
    ``GRAZING_DEG[0]`` to 1 at ``GRAZING_DEG[1]`` (angle between ray and surface normal).

A pattern is ``"<sampler>"`` or ``"<corruption>+<sampler>"``, e.g. ``"holes+pixels"``.
Numpy only, so a config checks pattern names for free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fliptosee.geometry.clouds import farthest_points, voxel_down

SAMPLERS = ("fps", "pixels", "voxel")
CORRUPTIONS = ("noise", "holes", "grazing")
VOXEL_FRACTION = 0.04        # voxel edge / the object's bounding radius
DEPTH_SIGMA_M = 0.002        # depth noise at 0.5 m (m)
HOLES = 3                    # holes per view ...
HOLE_FRACTION = 0.15         # ... each of this radius / the object's bounding radius
GRAZING_DEG = (65.0, 85.0)   # incidence where returns start to drop, and where none are left
# Every constant above that shapes a pattern's cloud: view caches of patterns are keyed by it.
PATTERN_SETTINGS = {"voxel_fraction": VOXEL_FRACTION, "depth_sigma_m": DEPTH_SIGMA_M, "holes": HOLES,
                    "hole_fraction": HOLE_FRACTION, "grazing_deg": GRAZING_DEG}


@dataclass(frozen=True)
class DenseView:
    """Every ray hit of one rendered view, in W (m).

    Attributes:
        points_W: (K, 3) hits.  normals_W: (K, 3) unit outward normals of the hit triangles.
        camera_W: (3,) camera position.  radius: the object's bounding radius (m), the
            length the corruptions scale with.
    """

    points_W: np.ndarray
    normals_W: np.ndarray
    camera_W: np.ndarray
    radius: float


def check_pattern(pattern: str) -> tuple[str | None, str]:
    """(corruption or None, sampler) of a pattern name.

    Raises:
        ValueError: naming the pattern, if it is not ``sampler`` or ``corruption+sampler``.
    """
    parts = str(pattern).split("+")
    corruption, sampler = (None, parts[0]) if len(parts) == 1 else (parts[0], parts[-1])
    if len(parts) > 2 or sampler not in SAMPLERS or (corruption is not None and corruption not in CORRUPTIONS):
        raise ValueError(f"sampling pattern {pattern!r}: expected one of {SAMPLERS}, or "
                         f"<corruption>+<sampler> with a corruption of {CORRUPTIONS}")
    return corruption, sampler


def corrupt(view: DenseView, corruption: str, rng: np.random.Generator) -> np.ndarray:
    """The view's hits (K', 3) in W after one corruption (see the module docstring)."""
    p, n, cam = view.points_W, view.normals_W, view.camera_W
    if corruption == "noise":
        ray = p - cam
        depth = np.linalg.norm(ray, axis=1, keepdims=True)
        sigma = DEPTH_SIGMA_M * (depth / 0.5) ** 2
        return p + ray / depth * rng.normal(0.0, 1.0, size=depth.shape) * sigma
    if corruption == "holes":
        keep = np.ones(len(p), bool)
        for c in p[rng.choice(len(p), size=min(HOLES, len(p)), replace=False)]:
            keep &= np.linalg.norm(p - c, axis=1) > HOLE_FRACTION * view.radius
        return p[keep]
    if corruption == "grazing":
        ray = (p - cam) / np.linalg.norm(p - cam, axis=1, keepdims=True)
        incidence = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", ray, n), -1.0, 1.0)))
        lost = np.clip((incidence - GRAZING_DEG[0]) / (GRAZING_DEG[1] - GRAZING_DEG[0]), 0.0, 1.0)
        return p[rng.random(len(p)) >= lost]
    raise ValueError(f"corruption must be one of {CORRUPTIONS}, got {corruption!r}")


def sample_view(view: DenseView, pattern: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points in W of one view under ``pattern``, in random order.

    Raises:
        ValueError: a bad pattern name, or no hit left after the corruption.
    """
    corruption, sampler = check_pattern(pattern)
    points = view.points_W if corruption is None else corrupt(view, corruption, rng)
    if len(points) == 0:
        raise ValueError(f"pattern {pattern!r} left no point of the view")
    if sampler == "voxel":
        points = voxel_down(points, VOXEL_FRACTION * view.radius)
    k = len(points)
    if k < n:   # every point once, then repeats
        return points[rng.permutation(np.concatenate([np.arange(k), rng.integers(0, k, n - k)]))]
    if sampler == "fps":   # the draws of views.downsample's open3d FPS: the start, then the order
        return points[np.sort(farthest_points(points, n, rng))][rng.permutation(n)]
    return points[rng.choice(k, size=int(n), replace=False)]
