"""PlacementPrior and `fliptosee predict` on a checkpoint trained here on the tiny table."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fliptosee.geometry.cloud_files import read_cloud
from fliptosee.geometry.clouds import MIN_POINTS, prepare_cloud
from fliptosee.models.train import success_at_1
from fliptosee.prior import PlacementPrior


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


def test_fewer_proposals_are_a_prefix_of_the_reranked_five(checkpoint, cloud):
    """k < top_k still reranks the heads' 5 candidates: k = 1 is the joint top-1, not the density one."""
    prior = PlacementPrior.load(checkpoint)
    assert prior.top_k == 5
    for ranking in ("density", "robustness", "joint"):
        five = [p.normal_C for p in prior.propose(cloud, k=5, ranking=ranking)]
        for k in (1, 2, 4):
            np.testing.assert_array_equal([p.normal_C for p in prior.propose(cloud, k=k, ranking=ranking)], five[:k])
    density = [p.normal_C for p in prior.propose(cloud, k=5, ranking="density")]
    robust = [p.normal_C for p in prior.propose(cloud, k=5, ranking="robustness")]
    assert not np.array_equal(density, robust)   # the rerank moves something on this cloud
    with pytest.raises(ValueError, match="candidates=2"):
        prior.net.propose(prior._forward(torch.zeros(1, prior.n_points, 3).uniform_()), k=3, candidates=2)


def test_val_proxy_scores_the_top_1_that_propose_returns(checkpoint, cloud):
    """The training log's Success@1 proxy reranks the same top_k candidates as PlacementPrior."""
    prior = PlacementPrior.load(checkpoint)
    eps = np.deg2rad(1.0)
    mask = torch.ones(1, 1, dtype=torch.bool)

    def hit(target, ranking, candidates):
        targets = torch.as_tensor(target, dtype=torch.float32)[None, None]
        return bool(success_at_1(prior.net, out, targets, mask, eps, ranking, candidates=candidates))

    def deg(a, b):
        return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))

    density_top = prior.propose(cloud, k=1, ranking="density")[0].normal_C
    moved = 0
    with torch.no_grad():
        out = prior._forward(torch.from_numpy(prepare_cloud(cloud, prior.n_points, 0, False))[None])
        for ranking in ("density", "robustness", "joint"):
            top, second = prior.propose(cloud, k=2, ranking=ranking)
            assert hit(top.normal_C, ranking, prior.top_k)
            assert hit(second.normal_C, ranking, prior.top_k) is (deg(second.normal_C, top.normal_C) < 1.0)
            if deg(top.normal_C, density_top) > 1.0:   # the rerank moved the top-1: 1 candidate misses it
                moved += 1
                assert not hit(top.normal_C, ranking, 1)
    assert moved >= 1   # on this cloud some rerank changes the top-1, so the checks above can fail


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


def test_one_encoding_ranks_as_propose_batch_for_every_head_ranking_and_hull(checkpoint, cloud):
    """encode + propose_encoded is propose_batch; a load with the other head reuses the encoding."""
    aligned = PlacementPrior.load(checkpoint)
    mode = PlacementPrior.load(checkpoint, robustness="mode_supervised")
    clouds = [cloud, cloud[:, [1, 0, 2]]]
    encoded = aligned.encode(clouds, seed=3, keep_order=True, mirror=True)
    assert encoded.clouds.batch.shape == (2, aligned.n_points, 3)
    assert mode.weights_digest == aligned.weights_digest
    q = {}
    for name, prior in (("aligned", aligned), ("mode", mode)):
        for ranking in ("density", "robustness", "joint"):
            for hull, mirror in itertools.product((False, True), (False, True)):
                want = prior.propose_batch(clouds, 5, ranking, seed=3, hull=hull, keep_order=True, mirror=mirror)
                got = prior.propose_encoded(encoded, 5, ranking, hull=hull, mirror=mirror)
                assert [[p.to_dict() for p in c] for c in got] == [[p.to_dict() for p in c] for c in want]
        q[name] = [p.robustness for p in prior.propose_encoded(encoded, 5, "density")[0]]
    assert not np.allclose(q["aligned"], q["mode"])   # the two heads score the same candidates apart


def test_prepared_clouds_serve_several_priors_exactly(checkpoint, tiny_mlp_checkpoint, cloud):
    """Clouds prepared once and encoded by two networks: each output is bit for bit what the
    encoder gives when it samples its own indices; indices and hull faces are computed once."""
    from fliptosee.prior import PreparedClouds

    vmf, mlp = PlacementPrior.load(checkpoint), PlacementPrior.load(tiny_mlp_checkpoint)
    assert vmf.n_points == mlp.n_points
    clouds = [cloud, cloud * [0.5, 1.0, 2.0]]
    prepared = PreparedClouds(clouds, vmf.n_points, seed=3, keep_order=True)
    for prior in (vmf, mlp):
        encoded = prior.encode(prepared)
        assert encoded.clouds is prepared
        with torch.no_grad():
            alone = prior._forward(prepared.batch)              # the encoder samples its own indices
        assert alone.keys() == encoded.out.keys()
        for name in alone:
            assert torch.equal(alone[name], encoded.out[name]), name
    assert prepared.indices(vmf.net.encoder) is prepared.indices(mlp.net.encoder)   # same sampling: once
    hull = vmf.propose_encoded(vmf.encode(prepared), 5, "joint", hull=True)
    assert prepared.hull_faces() is prepared.hull_faces()
    assert [[p.to_dict() for p in c] for c in hull] == \
        [[p.to_dict() for p in c] for c in vmf.propose_batch(clouds, 5, "joint", seed=3, hull=True, keep_order=True)]
    with pytest.raises(ValueError, match="prepared for 512 points; this prior takes"):
        vmf.encode(PreparedClouds(clouds, 512))


def test_an_encoding_is_refused_by_other_weights(checkpoint, tiny_mlp_checkpoint, cloud):
    encoded = PlacementPrior.load(tiny_mlp_checkpoint).encode([cloud])
    prior = PlacementPrior.load(checkpoint)
    with pytest.raises(ValueError, match=r"these clouds were encoded by other weights \(\w+\); this prior's are \w+"):
        prior.propose_encoded(encoded, ranking="density")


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
    with pytest.raises(ValueError, match="a point cloud holds real coordinates, got dtype <U1"):
        prior.propose(np.full((100, 3), "a"))
    with pytest.raises(ValueError, match=r"need at least 32 finite points, got 0 \(of 100"):   # 1e200: would overflow
        prior.propose(np.random.default_rng(0).normal(size=(100, 3)) * 1e200)
    with pytest.raises(ValueError, match="ranking must be one of"):
        prior.propose(np.random.default_rng(0).normal(size=(100, 3)), ranking="best")
    with pytest.raises(ValueError, match=r"k must be in \[1, 14\]: the prior has 14 mixture components"):
        prior.propose(np.random.default_rng(0).normal(size=(100, 3)), k=15)
    with pytest.raises(ValueError, match="at least one cloud"):
        prior.propose_batch([])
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


def test_prepare_cloud_puts_points_in_a_seeded_random_order():
    """The encoder takes ball neighbours by index, and it was trained on clouds in random order:
    a raster-ordered input must not reach it as is (unless the caller keeps its order)."""
    rng = np.random.default_rng(0)
    for n in (3000, 500):                        # subsampled, and padded with repeats
        line = np.column_stack([np.linspace(0.0, 1.0, n), rng.normal(0, 0.01, (n, 2))])   # in x order
        out = prepare_cloud(line, 1024, seed=3)
        np.testing.assert_array_equal(out, prepare_cloud(line, 1024, seed=3))
        assert not np.array_equal(out, prepare_cloud(line, 1024, seed=4))
        assert abs(np.corrcoef(np.arange(1024), out[:, 0])[0, 1]) < 0.2          # no trace of the input order
        kept = prepare_cloud(line, 1024, seed=3, keep_order=True)
        head = kept[:min(n, 1024), 0]
        assert np.all(np.diff(head) > 0)                                       # the input order
        np.testing.assert_array_equal(np.sort(out, axis=0), np.sort(kept, axis=0))   # the same points


def test_cli_predict_json_and_plot(checkpoint, cloud, tmp_path):
    path = tmp_path / "cloud.npy"
    np.save(path, cloud)
    png = tmp_path / "plots" / "pred.png"            # a folder that does not exist yet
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
    mirror = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(path), "--weights", str(checkpoint),
                             "--json", "--k", "3", "--mirror"], capture_output=True, text=True, timeout=120)
    assert mirror.returncode == 0, mirror.stderr
    want = PlacementPrior.load(checkpoint).propose(cloud, k=3, ranking="joint", mirror=True)
    assert json.loads(mirror.stdout)["proposals"] == [p.to_dict() for p in want]
    bad = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(tmp_path / "none.ply"),
                          "--weights", str(checkpoint)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "not found" in bad.stderr
    junk = tmp_path / "junk.ply"
    junk.write_text("not a point cloud\n")
    bad = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(junk), "--weights", str(checkpoint)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "junk.ply: not a PLY file" in bad.stderr


def test_cli_predict_table_is_the_api_ranking(checkpoint, cloud, tmp_path):
    """The printed table (no --json) lists what ``propose`` returns, with the hull column under --hull."""
    path = tmp_path / "cloud.npy"
    np.save(path, cloud)
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(path), "--weights", str(checkpoint),
                          "--k", "4", "--ranking", "density", "--hull"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    header, *rows = out.stdout.strip().splitlines()
    assert header.split() == ["rank", "normal", "(x,", "y,", "z)", "density", "robust", "score", "hull"]
    want = PlacementPrior.load(checkpoint).propose(cloud, k=4, ranking="density", hull=True)
    assert len(rows) == len(want) >= 4
    for r, (row, p) in enumerate(zip(rows, want), 1):
        cells = row.replace(",", " ").split()
        assert int(cells[0]) == r
        np.testing.assert_allclose([float(x) for x in cells[1:4]], p.normal_C, atol=6e-4)
        assert cells[5] == ("-" if p.robustness is None else f"{p.robustness:.3f}")
        np.testing.assert_allclose([float(cells[4]), float(cells[6]), float(cells[7])],
                                   [p.density, p.score, p.hull], atol=6e-4)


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


@pytest.mark.filterwarnings("ignore:bf16 autocast on a CPU without native bf16")   # bf16 on any CPU, on purpose
def test_bf16_encoder_moves_proposals_by_a_fraction_of_a_degree():
    """bf16 autocast on the encoder (as trained) proposes the same normals as float32.

    Committed weights, example cloud: measured 0.05 deg worst, score change 0.04; the
    tolerance (0.5 deg, 0.15 in score) leaves room for other weights and CPUs.
    """
    from fliptosee.examples import EXAMPLE_CLOUD

    cloud = read_cloud(EXAMPLE_CLOUD)
    f32 = PlacementPrior.load().propose(cloud, ranking="joint")
    bf16 = PlacementPrior.load(bf16=True).propose(cloud, ranking="joint")
    a, b = np.array([p.normal_C for p in f32]), np.array([p.normal_C for p in bf16])
    match = (a @ b.T).argmax(1)                       # ranks may swap where scores are close
    assert sorted(match) == list(range(len(a)))
    assert np.degrees(np.arccos(np.clip((a * b[match]).sum(1), -1, 1))).max() < 0.5
    np.testing.assert_allclose([p.score for p in f32], [bf16[j].score for j in match], atol=0.15)


def test_hull_check_scores_the_prior_and_hull_candidates_alike(checkpoint, cloud):
    """hull=True: the prior's k candidates plus the hull faces they miss, every one scored
    by the prior's mixture log density + log q + log(p_hull + HULL_FLOOR); the best k."""
    import torch

    from fliptosee.geometry.stable_faces import observed_hull_faces
    from fliptosee.rescoring import HULL_FLOOR, hull_candidates, hull_probability

    prior = PlacementPrior.load(checkpoint)
    plain = prior.propose(cloud, k=5, ranking="joint")
    hull = prior.propose(cloud, k=5, ranking="joint", hull=True)
    points = prepare_cloud(cloud, prior.n_points)
    extra = hull_candidates(observed_hull_faces(points), np.array([p.normal_C for p in plain]), 5)
    pool = np.concatenate([[p.normal_C for p in plain], extra])
    assert len(hull) == 5 and len(pool) > 5                       # the hull adds candidates here
    with torch.no_grad():
        out = prior._forward(torch.from_numpy(points)[None])
        want = prior.net.score_normals(out, torch.from_numpy(pool).float()[None], "joint")
    score = want["scores"][0].double().numpy() + np.log(hull_probability(points, pool) + HULL_FLOOR)
    best = np.argsort(-score, kind="stable")[:5]
    np.testing.assert_allclose([p.normal_C for p in hull], pool[best], atol=1e-7)
    np.testing.assert_allclose([p.score for p in hull], score[best], atol=1e-5)
    np.testing.assert_allclose([p.density for p in hull], want["density"][0, best].numpy(), atol=1e-5)
    np.testing.assert_allclose([p.hull for p in hull], hull_probability(points, pool[best]), atol=1e-12)
    assert [p.score for p in hull] == sorted((p.score for p in hull), reverse=True)
    assert "hull" in hull[0].to_dict() and "hull" not in plain[0].to_dict()


def test_mirror_average_scores_the_candidates_of_both_images_alike(checkpoint, cloud):
    """mirror=True: the prior's k candidates plus the mirror image's (mirrored back) that name
    other faces, each scored by the log of the two mixtures' mean density + the mean of the two
    heads' log q; the best k.  The mirror image of the prepared cloud is the prepared mirror image."""
    from fliptosee.geometry.modes import pick_distinct
    from fliptosee.prior import PreparedClouds
    from fliptosee.rescoring import MIRROR

    M = MIRROR.numpy().astype(float)
    prior = PlacementPrior.load(checkpoint)
    plain = prior.propose(cloud, k=5, ranking="joint")
    image = prior.propose(cloud * M, k=5, ranking="joint")
    got = prior.propose(cloud, k=5, ranking="joint", mirror=True)
    prepared = PreparedClouds([cloud], prior.n_points)
    assert torch.equal(prepared.mirrored.batch, PreparedClouds([cloud * M], prior.n_points).batch)
    assert prepared.mirrored is prepared.mirrored                                # made once
    ours = np.array([p.normal_C for p in plain])
    back = np.array([p.normal_C for p in image]) * M
    pool = np.concatenate([ours, back[pick_distinct(back, 5, ours)]])
    assert len(pool) > 5                                           # the mirror image adds candidates here
    with torch.no_grad():
        s = [prior.net.score_normals(prior._forward(batch), torch.from_numpy(n).float()[None], "joint")
             for batch, n in ((prepared.batch, pool), (prepared.mirrored.batch, pool * M))]
    density = np.logaddexp(s[0]["density"][0].double(), s[1]["density"][0].double()) - np.log(2.0)
    log_q = (s[0]["log_q"][0].double() + s[1]["log_q"][0].double()).numpy() / 2
    score = density.numpy() + log_q
    best = np.argsort(-score, kind="stable")[:5]
    np.testing.assert_allclose([p.normal_C for p in got], pool[best], atol=1e-7)
    np.testing.assert_allclose([p.score for p in got], score[best], atol=1e-5)
    np.testing.assert_allclose([p.density for p in got], density[best], atol=1e-5)
    np.testing.assert_allclose([p.robustness for p in got], np.exp(log_q[best]), atol=1e-6)
    assert [p.hull for p in got] == [None] * 5
    both = prior.propose(cloud, k=5, ranking="joint", mirror=True, hull=True)    # the hull's faces join them
    assert len(both) == 5 and all(p.hull is not None for p in both)


def test_mirror_average_needs_a_mixture_and_the_mirror_encoding(checkpoint, cloud, tiny_mlp_checkpoint):
    mlp = PlacementPrior.load(tiny_mlp_checkpoint)
    with pytest.raises(ValueError, match="mirror average scores candidates by the prior's density; a mlp regressor"):
        mlp.propose(cloud, ranking="density", mirror=True)
    prior = PlacementPrior.load(checkpoint)
    with pytest.raises(ValueError, match=r"needs the clouds' mirror images encoded too: encode\(..., mirror=True\)"):
        prior.propose_encoded(prior.encode([cloud]), mirror=True)


def test_score_normals_is_the_mixture_log_density(checkpoint):
    """On a hand-built vMF mixture (in K = C), the closed form; at a sharp mean it exceeds
    that component's density score log pi + log C3(kappa) + kappa by the others' share only."""
    import torch

    from fliptosee.models.vmf import log_c3

    net = PlacementPrior.load(checkpoint, robustness=None).net
    kappa = torch.tensor([[150.0, 2.0]], dtype=torch.float64)
    out = {"R_CK": torch.eye(3, dtype=torch.float64)[None], "h": None,
           "log_weights": torch.tensor([[0.7, 0.3]], dtype=torch.float64).log(),
           "means": torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0]]], dtype=torch.float64), "kappa": kappa}
    n = torch.tensor([[[1.0, 0, 0], [0, 0, 1.0]]], dtype=torch.float64)
    got = net.score_normals(out, n, "density")["density"][0]
    lc3 = log_c3(kappa[0]).numpy()
    peak = np.log(0.7) + lc3[0] + 150.0                                  # the sharp one's density score
    want_x = np.logaddexp(peak, np.log(0.3) + lc3[1] - 2.0)              # + the broad one at n . mu = -1
    want_z = np.logaddexp(np.log(0.7) + lc3[0], np.log(0.3) + lc3[1])    # n . mu = 0 for both
    np.testing.assert_allclose(got.numpy(), [want_x, want_z], rtol=1e-12)
    assert 0 < got[0] - peak < 2e-4                                      # the broad component's share
    with pytest.raises(ValueError, match=r"ranking='joint' needs log_q \(a robustness head\)"):
        net.score_normals(out, n, "joint")


def test_hull_candidates_of_a_box_view():
    """2 x 1 x 1 box on a long face: the faces the given normals miss, most probable first,
    never the support (-z) and never within 10 deg of a given normal."""
    import itertools

    from fliptosee.geometry.stable_faces import observed_hull_faces
    from fliptosee.rescoring import hull_candidates

    corners = np.array(list(itertools.product((-1.0, 1.0), (-0.5, 0.5), (-0.5, 0.5))))
    faces = observed_hull_faces(corners)
    got = hull_candidates(faces, np.array([[0.0, 0.1, 0.995], [1.0, 0.0, 0.0]]), k=5)  # ~+z (5.7 deg), +x
    assert sorted(map(tuple, np.round(got, 9))) == [(-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 1.0, 0.0)]
    assert abs(got[0][1]) == 1.0                                    # a long face (more probable) first
    assert len(hull_candidates(faces, np.zeros((0, 3)), k=2)) == 2
    assert hull_candidates([], np.zeros((0, 3)), k=5).shape == (0, 3)


def test_hull_check_needs_a_mixture(cloud, tiny_mlp_checkpoint):
    """A regressor has no density to score the hull's candidates with: a clear error."""
    mlp = PlacementPrior.load(tiny_mlp_checkpoint)
    assert len(mlp.propose(cloud, ranking="density")) == 1
    with pytest.raises(ValueError, match="regressor has none"):
        mlp.propose(cloud, ranking="density", hull=True)


def test_hull_probability_of_a_box_view():
    """A 2 x 1 x 1 box resting on a long face (its 8 corners, centroid = COM): each other face
    scores its closed-form landing probability, the support face (-z) none; a flat cloud 0."""
    import itertools

    from fliptosee.rescoring import hull_probability

    corners = np.array(list(itertools.product((-1.0, 1.0), (-0.5, 0.5), (-0.5, 0.5))))
    solid = lambda a, b, d: 4.0 * np.arcsin(a * b / np.sqrt((a * a + d * d) * (b * b + d * d)))
    p_end, p_long = solid(0.5, 0.5, 1.0) / (4 * np.pi), solid(1.0, 0.5, 0.5) / (4 * np.pi)
    axes = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    np.testing.assert_allclose(hull_probability(corners + [3.0, 1.0, 0.5], axes),   # any offset
                               [p_end, p_end, p_long, p_long, p_long, 0.0], atol=1e-9)
    flat = corners.copy()
    flat[:, 2] = 0.0
    assert hull_probability(flat, axes).tolist() == [0.0] * 6


def test_a_prior_with_fewer_components_than_top_k_still_proposes(cloud):
    """The M = 4 ablation prior (top_k 5, no heads): up to 4 proposals, its 4 means by density."""
    from fliptosee.config import TrainConfig, load_config, to_dict
    from fliptosee.models.checkpoint import build_net, model_args

    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", ["n_components=4", "robustness_heads=false"])
    with torch.random.fork_rng():   # an untrained net, seeded without touching the global RNG
        torch.manual_seed(0)
        net = build_net(model_args(cfg))
    prior = PlacementPrior(net, {"train_config": to_dict(cfg)}, None)
    assert prior.top_k == 5 and prior.net.config.n_components == 4
    four = prior.propose(cloud, k=4, ranking="density")
    assert len(four) == 4
    np.testing.assert_array_equal([p.normal_C for p in prior.propose(cloud, k=3, ranking="density")],
                                  [p.normal_C for p in four[:3]])


def _predict(*args, cwd=None):
    """``fliptosee predict`` as a subprocess."""
    return subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", *map(str, args)], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def _one_error_line(proc, *fragments):
    """Exit 2, nothing on stdout, one stderr line that holds every fragment (no traceback)."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and proc.stdout == "" and len(lines) == 1, proc.stderr
    assert lines[0].startswith("fliptosee: error: ") and all(f in lines[0] for f in fragments), lines[0]


def test_a_cut_off_cloud_file_is_an_error_naming_it(tmp_path):
    """A PLY / PCD that holds fewer points than its header declares: open3d returned every
    declared point, the missing ones as zeros, and predict exited 0 on them."""
    import open3d as o3d

    from fliptosee.examples import EXAMPLE_CLOUD

    cut = tmp_path / "t.ply"
    cut.write_bytes(EXAMPLE_CLOUD.read_bytes()[:16000])    # `head -c 16000`, inside row 513
    with pytest.raises(ValueError, match=r"t.ply: the header declares 1024 vertices, the file holds 512 complete"):
        read_cloud(cut)
    _one_error_line(_predict(cut, "--json"), "t.ply", "1024 vertices")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).normal(size=(300, 3))))
    for name, ascii in (("a.ply", True), ("b.ply", False), ("c.pcd", True), ("d.pcd", False)):
        whole = tmp_path / name
        o3d.io.write_point_cloud(str(whole), pcd, write_ascii=ascii)
        np.testing.assert_array_equal(read_cloud(whole), np.asarray(o3d.io.read_point_cloud(str(whole)).points))
        part = tmp_path / f"part_{name}"
        part.write_bytes(whole.read_bytes()[:-100])          # the last 100 bytes lost
        with pytest.raises(ValueError, match=rf"part_{name}: the header declares 300 (vertices|points), the file "
                                             rf"holds 29\d"):
            read_cloud(part)


def test_cloud_files_read_as_open3d_reads_them(tmp_path):
    """Our PLY / PCD / XYZ readers against open3d's, on every format open3d writes."""
    import open3d as o3d

    rng = np.random.default_rng(1)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(257, 3)) * 0.1 + 3.0))
    pcd.normals = o3d.utility.Vector3dVector(rng.normal(size=(257, 3)))
    pcd.colors = o3d.utility.Vector3dVector(rng.uniform(size=(257, 3)))
    for name, kw in (("a.ply", {"write_ascii": True}), ("b.ply", {}), ("c.pcd", {"write_ascii": True}), ("d.pcd", {}),
                     ("e.pcd", {"compressed": True}), ("f.xyz", {})):
        path = tmp_path / name
        o3d.io.write_point_cloud(str(path), pcd, **kw)
        np.testing.assert_array_equal(read_cloud(path), np.asarray(o3d.io.read_point_cloud(str(path)).points), name)


def test_open3d_console_output_never_reaches_stdout_under_json(checkpoint, cloud, tmp_path):
    """A cut-off compressed PCD (the one format read through open3d): its warnings go to stderr."""
    import open3d as o3d

    path = tmp_path / "c.pcd"
    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud)), compressed=True)
    path.write_bytes(path.read_bytes()[:-500])
    out = _predict(path, "--json", "--weights", checkpoint)
    assert out.returncode == 2 and out.stdout == "", out.stdout
    assert "c.pcd: the header declares 3000 points, open3d read 0" in out.stderr.splitlines()[-1]


@pytest.mark.parametrize("array, fragment", [
    (np.arange(300).reshape(100, 3), "holds int64 values"),
    (np.array([[1.0, 2.0, 3.0]] * 40, dtype=object), "not a readable .npy array"),
    (np.zeros((100, 2)), "holds an array of shape (100, 2)"),
    (np.zeros(300), "holds an array of shape (300,)"),
    (np.full((100, 3), np.nan), "need at least 32 finite points, got 0 (of 100"),
    (np.ones((100, 3)), "all points are identical"),
])
def test_a_bad_npy_is_one_line_naming_it_before_the_model_loads(tmp_path, array, fragment):
    """--weights names a file that is no checkpoint: the cloud's error comes first, so the cloud
    was checked before the model was loaded."""
    path = tmp_path / "bad.npy"
    np.save(path, array, allow_pickle=True)
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    _one_error_line(_predict(path, "--json", "--weights", junk), "bad.npy: ", fragment)


def test_output_and_input_paths_are_checked_before_the_model_loads(checkpoint, cloud, tmp_path):
    path = tmp_path / "cloud.npy"
    np.save(path, cloud)
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    _one_error_line(_predict(path, "--plot", tmp_path, "--weights", junk), f"--plot: {tmp_path} is a directory")
    (tmp_path / "file").write_text("")
    _one_error_line(_predict(path, "--plot", tmp_path / "file" / "p.png", "--weights", junk), "is a file, not a directory")
    _one_error_line(_predict(tmp_path / "nowhere.ply", "--weights", junk), "point cloud not found", "nowhere.ply")
    _one_error_line(_predict(path, "--weights", tmp_path / "gone.pt"), "checkpoint not found", "gone.pt")
    _one_error_line(_predict(path, "--weights", junk), "junk.pt is not a readable checkpoint")
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_error_line(_predict(empty, "--weights", junk), "empty is a directory without point cloud files")
    _one_error_line(_predict(path, "--threads", "0", "--weights", junk), "--threads must be >= 1, got 0")
    _one_error_line(_predict(path, "--k", "15", "--weights", checkpoint), "k must be in [1, 14]")


def test_a_checkpoint_without_what_inference_reads_names_the_file_and_key(checkpoint, cloud, tmp_path):
    from fliptosee.models.checkpoint import load_checkpoint, save_checkpoint

    ck = load_checkpoint(checkpoint)
    for key, drop in (("model_args.prior", lambda c: c["model_args"].pop("prior")),
                      ("state_dict", lambda c: c.pop("state_dict")),
                      ("train_config.n_points", lambda c: c["train_config"].pop("n_points"))):
        broken = {**ck, "model_args": dict(ck["model_args"]), "train_config": dict(ck["train_config"])}
        drop(broken)
        path = tmp_path / f"no_{key}.pt"
        save_checkpoint(path, broken)
        with pytest.raises(ValueError, match=rf"no_{key}.pt is not a complete fliptosee checkpoint: no {key} "):
            PlacementPrior.load(path)
    np.save(tmp_path / "cloud.npy", cloud)
    _one_error_line(_predict(tmp_path / "cloud.npy", "--weights", tmp_path / "no_model_args.prior.pt"),
                    "no_model_args.prior.pt is not a complete fliptosee checkpoint: no model_args.prior")
    save_checkpoint(tmp_path / "wrong.pt", {**ck, "state_dict": {"x": torch.zeros(1)}})
    with pytest.raises(ValueError, match=r"wrong.pt: its state_dict does not fit its model_args"):
        PlacementPrior.load(tmp_path / "wrong.pt")


def test_many_clouds_in_one_call_each_as_alone(checkpoint, cloud, tmp_path):
    """Files, a directory and a pattern: one JSON line per cloud, named, each what that file
    alone gives; one bad file among them is named and nothing is predicted."""
    folder = tmp_path / "views"
    folder.mkdir()
    clouds = {"a.npy": cloud, "b.npy": cloud[:, [1, 0, 2]], "c.npy": cloud * [1.0, 0.5, 2.0]}
    for name, c in clouds.items():
        np.save(folder / name, c)
    (folder / "notes.txt").write_text("not a cloud")
    prior = PlacementPrior.load(checkpoint)   # a single-file call prints what propose gives (above)
    alone = {name: [p.to_dict() for p in prior.propose(c, k=3)] for name, c in clouds.items()}
    out = _predict(folder / "c.npy", folder, str(folder / "[ab].npy"), "--json", "--k", "3", "--weights", checkpoint)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line["file"] for line in lines] == [str(folder / n) for n in ("c.npy", "a.npy", "b.npy", "c.npy", "a.npy",
                                                                          "b.npy")]
    assert all(line["proposals"] == alone[Path(line["file"]).name] for line in lines)
    np.save(folder / "d.npy", np.zeros((10, 3)))
    _one_error_line(_predict(folder, "--json", "--weights", checkpoint), "d.npy: need at least 32 finite points")
    table = _predict(folder / "a.npy", folder / "b.npy", "--k", "2", "--weights", checkpoint).stdout.splitlines()
    assert table[0] == str(folder / "a.npy") and table[5] == str(folder / "b.npy") and table[4] == ""
    _one_error_line(_predict(folder / "a.npy", folder / "b.npy", "--plot", tmp_path / "p.png", "--weights",
                             checkpoint), "--plot draws one cloud; 2 are given")


def test_far_outliers_are_isolated_points_beyond_the_stated_reach():
    """The rule (fliptosee.geometry.clouds.far_outliers): with s the median distance to the 4th
    neighbour and R = 32 s, a point with 4 others within R stays, one with fewer than 4 within
    2 sqrt(3) R goes; a clean cloud prepares exactly as before."""
    from fliptosee.geometry.clouds import clean, far_outliers, kth_neighbour_spacing

    rng = np.random.default_rng(3)
    box = rng.uniform(-1, 1, (2000, 3)) * [0.08, 0.04, 0.02]
    assert not far_outliers(box).any()
    R = 32 * kth_neighbour_spacing(box)
    far = np.array([10 * R, 0.0, 0.0])
    four = far + rng.normal(size=(4, 3)) * 0.01 * R        # each has 3 others near: all go
    five = -far + rng.normal(size=(5, 3)) * 0.01 * R       # each has 4 others near: all stay
    near = np.array([[0.08 + 0.5 * R, 0.0, 0.0]])          # within R of the box: stays
    cloud = np.vstack([box, four, five, near])
    assert kth_neighbour_spacing(cloud) == pytest.approx(kth_neighbour_spacing(box), rel=0.1)
    np.testing.assert_array_equal(np.flatnonzero(far_outliers(cloud)), 2000 + np.arange(4))
    np.testing.assert_array_equal(clean(np.vstack([box, [[1e3, 1e3, 1e3]]])), box)
    np.testing.assert_array_equal(prepare_cloud(np.vstack([box[:7], [[5e2, 0, 0]], box[7:]]), 1024, seed=2),
                                  prepare_cloud(box, 1024, seed=2))       # as if it had never been there


def test_an_upside_down_cloud_warns_that_the_table_is_not_under_it(checkpoint, tmp_path):
    """The example view passes the support-plane check; the same view with +z pointing down sees
    its top face at the bottom, which no camera above a table can: a warning on stderr, the
    JSON on stdout intact."""
    import warnings

    from fliptosee.examples import EXAMPLE_CLOUD
    from fliptosee.geometry.clouds import check_support_plane, support_plane_problem

    view = read_cloud(EXAMPLE_CLOUD)
    assert support_plane_problem(view) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_support_plane(view)
    with pytest.warns(UserWarning, match=r"flipped: a face is seen at the bottom of the cloud \(38 % of its points"):
        check_support_plane(view * [1.0, 1.0, -1.0], "flipped")
    flat = view.copy()
    flat[:, 2] = flat[:, 2] * -0.1                         # upside down but flat: cannot be told, no warning
    assert support_plane_problem(flat) is None
    path = tmp_path / "down.npy"
    np.save(path, view * [1.0, 1.0, -1.0])
    out = _predict(path, "--json", "--weights", checkpoint)
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout)["proposals"]) == 5
    assert out.stderr.startswith(f"fliptosee: warning: {path}: a face is seen at the bottom"), out.stderr


# Golden output of the committed vMF prior on the example cloud with both rescorings (joint
# ranking, k = 5), recorded when they moved out of PlacementPrior into fliptosee.rescoring (bit
# for bit equal then, on 192 weight x head x ranking x rescoring x k cases and 4 clouds).
# Regenerate only when a rescoring or the committed weights change on purpose (say so in the
# commit): print [(p.normal_C.round(6).tolist(), round(p.score, 6)) for p in got].
# Tolerance 1e-4: float32 kernels of other CPUs move these by ~1e-6; a change to a rescoring by far more.
GOLDEN_HULL_MIRROR = [([-0.001746, 0.000185, 0.999998], -0.5004), ([0.999913, -0.013169, -0.000268], -1.699643),
                      ([0.00326, 0.705592, 0.70861], -3.29589), ([-0.012045, -0.999927, -0.000498], -3.554422),
                      ([-0.46894, -0.392838, -0.791058], -4.931987)]


def test_the_rescorings_give_what_they_gave_inside_the_prior():
    from fliptosee.examples import EXAMPLE_CLOUD

    got = PlacementPrior.load().propose(read_cloud(EXAMPLE_CLOUD), k=5, ranking="joint", hull=True, mirror=True)
    print("golden:", [(p.normal_C.round(6).tolist(), round(p.score, 6)) for p in got])
    assert len(got) == len(GOLDEN_HULL_MIRROR)
    for p, (normal, score) in zip(got, GOLDEN_HULL_MIRROR):
        np.testing.assert_allclose(p.normal_C, normal, atol=1e-4)
        assert p.score == pytest.approx(score, abs=1e-4)


def test_committed_weights_load_by_name(cloud, tmp_path, monkeypatch):
    """A bare name is the committed ``<name>.pt`` (the default is ``vmf_blocks``); an unknown
    name is one line listing the names there are, exit 2; a path stays a path, also in a config."""
    from fliptosee.config import load_config
    from fliptosee.named_weights import committed_names, is_weights_name, weights_path
    from fliptosee.robot.config import DemoConfig

    assert PlacementPrior.load("vmf_blocks").weights_digest == PlacementPrior.load().weights_digest
    assert PlacementPrior.load("vmf_blocks_s1").weights_digest != PlacementPrior.load().weights_digest
    assert {"vmf_blocks", "vmf_blocks_s1", "gmm_blocks"} <= set(committed_names())
    with pytest.raises(FileNotFoundError, match=r"no committed weights named 'vmf_nope' \(committed: gmm_blocks, "):
        weights_path("vmf_nope")
    assert weights_path("runs/x/model.pt") == Path("runs/x/model.pt")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").write_bytes(b"")   # a file of that name here is a path
    assert is_weights_name("vmf_blocks") and not is_weights_name("mine") and not is_weights_name("a.pt")
    (tmp_path / "demo.yaml").write_text("weights: vmf_blocks_s1\n")
    assert load_config(DemoConfig, tmp_path / "demo.yaml").weights == "vmf_blocks_s1"   # not read as a path

    np.save(tmp_path / "c.npy", cloud)
    by_name = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", "c.npy", "--weights", "vmf_blocks_s1",
                              "--json"], capture_output=True, text=True, timeout=120)
    assert by_name.returncode == 0, by_name.stderr
    want = PlacementPrior.load("vmf_blocks_s1").propose(cloud, k=5, ranking="joint")
    assert json.loads(by_name.stdout)["proposals"] == [p.to_dict() for p in want]
    bad = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", "c.npy", "--weights", "vmf_nope"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no committed weights named 'vmf_nope'" in bad.stderr
