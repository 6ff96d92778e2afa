"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A vMF prior (both robustness heads) trained here for one epoch on the tiny table.

    Never the committed weights: tests of the machinery must not depend on them.
    """
    from fliptosee.config import TrainConfig, load_config
    from fliptosee.models.train import run

    root = tmp_path_factory.mktemp("prior")
    cfg = load_config(TrainConfig, Path(__file__).resolve().parents[1] / "configs" / "train_tiny.yaml",
                      [f"out_dir={root}/runs", f"cache_dir={root}/cache", "max_epochs=1", "head_epochs=1"])
    return Path(run(cfg, progress=False))


@pytest.fixture(scope="session")
def tiny_mlp_checkpoint(tmp_path_factory) -> Path:
    """An MLP regressor (no mixture, no heads) trained here for one epoch on the tiny table."""
    from fliptosee.config import TrainConfig, load_config
    from fliptosee.models.train import run

    root = tmp_path_factory.mktemp("mlp")
    cfg = load_config(TrainConfig, Path(__file__).resolve().parents[1] / "configs" / "train_tiny.yaml",
                      [f"out_dir={root}/runs", f"cache_dir={root}/cache", "max_epochs=1", "method=mlp",
                       "name=tiny_mlp"])
    return Path(run(cfg, progress=False))


@pytest.fixture(scope="session")
def ycb_root() -> Path:
    """The YCB mesh folder (``$FLIPTOSEE_YCB_DIR``); tests that take it skip without one."""
    from fliptosee.geometry.ycb import resolve_ycb_dir

    try:
        return resolve_ycb_dir()
    except FileNotFoundError as err:
        pytest.skip(str(err))
