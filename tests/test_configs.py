"""Every shipped YAML config loads and validates; overrides and errors behave."""

from __future__ import annotations

from pathlib import Path

import pytest

from fliptosee.config import DatasetConfig, TrainConfig, load_config
from fliptosee.eval.config import EvalConfig
from fliptosee.robot.config import DemoConfig

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))
assert CONFIGS, "no configs/*.yaml beside tests/"


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_config_loads(path):
    prefix = path.stem.split("_")[0]
    cls = {"train": TrainConfig, "eval": EvalConfig, "demo": DemoConfig}.get(prefix, DatasetConfig)
    cfg = load_config(cls, path)   # raises on unknown keys and invalid values
    assert isinstance(cfg, cls) and getattr(cfg, "name", path.stem)


def test_overrides_nest_and_parse_yaml():
    cfg = load_config(DatasetConfig, "configs/tiny.yaml", ["physics.time_step=0.005", "tilts_deg=[1, 2]"])
    assert cfg.physics.time_step == 0.005 and cfg.tilts_deg == (1, 2)
    # YAML 1.1 reads "2e-3" as a string; float fields take it as the number.
    assert load_config(TrainConfig, None, ["lr=2e-3"]).lr == 0.002
    with pytest.raises(ValueError, match="TrainConfig.lr must be a number"):
        load_config(TrainConfig, None, ["lr=fast"])


def test_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown field"):
        load_config(DatasetConfig, "configs/tiny.yaml", ["n_drop=3"])
    with pytest.raises(ValueError, match="PhysicsConfig.time_step"):
        load_config(DatasetConfig, None, ["physics.time_step=-1"])
    with pytest.raises(FileNotFoundError, match="config file not found"):
        load_config(TrainConfig, "configs/nope.yaml")
