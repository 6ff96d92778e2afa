"""Learning curves against CPU-hours: the val Success@1 proxy and the val NLL of training runs.

    .venv/bin/python benchmarks/learning_curve.py --logs runs/blocks_vmf runs/blocks_vmf_cos [--marks 1 2 4]
    .venv/bin/python benchmarks/learning_curve.py --config configs/train_vmf.yaml --budget-min 60 --threads 1 \\
        --recipe cos=cosine_from_epoch=0,cosine_restarts=[] --recipe mirror=mirror_from_epoch=0

``--logs``: reads each run folder's per-epoch log (``last.pt``'s, written every epoch, else
``log.csv``) and plots both against the run's ``cpu_hours`` (core-hours: wall-clock hours x
torch threads, summed over resumed legs; :mod:`fliptosee.models.train`), one PNG of two
panels with each run's CPU kind in its legend.  It prints a table of each run's proxy and NLL
at common CPU-hour marks (``--marks``; default five, from where every run has finished an epoch
to where the shortest run ends): at each mark, the last epoch a run had finished by then.  A run logged before the column
existed gets ``time_s / 3600 x threads`` of its ``last.pt`` config.

``--axis process_hours`` puts the training process's own CPU time on the x axis (the log's
``process_hours``) instead: wall-clock hours x threads grow when other work shares the cores,
a process's CPU time does not, so curves of runs beside other work compare on it.

``--target S ...``: fits each run's proxy over the later half of its hours (``--fit-from``) to
a power law, 1 - S(h) = c h^-b (a line in log-log), and prints the CPU-hours each target S
implies (:func:`extrapolate`).  Fit one schedule's steady part: a cosine that has reached its
end says nothing about where a longer one would go.

``--config`` with ``--recipe NAME=key=value,key=value ...``: trains ``base`` (the config as it
is) and each recipe (the config with those overrides; a comma inside brackets belongs to a
list value) side by side, as separate ``fliptosee train`` processes started together, each
with ``time_budget_min = --budget-min`` and ``threads = --threads``, without robustness heads,
into ``--out-dir`` (a scratch folder; a rerun with a larger budget resumes them).  Their view
caches and indices are built first, one recipe after another, so the runs share the same load
while they train.  Then it plots and prints as ``--logs`` does.  Give the box's cores:
recipes + 1 runs of ``--threads`` each.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
from pathlib import Path

from json_report import emit          # benchmarks/, the script's folder

AXES = {"cpu_hours": "CPU-hours (wall-clock hours x threads)",
        "process_hours": "process CPU-hours (the training process's own CPU time)"}
FIXED = ("name", "out_dir", "threads", "time_budget_min")   # the benchmark's, the same for every recipe
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def _number(value: str):
    return float(value) if value not in ("", None) else None


def read_curve(run_dir: str | Path, axis: str = "cpu_hours") -> dict:
    """One run's curve: {"name", "run_dir", "cpu_kind", "epoch", "cpu_hours", "val_success1", "val_loss"} (lists
    per epoch; ``cpu_kind``: the kinds its epochs ran on, joined by ``+``).  With ``axis``
    ``process_hours``, the ``cpu_hours`` list holds the log's ``process_hours`` (the CPU time the
    training process used; a row without it raises).

    Raises:
        FileNotFoundError: neither ``last.pt`` nor ``log.csv`` in ``run_dir``.  ValueError: a log
            without ``cpu_hours`` and no ``last.pt`` to give its threads.
    """
    run_dir = Path(run_dir)
    last, log = run_dir / "last.pt", run_dir / "log.csv"
    threads = None
    if last.is_file():
        from fliptosee.models.checkpoint import load_checkpoint

        ck = load_checkpoint(last)
        rows, threads = ck["log"], ck["train_config"]["threads"]
    elif log.is_file():
        with log.open(newline="") as f:
            rows = list(csv.DictReader(f))
    else:
        raise FileNotFoundError(f"{run_dir}: no last.pt or log.csv (not a fliptosee train run folder)")
    if not rows:
        raise ValueError(f"{run_dir}: its log has no epoch yet")
    curve = {"name": run_dir.name, "run_dir": str(run_dir), "epoch": [], "cpu_hours": [], "val_success1": [],
             "val_loss": [], "kinds": []}
    for r in rows:
        hours = _number(r.get(axis))
        if hours is None and axis == "process_hours":
            raise ValueError(f"{run_dir}: epoch {r['epoch']} has no process_hours (logged before the column): "
                             f"use --axis cpu_hours")
        if hours is None:   # a row from before the column: its leg's threads are unknown, the run's are taken
            if threads is None:
                raise ValueError(f"{log}: no cpu_hours column and no last.pt to give the run's threads")
            hours = float(r["time_s"]) / 3600 * threads
        curve["epoch"].append(int(r["epoch"]))
        curve["cpu_hours"].append(hours)
        curve["val_success1"].append(float(r["val_success1"]))
        curve["val_loss"].append(float(r["val_loss"]))
        kind = r.get("cpu_kind") or "unknown"
        if kind not in curve["kinds"]:
            curve["kinds"].append(kind)
    curve["cpu_kind"] = "+".join(curve.pop("kinds"))
    return curve


def at_mark(curve: dict, hours: float) -> dict | None:
    """The last epoch ``curve`` had finished by ``hours`` CPU-hours ({"epoch", "cpu_hours",
    "val_success1", "val_loss"}), or None before its first."""
    done = [i for i, h in enumerate(curve["cpu_hours"]) if h <= hours]
    if not done:
        return None
    i = done[-1]
    return {key: curve[key][i] for key in ("epoch", "cpu_hours", "val_success1", "val_loss")}


def default_marks(curves: list[dict], n: int = 5) -> list[float]:
    """``n`` evenly spaced CPU-hour marks from where every run has an epoch to where the shortest ends
    (the two ends alone where runs do not overlap)."""
    start, end = max(c["cpu_hours"][0] for c in curves), min(c["cpu_hours"][-1] for c in curves)
    if end <= start:
        return sorted({end, start})
    return [round(start + (end - start) * i / (n - 1), 6) for i in range(n)]


def extrapolate(curve: dict, targets: list[float], fit_from: float = 0.5) -> dict:
    """Fit ``1 - S = c h^-b`` to the run's proxy S at hours h >= ``fit_from`` x its last, by least
    squares of log(1 - S) on log h; the hours at which the fit reaches each target.

    Returns:
        {"b", "c", "epochs_fitted", "from_hours", "hours": {str(target): hours, or None where the
        fit does not approach 1 (b <= 0)}}.
    Raises:
        ValueError: fewer than 3 epochs to fit, a proxy of 1, or a target outside (0, 1).
    """
    import numpy as np

    h, s = np.asarray(curve["cpu_hours"], float), np.asarray(curve["val_success1"], float)
    keep = (h >= fit_from * h[-1]) & (h > 0)
    if keep.sum() < 3:
        raise ValueError(f"{curve['name']}: {int(keep.sum())} epochs after {fit_from:g} of its hours, need 3 to fit")
    if np.any(s[keep] >= 1):
        raise ValueError(f"{curve['name']}: a proxy of 1 has no power-law gap to fit")
    if any(not 0 < t < 1 for t in targets):
        raise ValueError(f"--target values must lie in (0, 1), got {targets}")
    slope, intercept = np.polyfit(np.log(h[keep]), np.log(1 - s[keep]), 1)
    b, c = float(-slope), float(np.exp(intercept))
    return {"b": b, "c": c, "epochs_fitted": int(keep.sum()), "from_hours": float(h[keep][0]),
            "hours": {f"{t:g}": (float((c / (1 - t)) ** (1 / b)) if b > 0 else None) for t in targets}}


def plot(curves: list[dict], path: Path, axis: str = "cpu_hours") -> None:
    """Two panels against CPU-hours: the val Success@1 proxy (%) and the val NLL; CPU kinds in the legend."""
    from matplotlib.figure import Figure

    from fliptosee.atomic import save_png

    fig = Figure(figsize=(10, 3.6))
    ax = fig.subplots(1, 2)
    for c in curves:
        label = f"{c['name']} ({c['cpu_kind']})"
        ax[0].plot(c["cpu_hours"], [100 * s for s in c["val_success1"]], marker=".", label=label)
        ax[1].plot(c["cpu_hours"], c["val_loss"], marker=".", label=label)
    ax[0].set_ylabel("val Success@1 proxy (%)")
    ax[1].set_ylabel("val NLL")
    for a in ax:
        a.set_xlabel(AXES[axis])
        a.grid(alpha=0.3)
    ax[1].legend(fontsize=8)
    kinds = sorted({k for c in curves for k in c["cpu_kind"].split("+")})
    fig.suptitle(f"learning curves on {', '.join(kinds)}", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)


def table(curves: list[dict], marks: list[float]) -> list[dict]:
    """Per mark: {"cpu_hours": mark, "runs": {name: :func:`at_mark` or None}}."""
    return [{"cpu_hours": m, "runs": {c["name"]: at_mark(c, m) for c in curves}} for m in marks]


def markdown(curves: list[dict], rows: list[dict], axis: str = "cpu_hours") -> str:
    """The table as Markdown: per run, the proxy (%) / NLL (epoch) at each mark."""
    head = f"| {AXES[axis].split(' (')[0]} | " + " | ".join(f"{c['name']} ({c['cpu_kind']}) S@1 % / NLL (epoch)" for c in curves) + " |"
    lines = [head, "|---" * (len(curves) + 1) + "|"]
    for row in rows:
        cells = [f"{row['cpu_hours']:.4g}"]
        for c in curves:
            v = row["runs"][c["name"]]
            cells.append("-" if v is None else f"{100 * v['val_success1']:.1f} / {v['val_loss']:.3f} ({v['epoch']})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def split_overrides(text: str) -> list[str]:
    """``a=1,b=[2,3]`` -> ``["a=1", "b=[2,3]"]``: commas inside brackets or braces stay in their value."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += (ch in "[{") - (ch in "]}")
        if ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts if p.strip()]


def parse_recipe(text: str) -> tuple[str, list[str]]:
    """``NAME=key=value,key=value`` -> (NAME, ["key=value", ...]).

    Raises:
        ValueError: naming the recipe: no name, a bad name, ``base``, an item without ``=``, or
            a key the benchmark sets itself (:data:`FIXED`).
    """
    name, sep, rest = text.partition("=")
    if not sep or not _NAME.match(name) or name == "base":
        raise ValueError(f"--recipe {text!r}: give NAME=key=value,... with NAME of [A-Za-z0-9_.-] and not base")
    overrides = split_overrides(rest)
    for item in overrides:
        key = item.partition("=")[0].strip()
        if "=" not in item:
            raise ValueError(f"--recipe {name}: {item!r} must look like key=value")
        if key in FIXED:
            raise ValueError(f"--recipe {name}: {key} is the benchmark's ({', '.join(FIXED)} are the same for all)")
    return name, overrides


def prepare(config) -> None:
    """Build one recipe's view caches, indices and (an encoder that takes them) normals, as its
    training would, into its cache_dir: no run spends its budget building them while others train."""
    from fliptosee.data.table import GroundTruthTable
    from fliptosee.models.checkpoint import build_net, model_args
    from fliptosee.models.train import cache_indices, cache_normals, val_rows, view_caches

    caches = view_caches(config, GroundTruthTable.load(config.data), progress=False)
    net = build_net(model_args(config))
    val_points = caches["val"].points_C[val_rows(config, caches["val"])]
    for points in (caches["train"].points_C, val_points):
        cache_indices(net, points, root=config.cache_dir)
        cache_normals(net, points, root=config.cache_dir)


def train_side_by_side(config_path: str, recipes: list[tuple[str, list[str]]], budget_min: float, threads: int,
                       out_dir: Path) -> list[Path]:
    """Train every recipe as its own ``fliptosee train`` process, all started together; returns the run folders.

    Raises:
        ValueError: a recipe's config is invalid (naming it and the key), before anything trains;
            a run failed (naming its log).
    """
    from fliptosee.config import TrainConfig, load_config

    runs = []
    for name, overrides in recipes:
        sets = ["robustness_heads=false", *overrides, f"name={name}", f"out_dir={out_dir}", f"threads={threads}",
                f"time_budget_min={budget_min}"]
        try:
            config = load_config(TrainConfig, config_path, sets)
        except ValueError as e:
            raise ValueError(f"recipe {name}: {e}") from None
        runs.append((name, config, sets))
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, config, _ in runs:
        print(f"preparing caches of {name}", file=sys.stderr, flush=True)
        prepare(config)
    procs = []
    for name, _, sets in runs:
        log = (out_dir / f"{name}.out").open("w")
        procs.append((name, log, subprocess.Popen(
            [sys.executable, "-m", "fliptosee.cli", "train", "--config", config_path, "--set", *sets, "--quiet"],
            stdout=log, stderr=subprocess.STDOUT)))
    print(f"training {len(procs)} runs side by side for {budget_min} min each, {threads} threads each",
          file=sys.stderr, flush=True)
    failed = []
    for name, log, proc in procs:
        if proc.wait() != 0:
            failed.append(f"{name} (see {out_dir / f'{name}.out'})")
        log.close()
    if failed:
        raise ValueError(f"training failed: {', '.join(failed)}")
    return [out_dir / name for name, _, _ in runs]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--logs", nargs="+", metavar="RUN_DIR", help="plot these runs (folders of fliptosee train)")
    src.add_argument("--config", help="train base and each --recipe of this train config side by side")
    parser.add_argument("--recipe", action="append", default=[], metavar="NAME=key=value,...",
                        help="a recipe: overrides of --config (repeat for more)")
    parser.add_argument("--budget-min", type=float, default=None, help="each recipe's time_budget_min")
    parser.add_argument("--threads", type=int, default=1, help="each recipe's torch threads (default 1)")
    parser.add_argument("--out-dir", default="runs/learning_curve", help="scratch folder of the runs and the PNG")
    parser.add_argument("--axis", choices=list(AXES), default="cpu_hours",
                        help="the x axis: cpu_hours (wall x threads; compare on an idle box) or process_hours "
                             "(the process's own CPU time; fair while other work shares the cores)")
    parser.add_argument("--marks", type=float, nargs="+", default=None,
                        help="CPU-hours of the table (default: 5 where all runs have epochs)")
    parser.add_argument("--target", type=float, nargs="+", default=[],
                        help="proxy values to extrapolate each run's fitted power law to (e.g. 0.9 0.95)")
    parser.add_argument("--fit-from", type=float, default=0.5,
                        help="fit the epochs after this share of each run's hours (default 0.5)")
    parser.add_argument("--png", default=None, help="the plot (default OUT_DIR/learning_curve.png)")
    parser.add_argument("--json", default=None, help="also write the report here")
    args = parser.parse_args(argv)
    out_dir = Path(args.out_dir)
    try:
        if args.config:
            if not args.budget_min or args.budget_min <= 0:
                raise ValueError("--config needs --budget-min > 0 (each recipe's time budget)")
            if args.threads < 1:
                raise ValueError(f"--threads must be >= 1, got {args.threads}")
            recipes = [("base", []), *(parse_recipe(r) for r in args.recipe)]
            names = [n for n, _ in recipes]
            if len(set(names)) != len(names):
                raise ValueError(f"--recipe names must differ, got {names}")
            run_dirs = train_side_by_side(args.config, recipes, args.budget_min, args.threads, out_dir)
        else:
            if args.recipe or args.budget_min is not None:
                raise ValueError("--recipe and --budget-min go with --config, not --logs")
            run_dirs = [Path(d) for d in args.logs]
        curves = [read_curve(d, args.axis) for d in run_dirs]
        names = [c["name"] for c in curves]
        if len(set(names)) != len(names):
            raise ValueError(f"runs of the same name {names}: give folders of different names")
        marks = sorted(args.marks) if args.marks else default_marks(curves)
        rows = table(curves, marks)
        fits = {c["name"]: extrapolate(c, args.target, args.fit_from) for c in curves} if args.target else {}
        png = Path(args.png) if args.png else out_dir / "learning_curve.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        plot(curves, png, args.axis)
    except (OSError, ValueError) as e:
        print(f"learning_curve: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(markdown(curves, rows, args.axis))
    for name, fit in fits.items():
        implied = ", ".join(f"S = {t}: " + ("never" if v is None else f"{v:.3g} h") for t, v in fit["hours"].items())
        print(f"{name}: 1 - S = {fit['c']:.3g} h^-{fit['b']:.3g} over {fit['epochs_fitted']} epochs "
              f"from {fit['from_hours']:.3g} h; {implied}")
    print(png)
    emit({"runs": [{k: c[k] for k in ("name", "run_dir", "cpu_kind")}
                   | {"epochs": len(c["epoch"]), "cpu_hours": c["cpu_hours"][-1],
                      "val_success1": c["val_success1"][-1], "val_loss": c["val_loss"][-1]} for c in curves],
          "axis": args.axis, "marks": marks, "table": rows, "extrapolation": fits, "png": str(png)}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
