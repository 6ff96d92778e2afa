"""The training log's clock (``time_s``, ``cpu_hours``, ``cpu_kind``) over resumed legs, and
``benchmarks/learning_curve.py`` on a tiny run's log."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fliptosee.config import TrainConfig, load_config, to_dict
from fliptosee.models.checkpoint import load_checkpoint
from fliptosee.models.precision import cpu_kind
from fliptosee.models.train import _check_resume, run

REPO = Path(__file__).resolve().parents[1]


def _tolerance(threads: int) -> float:
    """time_s is rounded to 0.1 s and cpu_hours to 1e-6 h: a CPU-hour difference read through
    time_s is known to 0.1 s x threads (two roundings of 0.05 s), plus two cpu_hours roundings."""
    return 0.1 * threads / 3600 + 2e-6


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory) -> Path:
    """A tiny prior: epoch 0 on 1 thread from the repository root, then resumed for epoch 1 on 2
    threads from another working directory (so its ``data`` path reads differently)."""
    root = tmp_path_factory.mktemp("curve")
    over = [f"out_dir={root}/runs", f"cache_dir={root}/cache", "robustness_heads=false"]
    here = os.getcwd()
    try:
        os.chdir(REPO)
        first = load_config(TrainConfig, "configs/train_tiny.yaml", over + ["max_epochs=1", "threads=1"])
        run(first, progress=False)
        shutil.copy(root / "runs/tiny_vmf/log.csv", root / "first_leg.csv")
        os.chdir(root)
        second = load_config(TrainConfig, REPO / "configs/train_tiny.yaml", over + ["max_epochs=2", "threads=2"])
        assert first.data == "data/tiny" and second.data == str(REPO / "data/tiny")   # what the old check refused
        run(second, progress=False)
    finally:
        os.chdir(here)
    return root


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_cpu_hours_accumulate_over_a_leg_resumed_from_another_folder(resumed_run):
    first, rows = _rows(resumed_run / "first_leg.csv"), _rows(resumed_run / "runs/tiny_vmf/log.csv")
    assert [r["epoch"] for r in rows] == ["0", "1"] and rows[0] == first[0]   # the first leg's row, kept
    assert {r["cpu_kind"] for r in rows} == {cpu_kind()}
    t0, t1 = float(rows[0]["time_s"]), float(rows[1]["time_s"])
    h0, h1 = float(rows[0]["cpu_hours"]), float(rows[1]["cpu_hours"])
    assert t1 >= t0 > 0 and h1 >= h0 > 0   # >=: a tiny leg can take under the log's 0.1 s rounding
    assert h0 == pytest.approx(t0 / 3600 * 1, abs=_tolerance(1))            # leg 1: one thread
    assert h1 - h0 == pytest.approx((t1 - t0) / 3600 * 2, abs=_tolerance(2))  # leg 2 continues it, on two
    ck = load_checkpoint(resumed_run / "runs/tiny_vmf/last.pt")
    assert ck["cpu_hours"] == pytest.approx(h1, abs=1e-6) and ck["elapsed_s"] == pytest.approx(t1, abs=0.05)
    p0, p1 = float(rows[0]["process_hours"]), float(rows[1]["process_hours"])
    assert p1 >= p0 > 0 and ck["process_hours"] == pytest.approx(p1, abs=1e-6)   # the second leg added (to 1e-6 h)


def test_learning_curve_reads_process_hours_and_refuses_a_log_without_them(resumed_run, tmp_path):
    rows = _rows(resumed_run / "runs/tiny_vmf/log.csv")
    p0, p1 = float(rows[0]["process_hours"]), float(rows[1]["process_hours"])
    out = _bench("--logs", str(resumed_run / "runs/tiny_vmf"), "--axis", "process_hours", "--marks", repr(p0), repr(p1),
                 "--png", str(tmp_path / "p.png"), "--json", str(tmp_path / "p.json"))
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "p.json").read_text())
    assert report["axis"] == "process_hours"
    assert [m["runs"]["tiny_vmf"]["epoch"] for m in report["table"]] == [0, 1]
    assert [m["runs"]["tiny_vmf"]["cpu_hours"] for m in report["table"]] == [p0, p1]   # the x axis's values
    old = tmp_path / "old"
    old.mkdir()
    with (old / "log.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[k for k in rows[0] if k != "process_hours"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    out = _bench("--logs", str(old), "--axis", "process_hours", "--png", str(tmp_path / "o.png"))
    assert out.returncode == 2 and "old: epoch 0 has no process_hours" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_resume_compares_the_tables_not_the_paths_they_were_read_by():
    cfg = load_config(TrainConfig, REPO / "configs/train_tiny.yaml", ["data=data/tiny"])
    ck = {"train_config": to_dict(cfg), "table_digest": "abc"}
    moved = dataclasses.replace(cfg, data=str(REPO / "data/tiny"))
    _check_resume(ck, moved, "abc", "last.pt")   # the same table, read from elsewhere
    with pytest.raises(ValueError, match="trained on table abc, not xyz"):
        _check_resume(ck, moved, "xyz", "last.pt")
    with pytest.raises(ValueError, match="cannot resume last.pt with a different data: 'data/tiny' -> '/"):
        _check_resume({"train_config": ck["train_config"]}, moved, "abc", "last.pt")   # no digest to compare


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "benchmarks/learning_curve.py"), *args], capture_output=True,
                          text=True, timeout=120, cwd=REPO)


def test_learning_curve_table_reads_the_log_at_each_mark(resumed_run, tmp_path):
    rows = _rows(resumed_run / "runs/tiny_vmf/log.csv")
    h0, h1 = float(rows[0]["cpu_hours"]), float(rows[1]["cpu_hours"])
    csv_only = tmp_path / "tiny_csv"   # the same log without last.pt: read from log.csv
    csv_only.mkdir()
    shutil.copy(resumed_run / "runs/tiny_vmf/log.csv", csv_only / "log.csv")
    marks = [h0 / 2, h0, (h0 + h1) / 2, h1]
    out = _bench("--logs", str(resumed_run / "runs/tiny_vmf"), str(csv_only), "--marks", *map(repr, marks),
                 "--png", str(tmp_path / "curve.png"), "--json", str(tmp_path / "curve.json"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "curve.png").stat().st_size > 0
    report = json.loads((tmp_path / "curve.json").read_text())
    assert [r["name"] for r in report["runs"]] == ["tiny_vmf", "tiny_csv"]
    assert {r["cpu_kind"] for r in report["runs"]} == {cpu_kind()} and report["marks"] == marks
    expect = [None, rows[0], rows[0], rows[1]]   # the last epoch finished by each mark
    for mark, want in zip(report["table"], expect):
        for name in ("tiny_vmf", "tiny_csv"):
            got = mark["runs"][name]
            if want is None:
                assert got is None
                continue
            assert got["epoch"] == int(want["epoch"]) and got["cpu_hours"] == float(want["cpu_hours"])
            assert got["val_success1"] == float(want["val_success1"]) and got["val_loss"] == float(want["val_loss"])
    table = out.stdout.split("\n{")[0]   # the Markdown table, then the PNG's path, then the JSON
    assert f"tiny_vmf ({cpu_kind()}) S@1 % / NLL (epoch)" in table
    assert f"{100 * float(rows[1]['val_success1']):.1f} / {float(rows[1]['val_loss']):.3f} (1)" in table


def test_learning_curve_refuses_bad_recipes_before_training(tmp_path):
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        from learning_curve import parse_recipe
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    assert parse_recipe("cos=cosine_from_epoch=0,cosine_restarts=[3,5], lr=1e-3") == \
        ("cos", ["cosine_from_epoch=0", "cosine_restarts=[3,5]", "lr=1e-3"])
    for bad, message in (("base=lr=1", "not base"), ("x=threads=4", "threads is the benchmark's"),
                         ("x=lr", "'lr' must look like key=value")):
        with pytest.raises(ValueError, match=message):
            parse_recipe(bad)
    out = _bench("--config", "configs/train_tiny.yaml", "--recipe", "small=batch_size=1", "--budget-min", "0.01",
                 "--out-dir", str(tmp_path / "lc"))
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert out.stderr.startswith("learning_curve: error: recipe small: TrainConfig.batch_size must be >= 2")
    assert not (tmp_path / "lc").exists()   # nothing was made, nothing trained


def test_a_run_logged_before_the_clock_columns_resumes_and_plots(resumed_run, tmp_path):
    """A checkpoint from before ``cpu_hours`` resumes from ``elapsed_s`` x its threads, its old rows
    blank in those columns, and the benchmark reads them as ``time_s / 3600`` x the run's threads."""
    import torch

    from fliptosee.models.checkpoint import save_checkpoint

    run_dir = tmp_path / "runs/tiny_vmf"
    shutil.copytree(resumed_run / "runs/tiny_vmf", run_dir)
    ck = load_checkpoint(run_dir / "last.pt")
    del ck["cpu_hours"]
    for row in ck["log"]:
        del row["cpu_hours"], row["cpu_kind"]
    save_checkpoint(run_dir / "last.pt", ck)
    with torch.random.fork_rng(devices=[]):
        run(load_config(TrainConfig, REPO / "configs/train_tiny.yaml",
                        [f"out_dir={tmp_path}/runs", f"cache_dir={resumed_run}/cache", "robustness_heads=false",
                         "max_epochs=3", "threads=2", f"data={REPO / 'data/tiny'}"]), progress=False)
    rows = _rows(run_dir / "log.csv")
    assert [(r["cpu_hours"], r["cpu_kind"]) for r in rows[:2]] == [("", "")] * 2 and rows[2]["cpu_kind"] == cpu_kind()
    t1, t2 = float(rows[1]["time_s"]), float(rows[2]["time_s"])
    assert float(rows[2]["cpu_hours"]) == pytest.approx(t2 / 3600 * 2, abs=_tolerance(2))   # both legs on 2 threads
    out = _bench("--logs", str(run_dir), "--marks", repr(t1 / 3600 * 2), "--png", str(tmp_path / "c.png"),
                 "--json", str(tmp_path / "c.json"))
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "c.json").read_text())
    assert report["runs"][0]["cpu_kind"] == f"unknown+{cpu_kind()}"
    assert report["table"][0]["runs"]["tiny_vmf"]["epoch"] == 1


def test_extrapolation_recovers_a_power_law_and_the_hours_it_implies():
    """1 - S = 0.3 h^-0.5 exactly: the fit gives b = 0.5, c = 0.3, and S = 0.97 at (0.3 / 0.03)^2 =
    100 h; a flat curve never gets there; too few epochs or a target of 1 are errors."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        from learning_curve import extrapolate
    finally:
        sys.path.pop(0)
    hours = [0.5 * k for k in range(1, 11)]
    curve = {"name": "law", "cpu_hours": hours, "val_success1": [1 - 0.3 * h ** -0.5 for h in hours]}
    fit = extrapolate(curve, [0.97, 0.9])
    assert fit["b"] == pytest.approx(0.5) and fit["c"] == pytest.approx(0.3)
    assert fit["hours"]["0.97"] == pytest.approx(100.0) and fit["hours"]["0.9"] == pytest.approx(9.0)
    assert fit["epochs_fitted"] == 6 and fit["from_hours"] == 2.5            # the later half: 2.5 .. 5 h
    flat = {"name": "flat", "cpu_hours": hours, "val_success1": [0.7] * len(hours)}
    assert extrapolate(flat, [0.9])["hours"]["0.9"] is None
    with pytest.raises(ValueError, match="need 3 to fit"):
        extrapolate(curve, [0.9], fit_from=0.95)
    with pytest.raises(ValueError, match=r"--target values must lie in \(0, 1\)"):
        extrapolate(curve, [1.0])
