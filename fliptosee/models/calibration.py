"""How likely a proposal is a stable face: a logistic (Platt) calibration of its scores.

The regrasp loop weighs a proposal's visibility gain by P(the proposal is a stable face).
The prior's scores rank proposals but are not probabilities; this module maps them to one:

    p_stable = sigmoid(intercept + coef . x),   x = FEATURES of the proposal

fitted by Newton's method (IRLS) with a small L2 penalty on proposals of the blocks ``val``
split, labelled from the ground-truth table (:func:`label_proposals`; no simulation).  Never
fit on ``ycb``: it is the zero-shot test set.  :func:`fliptosee.eval.calibrate.calibrate`
(``fliptosee calibrate``) renders the views, fits, reports reliability on held-out objects and
stores the result in the weights' model card under ``"calibration"``, which
:meth:`fliptosee.prior.PlacementPrior.load` reads (:func:`read_calibration`).

A calibration belongs to one scoring of the proposals (``VARIANTS``): ``plain`` (the prior's
k with a robustness head, the default) and ``hull`` (the observed hull check, whose density is
the mixture's log density at the normal and which adds the hull's landing probability).  The
mirror average and a prior without a robustness head score differently and get none.

Numpy only: the prior imports it, so it loads no torch, dataset or training code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HULL_FLOOR = 1e-3      # as fliptosee.rescoring.HULL_FLOOR: log(hull + floor) is the hull's score term
FEATURES = {"plain": ("density", "log_q"), "hull": ("density", "log_q", "log_hull")}
VARIANTS = tuple(FEATURES)
LABELS = {
    "mode": "within eps_deg of a true stable mode of the placement (any drop mode of the object, "
            "the current support included)",
    "robust_mode": "within eps_deg of a true stable mode whose tilt robustness (share of the table's "
                   "tilt trials that return) is >= 0.5",
}
ROBUST_MIN = 0.5
CALIBRATION_SCHEMA = "fliptosee.calibration/1"


def sigmoid(z: np.ndarray) -> np.ndarray:
    """1 / (1 + exp(-z)), elementwise."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))   # overflow-free logistic


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-3, max_iter: int = 100,
                 tol: float = 1e-10) -> tuple[np.ndarray, float]:
    """Maximum-likelihood logistic regression by Newton's method (IRLS), deterministic.

    The features are standardised for the solve (mean 0, std 1) and the L2 penalty
    ``l2 * n * |w_std|^2 / 2`` acts on the standardised coefficients (not the intercept),
    so it does not depend on the features' units; the result is mapped back to raw units.

    Args:
        X: (n, d) finite features.  y: (n,) labels in {0, 1}.
        l2: penalty weight per sample (> 0 keeps a separable set finite).
    Returns:
        (coef (d,), intercept) with P(y=1 | x) = sigmoid(intercept + coef . x).
    Raises:
        ValueError: empty, non-finite or mismatched inputs, or labels of one class only.
    """
    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    if X.ndim != 2 or y.shape != (len(X),) or len(X) == 0:
        raise ValueError(f"need X (n, d) and y (n,) with n >= 1; got {X.shape} and {y.shape}")
    if not (np.isfinite(X).all() and np.isin(y, (0.0, 1.0)).all()):
        raise ValueError("features must be finite and labels 0 or 1")
    if y.min() == y.max():
        raise ValueError(f"all {len(y)} labels are {int(y[0])}: a calibration needs both classes")
    mean, std = X.mean(axis=0), X.std(axis=0)
    std = np.where(std > 0, std, 1.0)   # a constant feature keeps weight 0 under the penalty
    Z = np.hstack([np.ones((len(X), 1)), (X - mean) / std])
    penalty = np.full(Z.shape[1], l2 * len(X))
    penalty[0] = 0.0
    beta = np.zeros(Z.shape[1])
    beta[0] = math.log(y.mean() / (1.0 - y.mean()))
    for _ in range(max_iter):
        p = sigmoid(Z @ beta)
        grad = Z.T @ (y - p) - penalty * beta
        hess = (Z * (p * (1.0 - p))[:, None]).T @ Z + np.diag(penalty)
        step = np.linalg.solve(hess + 1e-12 * np.eye(len(beta)), grad)
        beta = beta + step
        if np.max(np.abs(step)) < tol:
            break
    coef = beta[1:] / std
    return coef, float(beta[0] - coef @ mean)


def reliability(p: np.ndarray, y: np.ndarray, n_bins: int = 10) -> dict:
    """Expected calibration error, Brier score and the reliability bins of probabilities ``p``.

    Bins are equal-width on [0, 1]; ECE is the sample-weighted mean |mean p - share of
    positives| over non-empty bins.

    Args:
        p: (n,) predicted probabilities.  y: (n,) labels in {0, 1}.
    Returns:
        {"n", "ece", "brier", "positive_rate", "auc" (None with one class),
         "bins": [{"lo", "hi", "n", "mean_p", "positive_rate"}]}.
    """
    p, y = np.asarray(p, dtype=float), np.asarray(y, dtype=float)
    which = np.minimum((p * n_bins).astype(int), n_bins - 1)
    bins, ece = [], 0.0
    for b in range(n_bins):
        m = which == b
        if not m.any():
            continue
        mean_p, rate = float(p[m].mean()), float(y[m].mean())
        ece += m.sum() / len(p) * abs(mean_p - rate)
        bins.append({"lo": b / n_bins, "hi": (b + 1) / n_bins, "n": int(m.sum()),
                     "mean_p": round(mean_p, 4), "positive_rate": round(rate, 4)})
    return {"n": len(p), "ece": round(float(ece), 4), "brier": round(float(np.mean((p - y) ** 2)), 4),
            "positive_rate": round(float(y.mean()), 4), "auc": _auc(p, y), "bins": bins}


def _auc(p: np.ndarray, y: np.ndarray) -> float | None:
    """P(a positive scores above a negative), ties counted half (the Mann-Whitney U); None with one class."""
    pos, neg = p[y == 1], p[y == 0]
    if not len(pos) or not len(neg):
        return None
    ranks = np.empty(len(p))
    order = np.argsort(p, kind="stable")
    ranks[order] = np.arange(1, len(p) + 1)
    for value in np.unique(p):   # mid-ranks for ties
        tied = p == value
        ranks[tied] = ranks[tied].mean()
    return round(float((ranks[y == 1].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg))), 4)


def proposal_features(names: tuple[str, ...], density: float, robustness: float | None,
                      hull: float | None) -> np.ndarray | None:
    """(d,) the named features of one proposal's scores, or None where it lacks one (no q, no hull score).

    ``density``: :attr:`fliptosee.prior.Proposal.density`; ``log_q``: log of its robustness q
    (floored at 1e-12); ``log_hull``: log(hull + HULL_FLOOR), the hull check's score term.
    """
    values = {"density": density,
              "log_q": None if robustness is None else math.log(max(robustness, 1e-12)),
              "log_hull": None if hull is None else math.log(hull + HULL_FLOOR)}
    x = [values[name] for name in names]
    return None if any(v is None for v in x) else np.array(x, dtype=float)


@dataclass(frozen=True)
class Calibration:
    """One fitted calibration: P(stable) = sigmoid(intercept + coef . features(proposal)).

    Attributes:
        variant: ``plain`` or ``hull`` (see ``VARIANTS``).  features: names of ``FEATURES[variant]``.
        coef: (d,) per feature.  intercept: the constant term.
        head: the robustness head whose q it was fitted on (``candidate_aligned``).
    """

    variant: str
    features: tuple[str, ...]
    coef: tuple[float, ...]
    intercept: float
    head: str

    def probability(self, density: float, robustness: float | None, hull: float | None = None) -> float | None:
        """P(stable) of one proposal's scores (see :class:`fliptosee.prior.Proposal`); None if a feature is missing."""
        x = proposal_features(self.features, density, robustness, hull)
        return None if x is None else float(sigmoid(self.intercept + np.dot(self.coef, x)))

    def to_dict(self) -> dict:
        return {"features": list(self.features), "coef": [round(c, 10) for c in self.coef],
                "intercept": round(self.intercept, 10), "head": self.head}

    @classmethod
    def from_dict(cls, variant: str, d: dict, where: str) -> "Calibration":
        """Read one variant of a card's ``calibration``; ``where`` names the file in errors."""
        try:
            features = tuple(d["features"])
            coef = tuple(float(c) for c in d["coef"])
            intercept, head = float(d["intercept"]), str(d["head"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: calibration.variants.{variant} is not a calibration "
                             f"({type(e).__name__}: {e})") from e
        if variant not in FEATURES or features != FEATURES[variant] or len(coef) != len(features):
            raise ValueError(f"{where}: calibration.variants.{variant} has features {list(features)} and "
                             f"{len(coef)} coefficients; expected {list(FEATURES.get(variant, ()))}")
        return cls(variant, features, coef, intercept, head)


def read_calibration(card: dict, where: str) -> dict[str, Calibration]:
    """The calibrations of a model card's ``calibration`` key, by variant ({} without one)."""
    cal = card.get("calibration") if isinstance(card, dict) else None
    if cal is None:
        return {}
    if not isinstance(cal, dict) or cal.get("schema") != CALIBRATION_SCHEMA or not isinstance(cal.get("variants"), dict):
        raise ValueError(f"{where}: calibration is not a {CALIBRATION_SCHEMA} record")
    return {v: Calibration.from_dict(v, d, where) for v, d in cal["variants"].items()}


def label_proposals(normals_C: np.ndarray, modes_C: np.ndarray, robustness: np.ndarray,
                    eps_rad: float) -> dict[str, np.ndarray]:
    """Labels of proposals from a placement's true modes.

    Args:
        normals_C: (K, 3) unit proposals.  modes_C: (M, 3) unit true modes of the placement in C.
        robustness: (M,) each mode's tilt robustness.  eps_rad: the table's face tolerance.
    Returns:
        {label: (K,) bool} for each of ``LABELS``.
    """
    near = np.asarray(normals_C, float) @ np.asarray(modes_C, float).T >= math.cos(eps_rad)   # (K, M)
    return {"mode": near.any(axis=1), "robust_mode": (near & (np.asarray(robustness) >= ROBUST_MIN)).any(axis=1)}
