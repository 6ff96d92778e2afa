"""Estimated surface normals as extra input channels (``TrainConfig.normals``, off by default).

The closed forms and invariances of :func:`fliptosee.geometry.clouds.view_normals`, the encoder's
6-channel SA1, the training path that turns them with the augmentation, and a tiny checkpoint
trained with them that loads through :class:`PlacementPrior` and stays yaw-equivariant; the
committed (xyz-only) weights propose what they proposed before the option existed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from fliptosee.config import TrainConfig, load_config, to_dict
from fliptosee.geometry.clouds import NORMALS_K, view_normals
from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder, gather
from fliptosee.prior import PlacementPrior, PreparedClouds

ROOT = Path(__file__).resolve().parents[1]


def yaw(phi: float) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_view(n: int = 600, seed: int = 0) -> np.ndarray:
    """Points on the three faces of a box a camera above its +x+y+z corner sees (no ties)."""
    rng = np.random.default_rng(seed)
    half = np.array([0.08, 0.05, 0.03])
    p = rng.uniform(-1, 1, (n, 3)) * half
    face = rng.integers(3, size=n)
    p[np.arange(n), face] = half[face]
    return p + [0.4, -0.2, 0.1]


# ---------------------------------------------------------------- view_normals

@pytest.mark.parametrize("normal, expected", [
    ((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),      # a table-top: up
    ((1.0, 2.0, -3.0), (-1.0, -2.0, 3.0)),   # tilted: the up-facing side (n . e_z r > 0)
    ((0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),      # vertical, through o: the tie rule, n_z ~ 0, n_x ~ 0, so +y
    ((-1.0, 1.0, 0.0), (1.0, -1.0, 0.0)),    # vertical: the tie rule's +x
])
def test_points_on_a_plane_get_its_normal_exactly(normal, expected):
    """Every point of a plane cloud gets the plane's normal; the sign is the convention's
    (outward from o = centroid - r e_z, which lies on a vertical plane: then n_z, n_x, n_y)."""
    n = np.array(normal) / np.linalg.norm(normal)
    a = np.cross(n, [0.3, 0.5, 0.7])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = np.random.default_rng(1).uniform(-1, 1, (400, 2))
    points = uv[:, :1] * a + uv[:, 1:] * b + [0.2, -0.1, 0.5]
    want = np.array(expected) / np.linalg.norm(expected)
    np.testing.assert_allclose(view_normals(points), np.tile(want, (400, 1)), atol=1e-12)   # float64 rounding


def fibonacci_sphere(m: int) -> np.ndarray:
    i = np.arange(m) + 0.5
    z = 1 - 2 * i / m
    phi = np.pi * (1 + 5 ** 0.5) * i
    return np.column_stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z])


def test_a_sphere_gets_radial_normals_outward_or_towards_a_viewpoint():
    """On a sphere the PCA normal is radial, outward by the convention (o is the south pole,
    below every point) at any offset and unit, and inward when oriented towards the centre."""
    p = fibonacci_sphere(3000)
    n = view_normals(0.05 * p + [1.0, 2.0, 0.3])
    assert (n * p).sum(1).min() > 0.9995        # 16 neighbours span ~0.15 rad: measured 0.99985
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(view_normals(p), n, atol=1e-12)   # offset and unit: rounding only
    np.testing.assert_array_equal(view_normals(p, viewpoint=np.zeros(3)), -view_normals(p))   # same PCA


def test_view_normals_turn_with_a_yaw_and_a_mirror_and_follow_a_permutation():
    """Turning the cloud about z turns its normals, mirroring it (x -> -x) mirrors them, and
    permuting its points permutes them.  Tolerance 1e-9: only float64 rounding of the rotated
    coordinates differs (measured 6e-15)."""
    p = box_view()
    n = view_normals(p)
    for phi in (0.3, np.pi / 2, 2.5):
        R = yaw(phi)
        np.testing.assert_allclose(view_normals(p @ R.T), n @ R.T, atol=1e-9)
    M = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(view_normals(p * M), n * M, atol=1e-9)
    perm = np.random.default_rng(2).permutation(len(p))
    np.testing.assert_allclose(view_normals(p[perm]), n[perm], atol=1e-12)
    np.testing.assert_array_equal(view_normals(p), n)   # deterministic


def test_view_normals_of_a_box_view_face_the_faces_outward():
    """Inside each seen face of a box (away from its edges) the normal is the face's outward one."""
    p = box_view(2000)
    n = view_normals(p)
    local = p - [0.4, -0.2, 0.1]
    half = np.array([0.08, 0.05, 0.03])
    for axis in range(3):
        on_face = np.isclose(local[:, axis], half[axis])
        others = [a for a in range(3) if a != axis]
        inner = on_face & np.all(np.abs(local[:, others]) < half[others] - 0.015, axis=1)
        assert inner.sum() > 20
        np.testing.assert_allclose(n[inner], np.tile(np.eye(3)[axis], (inner.sum(), 1)), atol=1e-9)


def test_view_normals_refuse_a_bad_cloud_or_k():
    with pytest.raises(ValueError, match=r"\(N >= 3, 3\) cloud"):
        view_normals(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="k must be an integer >= 3"):
        view_normals(box_view(), k=2)
    assert view_normals(box_view(5), k=16).shape == (5, 3)   # k beyond N uses all N


# ---------------------------------------------------------------- encoder

SMALL = PointNet2Config(npoint=(64, 16), radius=(0.3, 0.6), nsample=(16, 8), width=0.25, feature_dim=32)


def test_the_encoder_takes_normals_exactly_when_configured():
    assert PointNet2Encoder(SMALL).sa1.linears[0].in_features == 3
    enc = PointNet2Encoder(dataclasses.replace(SMALL, normals_k=16)).eval()
    assert enc.sa1.linears[0].in_features == 6   # [p_j - c, n_j]
    g = torch.Generator().manual_seed(0)
    points = torch.randn(2, 128, 3, generator=g)
    normals = torch.nn.functional.normalize(torch.randn(2, 128, 3, generator=g), dim=-1)
    with torch.no_grad():
        h = enc(points, None, normals)
        assert not torch.allclose(h, enc(points, None, -normals))   # it reads them
        with pytest.raises(ValueError, match=r"takes normals \(normals_k = 16\), got none"):
            enc(points)
        with pytest.raises(ValueError, match="shaped like the points"):
            enc(points, None, normals[:, :64])
        with pytest.raises(ValueError, match="takes no normals"):
            PointNet2Encoder(SMALL)(points, None, normals)
    for bad in (2, -1, True, 1.5):
        with pytest.raises(ValueError, match="normals_k must be 0"):
            dataclasses.replace(SMALL, normals_k=bad)


def test_sa1_with_normals_is_the_mlp_of_offsets_and_normals():
    """Twin check: SA1's per-point first layer equals the MLP on the grouped concatenation
    [p_j - c, n_j] (float64, eval mode; folding and the per-point split differ by rounding only)."""
    enc = PointNet2Encoder(dataclasses.replace(SMALL, normals_k=16)).double().eval()
    g = torch.Generator().manual_seed(1)
    p = torch.randn(2, 128, 3, generator=g, dtype=torch.float64)
    n = torch.nn.functional.normalize(torch.randn(2, 128, 3, generator=g, dtype=torch.float64), dim=-1)
    sa1 = enc.sa1
    idx = sa1.indices(p)
    with torch.no_grad():
        c, fast = sa1(p, n, idx)
        x = torch.cat([gather(p, idx.neighbours) - c.unsqueeze(2), gather(n, idx.neighbours)], dim=-1)
        for linear, norm in zip(sa1.linears, sa1.norms):
            x = norm(linear(x))
    torch.testing.assert_close(fast, x.amax(dim=2), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- training path

def test_yaw_batch_turns_normals_as_the_targets_and_leaves_them_unjittered():
    from fliptosee.models.train import yaw_batch

    g = torch.Generator().manual_seed(3)
    points, targets = torch.randn(50, 6, 3, generator=g), torch.randn(50, 8, 3, generator=g)
    normals = torch.nn.functional.normalize(torch.randn(50, 6, 3, generator=g), dim=-1)
    for mirror in (False, True):
        plain = yaw_batch(points, targets, torch.Generator().manual_seed(0), 0.01, mirror)
        p, t, n = yaw_batch(points, targets, torch.Generator().manual_seed(0), 0.01, mirror, normals)
        assert len(plain) == 2   # without normals: what it always returned, drawn alike
        torch.testing.assert_close(p, plain[0], rtol=0, atol=0)
        torch.testing.assert_close(t, plain[1], rtol=0, atol=0)
        Q = torch.linalg.lstsq(targets, t).solution                 # each sample's map (B, 3, 3)
        torch.testing.assert_close(n, normals @ Q, atol=1e-5, rtol=0)
        torch.testing.assert_close(n.norm(dim=-1), torch.ones(50, 6), atol=1e-6, rtol=0)   # not jittered


def test_cache_normals_are_view_normals_kept_on_disk(tmp_path):
    from fliptosee.models.checkpoint import build_net, model_args
    from fliptosee.models.train import cache_normals

    cfg = load_config(TrainConfig, ROOT / "configs" / "train_tiny.yaml", ["normals=true"])
    net = build_net(model_args(cfg))
    clouds = np.stack([box_view(256, s).astype(np.float32) for s in range(3)])
    got = cache_normals(net, clouds, root=tmp_path)
    assert got.dtype == np.float32 and got.shape == (3, 256, 3)
    np.testing.assert_array_equal(got, np.stack([view_normals(c, NORMALS_K).astype(np.float32) for c in clouds]))
    assert len(list(tmp_path.glob("normals-*.npz"))) == 1
    np.testing.assert_array_equal(cache_normals(net, clouds, root=tmp_path), got)   # read back
    assert cache_normals(build_net(model_args(dataclasses.replace(cfg, normals=False))), clouds) is None


def test_the_option_is_a_validated_setting_that_a_run_cannot_change_on_resume():
    from fliptosee.models.train import _check_resume

    assert TrainConfig().normals is False   # the paper's recipe: xyz
    with pytest.raises(ValueError, match="normals"):
        load_config(TrainConfig, None, ["normals=often"])
    with pytest.raises(ValueError, match="TrainConfig.normals must be true or false"):
        TrainConfig(normals=1)
    cfg = load_config(TrainConfig, ROOT / "configs" / "train_tiny.yaml", [])
    old = {"train_config": {k: v for k, v in to_dict(cfg).items() if k != "normals"}}   # from before the option
    _check_resume(old, cfg, None, Path("last.pt"))                                      # it ran xyz: resumes
    with pytest.raises(ValueError, match="cannot resume last.pt with a different normals: False -> True"):
        _check_resume(old, dataclasses.replace(cfg, normals=True), None, Path("last.pt"))


# ---------------------------------------------------------------- checkpoints and prediction

@pytest.fixture(scope="module")
def normals_checkpoint(tmp_path_factory) -> Path:
    """A vMF prior with both heads, trained here with ``normals=true`` for one epoch on the tiny table."""
    from fliptosee.models.train import run

    root = tmp_path_factory.mktemp("normals")
    cfg = load_config(TrainConfig, ROOT / "configs" / "train_tiny.yaml",
                      [f"out_dir={root}/runs", f"cache_dir={root}/cache", "max_epochs=1", "head_epochs=1",
                       "normals=true", "name=tiny_normals"])
    return Path(run(cfg, progress=False))


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(-1, 1, (3000, 3)) * [0.08, 0.04, 0.02] + [1.0, 2.0, 0.3]


def test_a_normals_checkpoint_records_them_and_the_prior_reads_them(normals_checkpoint, cloud):
    from fliptosee.models.checkpoint import load_checkpoint

    ck = load_checkpoint(normals_checkpoint)
    assert ck["train_config"]["normals"] is True
    assert ck["model_args"]["prior"]["encoder"]["normals_k"] == NORMALS_K
    prior = PlacementPrior.load(normals_checkpoint)
    assert prior.net.encoder.sa1.linears[0].in_features == 6
    prepared = PreparedClouds([cloud], prior.n_points)
    normals = prepared.normals(NORMALS_K)
    np.testing.assert_array_equal(normals[0].numpy(), view_normals(prepared.batch[0].numpy()).astype(np.float32))
    with torch.no_grad():
        out = prior._forward(prepared.batch, None, None, normals)
        flipped = prior._forward(prepared.batch, None, None, -normals)
        assert not torch.allclose(out["h"], flipped["h"])
        with pytest.raises(ValueError, match="takes normals"):
            prior._forward(prepared.batch)
    # The mirror images' normals are the clouds' mirrored, which is what the convention gives them.
    M = torch.tensor([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(prepared.mirrored.normals(NORMALS_K).numpy(),
                               view_normals((prepared.batch[0] * M).numpy()).astype(np.float32)[None],
                               atol=1e-5)   # float32 rounding of the mirrored points
    props = prior.propose(cloud, k=5, ranking="joint", hull=True, mirror=True)
    assert len(props) == 5 and all(abs(np.linalg.norm(p.normal_C) - 1) < 1e-5 for p in props)


@pytest.mark.parametrize("phi", [0.7, np.pi / 2, 2.5, np.pi])
def test_a_normals_prior_is_yaw_equivariant(normals_checkpoint, cloud, phi):
    """As for xyz (tests/test_predict.py): the normals turn with the cloud into the same frame K.
    Tolerance that test's, 1e-3 rad (measured 5.4e-4 rad worst over these angles)."""
    prior = PlacementPrior.load(normals_checkpoint)
    R = yaw(phi)
    a = prior.propose(cloud, ranking="joint")
    b = prior.propose(cloud @ R.T, ranking="joint")
    for pa, pb in zip(a, b):
        assert np.arccos(np.clip(np.dot(R @ pa.normal_C, pb.normal_C), -1, 1)) < 1e-3
        assert pb.score == pytest.approx(pa.score, abs=1e-4)


def test_predict_runs_on_a_normals_checkpoint(normals_checkpoint, cloud, tmp_path, capsys):
    import json

    from fliptosee.cli import main

    np.save(tmp_path / "x.npy", cloud)
    assert main(["predict", str(tmp_path / "x.npy"), "--json", "--weights", str(normals_checkpoint)]) == 0
    got = [p["normal"] for p in json.loads(capsys.readouterr().out)["proposals"]]
    want = [p.normal_C for p in PlacementPrior.load(normals_checkpoint).propose(cloud)]
    np.testing.assert_allclose(got, want, atol=1e-6)   # the JSON rounds to 6 decimals


# The committed weights' joint top 5 on the example view, computed before normals existed
# (candidate_aligned head, no hull, no mirror).  Regenerate when the committed weights change.
COMMITTED_JOINT_TOP5 = [[-0.001746, 0.000185, 0.999998], [0.999913, -0.013169, -0.000268],
                        [-0.012045, -0.999927, -0.000498], [0.013464, 0.999909, -0.000737],
                        [-0.999829, 0.016697, -0.007911]]
COMMITTED_JOINT_SCORES = [0.83865, 0.64256, 0.58715, 0.39955, 0.31232]


def test_xyz_weights_from_before_the_option_load_and_propose_as_before():
    """The committed weights have no ``normals_k``: they load as xyz only, the encoder runs its
    xyz path bit for bit (SA1 without features), and the proposals are those recorded before the
    option (measured equal bit for bit on this machine; 1e-5: other CPUs' last digits)."""
    from fliptosee.examples import EXAMPLE_CLOUD
    from fliptosee.geometry.cloud_files import read_cloud
    from fliptosee.models.canonical import to_K
    from fliptosee.models.checkpoint import load_checkpoint
    from fliptosee.prior import DEFAULT_WEIGHTS

    assert "normals_k" not in load_checkpoint(DEFAULT_WEIGHTS)["model_args"]["prior"]["encoder"]
    prior = PlacementPrior.load()
    assert prior.net.encoder.config.normals_k == 0
    cloud = read_cloud(EXAMPLE_CLOUD)
    props = prior.propose(cloud, k=5, ranking="joint")
    np.testing.assert_allclose([p.normal_C for p in props], COMMITTED_JOINT_TOP5, atol=1e-5)
    np.testing.assert_allclose([p.score for p in props], COMMITTED_JOINT_SCORES, atol=1e-4)
    prepared = PreparedClouds([cloud], prior.n_points)
    enc = prior.net.encoder
    with torch.no_grad():
        idx1, idx2 = prepared.indices(enc)
        points_K = to_K(prepared.batch, prepared.R_CK)
        by_hand = enc.sa3(*enc.sa2(*enc.sa1(points_K, None, idx1), idx2))   # the encoder before the option
        assert torch.equal(prior._forward_prepared(prepared)["h"], by_hand)
