"""Wall time of a Table I evaluation and the verification-cache hit rate, cold then warm.

    .venv/bin/python benchmarks/eval_cost.py                                   # full Table I (hours cold)
    .venv/bin/python benchmarks/eval_cost.py --max-objects 2 --geometric-only  # minutes
    .venv/bin/python benchmarks/eval_cost.py --cache-dir cache/verify --repeats 1  # warm, after an evaluate

Table I = every method with the density ranking, plus FlipToSee (vMF, joint,
candidate-aligned), FlipToSee + hull check and the mirror average's rows, on the sets of
``--config`` (Block ID test + Block OOD).
The cold run starts from an empty verification cache in a temporary folder
(proposals shared within the run still hit); the warm runs reuse it, so they
simulate nothing and cost rendering + proposing + scoring.  ``--cache-dir`` uses an
existing cache instead (e.g. the one ``fliptosee evaluate`` filled), read-only in
effect when it is warm: then the first run is warm too.  Reported: wall time
(median over ``--repeats`` warm runs), drops simulated, hit rate, and for a
subset run an extrapolation to the whole sets (per-object task time x objects
in the sets / workers; an estimate, labelled as such).  Not a test: prints figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from fliptosee.config import load_config
from fliptosee.eval.config import EvalConfig
from fliptosee.eval.runner import run


def table_one(config: EvalConfig, geometric_only: bool) -> EvalConfig:
    """Only what Table I needs: density ranking, plus joint/candidate-aligned for vMF (FlipToSee);
    a hull-check or mirror-average method keeps its own variants (its rows are ours, beyond the paper)."""
    methods = []
    for m in config.methods:
        if not m.learned or m.hull or m.mirror:
            methods.append(m)
        elif not geometric_only:
            rankings = ("density", "joint") if m.name == "vmf" and "joint" in m.rankings else ("density",)
            methods.append(dataclasses.replace(m, rankings=rankings, heads=("candidate_aligned",)))
    return dataclasses.replace(config, methods=tuple(methods))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/eval_blocks.yaml")
    ap.add_argument("--max-objects", type=int, default=None, help="objects per set (0: all; default: the config's)")
    ap.add_argument("--workers", type=int, default=None, help="default: the config's")
    ap.add_argument("--repeats", type=int, default=3, help="warm runs (median reported)")
    ap.add_argument("--geometric-only", action="store_true", help="drop learned methods (no weights needed)")
    ap.add_argument("--cache-dir", default=None, help="existing verification cache (default: a cold temporary one)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides (not cache_dir / results_dir: see --cache-dir; results go to a temp dir)")
    args = ap.parse_args()
    for key in ("cache_dir", "results_dir"):
        if any(s.split("=", 1)[0] == key for s in args.set):
            raise SystemExit(f"eval_cost: --set {key}=... is not used here (the cache is --cache-dir, results a temp dir)")
    overrides = list(args.set) + [f"{k}={v}" for k, v in (("max_objects", args.max_objects),
                                                         ("workers", args.workers)) if v is not None]
    with tempfile.TemporaryDirectory(prefix="eval_cost_") as tmp:
        config = load_config(EvalConfig, args.config, overrides)
        config = dataclasses.replace(table_one(config, args.geometric_only),
                                     cache_dir=args.cache_dir or str(Path(tmp) / "verify"),
                                     results_dir=str(Path(tmp) / "results"))
        print(f"config {args.config}: sets {[s.name for s in config.sets]}, "
              f"methods {[m.name for m in config.methods]}, max_objects {config.max_objects}, "
              f"workers {config.workers}")
        first = "given-cache" if args.cache_dir else "cold"
        runs = []
        for i in range(1 + args.repeats):
            t0 = time.perf_counter()
            out = run(config, progress=False)
            out["wall"] = time.perf_counter() - t0
            runs.append(out)
            print(f"{'warm' if i else first} run {i}: {out['wall']:.1f} s wall, "
                  f"{out['objects']} objects, "
                  f"{out['views']} views, {out['drops']} drops, hit rate {out['hit_rate']:.3f}, "
                  f"summed per-object task time {out['object_seconds']:.1f} s, "
                  f"{out['summary_seconds']:.1f} s after the last object")
        cold, warm = runs[0], runs[1:]
        warm_wall = statistics.median(r["wall"] for r in warm) if warm else float("nan")
        per_drop = (f", {1e3 * cold['object_seconds'] / cold['drops']:.1f} ms task time per drop incl. proposing"
                    if cold["drops"] else "")
        print(f"{first}: {cold['wall']:.1f} s, hit rate {cold['hit_rate']:.3f} ({cold['drops']} drops{per_drop})")
        print(f"warm: median {warm_wall:.1f} s over {len(warm)} runs, hit rate "
              f"{statistics.median(r['hit_rate'] for r in warm) if warm else float('nan'):.3f}")
        if cold["objects"] < cold["objects_in_sets"]:
            scale = cold["objects_in_sets"] / cold["objects"] / config.workers
            warm_obj = statistics.median(r["object_seconds"] for r in warm) if warm else float("nan")
            print(f"extrapolated to all {cold['objects_in_sets']} objects on {config.workers} workers "
                  f"(estimate): cold {cold['object_seconds'] * scale / 60:.1f} min, "
                  f"warm {warm_obj * scale / 60:.1f} min")


if __name__ == "__main__":
    main()
