"""``fliptosee demo --json``: the run's record, the same values as the printed step table."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pydrake")

from fliptosee.config import load_config
from fliptosee.robot.config import DemoConfig
from fliptosee.robot.demo import DemoResult, demo_record, run, step_record
from fliptosee.robot.regrasp import ProposalReport, StepReport

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "demo_tiny.yaml"
STEP_LINE = re.compile(r"^step (\d+): coverage +([\d.]+) %  points +(\d+)  (.*)$")
PROPOSAL_LINE = re.compile(r"^   ([* ])(\d+)  n_C = \(([^)]*)\)  score +(\S+)(?:  P\(stable\) (\S+))?  (.*?)(?:  new area .*)?$")
SETTLED_LINE = re.compile(r"^    settled as predicted: (yes|no) \(([\d.]+) deg from the proposal\)")


def test_demo_json_on_stdout_matches_the_printed_step_table(tmp_path):
    """One short run (the 3-voxel L, one regrasp, CHSA): stdout is the JSON record only, the
    table goes to stderr, and every value the table prints is the record's, rounded as printed."""
    cmd = [sys.executable, "-m", "fliptosee.cli", "demo", "--config", str(TINY), "--out-dir", str(tmp_path), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    record = json.loads(done.stdout)
    assert {k: record[k] for k in ("object", "method", "seed", "regrasps")} == {
        "object": "l_small", "method": "chsa", "seed": 0, "regrasps": 1}
    assert f"demo: 1 regrasp steps in {record['seconds']:.1f} s" in done.stderr

    table = [line for line in done.stderr.splitlines() if STEP_LINE.match(line) or line.startswith("    ")
             or PROPOSAL_LINE.match(line)]
    table = table[table.index(next(t for t in table if t.startswith("step 0: coverage"))):]
    steps = record["steps"]
    assert [int(STEP_LINE.match(t)[1]) for t in table if STEP_LINE.match(t)] == [s["step"] for s in steps] == [0, 1]
    step, seen = None, {"proposal": 0, "settled": 0}
    for line in table:
        if m := STEP_LINE.match(line):
            step = steps[int(m[1])]
            assert m[2] == f"{100 * step['coverage']:.1f}" and int(m[3]) == step["n_points"]
            assert m[4] == step["executed"]
            proposals = iter(step["proposals"])
        elif m := PROPOSAL_LINE.match(line):
            p = next(proposals)
            seen["proposal"] += 1
            assert int(m[2]) == step["proposals"].index(p) + 1
            assert (m[1] == "*") == (step["chosen"] == int(m[2]) - 1)
            assert m[3] == ", ".join(f"{x:+.2f}" for x in p["normal_C"])
            assert m[4] == f"{p['score']:.3f}" and m[6] == p["status"]
            assert m[5] == (None if p["p_stable"] is None else f"{p['p_stable']:.2f}")
        elif m := SETTLED_LINE.match(line):
            assert step["chosen"] is not None
            seen["settled"] += 1
            assert (m[1] == "yes") == step["settled_as_predicted"]
            assert m[2] == f"{step['settle_error_deg']:.1f}"
    regrasp = steps[1]
    assert seen == {"proposal": len(regrasp["proposals"]), "settled": int(regrasp["chosen"] is not None)}
    assert regrasp["proposals"], "CHSA proposes on the 3-voxel L"
    assert regrasp["tries"] == len(re.findall(r"(?:^|; )#\d+ ", regrasp["executed"]))
    feasible = [p for p in regrasp["proposals"] if p["status"] == "feasible"]
    assert (regrasp["reason"] is None) == bool(feasible)
    if regrasp["chosen"] is not None:
        assert regrasp["executed"].endswith(": ok") and regrasp["settle_error_deg"] is not None


def test_demo_json_file_is_the_record_of_the_run_and_stdout_keeps_the_table(tmp_path):
    out = tmp_path / "runs" / "steps.json"
    cmd = [sys.executable, "-m", "fliptosee.cli", "demo", "--config", str(TINY), "--regrasps", "0",
           "--out-dir", str(tmp_path), "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert re.search(r"^step 0: coverage +\d+\.\d % +points +\d+ +first view$", done.stdout, re.M), done.stdout
    assert done.stdout.splitlines()[-1] == str(out)
    record = json.loads(out.read_text())
    (first,) = record["steps"]
    assert first["step"] == 0 and first["executed"] == "first view" and first["tries"] == 0
    assert f"coverage {100 * first['coverage']:.1f} %" in done.stdout
    assert [p.name for p in tmp_path.rglob("*.tmp")] == []          # written atomically: no temporary left


def test_a_json_path_that_cannot_be_written_is_refused_before_the_station_is_built(tmp_path, monkeypatch):
    from fliptosee.robot import station

    def never(*args, **kwargs):
        raise AssertionError("the station was built")

    monkeypatch.setattr(station, "make_station", never)
    (tmp_path / "steps.json").mkdir()
    config = load_config(DemoConfig, TINY, [f"out_dir={tmp_path}", f"json={tmp_path / 'steps.json'}"])
    with pytest.raises(ValueError) as err:
        run(config, progress=False)
    assert str(err.value) == f"DemoConfig.json: {tmp_path / 'steps.json'} is a directory, not a file"


def test_step_record_serialises_every_field_counts_tries_and_names_why_nothing_was_feasible():
    report = StepReport(2, proposals=[
        ProposalReport(np.array([0.0, 0.0, 1.0]), np.float64(0.5), "infeasible: IK finds no solution",
                       constraint="IK finds no solution"),
        ProposalReport(np.array([1.0, 0.0, 0.0]), 0.25, "visited")],
        executed="via (+0.00, +1.00, +0.00): ok; #1 (+0.00, +0.00, +1.00): grasp missed; no feasible proposal",
        settle_error_deg=float("nan"), coverage=np.float64(0.75), n_points=np.int64(12),
        intermediate=[{"normal_C": [0.0, 1.0, 0.0], "outcome": "ok", "settle_error_deg": 1.5}])
    record = step_record(report)
    assert json.loads(json.dumps(record, allow_nan=False)) == record           # strict JSON
    assert record["proposals"][0] == {"normal_C": [0.0, 0.0, 1.0], "score": 0.5,
                                      "status": "infeasible: IK finds no solution", "visibility": 0.0,
                                      "method": "", "constraint": "IK finds no solution", "p_stable": None,
                                      "support_area": 0.0, "after_slide": False}
    assert record["settle_error_deg"] is None and record["coverage"] == 0.75 and record["n_points"] == 12
    assert record["intermediate"] == [{"normal_C": [0.0, 1.0, 0.0], "outcome": "ok", "settle_error_deg": 1.5}]
    assert record["tries"] == 1                                # the intermediate is not a try
    assert record["reason"] == "no feasible proposal: #1 infeasible: IK finds no solution; #2 visited"
    assert set(record) == set(StepReport.__dataclass_fields__) | {"tries", "reason"}
    report.proposals[1].status = "feasible"
    assert step_record(report)["reason"] is None
    assert step_record(StepReport(1))["reason"] == "no proposal"
    assert step_record(StepReport(0, executed="first view"))["reason"] is None


def test_demo_record_names_the_run():
    config = load_config(DemoConfig, TINY, ["seed=3"])
    record = demo_record(config, DemoResult(steps=[StepReport(0, executed="first view", coverage=0.5)], seconds=1.25))
    assert {k: v for k, v in record.items() if k != "steps"} == {
        "object": "l_small", "method": "chsa", "seed": 3, "regrasps": 1, "seconds": 1.25}
    assert [s["coverage"] for s in record["steps"]] == [0.5]
