"""The stable-face calibration: the logistic fit, its reliability, labels, the CLI and p_stable on proposals."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from fliptosee.cli import main
from fliptosee.models.calibration import FEATURES, HULL_FLOOR, fit_logistic, label_proposals, reliability

ROOT = Path(__file__).resolve().parents[1]


def _logistic_sample(n: int, coef: np.ndarray, intercept: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Features on other scales and offsets than N(0, 1) (as density and log q are) and labels drawn
    from the logistic model itself."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, len(coef))) * np.array([3.0, 0.5, 1.0][:len(coef)]) + np.array([5.0, -1.0, 0.0][:len(coef)])
    y = (rng.random(n) < 1.0 / (1.0 + np.exp(-(intercept + X @ coef)))).astype(float)
    return X, y


def test_fit_recovers_the_coefficients_of_a_known_logistic_model():
    coef, intercept = np.array([0.8, -1.5, 0.6]), -2.0
    X, y = _logistic_sample(40_000, coef, intercept, seed=0)
    got, b = fit_logistic(X, y, l2=1e-8)
    # The MLE's standard errors at n = 40 000 are ~0.01-0.04 here (largest for the intercept,
    # whose feature means are far from 0): 0.12 is > 3 of them.
    np.testing.assert_allclose(got, coef, atol=0.12)
    assert b == pytest.approx(intercept, abs=0.12)
    # And it is the maximum: the score equations sum (y - p) [1, x] = 0 hold (up to the tiny penalty).
    p = 1.0 / (1.0 + np.exp(-(b + X @ got)))
    np.testing.assert_allclose(np.hstack([np.ones((len(X), 1)), X]).T @ (y - p) / len(X), 0.0, atol=1e-6)


def test_fit_does_not_depend_on_the_order_of_the_samples():
    X, y = _logistic_sample(2_000, np.array([1.0, 0.5]), 0.3, seed=1)
    perm = np.random.default_rng(2).permutation(len(X))
    a, b = fit_logistic(X, y), fit_logistic(X[perm], y[perm])
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-10)   # float sums in another order: 1e-10, not bit-equal
    assert a[1] == pytest.approx(b[1], abs=1e-10)


def test_fit_refuses_a_single_class_and_stays_finite_on_separable_data():
    X = np.arange(10.0)[:, None]
    with pytest.raises(ValueError, match="both classes"):
        fit_logistic(X, np.ones(10))
    coef, b = fit_logistic(X, (X[:, 0] > 4.5).astype(float), l2=1e-3)   # separable: the penalty keeps it finite
    assert np.isfinite(coef).all() and np.isfinite(b) and coef[0] > 0


def test_reliability_of_a_hand_computed_case():
    r = reliability(np.array([0.1, 0.1, 0.9, 0.9]), np.array([0, 0, 1, 0]))
    assert r["ece"] == pytest.approx(0.5 * 0.1 + 0.5 * 0.4)
    assert r["brier"] == pytest.approx((0.01 + 0.01 + 0.01 + 0.81) / 4)
    assert [(b["n"], b["mean_p"], b["positive_rate"]) for b in r["bins"]] == [(2, 0.1, 0.0), (2, 0.9, 0.5)]
    assert r["auc"] == pytest.approx((2 + 0.5) / 3, abs=1e-4)   # the positive beats two negatives, ties one


def test_auc_agrees_with_counting_every_pair():
    rng = np.random.default_rng(4)
    p = rng.integers(0, 7, 60) / 7.0   # few distinct values: many ties
    y = (rng.random(60) < 0.4).astype(float)
    pairs = [(a > b) + 0.5 * (a == b) for a, ya in zip(p, y) for b, yb in zip(p, y) if ya == 1 and yb == 0]
    assert reliability(p, y)["auc"] == pytest.approx(np.mean(pairs), abs=1e-4)   # the card rounds to 4 decimals
    assert reliability(p, np.ones(60))["auc"] is None


def test_labels_are_the_true_modes_within_eps_and_robust_ones_among_them():
    modes = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    tilt = lambda deg: [math.sin(math.radians(deg)), 0.0, math.cos(math.radians(deg))]  # noqa: E731
    normals = np.array([tilt(5.0), tilt(15.0), [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    labels = label_proposals(normals, modes, np.array([0.25, 1.0]), math.radians(10.0))
    assert labels["mode"].tolist() == [True, False, False, True]
    assert labels["robust_mode"].tolist() == [False, False, False, True]   # mode 0 returns from 1/4 tilts only


@pytest.fixture(scope="module")
def calibrated(tiny_checkpoint, tmp_path_factory) -> Path:
    """A copy of the tiny checkpoint and its card, calibrated on the tiny table's val split by the CLI."""
    folder = tmp_path_factory.mktemp("calibrated")
    shutil.copy(tiny_checkpoint, folder / "model.pt")
    shutil.copy(tiny_checkpoint.with_suffix(".json"), folder / "model.json")
    argv = ["calibrate", "--weights", str(folder / "model.pt"), "--data", str(ROOT / "data" / "tiny"),
            "--split", "val", "--seed", "3", "--quiet"]
    assert main(argv) == 0
    return folder / "model.pt"


def test_calibrate_writes_the_calibration_into_the_card_and_keeps_the_rest(calibrated, tiny_checkpoint):
    card = json.loads(calibrated.with_suffix(".json").read_text())
    before = json.loads(tiny_checkpoint.with_suffix(".json").read_text())
    assert {k: v for k, v in card.items() if k != "calibration"} == before
    cal = card["calibration"]
    assert cal["label"] == "mode" and cal["eps_deg"] == 10.0
    assert cal["fit"]["split"] == "val" and cal["fit"]["seed"] == 3
    assert cal["fit"]["views"] == cal["fit"]["proposals"] // 5 > 0
    for variant, features in FEATURES.items():
        v = cal["variants"][variant]
        assert v["features"] == list(features) and len(v["coef"]) == len(features)
        assert v["head"] == "candidate_aligned"
        for label in ("mode", "robust_mode"):
            held = cal["held_out"][variant][label]
            assert 0.0 <= held["ece"] <= 1.0 and 0.0 <= held["brier"] <= 1.0
            assert sum(b["n"] for b in held["bins"]) == held["n"] > 0


@pytest.mark.parametrize("argv, message", [
    (["--split", "nope"], "--split 'nope' is not in"),
    (["--split", "ycb"], "zero-shot test set"),
    (["--weights", "missing/model.pt"], "weights not found: missing/model.pt"),
])
def test_calibrate_user_errors_are_one_line_exit_2(tiny_checkpoint, capsys, argv, message):
    base = {"--weights": str(tiny_checkpoint), "--data": str(ROOT / "data" / "tiny"), "--split": "val"}
    base.update(dict(zip(argv[::2], argv[1::2])))
    assert main(["calibrate", *[x for kv in base.items() for x in kv], "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fliptosee: error: ") and message in err


def _sigmoid_of_card(card: dict, variant: str, p) -> float:
    """The stored logistic on a proposal's scores, written out from the card by hand."""
    v = card["calibration"]["variants"][variant]
    x = {"density": p.density, "log_q": math.log(p.robustness),
         "log_hull": None if p.hull is None else math.log(p.hull + HULL_FLOOR)}
    z = v["intercept"] + sum(c * x[name] for c, name in zip(v["coef"], v["features"]))
    return 1.0 / (1.0 + math.exp(-z))


def test_proposals_of_a_calibrated_prior_carry_the_stored_logistic_of_their_scores(calibrated, tiny_checkpoint):
    from fliptosee.prior import PlacementPrior

    card = json.loads(calibrated.with_suffix(".json").read_text())
    cloud = np.random.default_rng(0).normal(size=(400, 3)) * [0.05, 0.03, 0.02]
    prior = PlacementPrior.load(calibrated)
    for hull in (False, True):
        props = prior.propose(cloud, k=5, hull=hull)
        variant = "hull" if hull else "plain"
        for p in props:
            # 1e-9: the golden logistic is evaluated in another order of float operations.
            assert p.p_stable == pytest.approx(_sigmoid_of_card(card, variant, p), abs=1e-9)
            assert p.to_dict()["p_stable"] == round(p.p_stable, 6)
    assert all(p.p_stable is None for p in prior.propose(cloud, k=5, mirror=True))   # other scores: none
    density_only = PlacementPrior.load(calibrated, robustness=None)
    assert all(p.p_stable is None for p in density_only.propose(cloud, k=5, ranking="density"))
    uncalibrated = PlacementPrior.load(tiny_checkpoint)
    assert all(p.p_stable is None and "p_stable" not in p.to_dict() for p in uncalibrated.propose(cloud, k=5))


def test_a_card_calibrated_for_other_weights_is_refused(calibrated, tmp_path):
    from fliptosee.prior import PlacementPrior

    shutil.copy(calibrated.with_suffix(".json"), tmp_path / "other.json")
    ck = calibrated.read_bytes()
    (tmp_path / "other.pt").write_bytes(ck)
    PlacementPrior.load(tmp_path / "other.pt")   # the same bytes: accepted
    import torch

    state = torch.load(calibrated, weights_only=True)
    state["seed"] = 12345
    torch.save(state, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.json: its calibration was fitted for other weights"):
        PlacementPrior.load(tmp_path / "other.pt")
    assert PlacementPrior.load(tmp_path / "other.pt", calibration=False).calibration == {}


def test_the_prior_system_carries_p_stable_and_geometric_methods_have_none(calibrated):
    from fliptosee.prior import PlacementPrior
    from fliptosee.robot.prior_system import make_proposer

    cloud = np.random.default_rng(1).normal(size=(400, 3)) * [0.05, 0.03, 0.02]
    ranked = make_proposer("vmf", k=5, weights=str(calibrated))(cloud)
    want = PlacementPrior.load(calibrated).propose(cloud, k=5)
    assert [r.p_stable for r in ranked] == [p.p_stable for p in want]
    assert all(r.p_stable is not None for r in ranked)
    assert all(r.p_stable is None for r in make_proposer("chsa", k=5)(cloud))


def test_predict_json_prints_p_stable_of_a_calibrated_prior(calibrated, tmp_path, capsys):
    from fliptosee.prior import PlacementPrior

    cloud = np.random.default_rng(2).normal(size=(400, 3)) * [0.05, 0.03, 0.02]
    np.save(tmp_path / "x.npy", cloud)
    assert main(["predict", str(tmp_path / "x.npy"), "--json", "--weights", str(calibrated)]) == 0
    printed = json.loads(capsys.readouterr().out)["proposals"]
    want = PlacementPrior.load(calibrated).propose(cloud, k=5)
    assert [p["p_stable"] for p in printed] == [round(p.p_stable, 6) for p in want]


def test_the_hull_feature_uses_the_hull_checks_floor():
    """calibration keeps its own copy (it must not import torch through rescoring): the two agree."""
    from fliptosee.rescoring import HULL_FLOOR as RESCORING_FLOOR

    assert HULL_FLOOR == RESCORING_FLOOR
