"""Tests for fliptosee.data.views: camera lattice, ray-cast partial views, normalisation, augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fliptosee.data import views
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import angle_between, resting_rotation, rot_z, unit

EDGE = 0.04
# open3d casts rays in float32: at ~0.5 m range one float32 ulp is ~3e-8 m, so hits lie
# within ~1e-7 m of the true surface; 1e-5 m leaves ample margin and is still 4000x
# smaller than the 40 mm voxel edge, so a point on a wrong face could not pass.
SURFACE_TOL = 1e-5


@pytest.fixture(scope="module")
def box():
    """2x1x1 polycube: a 0.08 x 0.04 x 0.04 m cuboid with its COM at the origin of O."""
    return polycube_object(np.array([[0, 0, 0], [1, 0, 0]]), EDGE, 500.0, "box211")


@pytest.fixture(scope="module")
def ell():
    """Non-convex L polycube, so self-occlusion is possible."""
    return polycube_object(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 1]]),
                           EDGE, 500.0, "ell")


def mesh_W(obj, R_WO):
    m = obj.mesh_O.copy()
    T = np.eye(4)
    T[:3, :3] = R_WO
    T[:3, 3] = views.resting_position_W(obj, R_WO)
    m.apply_transform(T)
    return m


# ---------------------------------------------------------------- cameras
def test_lattice_on_upper_hemisphere():
    p = views.camera_positions(32, 0.5)
    assert p.shape == (32, 3)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 0.5, atol=1e-12)
    assert np.all(p[:, 2] > 0)
    # Closed form of the hemispherical Fibonacci lattice: equal-area bands in z.
    np.testing.assert_allclose(p[:, 2] / 0.5, 1 - (np.arange(32) + 0.5) / 32, atol=1e-12)
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(32)
    assert d.min() > 0.05  # 32 distinct, well-spread points (spacing ~ sqrt(2 pi r^2 / 32) = 0.22 m)


def test_eval_views_spread():
    assert len(views.EVAL_VIEWS) == 4 and len(set(views.EVAL_VIEWS)) == 4
    d = views.camera_positions()[list(views.EVAL_VIEWS)]
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360
    el = np.degrees(np.arcsin(d[:, 2] / 0.5))
    gaps = np.diff(np.append(az, az[0] + 360))
    # The lattice's azimuth steps are ~137.5 deg and its elevation bands a few deg, so
    # the nearest points miss the 90 deg targets by up to ~15 deg.
    np.testing.assert_allclose(gaps, 90, atol=20)
    assert np.all((el > 30) & (el < 60))


def test_resting_position(ell):
    R_WO = resting_rotation(unit(np.array([1.0, 0.0, 0.0])))
    p_WO = views.resting_position_W(ell, R_WO)
    v_W = np.asarray(ell.mesh_O.vertices) @ R_WO.T + p_WO
    assert abs(v_W[:, 2].min()) < 1e-12
    np.testing.assert_allclose(p_WO[:2], 0.0)


# ---------------------------------------------------------------- rendering
@pytest.mark.parametrize("view", [0, 8, 20, 31])
def test_box_points_on_surface(box, view):
    """Closed form: a point on a cuboid is inside it and on at least one of its planes."""
    R_WO = resting_rotation(np.array([1.0, 0.0, 0.0]))  # stood on its small end
    p_WO = views.resting_position_W(box, R_WO)
    pts_W, _ = views.render_points_W(box, R_WO, p_WO + views.camera_positions()[view])
    assert len(pts_W) > 1000
    half = np.array([EDGE, EDGE / 2, EDGE / 2])
    p_O = (pts_W - p_WO) @ R_WO  # R_WO^T (p_W - p_WO), row-wise
    gap = half - np.abs(p_O)
    assert np.all(gap > -SURFACE_TOL)
    assert np.all(gap.min(axis=1) < SURFACE_TOL)
    assert np.all(pts_W[:, 2] > -SURFACE_TOL)  # above the table


def test_box_from_above_sees_only_top(box):
    R_WO = np.eye(3)  # lying flat, 0.04 m tall
    p_WO = views.resting_position_W(box, R_WO)
    pts_W, _ = views.render_points_W(box, R_WO, p_WO + [0.0, 0.0, 0.5])
    np.testing.assert_allclose(pts_W[:, 2], EDGE, atol=SURFACE_TOL)  # no bottom or side points
    # The whole top face (0.08 x 0.04 m) is in view, corner to corner.
    np.testing.assert_allclose(pts_W[:, :2].min(axis=0), [-EDGE, -EDGE / 2], atol=2e-3)
    np.testing.assert_allclose(pts_W[:, :2].max(axis=0), [EDGE, EDGE / 2], atol=2e-3)


def test_box_from_side_sees_only_near_face(box):
    R_WO = np.eye(3)
    p_WO = views.resting_position_W(box, R_WO)
    pts_W, _ = views.render_points_W(box, R_WO, p_WO + [0.5, 0.0, 0.0])
    np.testing.assert_allclose(pts_W[:, 0], EDGE, atol=SURFACE_TOL)  # the +x end only


@pytest.mark.parametrize("view", [1, 9, 25])
def test_ell_points_visible(ell, view):
    """On the mesh, on faces turned to the camera, and the first surface along the camera ray."""
    R_WO = resting_rotation(np.array([0.0, -1.0, 0.0]))
    p_WO = views.resting_position_W(ell, R_WO)
    p_WK = p_WO + views.camera_positions()[view]
    pts_W, face_ids = views.render_points_W(ell, R_WO, p_WK)
    m_W = mesh_W(ell, R_WO)
    _, dist, _ = trimesh.proximity.closest_point(m_W, pts_W)
    assert dist.max() < SURFACE_TOL
    facing = np.einsum("ij,ij->i", m_W.face_normals[face_ids], pts_W - p_WK)
    assert np.all(facing < 0)
    # Independent visibility check with trimesh's own ray caster on a subset.
    sub = pts_W[:: max(1, len(pts_W) // 200)]
    dirs = unit(sub - p_WK)
    loc, ray_idx, _ = m_W.ray.intersects_location(np.broadcast_to(p_WK, dirs.shape), dirs,
                                                  multiple_hits=True)
    first = np.full(len(sub), np.inf)
    np.minimum.at(first, ray_idx, np.linalg.norm(loc - p_WK, axis=1))
    # 1e-6 m: trimesh's float64 intersections vs open3d's float32 ones (see SURFACE_TOL).
    assert np.all(np.linalg.norm(sub - p_WK, axis=1) < first + 1e-6)


# ---------------------------------------------------------------- sampling and normalisation
def test_observe_normalised_and_maps_back(ell):
    R_WO = resting_rotation(np.array([0.0, 0.0, -1.0]))
    obs = views.observe(ell, R_WO, views.EVAL_VIEWS[0], 1024, np.random.default_rng(0))
    assert obs.points_C.shape == (1024, 3)
    np.testing.assert_allclose(obs.points_C.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(obs.points_C, axis=1).max(), 1.0, atol=1e-12)
    assert len(np.unique(obs.points_C, axis=0)) == 1024  # enough hits: no repeats
    _, dist, _ = trimesh.proximity.closest_point(mesh_W(ell, R_WO), obs.to_W(obs.points_C))
    assert dist.max() < SURFACE_TOL
    p_WO = views.resting_position_W(ell, R_WO)
    np.testing.assert_allclose(obs.camera_W, p_WO + views.camera_positions()[views.EVAL_VIEWS[0]])


@pytest.mark.parametrize("method", ["fps", "random"])
def test_observe_is_seeded(box, method):
    R_WO = np.eye(3)
    a = views.observe(box, R_WO, 5, 512, np.random.default_rng(7), method=method)
    b = views.observe(box, R_WO, 5, 512, np.random.default_rng(7), method=method)
    c = views.observe(box, R_WO, 5, 512, np.random.default_rng(8), method=method)
    np.testing.assert_array_equal(a.points_C, b.points_C)
    assert a.scale == b.scale
    assert not np.array_equal(a.points_C, c.points_C)


def test_fps_matches_naive():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3))
    fast = views.downsample(pts, 64, np.random.default_rng(11))
    start = int(np.random.default_rng(11).integers(500))  # the start downsample() draws
    naive = pts[views.farthest_point_sample_naive(pts, 64, start)]
    # Same set of points; downsample() shuffles them, so compare in lexicographic order.
    np.testing.assert_array_equal(np.unique(fast, axis=0), np.unique(naive, axis=0))


def test_fewer_hits_than_n_samples_with_replacement(box):
    R_WO = np.eye(3)
    p_WK = views.resting_position_W(box, R_WO) + views.camera_positions()[3]
    hits, _ = views.render_points_W(box, R_WO, p_WK, resolution=24)
    obs = views.observe(box, R_WO, 3, 1024, np.random.default_rng(0), resolution=24)
    assert 64 <= len(hits) < 1024
    assert obs.points_C.shape == (1024, 3)
    assert len(np.unique(obs.points_C, axis=0)) == len(hits)  # every hit kept at least once


# ---------------------------------------------------------------- augmentation
def test_augment_rotates_normals_with_points():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3))
    n = unit(rng.normal(size=(5, 3)))
    p2, n2 = views.augment(p, n, np.random.default_rng(1), jitter_sigma=0.0)
    R = np.linalg.lstsq(p, p2, rcond=None)[0].T  # p2 = p R^T
    theta = np.arctan2(R[1, 0], R[0, 0])
    np.testing.assert_allclose(R, rot_z(theta), atol=1e-10)  # a yaw about gravity
    np.testing.assert_allclose(n2, n @ R.T, atol=1e-12)  # the same rotation for the normals
    # Angles between point-derived directions and normals are preserved.
    d, d2 = unit(p[1:] - p[0]), unit(p2[1:] - p2[0])
    np.testing.assert_allclose(angle_between(d[:, None], n[None]),
                               angle_between(d2[:, None], n2[None]), atol=1e-10)
    assert p2 is not p and n2 is not n


def test_augment_jitter_and_seed():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20000, 3))
    n = unit(rng.normal(size=(3, 3)))
    p2, n2 = views.augment(p, n, np.random.default_rng(2), jitter_sigma=0.01, rotate=False)
    np.testing.assert_array_equal(n2, n)
    # 60000 samples: the std estimate is within ~0.3% of sigma, so 3% is a loose bound.
    np.testing.assert_allclose(np.std(p2 - p), 0.01, rtol=0.03)
    a = views.augment(p, n, np.random.default_rng(5))
    b = views.augment(p, n, np.random.default_rng(5))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


# ---------------------------------------------------------------- errors
def test_bad_arguments_raise(box):
    rng = np.random.default_rng(0)
    R_WO = np.eye(3)
    for bad in (-1, 32, 1.5):
        with pytest.raises(ValueError, match="view_index"):
            views.observe(box, R_WO, bad, 1024, rng)
    with pytest.raises(ValueError, match="rng"):
        views.observe(box, R_WO, 0, 1024)
    with pytest.raises(ValueError, match="R_WO"):
        views.observe(box, 2 * np.eye(3), 0, 1024, rng)
    with pytest.raises(ValueError, match="min_hits"):  # 4 x 4 pixels: at most 16 hits
        views.observe(box, R_WO, 0, 1024, rng, resolution=4)
    with pytest.raises(ValueError, match="bounding sphere"):
        views.render_points_W(box, R_WO, views.resting_position_W(box, R_WO) + [0.0, 0.0, 0.03])
    with pytest.raises(ValueError, match="n must be a positive integer, got 0"):
        views.observe(box, R_WO, 0, 0, rng)
    with pytest.raises(ValueError, match="method"):
        views.observe(box, R_WO, 0, 1024, rng, method="voxel")
    for n, r, match in ((0, 0.5, "n must be a positive integer"), (32, 0.0, "radius must be positive")):
        with pytest.raises(ValueError, match=match):
            views.camera_positions(n, r)
    with pytest.raises(ValueError, match=r"points_C and normals_C must be \(N, 3\) and \(T, 3\)"):
        views.augment(np.zeros((4, 2)), np.zeros((1, 3)), rng)
    with pytest.raises(ValueError, match="jitter_sigma"):
        views.augment(np.zeros((4, 3)), np.zeros((1, 3)), rng, jitter_sigma=-1.0)


# ---------------------------------------------------------------- moved to fliptosee.geometry.clouds

def test_normalise_is_zero_mean_unit_radius_and_maps_back():
    from fliptosee.geometry.clouds import normalise

    points_W = np.random.default_rng(4).normal(size=(200, 3)) * [0.1, 0.05, 0.02] + [0.3, -0.2, 0.7]
    points_C, centroid_W, scale = normalise(points_W)
    np.testing.assert_allclose(points_C.mean(axis=0), 0.0, atol=1e-15)   # float64 rounding of a centred cloud
    assert np.linalg.norm(points_C, axis=1).max() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(points_C * scale + centroid_W, points_W, atol=1e-15)
    with pytest.raises(ValueError, match="all points are identical"):
        normalise(np.ones((10, 3)))


@pytest.mark.parametrize("n, voxel", [(1, 0.01), (40, 0.05), (3000, 0.002), (20000, 0.01)])
def test_voxel_down_is_open3d_bit_for_bit_and_in_its_order(n, voxel):
    """Twin: numpy's voxel_down and voxel_down_oriented against open3d 0.20's voxel_down_sample,
    points, mean normals and order (std::unordered_map's; 20 000 points in 1 cm voxels fill
    8 631 voxels, 10 273 buckets after nine rehashes)."""
    import open3d as o3d

    from fliptosee.geometry.clouds import voxel_down, voxel_down_oriented

    rng = np.random.default_rng(n)
    points = rng.normal(size=(n, 3)) * [0.1, 0.05, 0.03] + [0.5, -0.3, 0.2]
    normals = rng.normal(size=(n, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.normals = o3d.utility.Vector3dVector(normals / np.linalg.norm(normals, axis=1, keepdims=True))
    down = pcd.voxel_down_sample(voxel)
    mean = np.asarray(down.normals)
    np.testing.assert_array_equal(voxel_down(points, voxel), np.asarray(down.points))
    got_points, got_normals = voxel_down_oriented(points, normals, voxel)
    np.testing.assert_array_equal(got_points, np.asarray(down.points))
    np.testing.assert_array_equal(got_normals, mean / np.linalg.norm(mean, axis=1, keepdims=True))
    assert voxel_down(points.astype(np.float32), voxel).dtype == np.float64
