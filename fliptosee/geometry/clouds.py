"""Point-cloud preparation, the one home for it: clean, resample, normalise, voxel-downsample.

Numpy only at import (no torch, pydrake, open3d or scipy), so reading and checking a cloud
costs nothing the prediction does not need.  Every other module calls these:

- :func:`clean`: drop non-finite rows and isolated far outliers (:func:`far_outliers`), and
  refuse a cloud that is not (N, 3), has too few points left or no extent.
- :func:`normalise`: zero mean, unit max radius.
- :func:`prepare_cloud`: the prior's input, cleaned, resampled to its point count in a
  seeded random order and normalised; a denser cloud is thinned by farthest points
  (:func:`farthest_points`), as the training views were made.
- :func:`voxel_down`, :func:`voxel_down_oriented`: one centroid per occupied voxel, equal to
  open3d 0.20's ``voxel_down_sample`` bit for bit and in its order (below).
- :func:`check_support_plane`: warn when the cloud does not look like an object resting on a
  table under it, e.g. a cloud with +z pointing down.
- :func:`view_normals`: PCA normals over k neighbours, oriented without a camera, the optional
  extra input channels of the prior (``TrainConfig.normals``); it imports scipy when called.
"""

from __future__ import annotations

import warnings

import numpy as np

MIN_POINTS = 32          # fewer points cannot describe a view
MAX_COORDINATE = 1e100   # beyond this, float64 sums and squares of coordinates overflow: a row counts as non-finite
OUTLIER_K = 4            # a far outlier has fewer than this many other points near it ...
OUTLIER_REACH = 32.0     # ... within this many times the cloud's median distance to the k-th neighbour
SPACING_PROBES = 32      # points the median k-th-neighbour distance is measured on
FPS_POOL = 8             # a dense cloud is first cut to this many times the points wanted, at random


def kth_neighbour_spacing(points: np.ndarray, k: int = OUTLIER_K, probes: int = SPACING_PROBES) -> float:
    """The median distance from a point to its k-th nearest other point (at a distinct place).

    Measured on ``probes`` points spread evenly through the array (every (N / probes)-th),
    against all N; duplicates of a point do not count as its neighbours.

    Args:
        points: (N, 3) finite.
    Returns:
        the median distance (the cloud's unit); inf if most probes have fewer than k
        distinct neighbours.
    """
    n = len(points)
    probe = points[np.linspace(0, n - 1, min(n, probes)).astype(np.int64)]
    best = np.full((len(probe), k), np.inf)
    chunk = max(1, (1 << 18) // len(probe))
    for i in range(0, n, chunk):
        q = points[i:i + chunk]
        d2 = sum((probe[:, a, None] - q[None, :, a]) ** 2 for a in range(3))   # (P, chunk); per axis: fast
        d2[d2 == 0] = np.inf
        best = np.partition(np.concatenate([best, d2], axis=1), k - 1, axis=1)[:, :k]
    return float(np.median(np.sqrt(best.max(axis=1))))


def _row_ids(cells: np.ndarray) -> np.ndarray:
    """(N,) int64 ids of integer rows (N, 3), equal exactly where the rows are (any range)."""
    _, x = np.unique(cells[:, 0], return_inverse=True)
    _, y = np.unique(cells[:, 1], return_inverse=True)
    _, xy = np.unique(x * (y.max() + 1) + y, return_inverse=True)
    _, z = np.unique(cells[:, 2], return_inverse=True)
    return xy.reshape(-1) * (z.max() + 1) + z.reshape(-1)


def _squeeze_gaps(values: np.ndarray) -> np.ndarray:
    """Integer coordinates with every gap wider than 2 narrowed to 2: neighbours (|a - b| <= 1)
    stay exactly the neighbours, and the range drops to at most 2 N."""
    u, inverse = np.unique(values, return_inverse=True)
    squeezed = np.concatenate([[0], np.cumsum(np.minimum(np.diff(u), 2))])
    return squeezed[inverse.reshape(-1)]


_BLOCK = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])   # (27, 3)


def _block_counts(cells: np.ndarray) -> np.ndarray:
    """(N,) the number of rows of ``cells`` (N, 3) in the 3 x 3 x 3 block of cells around each row's."""
    c = np.column_stack([_squeeze_gaps(cells[:, a]) for a in range(3)]) + 1   # offsets -1 stay >= 0
    dy, dz = int(c[:, 1].max()) + 2, int(c[:, 2].max()) + 2
    _, first, inverse, counts = np.unique(_row_ids(c), return_index=True, return_inverse=True, return_counts=True)
    cc = c[first]                                                       # (M, 3) the occupied cells
    xy = (cc[:, 0, None] + _BLOCK[None, :, 0]) * dy + cc[:, 1, None] + _BLOCK[None, :, 1]   # (M, 27)
    xy_rank = np.searchsorted(np.unique(xy), xy)                       # < 27 M: the keys below fit int64
    keys = xy_rank * dz + cc[:, 2, None] + _BLOCK[None, :, 2]
    own = keys[:, 13]                                                   # offset (0, 0, 0)
    order = np.argsort(own)
    pos = np.searchsorted(own[order], keys).clip(max=len(own) - 1)
    found = own[order][pos] == keys
    return (counts[order][pos] * found).sum(axis=1)[inverse.reshape(-1)]


def far_outliers(points: np.ndarray, k: int = OUTLIER_K, reach: float = OUTLIER_REACH) -> np.ndarray:
    """(N,) bool: the isolated far outliers of a cloud (N, 3) of finite points.

    The rule: with s the cloud's :func:`kth_neighbour_spacing` and a grid of cubes of edge
    R = ``reach`` * s, a point is an outlier when fewer than ``k`` other points lie in the
    3 x 3 x 3 block of cubes around its own.  So a point with k others within R always stays,
    and one with fewer than k others within 2 sqrt(3) R (~3.5 R) always goes: a stray
    sensor point, or a clump of up to k - 1 of them, far from the object.  Rendered views
    (1024 points, FPS) have points up to 21.6 s from their 4th neighbour (all 9 708 views
    of the evaluation: 9 108 block, 600 YCB), so each keeps every point and the committed
    results stand; denser clouds of the same objects are tighter still.

    A cloud with no spacing (fewer than k + 1 points, or mostly duplicates) has none.
    """
    out = np.zeros(len(points), dtype=bool)
    if len(points) <= k:
        return out
    s = kth_neighbour_spacing(points, k)
    if not np.isfinite(s) or s <= 0:
        return out
    low = points.min(axis=0)
    if np.all(points.max(axis=0) - low <= reach * s):   # two cells an axis at most: one block holds all
        return out
    cells = np.floor(np.minimum((points - low) / (reach * s), 2.0 ** 40)).astype(np.int64)
    return _block_counts(cells) - 1 < k


def clean(points: np.ndarray) -> np.ndarray:
    """Validate a cloud and drop its non-finite rows and :func:`far_outliers`.

    A row is non-finite with a NaN or an infinite coordinate, or one beyond
    :data:`MAX_COORDINATE` in magnitude (garbage in any unit, and it would overflow).

    Args:
        points: (N, 3) array-like of real numbers.
    Returns:
        (N', 3) float64, the kept rows in their order (all of them for a clean cloud).
    Raises:
        ValueError: not (N, 3) real numbers, fewer than :data:`MIN_POINTS` points kept, or
            all of them at one place.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"a point cloud must have shape (N, 3), got {points.shape}")
    try:
        if points.dtype.kind not in "iufO":   # integers, floats, or objects that convert to them
            raise TypeError
        points = points.astype(np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"a point cloud holds real coordinates, got dtype {points.dtype}") from None
    with np.errstate(invalid="ignore"):
        finite = points[np.all(np.abs(points) <= MAX_COORDINATE, axis=1)]   # False for NaN and inf
    kept = finite[~far_outliers(finite)] if len(finite) >= MIN_POINTS else finite
    if len(kept) < MIN_POINTS:
        raise ValueError(f"need at least {MIN_POINTS} finite points, got {len(kept)} (of {len(points)}; "
                         f"NaN/inf rows and isolated far outliers are dropped)")
    if np.all(kept == kept[0]):
        raise ValueError("all points are identical: the cloud has no extent")
    return kept


def normalise(points_W: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Zero-mean, unit-max-radius copy of (N, 3) points in W.

    Returns:
        points_C (N, 3), centroid_W (3,) in m, scale (m per unit): p_C = (p_W - centroid_W) / scale.
    Raises:
        ValueError: the points have no extent (max radius <= 1e-12).
    """
    centroid_W = points_W.mean(axis=0)
    scale = float(np.linalg.norm(points_W - centroid_W, axis=1).max())
    if not scale > 1e-12:
        raise ValueError("all points are identical: the cloud has no extent")
    return (points_W - centroid_W) / scale, centroid_W, scale


def farthest_points(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) indices of farthest-point sampling from an ``rng``-chosen start, in the order taken.

    Each next point is the one farthest (squared Euclidean distance) from those taken; ties go
    to the lowest index.  ``points``: (N, 3) with N >= n.
    """
    x, y, z = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
    idx = np.empty(int(n), dtype=np.int64)
    idx[0] = rng.integers(len(x))
    d2 = np.full(len(x), np.inf)
    t, u = np.empty_like(x), np.empty_like(x)
    for i in range(int(n)):
        if i:
            idx[i] = int(np.argmax(d2))
        j = idx[i]
        np.subtract(x, x[j], out=t)
        np.multiply(t, t, out=t)
        np.subtract(y, y[j], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.subtract(z, z[j], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.minimum(d2, t, out=d2)
    return idx


def prepare_cloud(points: np.ndarray, n_points: int, seed: int = 0, keep_order: bool = False) -> np.ndarray:
    """Validate, :func:`clean`, resample and :func:`normalise` one cloud, in a seeded random order.

    A cloud with more than ``n_points`` points is thinned as the training views were: by
    farthest points (:func:`farthest_points`, after a random cut to ``FPS_POOL`` x
    ``n_points`` where it is denser still), which evens out a depth camera's density (dense
    where the surface faces the camera, sparse where it is foreshortened) into the training
    views' density.  On 9 Block ID objects' 2 656 rendered views the committed prior scored
    97.1 % Success@1 so, against 96.8 % on uniform subsamples (``benchmarks/view_robustness.py``,
    ``results/view_robustness_blocks.json``): within the noise there, but what it was trained on.

    The order matters: the encoder's ball query takes the *first* neighbours by index
    and its FPS starts at index 0, and the training clouds come in random order.  A
    raster-ordered cloud (a depth camera's) fed as is biases both; on dense rendered
    val views the Success@1 proxy fell from 0.89 to 0.72 (``benchmarks/point_order.py``).
    So the points are put in a random order drawn from ``seed`` (a permutation of the
    input order: turning the cloud about z keeps the proposals exactly equivariant).

    Args:
        points: (N, 3) array-like.  n_points: output size.  seed: resampling and order seed.
        keep_order: keep the input order (after the subsampling) instead, for clouds
            already sampled as the training views are (FPS, random order), e.g. the
            evaluation's views.
    Returns:
        (n_points, 3) float32, zero mean, max radius 1.
    Raises:
        ValueError: see :func:`clean`.
    """
    kept = clean(points)
    rng = np.random.default_rng(seed)
    if len(kept) == n_points:
        idx = rng.choice(n_points, n_points, replace=False)       # a random order
        idx = np.sort(idx) if keep_order else idx
    elif len(kept) > n_points:
        pool = np.arange(len(kept))
        if len(kept) > FPS_POOL * n_points:
            pool = np.sort(rng.choice(len(kept), FPS_POOL * n_points, replace=False))
        idx = pool[farthest_points(kept[pool], n_points, rng)]
        idx = np.sort(idx) if keep_order else rng.permutation(idx)
    else:  # keep every point once, then repeat random ones
        idx = np.concatenate([np.arange(len(kept)), rng.choice(len(kept), n_points - len(kept))])
        idx = idx if keep_order else rng.permutation(idx)
    return normalise(kept[idx])[0].astype(np.float32)


NORMALS_K = 16           # neighbours (the point itself included) a view normal is fitted to
NORMALS_TIE = 1e-9       # |n . d| / radius at or below this leaves the orientation to the next rule


def view_normals(points: np.ndarray, k: int = NORMALS_K, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Unit surface normals of a cloud: PCA over each point's k nearest points, then oriented.

    The normal n_i is the eigenvector of the smallest eigenvalue of the covariance of the k
    nearest points (:class:`scipy.spatial.cKDTree`, the point itself included), so points on
    a plane get its normal exactly and a smooth surface its normal up to O(spacing / radius
    of curvature).  Its sign:

    - ``viewpoint`` given (a camera position, the cloud's frame): towards it,
      n_i . (viewpoint - p_i) >= 0, as a single depth view's normals face its camera.
    - ``viewpoint`` None, the prior's convention (training and prediction alike; a user's
      cloud carries no camera pose, so the training views' known cameras are not used either):
      outward from o = centroid - r e_z, r the cloud's max radius about its centroid,
      n_i . (p_i - o) >= 0.  The cameras look down on an object resting on a table, so a
      face seen from above points up, and a side wall points away from the centroid
      horizontally.  Wrong, consistently, for concave parts (the inner walls of an L's notch
      point inward) and for undersides.  It needs no camera, and turns with the cloud: a
      yaw about z (or a mirror through a vertical plane) of the cloud maps its normals alike.

    Where |n_i . d_i| <= :data:`NORMALS_TIE` r (d_i the vector above; the point's tangent plane
    passes through o or the viewpoint, e.g. a vertical plane cloud), the first of n_z, n_x, n_y
    that is not ~0 is made positive instead.

    Args:
        points: (N, 3) finite, N >= 3.  k: neighbours, >= 3 (at most N are used).
        viewpoint: (3,) or None.
    Returns:
        (N, 3) float64 unit normals, deterministic; permuting the points permutes them (up
        to neighbour ties at the k-th distance).
    Raises:
        ValueError: not (N >= 3, 3), or k < 3.
    """
    from scipy.spatial import cKDTree   # scipy only here: this module loads numpy alone

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"view_normals needs an (N >= 3, 3) cloud, got shape {p.shape}")
    if isinstance(k, bool) or int(k) != k or k < 3:
        raise ValueError(f"view_normals: k must be an integer >= 3, got {k!r}")
    k = min(int(k), len(p))
    _, near = cKDTree(p).query(p, k)                                   # (N, k)
    q = p[near] - p[near].mean(axis=1, keepdims=True)                  # (N, k, 3)
    n = np.linalg.eigh(np.einsum("nki,nkj->nij", q, q))[1][:, :, 0]    # ascending: the smallest's
    centroid = p.mean(axis=0)
    r = float(np.linalg.norm(p - centroid, axis=1).max())
    d = p - (centroid - [0.0, 0.0, r]) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64) - p
    keys = np.column_stack([np.einsum("ni,ni->n", n, d) / max(r, 1e-300), n[:, 2], n[:, 0], n[:, 1]])
    first = (np.abs(keys) > NORMALS_TIE).argmax(axis=1)                # the first decisive rule (0: none is)
    sign = np.where(keys[np.arange(len(p)), first] < 0, -1.0, 1.0)
    return n * sign[:, None]


SUPPORT_POINTS = 1024    # the support-plane check looks at this many points spread through the cloud
SUPPORT_BAND = 0.5       # bottom / top: within this many spacings of the lowest / highest z
SUPPORT_REACH = 3.0      # a point is inside a face with other face points within this many spacings all round
SUPPORT_INSIDE = 0.02    # warn from this fraction of the points inside a bottom face ...
SUPPORT_FLAT = 0.25      # ... unless height < this fraction of the largest horizontal extent


def _inside_face(xy: np.ndarray, reach: float) -> np.ndarray:
    """(B,) bool: points (B, 2) with another point within ``reach`` in each quadrant around them."""
    dx, dy = xy[None, :, 0] - xy[:, None, 0], xy[None, :, 1] - xy[:, None, 1]   # (B, B): from i to j
    d2 = dx * dx + dy * dy
    near = (d2 > 0) & (d2 <= reach * reach)
    right, up = dx >= 0, dy >= 0
    return np.all([(near & (right == r) & (up == u)).any(axis=1) for r in (False, True) for u in (False, True)],
                  axis=0)


def support_plane_problem(points: np.ndarray) -> str | None:
    """Why a cloud (N, 3) of finite points does not look like one resting on a table under it, or None.

    A camera sees an object on a table from above the table, so no face can be seen at the
    cloud's bottom: the points there are the lower rims of its sides.  A face seen there
    means the cloud is upside down (+z pointing down) or the table is not under it.  The
    rule, on :data:`SUPPORT_POINTS` points spread through the cloud, s their
    :func:`kth_neighbour_spacing`: the bottom (top) points lie within s / 2 of the lowest
    (highest) z; a point is inside a face when the face's other points reach within 3 s of
    it in each quadrant of the xy plane.  The problem is at least 2 % of the points inside
    a bottom face and more than twice as many as inside a top face.  A flat cloud (height
    below 1/4 of its largest horizontal extent) passes: its top and bottom cannot be told
    apart.  On the evaluation's rendered views: none of the 9 108 block views and 4 of the
    600 YCB views (the bowl's: its floor lies within s / 2 of the table) have it; upside
    down, 38-50 % do (of 3 636 of them; the others see no top face, so show no floor).
    """
    if len(points) > SUPPORT_POINTS:
        points = points[np.linspace(0, len(points) - 1, SUPPORT_POINTS).astype(np.int64)]
    height = float(np.ptp(points[:, 2]))
    if height < SUPPORT_FLAT * float(np.ptp(points[:, :2], axis=0).max()):
        return None
    s = kth_neighbour_spacing(points)
    if not np.isfinite(s):
        return None
    z = points[:, 2]
    bottom = _inside_face(points[z <= z.min() + SUPPORT_BAND * s, :2], SUPPORT_REACH * s).sum() / len(points)
    if bottom < SUPPORT_INSIDE:   # the common case: only a rim at the bottom
        return None
    top = _inside_face(points[z >= z.max() - SUPPORT_BAND * s, :2], SUPPORT_REACH * s).sum() / len(points)
    if bottom <= 2 * top:
        return None
    return (f"a face is seen at the bottom of the cloud ({100 * bottom:.0f} % of its points; {100 * top:.0f} % "
            f"at the top), which a camera above the table cannot see: is +z pointing down? The prior assumes "
            f"+z against gravity, the table under the object")


def check_support_plane(points: np.ndarray, name: str = "the cloud") -> None:
    """Warn (``UserWarning``, naming ``name``) when :func:`support_plane_problem` finds one."""
    problem = support_plane_problem(np.asarray(points, dtype=np.float64))
    if problem is not None:
        warnings.warn(f"{name}: {problem}", stacklevel=2)


# libstdc++'s std::unordered_map bucket counts as it grows (the first above twice the last in
# its prime table, from 13 for the first insert, max load factor 1): what orders open3d's output.
_BUCKETS = (13, 29, 59, 127, 257, 541, 1109, 2357, 5087, 10273, 20753, 42043, 85229, 172933, 351061, 712697,
            1447153, 2938679)


def _voxel_hash(cells: np.ndarray) -> np.ndarray:
    """open3d's ``hash_eigen`` of integer voxel indices (M, 3): boost's hash_combine, mod 2^64."""
    h = np.zeros(len(cells), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for a in range(3):
            h ^= cells[:, a].astype(np.uint64) + np.uint64(0x9E3779B9) + (h << np.uint64(6)) + (h >> np.uint64(2))
    return h


def _unordered_map_order(h: np.ndarray) -> np.ndarray:
    """The iteration order of a libstdc++ unordered_map after inserting distinct keys of hashes
    ``h`` (M,) in turn: (M,) insertion indices.

    A new key goes to the front of its bucket's run of the map's one linked list, or starts a
    run at the list's front; a rehash re-threads the list in its order by the same rule.  So
    between rehashes the list is the last one followed by the new keys, sorted by the first
    time its bucket appears (latest first), then by time (latest first).  Past the last
    bucket count listed (2 938 679 voxels) the order is no longer open3d's.
    """
    n = len(h)
    order, start = np.zeros(0, dtype=np.int64), 0
    for i, buckets in enumerate(_BUCKETS):
        end = n if i == len(_BUCKETS) - 1 else min(n, buckets)
        seq = np.concatenate([order, np.arange(start, end)])
        _, first, inverse = np.unique(h[seq] % np.uint64(buckets), return_index=True, return_inverse=True)
        order = seq[np.lexsort((-np.arange(len(seq)), -first[inverse.reshape(-1)]))]
        start = end
        if end == n:
            break
    return order


def _voxel_groups(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel of each point (N,) numbered in open3d's output order, and each voxel's point count (M,).

    The voxel grid is open3d's: indices floor((p - (min - voxel / 2)) / voxel).
    """
    if not voxel > 0:
        raise ValueError(f"voxel must be > 0, got {voxel!r}")
    cells = np.floor((points - (points.min(axis=0) - voxel * 0.5)) / voxel).astype(np.int64)
    _, first, inverse = np.unique(_row_ids(cells), return_index=True, return_inverse=True)
    inserted = np.argsort(first)                          # voxels in the order their first point comes
    out = np.empty(len(first), dtype=np.int64)
    out[inserted[_unordered_map_order(_voxel_hash(cells[first[inserted]]))]] = np.arange(len(first))
    group = out[inverse.reshape(-1)]
    return group, np.bincount(group).astype(np.float64)


def _group_mean(values: np.ndarray, group: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(M, 3) per-voxel means, summed in point order as open3d does, then divided by the count."""
    return np.column_stack([np.bincount(group, weights=values[:, a], minlength=len(counts))
                            for a in range(3)]) / counts[:, None]


def voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel-grid downsampling (one centroid per occupied voxel), (M, 3) float64.

    Bit for bit what open3d 0.20's ``PointCloud.voxel_down_sample`` returns, in its order
    (that of its std::unordered_map of voxels; ``tests/test_clouds.py`` checks both against
    open3d), so clouds downsampled before this moved here prepare and rank the same.

    Args:
        points: (N, 3), N >= 1.  voxel: edge (the points' unit), > 0.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros((0, 3))
    group, counts = _voxel_groups(points, voxel)
    return _group_mean(points, group, counts)


def voxel_down_oriented(points: np.ndarray, normals: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`voxel_down` carrying normals: (M, 3) the same points, (M, 3) unit mean normals.

    A voxel's normal is the renormalised mean of its points' unit normals (a voxel whose
    normals cancel, e.g. on a wall thinner than ``voxel``, keeps a near-arbitrary one).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    group, counts = _voxel_groups(points, voxel)
    mean = _group_mean(n, group, counts)
    return _group_mean(points, group, counts), mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
