"""``benchmarks/view_robustness.py`` end to end on the tiny table: one object, two patterns."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "benchmarks/view_robustness.py"), *args], capture_output=True,
                          text=True, timeout=600, cwd=REPO)


def test_view_robustness_scores_every_lattice_view_per_pattern_and_band(tiny_checkpoint, tmp_path):
    from fliptosee.data.dataset import PlacementDataset
    from fliptosee.data.table import GroundTruthTable

    out = _bench("--weights", str(tiny_checkpoint), "--table", "data/tiny", "--split", "test", "--objects", "1",
                 "--patterns", "fps", "dense+holes", "--cache-dir", str(tmp_path / "verify"),
                 "--json", str(tmp_path / "r.json"), "--png", str(tmp_path / "r.png"))
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    ds = PlacementDataset(GroundTruthTable.load(REPO / "data/tiny"), "test", "eval", 1024, 0)
    first = min(e.object_index for e in ds.entries)
    placements = sum(e.object_index == first and len(e.targets_C) > 0 for e in ds.entries)
    assert report["views"] == 32 * placements and len(report["objects"]) == 1
    assert set(report["success1"]) == {"fps", "dense+holes"}
    for cells in report["success1"].values():
        assert list(cells) == ["all", "0-15", "15-30", "30-45", "45-60", "60-90"]
        assert all(0.0 <= v <= 100.0 for v in cells.values())              # every band has lattice views
    assert (tmp_path / "r.png").stat().st_size > 0
    assert "| fps |" in out.stdout and "| dense+holes |" in out.stdout
    again = _bench("--weights", str(tiny_checkpoint), "--table", "data/tiny", "--split", "test", "--objects", "1",
                   "--patterns", "fps", "dense+holes", "--cache-dir", str(tmp_path / "verify"),
                   "--json", str(tmp_path / "r2.json"))
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "r2.json").read_text())["success1"] == report["success1"]   # seeded, cached


def test_view_robustness_refuses_a_bad_pattern_in_one_line():
    out = _bench("--patterns", "fps", "blur+fps")
    assert out.returncode == 2 and "'blur+fps'" in out.stderr and len(out.stderr.strip().splitlines()) == 1
