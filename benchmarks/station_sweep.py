"""The regrasp demo over many objects: how often each step executes and lands as predicted (a probe, no timing).

    FLIPTOSEE_YCB_DIR=../shared/ycb PYTHONPATH=. .venv/bin/python benchmarks/station_sweep.py \\
        [--objects ID ...] [--methods vmf vmf+hull chsa] [--regrasps 2] [--workers 2] [--json out.json] \\
        [--png results/station_sweep.png] [--set station.gripper_contact=hull ...]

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
A step's ``tries`` counts its executions of a proposal (a failed one re-observes and
re-plans), ``intermediate`` its intermediate pick-and-places (a regrasp sequence), and
``slide`` how its slide to the table edge went (None: none was planned).

Every infeasible proposal names the constraint that failed
(:data:`fliptosee.robot.planning.CONSTRAINTS`); a run counts them in ``reasons`` and
the sweep prints them as a per-object table, and names, for each object that never
got a step executed, its most frequent reason (a failed constraint, or how the
executions failed).  ``--png``: per object, the coverage after the first view and after
the last step, objects without an executed step marked.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
from collections import Counter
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


def one_run(unit: tuple[str, str], regrasps: int, ycb_dir: str | None, sets: tuple[str, ...] = ()) -> dict:
    """The demo on one (object, method), with ``sets`` as more ``--set`` overrides: per-step
    outcomes, or the error it raised."""
    import torch

    from fliptosee.robot.demo import run

    torch.set_num_threads(1)
    obj, method = unit
    with TemporaryDirectory() as out:
        overrides = [*METHODS[method], f"regrasps={regrasps}", "html=null", f"out_dir={out}",
                     f"station.object={obj}", *sets]
        if ycb_dir is not None and not obj.startswith("l_"):
            overrides.append(f"station.ycb_dir={ycb_dir}")
        try:
            result = run(load_config(DemoConfig, DEMO_YAML, overrides), progress=False)
        except Exception as exc:   # recorded, so one object's failure does not hide the others
            return {"object": obj, "method": method, "error": f"{type(exc).__name__}: {exc}"}
    steps = [{"executed": s.executed, "ok": s.chosen is not None,
              "tries": sum(part.startswith("#") for part in s.executed.split("; ")),
              "intermediate": len(s.intermediate),
              "slide": None if s.slide is None else s.slide["outcome"],
              "settled_as_predicted": s.settled_as_predicted, "coverage": round(s.coverage, 4),
              "settle_error_deg": _round(s.settle_error_deg, 2), "rest_error_deg": _round(s.rest_error_deg, 2),
              "release_gap_mm": _round(s.release_gap_mm, 1),
              "reasons": [p.constraint for p in s.proposals if p.constraint]}
             for s in result.steps[1:]]
    reasons = Counter(c for s in steps for c in s["reasons"])
    return {"object": obj, "method": method, "first_coverage": round(result.steps[0].coverage, 4),
            "steps": steps, "reasons": dict(reasons.most_common()), "seconds": round(result.seconds, 1)}


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


def traced_reason(run: dict) -> str:
    """Why a run got no step executed: its most frequent failed constraint, or how its
    executions failed ("grasp missed ...", "object dropped while carried")."""
    if "error" in run:
        return run["error"]
    failures = Counter(f.split(": ", 1)[1] for s in run["steps"] for f in re.split("; ", s["executed"])
                       if ": " in f and not f.endswith(": ok"))
    counts = Counter(run["reasons"]) + failures
    return counts.most_common(1)[0][0] if counts else "no proposal"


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
            "slid_steps": sum(s["ok"] and s.get("slide") == "ok" for s in steps),
            "settled_as_predicted_share": round(sum(bool(s["settled_as_predicted"]) for s in ok) / max(len(ok), 1), 4),
            "median_first_coverage": round(statistics.median(r["first_coverage"] for r in done), 4) if done else None,
            "median_final_coverage": round(statistics.median(
                (r["steps"][-1]["coverage"] if r["steps"] else r["first_coverage"]) for r in done), 4) if done else None,
            "median_settle_error_deg": round(statistics.median(s["settle_error_deg"] for s in ok), 2) if ok else None,
            "objects_without_step": {r["object"]: traced_reason(r) for r in runs
                                     if r["method"] == method and not any(s["ok"] for s in r.get("steps", []))},
        }
    return out


def reason_table(runs: list[dict]) -> str:
    """Per (object, method): executed steps and the count of each failed constraint."""
    lines = []
    for r in runs:
        if "error" in r:
            lines.append(f"{r['object']:28s} {r['method']:9s} error: {r['error']}")
            continue
        executed = sum(s["ok"] for s in r["steps"])
        reasons = ", ".join(f"{n} x {c}" for c, n in r["reasons"].items()) or "-"
        lines.append(f"{r['object']:28s} {r['method']:9s} executed {executed}/{len(r['steps'])}  {reasons}")
    return "\n".join(lines)


def coverage_figure(runs: list[dict], method: str, path: str) -> None:
    """Per object: coverage after the first view and after the last step; no executed step: marked red."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from fliptosee.atomic import save_png

    done = sorted((r for r in runs if r["method"] == method and "error" not in r),
                  key=lambda r: r["steps"][-1]["coverage"] if r["steps"] else r["first_coverage"])
    fig = Figure(figsize=(11, 4.2))
    ax = fig.add_subplot()
    x = range(len(done))
    before = [100 * r["first_coverage"] for r in done]
    after = [100 * (r["steps"][-1]["coverage"] if r["steps"] else r["first_coverage"]) for r in done]
    failed = [not any(s["ok"] for s in r["steps"]) for r in done]
    ax.bar(x, after, color=["tab:red" if f else "tab:blue" for f in failed])
    ax.bar(x, before, color="0.75")
    for i, f in enumerate(failed):
        if f:
            ax.text(i, after[i] + 1, "x", ha="center", color="tab:red", fontsize=9)
    ax.set_xticks(list(x), [r["object"] for r in done], rotation=75, fontsize=7)
    ax.set_ylabel("surface coverage (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"station sweep, method {method}: red x = no step executed")
    # Explicit swatches: a bar list's legend entry takes its first bar's colour (red when the
    # lowest-coverage object had no executed step).
    after_label = f"after {len(done[0]['steps'])} steps" if done else "after"
    ax.legend(handles=[Patch(color="tab:blue", label=after_label), Patch(color="0.75", label="first view"),
                       Patch(color="tab:red", label="after, no step executed")], loc="lower right", fontsize=8)
    fig.tight_layout()
    save_png(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", nargs="+", default=None,
                        help="station objects (default: l_block and the YCB table's kept scans)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--regrasps", type=int, default=2)
    parser.add_argument("--ycb-table", default="data/ycb")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the report here")
    parser.add_argument("--png", default=None, help="coverage figure of the first method here")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="sets",
                        help="demo config overrides for every run (e.g. station.gripper_contact=hull)")
    args = parser.parse_args()
    ycb_dir = os.environ.get("FLIPTOSEE_YCB_DIR")
    objects = args.objects
    if objects is None:
        if ycb_dir is None:
            parser.error("the default objects include the YCB scans: set FLIPTOSEE_YCB_DIR or pass --objects")
        objects = ["l_block"] + [o.id for o in GroundTruthTable.load(args.ycb_table).objects if o.kept]
    units = [(obj, method) for obj in objects for method in args.methods]
    load_config(DemoConfig, DEMO_YAML, args.sets)   # a bad override fails here, not in every run
    results = map_unordered(partial(one_run, regrasps=args.regrasps, ycb_dir=ycb_dir, sets=tuple(args.sets)),
                            units, args.workers)
    runs = [r for _, r in tqdm(results, total=len(units), desc="demo runs", unit="run")]
    runs.sort(key=lambda r: (r["object"], r["method"]))
    summary = summarise(runs, args.methods)
    print(reason_table(runs))
    for method, s in summary.items():
        print(f"{method:9s} runs {s['runs']:3d} (errors {s['errors']}), steps executed {100 * s['executed_share']:.1f} % "
              f"({100 * s['first_try_share']:.1f} % at the first try), "
              f"settled as predicted {100 * s['settled_as_predicted_share']:.1f} % of those "
              f"({s['slid_steps']} after a slide to the edge), coverage "
              f"{s['median_first_coverage']} -> {s['median_final_coverage']} (medians); "
              f"{len(s['objects_without_step'])} objects without an executed step")
        for obj, why in s["objects_without_step"].items():
            print(f"    {obj}: {why}")
    if args.png:
        coverage_figure(runs, args.methods[0], args.png)
    emit({"regrasps": args.regrasps, "sets": args.sets, "summary": summary, "runs": runs}, args.json)


if __name__ == "__main__":
    main()
