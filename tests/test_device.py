"""``device: auto | cpu | cuda``: how it resolves, how a missing CUDA fails, and that the CPU path is the old one.

These run on the CPU; a machine with CUDA skips the tests of the error it would not raise.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fliptosee.config import TrainConfig, load_config
from fliptosee.eval.config import EvalConfig
from fliptosee.models import precision
from fliptosee.models.pointnet2 import SAIndices
from fliptosee.prior import PlacementPrior

REPO = Path(__file__).resolve().parents[1]
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA: `cuda` does not fail here")


def test_auto_picks_cuda_exactly_where_torch_sees_it(monkeypatch):
    assert precision.resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert precision.resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert precision.resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match=r"^TrainConfig.device is cuda, but torch .* sees no CUDA device"):
        precision.resolve_device("cuda", "TrainConfig.device")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert precision.resolve_device("auto") == torch.device("cuda")
    assert precision.resolve_device("cuda") == torch.device("cuda")


def test_bf16_auto_asks_the_gpu_on_cuda(monkeypatch):
    for native in (True, False):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda native=native: native)
        assert precision.resolve_bf16("auto", "cuda") is native
        assert precision.resolve_bf16(False, torch.device("cuda")) is False
    monkeypatch.setattr(precision, "native_bf16", lambda: True)
    assert precision.resolve_bf16("auto") is True   # the CPU's rule is unchanged: its flags decide


def test_only_the_three_device_values_pass_the_config_checks():
    for value in ("auto", "cpu", "cuda"):
        assert TrainConfig(device=value).device == value
        assert load_config(EvalConfig, REPO / "configs" / "eval_tiny.yaml", [f"device={value}"]).device == value
    assert TrainConfig().device == "auto" and load_config(EvalConfig, REPO / "configs" / "eval_tiny.yaml").device == "cpu"
    for value in ("gpu", "CUDA", "cuda:0", "", 1, None, True):
        with pytest.raises(ValueError, match="TrainConfig.device must be auto, cpu or cuda"):
            TrainConfig(device=value)
        with pytest.raises(ValueError, match="EvalConfig.device must be auto, cpu or cuda"):
            EvalConfig(name="x", sets=[{"name": "id", "table": "data/tiny", "split": "test"}],
                       methods=[{"name": "chsa"}], device=value)
    with pytest.raises(ValueError, match="TrainConfig.device must be auto, cpu or cuda, got 'gpu'"):
        load_config(TrainConfig, REPO / "configs" / "train_tiny.yaml", ["device=gpu"])
    with pytest.raises(ValueError, match="device must be auto, cpu or cuda, got 'gpu'"):
        PlacementPrior.load("no/such/model.pt", device="gpu")   # before the checkpoint is looked for


def _cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fliptosee.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


@NO_CUDA
def test_cuda_without_cuda_is_one_line_and_exit_2_before_any_work(tmp_path):
    # predict: before the clouds are read (this one does not exist) or the model loads.
    out = _cli("predict", str(tmp_path / "missing.npy"), "--device", "cuda")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith("fliptosee: error: --device is cuda, but torch ") and out.stderr.count("\n") == 1
    assert "sees no CUDA device on this machine; set --device to cpu or auto" in out.stderr
    # train: before the table loads or the run folder is made.
    out = _cli("train", "--config", "configs/train_tiny.yaml", "--set", f"out_dir={tmp_path}/runs",
               f"cache_dir={tmp_path}/cache", "device=cuda", "--quiet")
    assert out.returncode == 2 and out.stdout == "" and out.stderr.count("\n") == 1
    assert out.stderr.startswith("fliptosee: error: TrainConfig.device is cuda, but torch ")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "cache").exists()
    # evaluate: before any object is verified.
    out = _cli("evaluate", "--config", "configs/eval_tiny.yaml", "--set", f"results_dir={tmp_path}/results",
               f"cache_dir={tmp_path}/verify", "device=cuda", "--quiet")
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert out.stderr.startswith("fliptosee: error: EvalConfig.device is cuda, but torch ")
    assert not (tmp_path / "results").exists()


@NO_CUDA
def test_load_on_cuda_without_cuda_names_the_argument(tiny_checkpoint):
    with pytest.raises(ValueError, match=r"^device is cuda, but torch .* set device to cpu or auto$"):
        PlacementPrior.load(tiny_checkpoint, device="cuda")


def test_load_on_cpu_proposes_what_the_default_does(tiny_checkpoint):
    rng = np.random.default_rng(0)
    clouds = [rng.uniform(-1, 1, (900, 3)) * [0.08, 0.04, 0.02], rng.uniform(-1, 1, (700, 3)) * [0.03, 0.05, 0.04]]
    default = PlacementPrior.load(tiny_checkpoint)
    assert default.device == torch.device("cpu")
    for device in ("cpu", "auto") if not torch.cuda.is_available() else ("cpu",):
        prior = PlacementPrior.load(tiny_checkpoint, device=device)
        assert prior.device == torch.device("cpu") and prior.weights_digest == default.weights_digest
        for kw in ({"ranking": "joint"}, {"ranking": "density", "hull": True}, {"ranking": "joint", "mirror": True}):
            got, want = prior.propose_batch(clouds, **kw), default.propose_batch(clouds, **kw)
            assert [[p.to_dict() for p in c] for c in got] == [[p.to_dict() for p in c] for c in want], kw
            for a, b in zip(got, want):   # to the last bit, not only to to_dict's rounding
                np.testing.assert_array_equal([p.normal_C for p in a], [p.normal_C for p in b])


def test_to_device_keeps_containers_and_leaves_tensors_already_there():
    idx = (SAIndices(torch.arange(4).view(1, 4), torch.zeros(1, 4, 2, dtype=torch.long)), SAIndices(*[torch.ones(1)] * 2))
    moved = precision.to_device({"idx": idx, "n": 3, "l": [torch.zeros(2)]}, "cpu")
    assert type(moved["idx"]) is tuple and all(type(i) is SAIndices for i in moved["idx"])
    assert moved["idx"][0].centres is idx[0].centres and moved["n"] == 3 and isinstance(moved["l"], list)
    assert precision.to_device(None, "cpu") is None
