"""The regrasp demo over many objects: how often each step executes and lands as predicted (a probe, no timing).

    FLIPTOSEE_YCB_DIR=../shared/ycb PYTHONPATH=. .venv/bin/python benchmarks/station_sweep.py \\
        [--objects ID ...] [--methods vmf vmf+hull chsa] [--regrasps 2] [--workers 2] [--json out.json]

``fliptosee demo`` runs one object (the L block).  This runs the same demo
(``configs/demo.yaml``: its planner, seed and start pose; no Meshcat) on every
object given, by default the L block and every YCB scan the YCB table keeps
(``data/ycb``, needs ``$FLIPTOSEE_YCB_DIR``), once per method (``vmf+hull`` is the
vMF prior with the observed hull check).  Per run it records, for each regrasp
step, what was executed (``...: ok``, a failure, or no feasible proposal), whether
the object settled within 10 deg of the proposal, and the surface coverage; a run
that raises is recorded with its error and the others go on.  It prints, per
method, the share of steps that executed, of executed steps that settled as
predicted, and the median coverage after the first view and after the last step.
A step's ``tries`` counts its executions (a failed one re-observes and re-plans).
"""

from __future__ import annotations

import argparse
import os
import statistics
from functools import partial
from pathlib import Path
from tempfile import TemporaryDirectory

from json_report import emit          # benchmarks/, the script's folder
from tqdm import tqdm

from fliptosee.config import load_config
from fliptosee.data.table import GroundTruthTable
from fliptosee.executors import map_unordered
from fliptosee.robot.config import DemoConfig

DEMO_YAML = Path(__file__).resolve().parents[1] / "configs" / "demo.yaml"
METHODS = {"vmf": ["method=vmf"], "vmf+hull": ["method=vmf", "hull=true"], "chsa": ["method=chsa"]}


def one_run(unit: tuple[str, str], regrasps: int, ycb_dir: str | None) -> dict:
    """The demo on one (object, method): per-step outcomes, or the error it raised."""
    import torch

    from fliptosee.robot.demo import run

    torch.set_num_threads(1)
    obj, method = unit
    with TemporaryDirectory() as out:
        overrides = [*METHODS[method], f"regrasps={regrasps}", "html=null", f"out_dir={out}",
                     f"station.object={obj}"]
        if ycb_dir is not None and not obj.startswith("l_"):
            overrides.append(f"station.ycb_dir={ycb_dir}")
        try:
            result = run(load_config(DemoConfig, DEMO_YAML, overrides), progress=False)
        except Exception as exc:   # recorded, so one object's failure does not hide the others
            return {"object": obj, "method": method, "error": f"{type(exc).__name__}: {exc}"}
    steps = [{"executed": s.executed, "ok": s.executed.endswith(": ok"), "tries": s.executed.count("; ") + 1,
              "settled_as_predicted": s.settled_as_predicted, "coverage": round(s.coverage, 4)}
             for s in result.steps[1:]]
    return {"object": obj, "method": method, "first_coverage": round(result.steps[0].coverage, 4),
            "steps": steps, "seconds": round(result.seconds, 1)}


def summarise(runs: list[dict], methods: list[str]) -> dict:
    out = {}
    for method in methods:
        done = [r for r in runs if r["method"] == method and "error" not in r]
        steps = [s for r in done for s in r["steps"]]
        ok = [s for s in steps if s["ok"]]
        out[method] = {
            "runs": len(done), "errors": sum(r["method"] == method and "error" in r for r in runs),
            "steps": len(steps), "executed_share": round(len(ok) / max(len(steps), 1), 4),
            "first_try_share": round(sum(s["ok"] and s["tries"] == 1 for s in steps) / max(len(steps), 1), 4),
            "settled_as_predicted_share": round(sum(bool(s["settled_as_predicted"]) for s in ok) / max(len(ok), 1), 4),
            "median_first_coverage": round(statistics.median(r["first_coverage"] for r in done), 4) if done else None,
            "median_final_coverage": round(statistics.median(
                (r["steps"][-1]["coverage"] if r["steps"] else r["first_coverage"]) for r in done), 4) if done else None,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", nargs="+", default=None,
                        help="station objects (default: l_block and the YCB table's kept scans)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--regrasps", type=int, default=2)
    parser.add_argument("--ycb-table", default="data/ycb")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the report here")
    args = parser.parse_args()
    ycb_dir = os.environ.get("FLIPTOSEE_YCB_DIR")
    objects = args.objects
    if objects is None:
        if ycb_dir is None:
            parser.error("the default objects include the YCB scans: set FLIPTOSEE_YCB_DIR or pass --objects")
        objects = ["l_block"] + [o.id for o in GroundTruthTable.load(args.ycb_table).objects if o.kept]
    units = [(obj, method) for obj in objects for method in args.methods]
    results = map_unordered(partial(one_run, regrasps=args.regrasps, ycb_dir=ycb_dir), units, args.workers)
    runs = [r for _, r in tqdm(results, total=len(units), desc="demo runs", unit="run")]
    runs.sort(key=lambda r: (r["object"], r["method"]))
    summary = summarise(runs, args.methods)
    for method, s in summary.items():
        print(f"{method:9s} runs {s['runs']:3d} (errors {s['errors']}), steps executed {100 * s['executed_share']:.1f} % "
              f"({100 * s['first_try_share']:.1f} % at the first try), "
              f"settled as predicted {100 * s['settled_as_predicted_share']:.1f} % of those, coverage "
              f"{s['median_first_coverage']} -> {s['median_final_coverage']} (medians)")
    emit({"regrasps": args.regrasps, "summary": summary, "runs": runs}, args.json)


if __name__ == "__main__":
    main()
