"""``fliptosee calibrate``: fit a prior's stable-face calibration on a blocks split, store it in its card.

The split's eval views are rendered as ``fliptosee evaluate`` renders them
(:class:`~fliptosee.data.dataset.PlacementDataset` in eval mode, every alternative mode a
target), the prior proposes k = 5 (joint ranking) on each, plain and with the observed hull
check, and every proposal is labelled from the table's modes and their tilt robustness
(:func:`~fliptosee.models.calibration.label_proposals`; no simulation).  The model and its
reliability measures are in :mod:`fliptosee.models.calibration`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fliptosee.atomic import write_atomic
from fliptosee.data.dataset import PlacementDataset
from fliptosee.data.table import GroundTruthTable
from fliptosee.models.calibration import (CALIBRATION_SCHEMA, FEATURES, LABELS, ROBUST_MIN, VARIANTS, Calibration,
                                          fit_logistic, label_proposals, proposal_features, reliability, sigmoid)
from fliptosee.prior import PlacementPrior, PreparedClouds


def _fit(X: np.ndarray, y: np.ndarray, l2: float, what: str) -> tuple[np.ndarray, float]:
    try:
        return fit_logistic(X, y, l2)
    except ValueError as e:   # one class only: say which fit
        raise ValueError(f"{what}: {e}") from e


def _mean(p: np.ndarray) -> float | None:
    return round(float(p.mean()), 4) if len(p) else None   # None, not NaN: the card is strict JSON


def _collect(prior: PlacementPrior, table: GroundTruthTable, split: str, views: int | None, seed: int,
             progress: bool) -> dict:
    """Render the split's eval views, propose (k=5, joint) plain and with the hull check, label.

    Returns:
        ``views``: how many; per variant: ``X`` (n, d) features, ``object`` (n,) object indices
        and (n,) bool labels per ``LABELS``.
    """
    every = max(len(o.raw["modes"]) - 1 for o in table.objects)   # all alternatives, as the evaluation
    ds = PlacementDataset(table, split, "eval", prior.n_points, seed, max_targets=max(every, 1))
    order = np.arange(len(ds))
    if views is not None and views < len(ds):
        order = np.sort(np.random.default_rng(np.random.SeedSequence([seed, 37])).choice(len(ds), views,
                                                                                          replace=False))
    eps_rad = float(np.deg2rad(table.config["eps_deg"]))
    rows: dict[str, dict[str, list]] = {v: {"X": [], "object": [], **{name: [] for name in LABELS}} for v in VARIANTS}
    batch = 64
    for start in tqdm(range(0, len(order), batch), desc=f"calibrate {split}", unit="batch", disable=not progress):
        draws = [ds.draw(int(i)) for i in order[start:start + batch]]
        # As the evaluation: the views are FPS-sampled in random order, used in their order.
        prepared = PreparedClouds([d.observation.points_C for d in draws], prior.n_points, seed=seed, keep_order=True)
        encoded = prior.encode(prepared)
        for variant in VARIANTS:
            for d, props in zip(draws, prior.propose_encoded(encoded, 5, "joint", hull=variant == "hull")):
                record = table.objects[d.object_index]
                modes_C = np.vstack([d.targets_C, [0.0, 0.0, -1.0]])   # the alternatives and the current support
                rob = np.append(d.robustness, record.robustness[d.placement])
                labels = label_proposals(np.array([p.normal_C for p in props]), modes_C, rob, eps_rad)
                for j, p in enumerate(props):
                    rows[variant]["X"].append(proposal_features(FEATURES[variant], p.density, p.robustness, p.hull))
                    rows[variant]["object"].append(d.object_index)
                    for name in LABELS:
                        rows[variant][name].append(bool(labels[name][j]))
    return {"views": len(order), **{v: {key: np.array(value) for key, value in r.items()} for v, r in rows.items()}}


def calibrate(weights: str | Path, data: str | Path, split: str = "val", views: int | None = None,
              seed: int = 0, label: str = "mode", l2: float = 1e-3, progress: bool = True) -> dict:
    """Fit the calibrations of a prior on a table's split and store them in its model card.

    The split's eval views (as ``fliptosee evaluate`` renders them: ``PlacementDataset`` in
    eval mode, ``seed``; ``views``: a seeded subsample of them) get the prior's k = 5 joint
    proposals, plain and with the hull check, labelled by
    :func:`~fliptosee.models.calibration.label_proposals`.  The
    objects are split in two halves (seeded): a fit on one half is scored on the other
    (reliability of each label), then the fit on all objects of the ``label`` chosen is
    written to ``<weights>.json`` under ``"calibration"`` (atomically; the rest of the card kept).

    Returns:
        the ``calibration`` record written.
    Raises:
        FileNotFoundError: no weights, card or table.  ValueError: a bad split (or ``ycb``),
        label, views count or card, weights without a mixture or robustness head, or views
        too few to fit (fewer than 2 objects, or a half with labels of one class).
    """
    weights, card_path = Path(weights), Path(weights).with_suffix(".json")
    if label not in LABELS:
        raise ValueError(f"--label must be one of {sorted(LABELS)}, got {label!r}")
    if views is not None and views < 2:
        raise ValueError(f"--views must be >= 2, got {views}")
    if split == "ycb":
        raise ValueError("--split ycb: the YCB scans are the zero-shot test set; nothing may be fitted on them")
    if not weights.is_file():
        raise FileNotFoundError(f"weights not found: {weights}")
    if not card_path.is_file():
        raise FileNotFoundError(f"no model card beside the weights: {card_path} (publish them with `fliptosee publish`)")
    try:
        card = json.loads(card_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{card_path}: not a JSON model card ({e})") from e
    table = GroundTruthTable.load(data)
    if split not in table.splits():
        raise ValueError(f"--split {split!r} is not in {data} (splits: {sorted(table.splits())})")
    if any(o.kind == "ycb" for o in table.split(split)):
        raise ValueError(f"--split {split!r} of {data} holds YCB scans, the zero-shot test set; fit on blocks")
    prior = PlacementPrior.load(weights, calibration=False)   # a stale calibration is what this replaces
    if not prior.net.has_density or prior.robustness is None:
        raise ValueError(f"{weights}: a calibration needs a mixture prior with a robustness head")

    rows = _collect(prior, table, split, views, seed, progress)
    objects = np.unique(rows["plain"]["object"])
    if len(objects) < 2:
        raise ValueError(f"{data} split {split!r}: views of {len(objects)} object(s); a held-out half needs 2 or more")
    fit_half = set(np.random.default_rng(np.random.SeedSequence([seed, 38])).permutation(objects)[: len(objects) // 2])
    variants, held_out = {}, {}
    for v in VARIANTS:
        r = rows[v]
        fit = np.array([o in fit_half for o in r["object"]])
        held_out[v] = {}
        for name in LABELS:
            coef, b = _fit(r["X"][fit], r[name][fit], l2, f"{data} split {split!r}, half of its objects, {v} {name}")
            p = sigmoid(b + r["X"][~fit] @ coef)
            y = r[name][~fit]
            true_mode = r["mode"][~fit]
            held_out[v][name] = {**reliability(p, y), "mean_p_true_mode": _mean(p[true_mode]),
                                 "mean_p_not_mode": _mean(p[~true_mode])}
        coef, b = _fit(r["X"], r[label], l2, f"{data} split {split!r}, {v} {label}")
        variants[v] = Calibration(v, FEATURES[v], tuple(float(c) for c in coef), b, prior.robustness).to_dict()
    record = {"schema": CALIBRATION_SCHEMA, "label": label, "label_definition": LABELS[label],
              "eps_deg": float(table.config["eps_deg"]), "robust_min": ROBUST_MIN,
              "model": "p_stable = sigmoid(intercept + coef . features); density: Proposal.density, "
                       "log_q: log Proposal.robustness, log_hull: log(Proposal.hull + 1e-3)",
              "proposals": "k=5, ranking joint", "variants": variants,
              "fit": {"data": str(data), "table_digest": table.header["config_digest"], "split": split,
                      "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
                      "views": rows["views"], "seed": seed, "l2": l2,
                      "objects": int(len(objects)), "proposals": int(len(rows["plain"]["object"])),
                      "command": f"fliptosee calibrate --weights {weights} --data {data} --split {split}"
                                 + (f" --views {views}" if views is not None else "") + f" --seed {seed}"
                                 + (f" --label {label}" if label != "mode" else "")},
              "held_out_protocol": "per label, fit on a seeded half of the objects, scored on the other half",
              "held_out": held_out}
    write_atomic(card_path, json.dumps({**card, "calibration": record}, indent=1, sort_keys=True) + "\n")
    return record
