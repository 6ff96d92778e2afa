"""Tests for fliptosee.models.sampling: fast FPS / ball query against their loop twins."""

from __future__ import annotations

import math

import pytest
import torch

from fliptosee.models.pointnet2 import gather
from fliptosee.models.sampling import (_fps, _fps_batched, _rank_hits_torch, ball_query, ball_query_naive,
                                       farthest_point_sample, farthest_point_sample_naive,
                                       farthest_point_sample_nested, square_distance)


def cloud(B: int, N: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g, dtype=dtype) * 2 - 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_naive_on_random_clouds(seed):
    points = cloud(2, 48, seed)
    assert torch.equal(farthest_point_sample(points, 16), farthest_point_sample_naive(points, 16))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fps_cpu_path_equals_the_batched_torch_path(dtype):
    # The per-cloud numpy loop (CPU) and the batched torch loop (other devices) pick the same
    # indices, ties included: a grid has many equal distances; and end at the same largest
    # distance to the samples (0 once the 216 grid points are all taken).
    grid = torch.stack(torch.meshgrid(*[torch.linspace(-1, 1, 6, dtype=dtype)] * 3, indexing="ij"), -1)
    for points, n in ((cloud(4, 512, 7, dtype), 128), (grid.reshape(1, -1, 3), 128), (grid.reshape(1, -1, 3), 216)):
        start = torch.arange(len(points)) * 3
        idx, left = _fps(points, n, start)
        idx_torch, left_torch = _fps_batched(points, n, start)
        assert torch.equal(idx, idx_torch) and torch.equal(left, left_torch)
        assert torch.equal(idx, farthest_point_sample(points, n, start))
        d = ((points.unsqueeze(2) - gather(points, idx).unsqueeze(1)) ** 2).sum(-1).amin(2).amax(1)
        torch.testing.assert_close(left, d, rtol=1e-6, atol=0)   # (dx^2 + dy^2) + dz^2 vs sum(): rounding
    assert left.tolist() == [0.0]


def test_fps_start_and_properties():
    points = cloud(3, 40, 3)
    start = torch.tensor([0, 5, 39])
    idx = farthest_point_sample(points, 40, start)
    assert torch.equal(idx[:, 0], start)
    assert torch.equal(idx, farthest_point_sample_naive(points, 40, start))
    # n = N visits every point exactly once (all distances are > 0 on a random cloud).
    assert all(len(set(row.tolist())) == 40 for row in idx)
    # The second sample is the point farthest from the first.
    d = ((points - points[torch.arange(3), start].unsqueeze(1)) ** 2).sum(-1)
    assert torch.equal(idx[:, 1], d.argmax(1))


def test_fps_duplicate_points():
    # Points 0..7 repeated 4 times: the 8 distinct points come first (lowest index among
    # duplicates), then every remaining distance is 0 and argmax picks index 0 again.
    base = cloud(1, 8, 4)
    points = base.repeat(1, 4, 1)
    idx = farthest_point_sample(points, 12)
    assert torch.equal(idx, farthest_point_sample_naive(points, 12))
    assert sorted(idx[0, :8].tolist()) == list(range(8))
    assert idx[0, 8:].tolist() == [0, 0, 0, 0]


def chained_fps(points: torch.Tensor, n, fps=farthest_point_sample) -> list[torch.Tensor]:
    """FPS level by level, each of the previous level's samples: what the nested FPS must equal."""
    levels = []
    for k in n:
        levels.append(fps(points, k))
        points = gather(points, levels[-1])
    return levels


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_nested_fps_equals_fps_level_by_level(dtype):
    # Random clouds, the encoder's counts (1024 -> 256 -> 64) and a three-level chain; and a
    # grid, whose many equal distances make every step a tie.
    grid = torch.stack(torch.meshgrid(*[torch.linspace(-1, 1, 8, dtype=dtype)] * 3, indexing="ij"), -1)
    for points, n in ((cloud(3, 1024, 11, dtype), (256, 64)), (cloud(2, 300, 12, dtype), (120, 120, 7)),
                      (grid.reshape(1, -1, 3), (200, 64))):
        nested = farthest_point_sample_nested(points, n)
        assert all(torch.equal(a, b) for a, b in zip(nested, chained_fps(points, n), strict=True))
        assert all(torch.equal(level, torch.arange(k).expand_as(level)) for level, k in zip(nested[1:], n[1:]))


def test_nested_fps_matches_the_naive_twin_level_by_level():
    for seed in range(3):
        points = cloud(2, 48, seed)
        expected = chained_fps(points, (20, 9), farthest_point_sample_naive)
        assert all(torch.equal(a, b) for a, b in zip(farthest_point_sample_nested(points, (20, 9)), expected))


def test_nested_fps_on_clouds_the_prefix_rule_does_not_cover():
    # 8 distinct points repeated: level 0 runs out of distinct points at its 9th sample, and
    # FPS of its samples differs from their first 10 (it returns to index 0 of the samples,
    # not of the cloud).  A NaN point is every argmax's pick.  Both run level by level.
    repeated = cloud(1, 8, 4).repeat(1, 4, 1)
    with_nan = cloud(2, 64, 5)
    with_nan[1, 9] = float("nan")
    for points, n in ((repeated, (12, 10)), (with_nan, (30, 12))):
        expected = chained_fps(points, n)
        assert all(torch.equal(a, b) for a, b in zip(farthest_point_sample_nested(points, n), expected))
    assert chained_fps(repeated, (12, 10))[1][0].tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 0, 0]
    assert chained_fps(repeated, (12, 10))[0][0, 8:].tolist() == [0, 0, 0, 0]


def test_nested_fps_rejects_counts_that_grow():
    with pytest.raises(ValueError, match="do not increase"):
        farthest_point_sample_nested(cloud(1, 40, 0), (10, 20))
    with pytest.raises(ValueError, match="do not increase"):
        farthest_point_sample_nested(cloud(1, 40, 0), ())
    with pytest.raises(ValueError, match="n must be in"):
        farthest_point_sample_nested(cloud(1, 40, 0), (41, 3))


def test_fps_rejects_bad_n():
    with pytest.raises(ValueError, match="n must be"):
        farthest_point_sample(cloud(1, 4, 0), 5)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("radius,nsample", [(0.3, 8), (0.6, 16), (1.0, 4)])
def test_ball_query_matches_naive_on_random_clouds(seed, radius, nsample):
    points = cloud(2, 64, seed)
    centres = gather(points, farthest_point_sample(points, 10))
    assert torch.equal(ball_query(points, centres, radius, nsample),
                       ball_query_naive(points, centres, radius, nsample))


def test_ball_query_edge_cases():
    points = torch.tensor([[[0.0, 0, 0], [5, 0, 0], [5.01, 0, 0], [0, 5, 0], [0.0, 0, 0], [5, 0.02, 0]]])
    centres = torch.tensor([[[0.0, 0, 0], [5, 0, 0], [0, 5, 0], [9, 9, 9]]])
    got = ball_query(points, centres, 0.1, 4)
    assert torch.equal(got, ball_query_naive(points, centres, 0.1, 4))
    assert got[0, 0].tolist() == [0, 4, 0, 0]         # duplicate point at the origin, padded with first
    assert got[0, 1].tolist() == [1, 2, 5, 1]         # first found by index, padded
    assert got[0, 2].tolist() == [3, 3, 3, 3]         # a ball with a single point
    assert got[0, 3].tolist() == [0, 0, 0, 0]         # empty ball -> 0, like the CUDA kernel
    # A radius covering everything takes the first nsample indices in order ...
    assert ball_query(points, centres, 100.0, 3)[0].tolist() == [[0, 1, 2]] * 4
    # ... and nsample > N pads the full list with its first entry.
    full = ball_query(points, centres, 100.0, 8)
    assert torch.equal(full, ball_query_naive(points, centres, 100.0, 8))
    assert full[0, 0].tolist() == [0, 1, 2, 3, 4, 5, 0, 0]


def test_ball_query_cpu_path_equals_the_torch_path():
    # The numpy ranking (CPU) and the torch one (other devices) fill the same slots from the
    # same distances: short rows, full rows, an empty ball, nsample past N.
    points = torch.cat([cloud(3, 300, 5), torch.full((3, 1, 3), 9.0)], dim=1)
    centres = torch.cat([gather(points, farthest_point_sample(points, 40)), torch.full((3, 1, 3), -9.0)], dim=1)
    for radius, nsample in ((0.15, 4), (0.4, 32), (5.0, 400)):
        slots = _rank_hits_torch(square_distance(centres, points).view(3 * 41, -1), radius * radius, nsample)
        assert torch.equal(ball_query(points, centres, radius, nsample), slots.view(3, 41, nsample))
    # The encoder's sizes: 1024 points, 256 centres, 32 of ~47 hits a ball (a fifth of the
    # balls short); then 64 of the centres, 64 of ~58 hits (two thirds short).
    big = cloud(2, 1024, 6)
    big_centres = gather(big, farthest_point_sample(big, 256))
    for p, c, radius, nsample in ((big, big_centres, 0.5, 32), (big_centres, big_centres[:, :64], 1.0, 64)):
        slots = _rank_hits_torch(square_distance(c, p).view(-1, p.shape[1]), radius * radius, nsample)
        assert torch.equal(ball_query(p, c, radius, nsample), slots.view(2, -1, nsample))
    # dtypes numpy lacks (bfloat16) take the torch path on the CPU too.
    p16, c16 = points.bfloat16(), centres.bfloat16()
    slots = _rank_hits_torch(square_distance(c16, p16).view(3 * 41, -1), 0.4 * 0.4, 8)
    assert torch.equal(ball_query(p16, c16, 0.4, 8), slots.view(3, 41, 8))


def test_ball_is_strict():
    # A point exactly on the sphere (d^2 == r^2 in float) is outside, as in the CUDA kernel.
    points = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0]]])
    assert ball_query(points, points[:, :1], 0.5, 2)[0, 0].tolist() == [0, 0]


def rot_z(theta: float, dtype) -> torch.Tensor:
    c, s = math.cos(theta), math.sin(theta)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=dtype)


@pytest.mark.parametrize("theta", [0.7, 2.0, -1.3])
def test_indices_invariant_to_rotation_about_z(theta):
    """FPS and ball query depend only on distances, which a rotation about gravity keeps.

    float64, because in float32 a rotated distance moves by ~1e-7 and, with ~500k
    (centre, point) pairs, about one of them is that close to the ball boundary.
    """
    points = cloud(2, 1024, 7, torch.float64)
    R_AC = rot_z(theta, torch.float64)
    points_A = points @ R_AC.T
    fps, fps_A = farthest_point_sample(points, 128), farthest_point_sample(points_A, 128)
    assert torch.equal(fps, fps_A)
    assert torch.equal(ball_query(points, gather(points, fps), 0.2, 32),
                       ball_query(points_A, gather(points_A, fps_A), 0.2, 32))


def test_square_distance():
    a, b = cloud(2, 5, 0, torch.float64), cloud(2, 7, 1, torch.float64)
    expected = ((a.unsqueeze(2) - b.unsqueeze(1)) ** 2).sum(-1)
    torch.testing.assert_close(square_distance(a, b), expected, rtol=0, atol=1e-14)  # float64 rounding
