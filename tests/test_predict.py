"""PlacementPrior and `fliptosee predict` on a checkpoint trained here on the tiny table."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from fliptosee.prior import MIN_POINTS, PlacementPrior, prepare_cloud


@pytest.fixture
def checkpoint(tiny_checkpoint):
    return tiny_checkpoint


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    box = rng.uniform(-1, 1, (3000, 3)) * [0.08, 0.04, 0.02]   # a flat box seen from anywhere
    return box + [1.0, 2.0, 0.3]                               # any offset, metres


def test_propose_returns_ranked_unit_normals(checkpoint, cloud):
    prior = PlacementPrior.load(checkpoint)
    for ranking in ("density", "robustness", "joint"):
        props = prior.propose(cloud, k=5, ranking=ranking)
        assert len(props) == 5
        scores = [p.score for p in props]
        assert scores == sorted(scores, reverse=True)
        for p in props:
            assert abs(np.linalg.norm(p.normal_C) - 1) < 1e-5 and 0 <= p.robustness <= 1
    joint = prior.propose(cloud, ranking="joint")
    for p in joint:
        # joint = density + log q, within float32 rounding
        assert p.score == pytest.approx(p.density + np.log(p.robustness), abs=1e-4)


def test_invariant_to_offset_and_unit(checkpoint, cloud):
    prior = PlacementPrior.load(checkpoint)
    a = prior.propose(cloud, ranking="density")
    b = prior.propose((cloud - 1.0) * 1000.0, ranking="density")  # same cloud in mm, shifted
    np.testing.assert_allclose([p.normal_C for p in a], [p.normal_C for p in b], atol=1e-4)


def test_batched_equals_single(checkpoint, cloud):
    prior = PlacementPrior.load(checkpoint)
    other = cloud[:, [1, 0, 2]]
    batch = prior.propose_batch([cloud, other], ranking="joint")
    for single, batched in zip((prior.propose(cloud), prior.propose(other)), batch):
        np.testing.assert_allclose([p.normal_C for p in single], [p.normal_C for p in batched], atol=1e-5)


def test_bad_inputs_fail_clearly(checkpoint):
    prior = PlacementPrior.load(checkpoint)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        prior.propose(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="finite points"):
        prior.propose(np.full((100, 3), np.nan))
    with pytest.raises(ValueError, match="finite points"):
        prior.propose(np.zeros((MIN_POINTS - 1, 3)))
    with pytest.raises(ValueError, match="identical"):
        prior.propose(np.ones((100, 3)))
    with pytest.raises(ValueError, match="ranking"):
        prior.propose(np.random.default_rng(0).normal(size=(100, 3)), ranking="best")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        PlacementPrior.load("missing.pt")


def test_prepare_cloud_drops_nan_and_resamples():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3))
    pts[::7] = np.nan
    out = prepare_cloud(pts, 1024)
    assert out.shape == (1024, 3) and np.isfinite(out).all()
    np.testing.assert_allclose(out.mean(0), 0, atol=1e-6)  # float32 rounding of a centred cloud
    assert np.linalg.norm(out, axis=1).max() == pytest.approx(1.0, abs=1e-6)


def test_cli_predict_json_and_plot(checkpoint, cloud, tmp_path):
    path = tmp_path / "cloud.npy"
    np.save(path, cloud)
    png = tmp_path / "pred.png"
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(path), "--weights", str(checkpoint),
                          "--json", "--k", "3", "--plot", str(png)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    props = json.loads(out.stdout)["proposals"]
    assert len(props) == 3 and set(props[0]) == {"normal", "density", "robustness", "score"}
    assert png.stat().st_size > 10_000
    fast = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(path), "--weights", str(checkpoint),
                           "--json", "--k", "3", "--bf16"], capture_output=True, text=True, timeout=120)
    assert fast.returncode == 0, fast.stderr
    fast = json.loads(fast.stdout)["proposals"]
    assert len(fast) == 3   # the same normals, up to bf16 rounding (and rank swaps of close scores)
    assert all(max(np.dot(p["normal"], q["normal"]) for p in props) > np.cos(np.radians(2.0)) for q in fast)
    bad = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(tmp_path / "none.ply"),
                          "--weights", str(checkpoint)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "not found" in bad.stderr


@pytest.mark.parametrize("phi", [0.7, np.pi / 2, 2.5, np.pi])
def test_yaw_equivariance(checkpoint, cloud, phi):
    """Turning the cloud about gravity by phi turns every proposal by phi.

    The network predicts in the cloud's canonical yaw frame (fliptosee.models.canonical),
    so this holds for any weights, trained or not; only FPS / ball-query ties and
    float32 rounding can differ.  Tolerance: 1e-3 rad (measured: 4.3e-4 rad worst over 25 angles, tiny checkpoint).
    """
    prior = PlacementPrior.load(checkpoint)
    c, s = np.cos(phi), np.sin(phi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    a = prior.propose(cloud, ranking="joint")
    b = prior.propose(cloud @ R.T, ranking="joint")
    for pa, pb in zip(a, b):
        assert np.arccos(np.clip(np.dot(R @ pa.normal_C, pb.normal_C), -1, 1)) < 1e-3
        assert pb.score == pytest.approx(pa.score, abs=1e-4)


def test_bf16_encoder_moves_proposals_by_a_fraction_of_a_degree():
    """bf16 autocast on the encoder (as trained) proposes the same normals as float32.

    Committed weights, example cloud: measured 0.05 deg worst, score change 0.04; the
    tolerance (0.5 deg, 0.15 in score) leaves room for other weights and CPUs.
    """
    from fliptosee.cli import read_cloud
    from fliptosee.examples import EXAMPLE_CLOUD

    cloud = read_cloud(EXAMPLE_CLOUD)
    f32 = PlacementPrior.load().propose(cloud, ranking="joint")
    bf16 = PlacementPrior.load(bf16=True).propose(cloud, ranking="joint")
    a, b = np.array([p.normal_C for p in f32]), np.array([p.normal_C for p in bf16])
    match = (a @ b.T).argmax(1)                       # ranks may swap where scores are close
    assert sorted(match) == list(range(len(a)))
    assert np.degrees(np.arccos(np.clip((a * b[match]).sum(1), -1, 1))).max() < 0.5
    np.testing.assert_allclose([p.score for p in f32], [bf16[j].score for j in match], atol=0.15)


def test_hull_check_reranks_the_same_candidates(checkpoint, cloud):
    """hull=True keeps the k candidates and adds log(p_hull + HULL_FLOOR) to each score."""
    from fliptosee.prior import HULL_FLOOR, hull_probability

    prior = PlacementPrior.load(checkpoint)
    plain = prior.propose(cloud, k=5, ranking="joint")
    hull = prior.propose(cloud, k=5, ranking="joint", hull=True)
    by_normal = {tuple(np.round(p.normal_C, 6)): p for p in plain}
    assert set(by_normal) == {tuple(np.round(p.normal_C, 6)) for p in hull}
    scores = [p.score for p in hull]
    assert scores == sorted(scores, reverse=True)
    p_hull = hull_probability(prepare_cloud(cloud, prior.n_points), np.array([p.normal_C for p in hull]))
    for p, ph in zip(hull, p_hull):
        assert p.hull == pytest.approx(ph, abs=1e-12) and 0 <= ph <= 1
        assert p.score == pytest.approx(by_normal[tuple(np.round(p.normal_C, 6))].score + np.log(ph + HULL_FLOOR),
                                        abs=1e-9)
    assert "hull" in hull[0].to_dict() and "hull" not in plain[0].to_dict()


def test_hull_probability_of_a_box_view():
    """A 2 x 1 x 1 box resting on a long face (its 8 corners, centroid = COM): each other face
    scores its closed-form landing probability, the support face (-z) none; a flat cloud 0."""
    import itertools

    from fliptosee.prior import hull_probability

    corners = np.array(list(itertools.product((-1.0, 1.0), (-0.5, 0.5), (-0.5, 0.5))))
    solid = lambda a, b, d: 4.0 * np.arcsin(a * b / np.sqrt((a * a + d * d) * (b * b + d * d)))
    p_end, p_long = solid(0.5, 0.5, 1.0) / (4 * np.pi), solid(1.0, 0.5, 0.5) / (4 * np.pi)
    axes = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    np.testing.assert_allclose(hull_probability(corners + [3.0, 1.0, 0.5], axes),   # any offset
                               [p_end, p_end, p_long, p_long, p_long, 0.0], atol=1e-9)
    flat = corners.copy()
    flat[:, 2] = 0.0
    assert hull_probability(flat, axes).tolist() == [0.0] * 6
