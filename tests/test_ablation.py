"""The ablation machinery behind notebooks/ablation_prior.ipynb, on the tiny table."""

from __future__ import annotations

import pytest

from fliptosee.config import DatasetConfig, load_config
from fliptosee.eval.ablation import drop_count_recall, markdown, train_sweep
from fliptosee.models.checkpoint import load_checkpoint, save_checkpoint


def test_train_sweep_trains_each_variant_once(tmp_path):
    # bf16=auto as the full-scale base: the checkpoint records what it resolved to, and still matches.
    common = [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "max_epochs=1", "robustness_heads=false",
              "bf16=auto"]
    variants = {"m4": ["n_components=4"], "m8": ["n_components=8"]}
    rows = train_sweep("configs/train_tiny.yaml", variants, common, progress=False)
    assert [r["variant"] for r in rows] == ["m4", "m8"]
    for r, m in zip(rows, (4, 8)):
        ck = load_checkpoint(r["checkpoint"])
        assert ck["model_args"]["prior"]["n_components"] == m and ck["robustness_heads"] == {}
        assert 0 <= r["val_success1"] <= 1 and r["epochs"] == 1 and r["best_epoch"] == 0
    stamps = [(tmp_path / "runs" / v / "model.pt").stat().st_mtime_ns for v in variants]
    again = train_sweep("configs/train_tiny.yaml", variants, common, progress=False)
    assert again == rows   # read back, not retrained
    assert stamps == [(tmp_path / "runs" / v / "model.pt").stat().st_mtime_ns for v in variants]
    # A run from before a config field existed is read back; one with another value is retrained.
    m4, m8 = (tmp_path / "runs" / v / "model.pt" for v in variants)
    for path, edit in ((m4, lambda c: c.pop("restart_lr")), (m8, lambda c: c.update(lr=0.5))):
        ck = load_checkpoint(path)
        edit(ck["train_config"])
        save_checkpoint(path, ck)
    stamps = [p.stat().st_mtime_ns for p in (m4, m8)]
    assert train_sweep("configs/train_tiny.yaml", variants, common, progress=False)[0] == rows[0]
    assert m4.stat().st_mtime_ns == stamps[0] and m8.stat().st_mtime_ns != stamps[1]
    assert load_checkpoint(m8)["train_config"]["lr"] == load_checkpoint(m4)["train_config"]["lr"]


def test_drop_count_recall_full_count_recovers_every_mode():
    cfg = load_config(DatasetConfig, "configs/tiny.yaml")
    rows = drop_count_recall(cfg, n_objects=2, full=40, counts=(10, 40), progress=False)
    assert [r["drops"] for r in rows] == [10, 40]
    assert rows[1]["mode_recall"] == 1.0 and rows[1]["weighted_recall"] == pytest.approx(1.0)
    assert rows[1]["largest_missed"] == 0.0
    assert 0 < rows[0]["mode_recall"] <= 1.0
    with pytest.raises(ValueError, match="drop count"):
        drop_count_recall(cfg, 1, full=40, counts=(50,))


def test_markdown_table():
    assert markdown([{"a": 0.5, "b": ["x=1"]}], ["a", "b"], digits=2) == "| a | b |\n|---|---|\n| 0.50 | x=1 |"
