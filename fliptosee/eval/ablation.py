"""Equal-budget ablations behind ``notebooks/ablation_prior.ipynb``.

- :func:`train_sweep` trains one prior per variant of a base training config (the number
  of components M, the kappa cap, vMF against GMM, the number of training views ...) and
  reads back each run's validation metrics.  A finished variant is read, not retrained,
  so an interrupted sweep resumes where it stopped (each run also resumes from its own
  ``last.pt``).
- :func:`drop_count_recall` measures how many of the modes found by ``full`` drops the
  first 100 / 300 ... drops already find, with the dataset's own seeds and physics.

Validation NLLs are comparable only between runs of one method (a GMM density in R³ and a
vMF density on S² use different measures); the Success@1 proxy compares any two.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fliptosee.config import DatasetConfig, TrainConfig, from_dict, load_config, to_dict


def train_sweep(base: str | Path, variants: Mapping[str, Sequence[str]], common: Sequence[str] = (),
                progress: bool = True) -> list[dict]:
    """Train (or read back) one prior per variant; one row of validation metrics each.

    A variant whose ``model.pt`` was trained with the same config (fields added to
    :class:`TrainConfig` since then at their defaults) is read back, not retrained.

    Args:
        base: the training config (``configs/train_vmf.yaml``).
        variants: variant name -> its ``key=value`` overrides; the name is also the run
            name (``out_dir/<name>``).
        common: overrides applied to every variant first (budget, ``out_dir`` ...).

    Returns:
        Rows in variant order: ``variant``, ``overrides``, ``val_success1`` and
        ``val_loss`` (every val cloud, float32), ``best_epoch``, ``epochs`` (run),
        ``train_minutes`` (prior training wall time), ``checkpoint``.
    """
    from fliptosee.models.precision import resolve_bf16
    from fliptosee.models.checkpoint import load_checkpoint
    from fliptosee.models.train import run

    rows = []
    bar = tqdm(variants.items(), desc="sweep", unit="run", disable=not progress)
    for name, overrides in bar:
        bar.set_postfix_str(name)
        cfg = load_config(TrainConfig, base, [*common, *overrides, f"name={name}"])
        final = Path(cfg.out_dir) / name / "model.pt"
        trained_as = dataclasses.replace(cfg, bf16=resolve_bf16(cfg.bf16))   # a checkpoint records what "auto" became
        if not (final.is_file() and from_dict(TrainConfig, load_checkpoint(final)["train_config"]) == trained_as):
            final = run(cfg, progress=False)   # one bar per run is enough in a notebook
        ck = load_checkpoint(final)
        log = load_checkpoint(final.with_name("last.pt"))["log"]
        rows.append({"variant": name, "overrides": list(overrides), "val_success1": ck["val"]["success1"],
                     "val_loss": ck["val"]["loss"], "best_epoch": ck["val"]["epoch"], "epochs": len(log),
                     "train_minutes": log[-1]["time_s"] / 60, "checkpoint": str(final)})
    return rows


def drop_count_recall(config: DatasetConfig, n_objects: int, full: int = 1000, counts: Sequence[int] = (100, 300),
                      progress: bool = True) -> list[dict]:
    """Mode recall of the first ``counts`` drops against the modes of ``full`` drops.

    The first ``n_objects`` objects of ``config`` are dropped ``full`` times each with the
    dataset's seeds and physics; the settled normals are clustered at ``eps_deg``, and for
    each count the modes of the first ``count`` drops are matched to the full modes.

    Returns:
        One row per count: ``drops``, ``mode_recall`` (matched / all full modes, pooled over
        objects), ``weighted_recall`` (mean over objects of the matched modes' drop
        frequency) and ``largest_missed`` (the drop frequency of the most frequent full mode
        that this count missed, on any object).
    """
    from fliptosee.data.generate import object_seed, object_specs
    from fliptosee.data.table import build_object
    from fliptosee.geometry.modes import cluster_normals, match_normals
    from fliptosee.sim.drops import random_drops_seeded
    from fliptosee.sim.plant import make_drop_scene

    if any(not 0 < c <= full for c in counts):
        raise ValueError(f"every drop count must be in (0, full={full}], got {list(counts)}")
    specs = object_specs(config)[:n_objects]
    if len(specs) < n_objects:
        raise ValueError(f"the config has {len(specs)} objects, fewer than n_objects={n_objects}")
    eps = np.deg2rad(config.eps_deg)
    stats = {c: [] for c in counts}
    for spec in tqdm(specs, desc="drops", unit="obj", disable=not progress):
        scene = make_drop_scene(build_object(spec, to_dict(config)), config.physics)
        drops = random_drops_seeded(scene, full, object_seed(config, spec["id"]), config.clearance, config.settle)
        def settled_normals(first):
            return np.array([d.n_O for d in drops[:first] if d.settled])

        modes = cluster_normals(settled_normals(full), eps)
        freq = modes.counts / modes.counts.sum()
        for c in counts:
            hit = match_normals(modes.normals, cluster_normals(settled_normals(c), eps).normals, eps) >= 0
            stats[c].append((len(hit), hit.sum(), freq[hit].sum(), freq[~hit].max(initial=0.0)))
    rows = []
    for c in counts:
        s = np.array(stats[c], float)
        rows.append({"drops": c, "mode_recall": s[:, 1].sum() / s[:, 0].sum(), "weighted_recall": s[:, 2].mean(),
                     "largest_missed": s[:, 3].max()})
    return rows


def markdown(rows: Sequence[Mapping], columns: Sequence[str], digits: int = 3) -> str:
    """A Markdown table of ``rows`` restricted to ``columns`` (floats to ``digits``)."""
    def fmt(v):
        return f"{v:.{digits}f}" if isinstance(v, float) else " ".join(v) if isinstance(v, list) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)
