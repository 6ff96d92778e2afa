"""Success@1 of the prior by camera elevation and by how the cloud was sampled, verified in Drake.

    .venv/bin/python benchmarks/view_robustness.py [--weights MODEL.pt] [--table data/blocks] \\
        [--split test] [--objects 9] [--patterns fps pixels voxel dense ...] [--json out.json] [--png out.png]

For the first ``--objects`` objects of the split, every placement is seen from all 32 lattice
cameras (:func:`fliptosee.data.views.camera_positions`; elevations 1-80 deg), each view rendered
once (every ray hit, :func:`fliptosee.data.views.render_dense`) and turned into one cloud per
pattern:

- ``fps``, ``pixels``, ``voxel``, ``<corruption>+<sampler>``: 1024 points sampled by
  :func:`fliptosee.geometry.patterns.sample_view` (``fps`` is how the training views are made);
- ``dense``, ``dense+<corruption>``: every hit left after the corruption, given as is to
  ``PlacementPrior.propose``: a user's dense cloud, prepared by ``predict``'s own preprocessing.

The prior's top-1 (``--ranking``, default joint) is verified in the drop plant as the evaluation
verifies (:func:`fliptosee.sim.drops.verify_proposal`, through its verification cache), on
placements with at least one alternative.  Success@1 is averaged hierarchically (views ->
placements -> objects), per pattern over all views and per elevation band.  Every random draw
is seeded by (``--seed``, object, placement, view, pattern).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from json_report import emit          # benchmarks/, the script's folder

BANDS = ((0.0, 15.0), (15.0, 30.0), (30.0, 45.0), (45.0, 60.0), (60.0, 90.0))   # camera elevation (deg)
DEFAULT_PATTERNS = ("fps", "pixels", "voxel", "dense", "dense+noise", "dense+holes", "dense+grazing")
N_POINTS = 1024


def pattern_cloud(view, pattern: str, rng: np.random.Generator) -> np.ndarray:
    """One view's cloud (N, 3) in W under ``pattern`` (see the module docstring)."""
    from fliptosee.geometry.patterns import corrupt, sample_view

    if pattern == "dense":
        return view.points_W
    if pattern.startswith("dense+"):
        return corrupt(view, pattern.split("+", 1)[1], rng)
    return sample_view(view, pattern, N_POINTS, rng)


def check_patterns(patterns: list[str]) -> None:
    from fliptosee.geometry.patterns import CORRUPTIONS, check_pattern

    for p in patterns:
        if p == "dense" or (p.startswith("dense+") and p.split("+", 1)[1] in CORRUPTIONS):
            continue
        check_pattern(p)


def elevation_deg(view_index: int) -> float:
    from fliptosee.data.views import camera_positions

    d = camera_positions()[view_index]
    return float(np.degrees(np.arcsin(d[2] / np.linalg.norm(d))))


def run_object(prior, ds, object_index: int, patterns: list[str], ranking: str, seed: int,
               cache_dir: str) -> list[dict]:
    """Rows {object, placement, view, elevation, pattern, success} for one object."""
    from fliptosee.data.views import N_VIEWS, lattice_view
    from fliptosee.eval.verify_cache import ObjectVerifier

    record = ds.table.objects[object_index]
    obj = ds.rigid_object(object_index)
    verify = ObjectVerifier(ds, object_index, cache_dir)   # the evaluation's cache, shared
    rows = []
    for e in ds.entries:
        if e.object_index != object_index or len(e.targets_C) == 0:
            continue
        clouds, keys = [], []
        for v in range(N_VIEWS):
            view = lattice_view(obj, e.R_WO, v)
            for p, pattern in enumerate(patterns):
                rng = np.random.default_rng(np.random.SeedSequence([seed, object_index, e.placement, v, p]))
                clouds.append(pattern_cloud(view, pattern, rng))
                keys.append((v, pattern))
        tops = [props[0].normal_C for props in prior.propose_batch(clouds, k=1, ranking=ranking, seed=seed)]
        for (v, pattern), n_C in zip(keys, tops):
            rows.append({"object": record.id, "placement": int(e.placement), "view": v,
                         "elevation": elevation_deg(v), "pattern": pattern,
                         "success": bool(verify(e.placement, n_C))})
    verify.cache.flush()
    return rows


def tabulate(rows: list[dict], patterns: list[str]) -> dict:
    """{pattern: {"all": S@1 %, "<lo>-<hi>": S@1 % per band}} (hierarchical means)."""
    from fliptosee.eval.metrics import hierarchical_mean

    out = {}
    for pattern in patterns:
        mine = [r for r in rows if r["pattern"] == pattern]
        cells = {}
        for name, (lo, hi) in [("all", (0.0, 90.0)), *((f"{lo:.0f}-{hi:.0f}", (lo, hi)) for lo, hi in BANDS)]:
            sel = [r for r in mine if lo <= r["elevation"] < hi]   # lattice cameras sit below 90 deg
            cells[name] = round(100 * hierarchical_mean(np.array([r["success"] for r in sel]),
                                                        [r["object"] for r in sel],
                                                        [r["placement"] for r in sel]), 1) if sel else None
        out[pattern] = cells
    return out


def markdown(table: dict) -> str:
    cols = list(next(iter(table.values())))
    lines = ["| pattern | " + " | ".join(("all views" if c == "all" else f"elev. {c} deg") for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for pattern, cells in table.items():
        lines.append(f"| {pattern} | " + " | ".join("-" if cells[c] is None else f"{cells[c]:.1f}" for c in cols) + " |")
    return "\n".join(lines)


def plot(table: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bands = [c for c in next(iter(table.values())) if c != "all"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for pattern, cells in table.items():
        ax.plot(range(len(bands)), [cells[b] if cells[b] is not None else np.nan for b in bands], marker="o",
                label=f"{pattern} ({cells['all']:.1f})")
    ax.set_xticks(range(len(bands)), [f"{b} deg" for b in bands])
    ax.set_xlabel("camera elevation")
    ax.set_ylabel("Success@1 (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="a checkpoint (default: PlacementPrior.load()'s)")
    parser.add_argument("--table", default="data/blocks")
    parser.add_argument("--split", default="test")
    parser.add_argument("--objects", type=int, default=9, help="the split's first N objects")
    parser.add_argument("--patterns", nargs="+", default=list(DEFAULT_PATTERNS))
    parser.add_argument("--ranking", default="joint")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache-dir", default="cache/verify", help="verification cache ('' disables it)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--png", default=None)
    args = parser.parse_args()
    try:
        check_patterns(args.patterns)
        if args.objects < 1:
            raise ValueError(f"--objects must be >= 1, got {args.objects}")
        from fliptosee.data.dataset import PlacementDataset
        from fliptosee.data.table import GroundTruthTable

        table = GroundTruthTable.load(args.table)
        ds = PlacementDataset(table, args.split, "eval", N_POINTS, args.seed)
        objects = sorted({e.object_index for e in ds.entries})[: args.objects]
        if not objects:
            raise ValueError(f"{args.table}: no object in split {args.split!r}")
        import torch

        from fliptosee.prior import PlacementPrior

        torch.set_num_threads(args.threads)
        prior = PlacementPrior.load(args.weights)
    except (OSError, ValueError) as e:
        print(f"view_robustness: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    rows = []
    for k in tqdm(objects, desc="objects", unit="obj"):
        rows += run_object(prior, ds, k, args.patterns, args.ranking, args.seed, args.cache_dir)
    table_out = tabulate(rows, args.patterns)
    print(markdown(table_out))
    weights = args.weights or "PlacementPrior.load() default"
    if args.png:
        plot(table_out, Path(args.png), f"{weights}, {args.ranking}; {len(objects)} {args.split} objects, 32 views")
    emit({"weights": weights, "ranking": args.ranking, "table": args.table, "split": args.split,
          "objects": [table.objects[k].id for k in objects], "views": len(rows) // len(args.patterns),
          "success1": table_out}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
