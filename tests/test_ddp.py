"""``torchrun`` + DistributedDataParallel: two CPU ranks (gloo, 1 thread each) train, agree and resume.

The runs are real ``torchrun --standalone`` launches (``torch.distributed.run`` as a subprocess) of
``python -m fliptosee.cli train`` on the tiny config; ``train_prior`` checks every epoch that the
ranks hold the same model, bit for bit, and stops the run if not (the last test shows it does).
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fliptosee.models.checkpoint import load_checkpoint
from fliptosee.models.train import Ranks, torchrun_ranks

REPO = Path(__file__).resolve().parents[1]
# A plain environment: none of torchrun's variables leak in from the caller; one thread per rank.
ENV = {**{k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR",
                                                           "MASTER_PORT")}, "OMP_NUM_THREADS": "1"}


def _torchrun(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--standalone", *args],
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=300)


def _train(out_dir: Path, cache_dir: Path, epochs: int) -> subprocess.CompletedProcess:
    return _torchrun("-m", "fliptosee.cli", "train", "--config", "configs/train_tiny.yaml", "--set",
                     f"out_dir={out_dir}", f"cache_dir={cache_dir}", "threads=1", f"max_epochs={epochs}",
                     "head_epochs=1", "--quiet")


def _log(run_dir: Path) -> list[dict]:
    with open(run_dir / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_two_cpu_ranks_train_one_model_write_once_and_resume_exactly(tmp_path):
    cache = tmp_path / "cache"
    out = _train(tmp_path / "runs", cache, 1)
    assert out.returncode == 0, out.stderr[-4000:]
    run_dir = tmp_path / "runs" / "tiny_vmf"
    assert out.stdout.splitlines() == [str(run_dir / "model.pt")]   # rank 0 alone reports (and writes)
    assert sorted(p.name for p in run_dir.iterdir()) == ["best.pt", "curve.png", "last.pt", "log.csv", "model.json",
                                                         "model.pt"]
    (row,) = _log(run_dir)
    # The tiny table's 3 batches of 8: one each for the 2 ranks, the third left out so both step alike.
    assert (row["epoch"], row["step"], row["cpu_kind"][-3:]) == ("0", "1", " x2")
    ck = load_checkpoint(run_dir / "model.pt")
    assert set(ck["robustness_heads"]) == {"candidate_aligned", "mode_supervised"}   # rank 0 trained them

    # Every rank resumes from last.pt: a second epoch continues the first as an unbroken 2-epoch run trains.
    out = _train(tmp_path / "runs", cache, 2)
    assert out.returncode == 0, out.stderr[-4000:]
    rows = _log(run_dir)
    assert [r["epoch"] for r in rows] == ["0", "1"] and rows[0] == row and rows[1]["step"] == "2"
    out = _train(tmp_path / "whole", cache, 2)
    assert out.returncode == 0, out.stderr[-4000:]
    resumed, whole = (load_checkpoint(d / "tiny_vmf" / "last.pt") for d in (tmp_path / "runs", tmp_path / "whole"))
    for name, value in whole["state_dict"].items():
        assert torch.equal(value, resumed["state_dict"][name]), name
    assert [r["val_loss"] for r in _log(tmp_path / "whole" / "tiny_vmf")] == [r["val_loss"] for r in rows]
    # One process would step twice the samples of theirs: a plain resume is refused, as a new batch_size is.
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "train", "--config", "configs/train_tiny.yaml",
                          "--set", f"out_dir={tmp_path}/runs", f"cache_dir={cache}", "threads=1", "max_epochs=3",
                          "--quiet"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert out.stderr.startswith(f"fliptosee: error: {run_dir / 'last.pt'} was trained by 2 process(es), not 1: ")
    assert len(_log(run_dir)) == 2


def test_ranks_whose_models_differ_stop_the_run(tmp_path):
    """The check train_prior runs every epoch: equal states pass, a one-ulp difference on rank 1 fails both."""
    script = tmp_path / "diverge.py"
    script.write_text(
        "import torch, torch.distributed as dist\n"
        "from fliptosee.models.train import check_replicas_agree\n"
        "dist.init_process_group('gloo')\n"
        "try:\n"
        "    state = {'w': torch.arange(4.0), 'n': torch.tensor(3)}\n"
        "    check_replicas_agree(state, 0)\n"
        "    print('agreed', flush=True)\n"
        "    if dist.get_rank() == 1:\n"
        "        state['w'][2] = torch.nextafter(state['w'][2], torch.tensor(9.0))\n"
        "    check_replicas_agree(state, 1)\n"
        "finally:\n"
        "    dist.destroy_process_group()\n")
    out = _torchrun(str(script))
    assert out.returncode != 0
    assert out.stdout.count("agreed") == 2
    assert out.stderr.count("RuntimeError: the ranks' models diverged after epoch 1") == 2, out.stderr[-4000:]


def test_a_bad_launch_is_one_line_and_exit_2_before_any_work(tmp_path):
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "train", "--config", "configs/train_tiny.yaml",
                          "--set", f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "--quiet"],
                         cwd=REPO, env={**ENV, "WORLD_SIZE": "2"}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stdout == "" and out.stderr.count("\n") == 1
    assert out.stderr.startswith("fliptosee: error: distributed training needs RANK, WORLD_SIZE, LOCAL_RANK, "
                                 "MASTER_ADDR, MASTER_PORT; WORLD_SIZE set, RANK, LOCAL_RANK, MASTER_ADDR, "
                                 "MASTER_PORT not: launch with torchrun --nproc_per_node=N")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "cache").exists()


def test_torchrun_environment_is_read_and_checked():
    full = {"RANK": "1", "WORLD_SIZE": "4", "LOCAL_RANK": "1", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29500"}
    assert torchrun_ranks({}) is None and torchrun_ranks({"MASTER_PORT": "29500", "PATH": "/bin"}) is None
    assert torchrun_ranks(full) == Ranks(rank=1, world_size=4, local_rank=1)
    with pytest.raises(ValueError, match=r"LOCAL_RANK set, RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT not"):
        torchrun_ranks({"LOCAL_RANK": "0"})
    with pytest.raises(ValueError, match=r"MASTER_PORT not"):
        torchrun_ranks({**full, "MASTER_PORT": ""})
    with pytest.raises(ValueError, match=r"must be integers, got .*'WORLD_SIZE': 'two'"):
        torchrun_ranks({**full, "WORLD_SIZE": "two"})
    for bad in ({"RANK": "4"}, {"LOCAL_RANK": "-1"}, {"WORLD_SIZE": "0"}):
        with pytest.raises(ValueError, match=r"must be in \[0, WORLD_SIZE\)"):
            torchrun_ranks({**full, **bad})
