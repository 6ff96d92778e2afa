"""``fliptosee dataset summary``: statistics of ground-truth tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fliptosee.data.table import TIMINGS_NAME, GroundTruthTable


def table_stats(table: GroundTruthTable) -> dict:
    """Counts, alternatives per placement, robustness, settling and drop-vs-analytic agreement."""
    alternatives = [len(o.raw["modes"]) - 1 for o in table.objects for _ in o.raw["modes"]]
    robustness = np.concatenate([o.robustness for o in table.objects]) if table.objects else np.zeros(0)
    n_drops = sum(o.raw["drops"]["n"] for o in table.objects)
    settled = sum(o.raw["drops"]["settled"] for o in table.objects)
    extra = sum(len(o.raw["disagreements"]["modes_without_face"]) for o in table.objects)
    missed = [f for o in table.objects for j in o.raw["disagreements"]["faces_without_mode"]
              for f in [o.raw["analytic_faces"][j]]]
    n_modes = sum(len(o.raw["modes"]) for o in table.objects)
    extra_ids = [o.id for o in table.objects if o.raw["disagreements"]["modes_without_face"]]
    stats = {
        "objects": len(table),
        "splits": table.splits(),
        "placements": len(alternatives),
        "alternatives_mean": float(np.mean(alternatives)) if alternatives else 0.0,
        "alternatives_p95": float(np.percentile(alternatives, 95)) if alternatives else 0.0,
        "robustness_quantiles": (np.quantile(robustness, [0, 0.25, 0.5, 0.75, 1]).round(3).tolist()
                                 if len(robustness) else []),
        "robustness_one_share": float(np.mean(robustness == 1.0)) if len(robustness) else 0.0,
        "drops": n_drops,
        "non_settled_drops": n_drops - settled,
        "modes": n_modes,
        "modes_without_analytic_face": extra,
        "objects_with_modes_without_face": extra_ids,
        "analytic_faces_without_mode": len(missed),
        "missed_face_probability_max": max((f["probability"] for f in missed), default=0.0),
        "missed_face_margin_median_mm": float(np.median([f["margin"] for f in missed]) * 1e3) if missed else 0.0,
    }
    kept = [o for o in table.objects if o.kind == "ycb"]
    if kept:
        stats["ycb_kept"] = [o.id for o in kept if o.kept]
    return stats


def summary(paths: list[str | Path]) -> str:
    """Human-readable summary of one or more dataset directories."""
    lines = []
    for path in paths:
        table = GroundTruthTable.load(path)
        s = table_stats(table)
        timings_path = Path(path) / TIMINGS_NAME
        wall = (sum(json.loads(timings_path.read_text())["wall_time_s"].values())
                if timings_path.is_file() else float("nan"))
        lines += [
            f"== {table.header['dataset']} ({path}, digest {table.header['config_digest']})",
            f"objects {s['objects']}  splits {s['splits']}  placements {s['placements']}",
            f"alternative modes per placement: mean {s['alternatives_mean']:.2f}, "
            f"95th percentile {s['alternatives_p95']:.0f}",
            f"robustness quantiles (0, .25, .5, .75, 1): {s['robustness_quantiles']}, "
            f"share = 1: {s['robustness_one_share']:.3f}",
            f"drops {s['drops']}, non-settling {s['non_settled_drops']} "
            f"({s['non_settled_drops'] / max(s['drops'], 1):.2%})",
            f"drop vs analytic: {s['modes']} drop modes, {s['modes_without_analytic_face']} without an "
            f"analytic face; {s['analytic_faces_without_mode']} analytic faces never reached by a drop "
            f"(max quasi-static probability {s['missed_face_probability_max']:.3f}, "
            f"median margin {s['missed_face_margin_median_mm']:.1f} mm)",
            f"objects with a drop mode that is no analytic face: {s['objects_with_modes_without_face'] or 'none'}",
            f"generation wall time (sum over objects, one core each): {wall / 60:.1f} min",
        ]
        if "ycb_kept" in s:
            lines.append(f"YCB objects kept by the filter ({len(s['ycb_kept'])}): {', '.join(s['ycb_kept'])}")
    return "\n".join(lines)
