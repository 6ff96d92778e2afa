"""Sampling patterns and sensor corruptions of one view (fliptosee.geometry.patterns), and the
farthest-point thinning of a dense cloud in ``prepare_cloud``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fliptosee.data.views import downsample, farthest_point_sample_naive, lattice_view
from fliptosee.geometry import patterns
from fliptosee.geometry.clouds import FPS_POOL, farthest_points, prepare_cloud
from fliptosee.geometry.patterns import DenseView, check_pattern, corrupt, sample_view
from fliptosee.geometry.polycubes import polycube_object


TINY = Path(__file__).resolve().parents[1] / "data" / "tiny"


@pytest.fixture(scope="module")
def box():
    return polycube_object(np.array([[0, 0, 0], [1, 0, 0]]), 0.04, 500.0, "box211")


def plane_view(n: int = 4000, seed: int = 0) -> DenseView:
    """Hits on the plane z = 0 (normal +z) in [-0.1, 0.1]^2, a camera 0.5 m above the origin."""
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.uniform(-0.1, 0.1, (n, 2)), np.zeros(n)])
    return DenseView(p, np.tile([0.0, 0.0, 1.0], (n, 1)), np.array([0.0, 0.0, 0.5]), 0.1)


def test_pattern_names_parse_and_a_bad_one_names_itself():
    assert check_pattern("fps") == (None, "fps")
    assert check_pattern("holes+pixels") == ("holes", "pixels")
    for bad in ("poisson", "blur+fps", "noise+holes+fps", "noise"):
        with pytest.raises(ValueError, match=repr(bad).replace("+", r"\+")):
            check_pattern(bad)


def test_render_dense_gives_outward_normals_facing_the_camera(box):
    view = lattice_view(box, np.eye(3), 10)
    ray = view.points_W - view.camera_W
    assert len(view.points_W) > 1000
    assert np.all(np.einsum("ij,ij->i", ray, view.normals_W) < 0)          # front faces only
    np.testing.assert_allclose(np.linalg.norm(view.normals_W, axis=1), 1.0, atol=1e-9)


def test_depth_noise_moves_points_along_their_rays_with_the_stated_sigma():
    view = plane_view(20000)
    moved = corrupt(view, "noise", np.random.default_rng(1))
    ray = view.points_W - view.camera_W
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    d = moved - view.points_W
    along = np.einsum("ij,ij->i", d, ray)
    np.testing.assert_allclose(d - along[:, None] * ray, 0.0, atol=1e-15)     # no sideways motion
    depth = np.linalg.norm(view.points_W - view.camera_W, axis=1)
    z = along / (patterns.DEPTH_SIGMA_M * (depth / 0.5) ** 2)                 # standard normal
    assert abs(z.mean()) < 0.03 and z.std() == pytest.approx(1.0, abs=0.02)


def test_holes_remove_exactly_the_balls_around_the_drawn_centres():
    view = plane_view()
    kept = corrupt(view, "holes", np.random.default_rng(5))
    centres = view.points_W[np.random.default_rng(5).choice(len(view.points_W), patterns.HOLES, replace=False)]
    r = patterns.HOLE_FRACTION * view.radius
    outside = np.all(np.linalg.norm(view.points_W[:, None] - centres[None], axis=2) > r, axis=1)
    np.testing.assert_array_equal(kept, view.points_W[outside])
    assert 0 < len(view.points_W) - len(kept) < len(view.points_W)


def test_grazing_keeps_frontal_returns_and_loses_the_grazing_ones():
    n = 3000
    incidence = np.radians(np.linspace(0.0, 89.0, n))
    view = DenseView(np.zeros((n, 3)), np.column_stack([np.sin(incidence), np.zeros(n), np.cos(incidence)]),
                     np.array([0.0, 0.0, 0.5]), 0.1)                          # rays along -z onto tilted normals
    lo, hi = patterns.GRAZING_DEG
    keep = np.zeros(n, bool)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        lost = np.clip((np.degrees(incidence) - lo) / (hi - lo), 0, 1)
        expect = rng.random(n) >= lost
        out = corrupt(view, "grazing", np.random.default_rng(seed))
        assert len(out) == expect.sum()
        keep |= expect
    deg = np.degrees(incidence)
    assert keep[deg < lo].all() and not keep[deg >= hi].any()


def test_samplers_give_n_points_of_the_view(box):
    view = lattice_view(box, np.eye(3), 3)
    for pattern in ("fps", "pixels", "voxel", "holes+fps", "grazing+pixels", "noise+voxel"):
        out = sample_view(view, pattern, 512, np.random.default_rng(0))
        assert out.shape == (512, 3) and np.isfinite(out).all()
    hits = {tuple(p) for p in view.points_W}
    for pattern in ("fps", "pixels"):
        assert all(tuple(p) in hits for p in sample_view(view, pattern, 512, np.random.default_rng(0)))
    for pattern, method in (("fps", "fps"), ("pixels", "random")):      # the renderer's samplers, draw for draw
        np.testing.assert_array_equal(sample_view(view, pattern, 512, np.random.default_rng(3)),
                                      downsample(view.points_W, 512, np.random.default_rng(3), method))


def test_farthest_points_is_the_reference_fps():
    points = np.random.default_rng(2).normal(size=(700, 3))
    idx = farthest_points(points, 90, np.random.default_rng(4))
    np.testing.assert_array_equal(idx, farthest_point_sample_naive(points, 90, idx[0]))


def test_prepare_cloud_evens_out_a_camera_density():
    """Four fifths of the points on one half of a square (a camera's foreshortening): uniform
    subsampling would keep that 20 % share on the sparse half; farthest points bring it near
    half (FPS on random points covers a sparse patch with somewhat fewer), also after the random
    cut to FPS_POOL x 1024 points.  The sparse half sits 1 cm higher, so its points are told
    apart after the normalisation."""
    rng = np.random.default_rng(0)
    n = 40000
    assert n > FPS_POOL * 1024
    dense = np.column_stack([rng.uniform(-1, 0, 4 * n // 5), rng.uniform(-1, 1, 4 * n // 5), np.zeros(4 * n // 5)])
    sparse = np.column_stack([rng.uniform(0, 1, n // 5), rng.uniform(-1, 1, n // 5), np.full(n // 5, 0.01)])
    cloud = np.vstack([dense, sparse])
    out = prepare_cloud(cloud, 1024, seed=1)
    z = out[:, 2]
    share = np.mean(z > 0.5 * (z.min() + z.max()))
    assert 0.4 < share < 0.55
    np.testing.assert_array_equal(out, prepare_cloud(cloud, 1024, seed=1))


def test_a_pattern_cache_samples_each_view_with_the_pattern_its_seed_draws(tmp_path):
    from fliptosee.data.cache import build_view_cache
    from fliptosee.data.dataset import PlacementDataset
    from fliptosee.data.table import GroundTruthTable
    from fliptosee.geometry.clouds import normalise

    table = GroundTruthTable.load(TINY)
    mixed = ("holes+fps", "pixels", "voxel")
    cache = build_view_cache(table, ["train"], 2, 256, 0, tmp_path, workers=1, progress=False, patterns=mixed)
    again = build_view_cache(table, ["train"], 2, 256, 0, tmp_path / "b", workers=1, progress=False, patterns=mixed)
    np.testing.assert_array_equal(cache.points_C, again.points_C)             # rebuilt elsewhere: the same
    plain = build_view_cache(table, ["train"], 2, 256, 0, tmp_path, workers=1, progress=False)
    assert plain.points_C.shape == cache.points_C.shape and not np.array_equal(plain.points_C, cache.points_C)
    ds = PlacementDataset(table, ["train"], "eval", 256, 0)
    drawn = set()
    for row in range(len(cache)):
        e = ds.entries[cache.entry[row]]
        rng = np.random.default_rng(np.random.SeedSequence([0, e.object_index, e.placement, int(cache.view[row])]))
        pattern = mixed[int(rng.integers(len(mixed)))]
        drawn.add(pattern)
        obj = ds.rigid_object(e.object_index)
        want = normalise(sample_view(lattice_view(obj, e.R_WO, int(cache.view[row])), pattern, 256, rng))[0]
        np.testing.assert_allclose(cache.points_C[row], want.astype(np.float32), atol=0)
    assert len(drawn) > 1
