"""Speed-up of tiny ground-truth generation from 1 to 2 workers, local pool vs Ray.

Each run is the real command in a fresh process and a fresh out_dir, so it counts
what a user waits for: interpreter start, imports, pool or Ray start-up, 12 objects
x 40 drops, merge.  Runs are interleaved (local-1, local-2, ray-1, ray-2, repeat) so
a drift in machine load hits every configuration alike; the medians are printed.

    .venv/bin/python benchmarks/executor_speedup.py --repeats 3

Needs Ray for the Ray rows (pip install -e '.[ray]'); without it they are skipped.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_once(executor: str, workers: int, out_dir: Path, config: str) -> float:
    """Wall seconds of one `fliptosee dataset generate` into a fresh out_dir."""
    cmd = [sys.executable, "-m", "fliptosee.cli", "dataset", "generate", "--config", config, "--quiet",
           "--executor", executor, "--set", f"out_dir={out_dir}", f"workers={workers}"]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", default="configs/tiny.yaml")
    args = parser.parse_args()
    executors = ["local"] + (["ray"] if importlib.util.find_spec("ray") else [])
    cases = [(e, w) for e in executors for w in (1, 2)]
    times: dict[tuple[str, int], list[float]] = {c: [] for c in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for e, w in cases:
                times[(e, w)].append(run_once(e, w, Path(tmp) / f"{e}{w}_{r}", args.config))
                print(f"repeat {r}: {e:5s} workers={w}: {times[(e, w)][-1]:.1f} s", flush=True)
    print(f"\n{args.config}, median of {args.repeats} (wall s, fresh process per run)")
    print(f"{'executor':8s} {'1 worker':>9s} {'2 workers':>10s} {'speed-up':>9s}")
    for e in executors:
        t1, t2 = statistics.median(times[(e, 1)]), statistics.median(times[(e, 2)])
        print(f"{e:8s} {t1:9.1f} {t2:10.1f} {t1 / t2:9.2f}")


if __name__ == "__main__":
    main()
