"""The training loop can fit: a few tiny-table placements are learned to near-perfect Success@1."""

from __future__ import annotations

import math

import torch

from fliptosee.config import TrainConfig, load_config
from fliptosee.data.cache import build_view_cache
from fliptosee.data.table import GroundTruthTable
from fliptosee.models.checkpoint import build_net, model_args
from fliptosee.models.train import evaluate, train_prior


def test_prior_overfits_the_tiny_training_placements(tmp_path):
    # One cached view per placement of the 4 tiny training objects (24 placements); the
    # same clouds serve as the "val" set, so the val Success@1 proxy is the train one.
    # Seeds 0-3 at 2 threads and 0, 4, 5 at 1 reached 0.958-1.0 (loss 2.8-3.2 -> 0.39 to -1.01) on the
    # AVX512 box; at lr 2e-3 seed 0's init stalled at 0.667 (loss 3.2 -> 2.5).
    cfg = load_config(TrainConfig, "configs/train_tiny.yaml",
                      [f"out_dir={tmp_path}", f"cache_dir={tmp_path}/cache", "train_views=1", "max_epochs=120",
                       "lr=1e-3", "jitter_sigma=0", "batch_size=8", "plateau_patience=1000"])
    table = GroundTruthTable.load(cfg.data)
    train = build_view_cache(table, ["train"], 1, cfg.n_points, cfg.seed, cfg.cache_dir, workers=1, progress=False)
    with torch.random.fork_rng(devices=[]):   # a seeded init, whatever tests ran before (as `run` does)
        torch.manual_seed(cfg.seed)
        net = build_net(model_args(cfg))
    before = evaluate(net, train, math.radians(cfg.eps_deg))
    best = train_prior(cfg, net, train, train, tmp_path, progress=False)
    after = evaluate(net, train, math.radians(cfg.eps_deg))
    assert len(train) == 24
    assert before["success1"] < 0.6                       # untrained: about the "flip it over" floor
    assert best["success1"] >= 0.9 and after["loss"] < before["loss"] - 1.0
