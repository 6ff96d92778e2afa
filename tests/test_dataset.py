"""Tests for fliptosee.data.dataset: sample lists, items, seeding and train augmentation."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Subset

from fliptosee.data import views
from fliptosee.data.dataset import PlacementDataset
from fliptosee.data.table import GroundTruthTable
from fliptosee.geometry.rotations import rot_z

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny"
N = 256  # points per item: enough for the checks below and 4x cheaper to sample than 1024
SPLITS = ("train", "val", "test", "ood")


@pytest.fixture(scope="module")
def table():
    return GroundTruthTable.load(TINY)


def n_usable_placements(table, splits):
    """Placements with at least one alternative, counted straight from the table."""
    return sum(len(p.targets_C) > 0 for o in table.objects if o.split in splits and o.kept
               for p in o.placements())


def fitted_yaw(p, q):
    """Least-squares angle theta with q ~ rot_z(theta) p for (N, 3) points about the z axis."""
    return np.arctan2(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]), np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]))


# ---------------------------------------------------------------- sample lists
@pytest.mark.parametrize("splits", [("train",), ("val", "test"), SPLITS])
def test_lengths_match_table(table, splits):
    n = n_usable_placements(table, splits)
    assert n > 0
    assert len(PlacementDataset(table, splits, "train", n_points=N)) == n
    ev = PlacementDataset(table, splits, "eval", n_points=N)
    assert len(ev) == 4 * n
    assert [v for _, v in ev.samples[:8]] == list(views.EVAL_VIEWS) * 2


def test_skips_unkept_objects_and_placements_without_alternatives(table):
    objects = [copy.deepcopy(o.raw) for o in table.objects]
    lonely = copy.deepcopy(table.split("train")[0].raw)
    lonely.update(id="lonely", modes=lonely["modes"][:1])  # one mode: T = 0 for its only placement
    rejected = {"id": "999_not_a_scan", "kind": "ycb", "split": "train", "voxels": None, "mass": 0.1,
                "modes": lonely["modes"] * 3, "ycb_filter": {"keep": False, "major_modes": [], "coverage": 0.0}}
    synthetic = GroundTruthTable(table.header, objects + [lonely, rejected])
    ds = PlacementDataset(synthetic, ["train"], "train", n_points=N)
    assert len(ds) == n_usable_placements(table, ("train",))
    assert {e.object_index for e in ds.entries} <= set(range(len(objects)))  # neither extra is used


def test_bad_arguments_raise(table):
    with pytest.raises(ValueError, match=r"valid splits are \['ood', 'test', 'train', 'val'\]"):
        PlacementDataset(table, ["train", "validation"])
    with pytest.raises(ValueError, match="mode must be one of"):
        PlacementDataset(table, ["train"], "test")
    with pytest.raises(ValueError, match="max_targets"):
        PlacementDataset(table, ["train"], max_targets=0)


# ---------------------------------------------------------------- items
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_item_shapes_dtypes_and_padding(table, mode):
    ds = PlacementDataset(table, ["test"], mode, n_points=N, max_targets=14)
    item = ds[0]
    assert item["points"].shape == (N, 3) and item["points"].dtype == torch.float32
    assert item["targets"].shape == (14, 3) and item["targets"].dtype == torch.float32
    assert item["target_mask"].shape == (14,) and item["target_mask"].dtype == torch.bool
    assert item["robustness"].shape == (14,) and item["robustness"].dtype == torch.float32
    assert all(isinstance(item[k], int) for k in ("object_index", "placement", "view"))
    p = table.objects[item["object_index"]].placement(item["placement"])
    t = len(p.targets_C)
    assert item["target_mask"].tolist() == [True] * t + [False] * (14 - t)
    assert torch.all(item["targets"][t:] == 0) and torch.all(item["robustness"][t:] == 0)
    np.testing.assert_allclose(item["robustness"][:t], p.robustness, atol=1e-7)  # float32 rounding
    # float32 storage: unit norm to ~1e-7; 1e-6 leaves margin.
    np.testing.assert_allclose(item["targets"][:t].norm(dim=1), 1.0, atol=1e-6)
    assert 0 <= item["view"] < views.N_VIEWS

    batch = next(iter(DataLoader(ds, batch_size=3)))  # default collate stacks the dict
    assert batch["points"].shape == (3, N, 3) and batch["target_mask"].shape == (3, 14)
    assert batch["object_index"].dtype == torch.int64


def test_eval_targets_are_the_tables_targets_in_C(table):
    ds = PlacementDataset(table, SPLITS, "eval", n_points=N)
    for k in range(0, len(ds), 37):  # a spread of objects, placements and all four views
        item = ds[k]
        p = table.objects[item["object_index"]].placement(item["placement"])
        t = len(p.targets_C)
        assert item["view"] == views.EVAL_VIEWS[k % 4]
        np.testing.assert_allclose(item["targets"][:t].numpy(), p.targets_C, atol=1e-7)  # float32 rounding
        pts = item["points"].numpy().astype(float)
        # C: zero mean (float32 sums of N points, ~1e-7 each) and max radius exactly 1.
        np.testing.assert_allclose(pts.mean(axis=0), 0.0, atol=1e-6)
        assert np.linalg.norm(pts, axis=1).max() == pytest.approx(1.0, abs=1e-6)


def test_truncation_keeps_most_frequent_modes(table):
    ds = PlacementDataset(table, ["test"], "eval", n_points=N, max_targets=4)
    big = [e for e in ds.entries if len(table.objects[e.object_index].placement(e.placement).targets_C) > 4]
    assert big, "the test split has a placement with more than 4 alternatives"
    for e in big:
        record = table.objects[e.object_index]
        p = record.placement(e.placement)
        order = np.argsort(-record.frequencies[p.target_modes], kind="stable")[:4]
        assert sorted(e.target_modes) == sorted(p.target_modes[order])
        assert record.frequencies[e.target_modes].min() >= np.sort(record.frequencies[p.target_modes])[-4]
        np.testing.assert_array_equal(e.targets_C, p.targets_C[np.searchsorted(p.target_modes, e.target_modes)])
    k = 4 * ds.entries.index(big[0])
    assert ds[k]["target_mask"].all() and ds[k]["targets"].shape == (4, 3)


# ---------------------------------------------------------------- seeding
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_seed_reproduces_and_distinguishes(table, mode):
    a, b = (PlacementDataset(table, ["val"], mode, n_points=N, seed=s) for s in (3, 3))
    c = PlacementDataset(table, ["val"], mode, n_points=N, seed=4)
    k = 5
    b[k + 1]  # order and caching must not matter
    assert torch.equal(a[k]["points"], b[k]["points"]) and torch.equal(a[k]["targets"], b[k]["targets"])
    assert not torch.equal(a[k]["points"], c[k]["points"])


def test_epochs_differ_and_workers_agree(table):
    ds = PlacementDataset(table, ["train"], "train", n_points=N, seed=1)
    e0 = ds[2]["points"]
    ds.set_epoch(1)
    assert not torch.equal(e0, ds[2]["points"])
    ds.set_epoch(0)
    assert torch.equal(e0, ds[2]["points"])
    sub = Subset(ds, range(6))
    serial = torch.stack([ds[i]["points"] for i in range(6)])
    parallel = torch.cat([b["points"] for b in DataLoader(sub, batch_size=2, num_workers=2)])
    assert torch.equal(serial, parallel)


# ---------------------------------------------------------------- augmentation
def test_train_yaw_is_applied_identically_to_points_and_targets(table):
    ds = PlacementDataset(table, ["train", "ood"], "train", n_points=N, jitter_sigma=0.0)
    yaws = []
    for k in range(0, len(ds), 9):
        d = ds.draw(k)
        R_WO = table.objects[d.object_index].placement(d.placement).R_WO
        p_WO = views.resting_position_W(ds.rigid_object(d.object_index), R_WO)
        # The raw observation is the un-augmented render of the drawn view.
        np.testing.assert_allclose(d.observation.camera_W, p_WO + views.camera_positions()[d.view], atol=1e-12)
        R_AC = rot_z(fitted_yaw(d.observation.points_C, d.points_A))
        # Without jitter the points are exactly R_AC p (float64 round-off only).
        np.testing.assert_allclose(d.points_A, d.observation.points_C @ R_AC.T, atol=1e-12)
        np.testing.assert_allclose(d.targets_A, d.targets_C @ R_AC.T, atol=1e-12)
        yaws.append(np.arctan2(R_AC[1, 0], R_AC[0, 0]))
    assert np.ptp(yaws) > 1.0  # the yaw really varies between items (uniform on [0, 2 pi))


def test_train_jitter_keeps_targets_on_the_points_rotation(table):
    ds = PlacementDataset(table, ["train"], "train", n_points=N, jitter_sigma=0.01)
    d = ds.draw(3)
    R_AC = rot_z(fitted_yaw(d.observation.points_C, d.points_A))
    # Yaw fitted through sigma = 0.01 jitter on N = 256 points of radius ~0.5: error
    # ~ sigma / (0.5 sqrt(N)) ~ 1e-3 rad, so the targets agree to a few 1e-3.
    np.testing.assert_allclose(d.targets_A, d.targets_C @ R_AC.T, atol=1e-2)
    residual = d.points_A - d.observation.points_C @ R_AC.T
    assert 0.005 < residual.std() < 0.02  # the jitter is there, at about sigma
    item = ds[3]
    np.testing.assert_array_equal(item["points"].numpy(), d.points_A.astype(np.float32))


# ---------------------------------------------------------------- view-cache names
def test_view_cache_name_changes_with_every_setting_and_render_constant(table, monkeypatch):
    from fliptosee.data import cache

    base = cache.cache_path(table, ["train"], 4, 1024, 0)
    others = [cache.cache_path(table, ["val"], 4, 1024, 0), cache.cache_path(table, ["train"], 2, 1024, 0),
              cache.cache_path(table, ["train"], None, 1024, 0), cache.cache_path(table, ["train"], 4, 512, 0),
              cache.cache_path(table, ["train"], 4, 1024, 1)]
    for key in views.RENDER_SETTINGS:
        monkeypatch.setitem(cache.RENDER_SETTINGS, key, "changed")
        others.append(cache.cache_path(table, ["train"], 4, 1024, 0))
        monkeypatch.undo()
    mixed = ("fps", "holes+pixels")
    others += [cache.cache_path(table, ["train"], 4, 1024, 0, patterns=mixed),
               cache.cache_path(table, ["train"], 4, 1024, 0, patterns=("pixels",))]
    for key in cache.PATTERN_SETTINGS:
        monkeypatch.setitem(cache.PATTERN_SETTINGS, key, "changed")
        others.append(cache.cache_path(table, ["train"], 4, 1024, 0, patterns=mixed))
        monkeypatch.undo()
    assert cache.cache_path(table, ["train"], 4, 1024, 0, patterns=("fps",)) == base   # the renderer's own
    assert cache.cache_path(table, ["train"], 4, 1024, 0) == base      # the name is a pure function of the settings
    assert len({base, *others}) == len(others) + 1
