"""The evaluation runner: verification cache, config, closed-form box results, `fliptosee evaluate`.

Metric definitions (hierarchical means, bipartite Recall@k vs brute force, the
Checks@k cap) are tested in test_metrics.py and the baselines on boxes in
test_baselines.py; this file tests what the runner adds on top.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fliptosee.atomic import write_atomic
from fliptosee.config import DatasetConfig, load_config, to_dict
from fliptosee.data.table import SCHEMA, GroundTruthTable, dumps_table
from fliptosee.eval import metrics, runner
from fliptosee.eval.config import EvalConfig, MethodSpec, with_user_inputs
from fliptosee.eval.report import _notes, load_results
from fliptosee.eval.runner import run, variants
from fliptosee.eval.verify_cache import DECIMALS, ObjectVerifyCache, quantise_normal
from fliptosee.geometry.rotations import angle_between, unit
from fliptosee.sim.drops import Verification

# Rounding each component to 1e-3 moves a unit normal by at most |(5e-4,)*3| = 8.7e-4 rad
# before renormalisation (0.05 deg); renormalising only shrinks that.
QUANT_RAD = np.sqrt(3) * 0.5 * 10.0 ** -DECIMALS
# Hierarchical means of a few dozen bools: float round-off only.
MEAN_ATOL = 1e-12


# ---------------------------------------------------------------- verification cache
def test_quantise_normal_is_close_and_canonical():
    rng = np.random.default_rng(0)
    for n in unit(rng.normal(size=(200, 3))):
        key, q = quantise_normal(3.0 * n)              # length does not matter
        assert angle_between(q, n) <= QUANT_RAD
        # What is verified is a function of the key alone: a nearby proposal with the same key
        # verifies bit for bit the same normal.
        key2, q2 = quantise_normal(n + 1e-5)
        if key2 == key:
            np.testing.assert_array_equal(q2, q)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert quantise_normal(np.array([-1e-9, 0.0, 1.0]))[0] == "0.000,0.000,1.000"  # no "-0.000"
    # 1 deg apart is 17 lattice steps: distinct keys.
    a, b = np.array([0.0, 0.0, 1.0]), np.array([np.sin(np.radians(1)), 0.0, np.cos(np.radians(1))])
    assert quantise_normal(a)[0] != quantise_normal(b)[0]
    with pytest.raises(ValueError, match="non-zero"):
        quantise_normal(np.zeros(3))
    with pytest.raises(ValueError, match="3-vector"):
        quantise_normal(np.array([np.nan, 0.0, 1.0]))


def _outcome(success: bool) -> Verification:
    return Verification(success, True, np.array([0.0, 0.0, 1.0]), "ok" if success else "landed elsewhere")


def test_verify_cache_hits_on_repeat_and_persists(tmp_path):
    up, side = quantise_normal(np.array([0, 0, 1.0]))[0], quantise_normal(np.array([1.0, 0, 0]))[0]
    c = ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "obj0")
    assert c.get(0, up) is None
    c.put(0, up, _outcome(True))
    assert c.get(0, up).success is True
    assert c.get(1, up) is None and c.get(0, side) is None   # placement and normal are both in the key
    assert (c.hits, c.misses) == (1, 3)
    assert not c.path.exists()
    c.flush()
    assert c.path.exists() and (c.path.stat().st_mode & 0o777) == 0o644
    assert [p.name for p in c.path.parent.iterdir()] == [c.path.name]   # no temporary file left
    # A fresh instance (a rerun) reads it back; another writer's entries survive a flush.
    other = ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "obj0")
    again = ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "obj0")
    assert other.get(0, up).success is True
    other.put(0, side, _outcome(False))
    again.put(1, up, _outcome(False))
    other.flush()
    again.flush()
    final = ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "obj0")
    assert final.get(0, up).success and not final.get(0, side).success and not final.get(1, up).success
    # A different table digest is a different cache, and so is another object digest under the
    # same id (a regenerated table entry, another mesh).
    assert ObjectVerifyCache(tmp_path, "digest1", "b7_0003", "obj0").get(0, up) is None
    scan = ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "mesh0")
    assert scan.path != final.path and scan.get(0, up) is None
    scan.put(0, up, _outcome(False))
    scan.flush()
    assert not ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "mesh0").get(0, up).success
    assert ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "mesh1").get(0, up) is None
    assert final.get(0, up).success
    with pytest.raises(ValueError, match="geometry must be a non-empty digest"):
        ObjectVerifyCache(tmp_path, "digest0", "b7_0003", None)
    # No root: memory only.
    mem = ObjectVerifyCache(None, "digest0", "b7_0003", "obj0")
    mem.put(0, up, _outcome(True))
    mem.flush()
    assert mem.path is None and mem.get(0, up).success
    # A truncated file (not from these writers) is recomputed, and said so.
    final.path.write_text('{"schema": ')
    with pytest.warns(UserWarning, match="unreadable verification cache"):
        assert ObjectVerifyCache(tmp_path, "digest0", "b7_0003", "obj0").get(0, up) is None


# ---------------------------------------------------------------- config
def test_eval_config_validates_and_expands_variants():
    sets = [{"name": "id", "table": "data/tiny", "split": "test"}]
    cfg = EvalConfig(sets=sets, methods=[{"name": "flip"}, {"name": "vmf", "checkpoints": ["a.pt", "b.pt"],
                                                            "rankings": ["density", "joint"],
                                                            "heads": ["candidate_aligned", "mode_supervised"]}])
    # density once (it uses no head), joint once per head.
    assert [v.id for v in variants(cfg)] == ["flip", "vmf", "vmf-joint-candidate_aligned",
                                              "vmf-joint-mode_supervised"]
    with pytest.raises(ValueError, match="unknown method 'foo'"):
        EvalConfig(sets=sets, methods=[{"name": "foo"}])
    with pytest.raises(ValueError, match="rankings"):
        EvalConfig(sets=sets, methods=[{"name": "vmf", "checkpoints": ["a.pt"], "rankings": ["best"]}])
    with pytest.raises(ValueError, match="one ranking"):
        EvalConfig(sets=sets, methods=[{"name": "chsa", "rankings": ["joint"]}])
    with pytest.raises(ValueError, match="'chsa': mirror must be true or false, and true only for a learned method"):
        EvalConfig(sets=sets, methods=[{"name": "chsa", "mirror": True}])
    with pytest.raises(ValueError, match="ks"):
        EvalConfig(sets=sets, methods=[{"name": "flip"}], ks=[3, 1])
    with pytest.raises(ValueError, match="duplicate"):
        EvalConfig(sets=sets, methods=[{"name": "flip"}, {"name": "flip"}])
    with pytest.raises(ValueError, match=r"checkpoints listed twice \['a.pt'\]"):
        EvalConfig(sets=sets, methods=[{"name": "vmf", "checkpoints": ["a.pt", "b.pt", "a.pt"]}])
    with pytest.raises(ValueError, match=r"variant ids \['vmf-joint-candidate_aligned'\] come from two methods"):
        EvalConfig(sets=sets, methods=[{"name": "vmf", "checkpoints": ["a.pt"], "rankings": ["joint"]},
                                       {"name": "vmf-joint-candidate_aligned", "checkpoints": ["b.pt"]}])
    assert EvalConfig(sets=sets, methods=[{"name": "flip"}]).max_targets == 0   # every mode is a target
    flip = [{"name": "flip"}]
    for bad, match in (({"ks": 5}, "ks must be a list"), ({"workers": "two"}, "workers must be an integer"),
                       ({"seed": 1.5}, "seed must be an integer"), ({"name": "table1"}, "not be table1"),
                       ({"name": "../x"}, "name must match"), ({"max_targets": -1}, "max_targets must be"),
                       ({"stop_at_first_success": "false"}, "stop_at_first_success must be true or false")):
        with pytest.raises(ValueError, match=match):
            EvalConfig(sets=sets, methods=flip, **bad)
    with pytest.raises(ValueError, match="unknown field"):
        EvalConfig(sets=[{"name": "id", "table": "t", "split": "s", "spilt": 1}], methods=[{"name": "flip"}])
    with pytest.raises(ValueError, match="together"):
        with_user_inputs(cfg, table="data/tiny")
    user = with_user_inputs(cfg, checkpoints=("c.pt",), name="mine", table="data/tiny", split="ood")
    assert user.methods[-1] == MethodSpec("mine", checkpoints=("c.pt",)) and user.sets[0].split == "ood"


@pytest.mark.parametrize("name", ["tiny", "blocks", "ycb"])
def test_shipped_eval_configs_load(name):
    cfg = load_config(EvalConfig, f"configs/eval_{name}.yaml")
    assert cfg.sets and {"chsa", "bbf", "rpf", "flip", "random"} <= {m.name for m in cfg.methods}


def test_report_notes_count_seeds_per_set_where_they_differ():
    def doc(label, n, learned=True):
        return {"label": label, "n_checkpoints": n, "learned": learned, "n_objects": 10, "n_objects_in_split": 10}

    results = {("id", "gmm"): doc("GMM-MDN", 3), ("ood", "gmm"): doc("GMM-MDN", 3), ("ycb", "gmm"): doc("GMM-MDN", 1),
               ("id", "vmf"): doc("vMF-MDN", 1), ("id", "chsa"): doc("CHSA", 1, learned=False)}
    assert _notes(results, list(results)) == [
        "- Learned methods: mean ± sample std over checkpoints (seeds): GMM-MDN 3 (id, ood), 1 (ycb), vMF-MDN 1."]


def test_summary_is_the_mean_and_sample_std_over_checkpoints_in_their_order():
    """Two seeds, one view each, by hand: rank-1 success vs success at rank 3; recall 0 vs 1."""
    cfg = EvalConfig(sets=[{"name": "ood", "table": "data/tiny", "split": "ood"}],
                     methods=[{"name": "vmf", "checkpoints": ["a.pt", "b.pt"]}])
    (variant,) = variants(cfg)
    x, z = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    view = {"placement": 0, "view": 0, "targets_C": np.array([x]), "n_verified": 1}
    rows = {("vmf", 0): [{**view, "success": np.array([1, 0, 0, 0, 0], bool), "proposals_C": np.array([z] * 5)}],
            ("vmf", 1): [{**view, "success": np.array([0, 0, 1, 0, 0], bool), "proposals_C": np.array([x] + [z] * 4),
                          "n_verified": 3}]}
    doc = runner._summarise(cfg, 0, variant, [{"object_id": "o", "rows": rows}], np.deg2rad(10.0), 2,
                            GroundTruthTable.load("data/tiny"))
    h = np.sqrt(0.5)   # the sample std of {0, 1} is sqrt(1/2); of {1, 3}, sqrt(2)
    np.testing.assert_allclose(doc["success"]["mean"], [0.5, 0.5, 1, 1, 1])
    np.testing.assert_allclose(doc["success"]["std"], [h, h, 0, 0, 0])
    np.testing.assert_allclose(doc["checks"]["mean"], [1, 1.5, 2, 2, 2])
    np.testing.assert_allclose(doc["checks"]["std"], [0, h, 2 * h, 2 * h, 2 * h])
    np.testing.assert_allclose(doc["recall"]["mean"], 0.5)
    np.testing.assert_allclose(doc["recall"]["std"], h)
    assert [p["checkpoint"] for p in doc["per_checkpoint"]] == ["a.pt", "b.pt"]
    assert [p["verifications"] for p in doc["per_checkpoint"]] == [1, 3]
    assert [p["success"][0] for p in doc["per_checkpoint"]] == [1.0, 0.0]
    assert doc["n_checkpoints"] == 2 and doc["max_targets"] == 0 and doc["n_placements"] == 1


def test_eval_targets_are_every_alternative_mode_unless_capped():
    """Recall@k's denominator is every ground-truth mode of the placement (max_targets 0)."""
    import torch

    table = GroundTruthTable.load("data/tiny")
    alternatives = {k: len(o.raw["modes"]) - 1 for k, o in enumerate(table.objects)}
    threads = torch.get_num_threads()
    try:
        for cap in (0, 4):
            runner._init_worker(load_config(EvalConfig, "configs/eval_tiny.yaml", [f"max_targets={cap}"]))
            entries = runner._dataset(0).entries + runner._dataset(1).entries
            counts = [(len(e.targets_C), alternatives[e.object_index]) for e in entries]
            assert all(n == (T if cap == 0 else min(T, cap)) for n, T in counts)
        assert max(T for _, T in counts) > 4   # the cap did cut some placements
    finally:
        runner._STATE.clear()
        torch.set_num_threads(threads)


def test_an_object_error_names_the_object_and_a_cache_that_could_not_be_saved(tmp_path, monkeypatch):
    import torch

    def boom(*args):
        raise ValueError("no proposals")

    def full(self):
        raise OSError("disk full")

    config = load_config(EvalConfig, "configs/eval_tiny.yaml", [f"cache_dir={tmp_path}"])
    monkeypatch.setattr(runner, "_propose", boom)
    monkeypatch.setattr(ObjectVerifyCache, "flush", full)
    threads = torch.get_num_threads()
    try:
        runner._init_worker(config)
        first = runner.select_objects(config, GroundTruthTable.load("data/tiny"), "test")[0]
        with pytest.raises(RuntimeError, match=r"object '.*': no proposals \(and its verification cache could "
                                               r"not be saved: OSError\('disk full'\)\)"):
            runner.evaluate_object(0, first)
    finally:
        runner._STATE.clear()
        torch.set_num_threads(threads)


def test_results_of_different_runs_do_not_share_a_table(tmp_path):
    base = {"schema": "fliptosee.eval_result/1", "set": "id", "table": "data/tiny", "split": "test",
            "table_digest": "d0", "seed": 0, "n_points": 1024, "max_targets": 0}
    write_atomic(tmp_path / "id__flip.json", json.dumps({**base, "variant": "flip"}))
    write_atomic(tmp_path / "ood__flip.json", json.dumps({**base, "set": "ood", "split": "ood", "variant": "flip"}))
    assert set(load_results(tmp_path)) == {("id", "flip"), ("ood", "flip")}
    old = {k: v for k, v in base.items() if k != "max_targets"}   # before max_targets was recorded: 14
    write_atomic(tmp_path / "id__chsa.json", json.dumps({**old, "variant": "chsa"}))
    with pytest.raises(ValueError, match=r"id__chsa.json and id__flip.json .*\(max_targets 14 vs 0\)"):
        load_results(tmp_path)
    write_atomic(tmp_path / "id__chsa.json", json.dumps({**base, "seed": 1, "variant": "chsa"}))
    with pytest.raises(ValueError, match="seed 1 vs 0"):
        load_results(tmp_path)


def test_stopping_at_first_success_changes_no_metric():
    """Success@k and Checks@k depend only on the first success; Recall@k not on physics."""
    rng = np.random.default_rng(3)
    full, lazy = [], []
    for v in range(60):
        K = int(rng.integers(0, 6))
        success = rng.random(K) < 0.4
        P, T = unit(rng.normal(size=(K, 3))).reshape(-1, 3), unit(rng.normal(size=(4, 3)))
        cut = success.copy()
        hits = np.flatnonzero(success)
        if len(hits):
            cut[hits[0] + 1:] = False
        full.append(metrics.ViewRecord(v % 7, v % 3, success, P, T))
        lazy.append(metrics.ViewRecord(v % 7, v % 3, cut, P, T))
    a, b = metrics.evaluate_views(full), metrics.evaluate_views(lazy)
    for name in ("success", "checks", "recall"):
        np.testing.assert_allclose(a[name], b[name], atol=MEAN_ATOL)


# ---------------------------------------------------------------- closed form: a 2 x 1 x 1 box
@pytest.fixture(scope="module")
def box_table(tmp_path_factory):
    """A one-object table: the 2 x 1 x 1 polycube (4 cm voxels), whose 6 faces are its 6 modes.

    Every face of a box is stable and the opposite face too, so flipping (+z) must succeed
    from every placement; the 5 other faces are the targets of each placement.
    """
    root = tmp_path_factory.mktemp("box")
    cfg = DatasetConfig(name="box", out_dir=str(root), id_counts={2: 1}, ood_counts={}, n_drops=1)
    faces = [[0, 0, -1], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0]]   # voxels along x
    modes = [{"normal_O": n, "count": 1, "frequency": f, "robustness": 1.0, "analytic_face": i,
              "support_area_fraction": None}
             for i, (n, f) in enumerate(zip(faces, [0.2, 0.2, 0.2, 0.2, 0.1, 0.1]))]
    obj = {"id": "box211", "kind": "polycube", "split": "test", "voxels": [[0, 0, 0], [1, 0, 0]], "mass": 0.128,
           "drops": {"n": 6, "settled": 6, "mean_settle_time": 1.0}, "modes": modes, "analytic_faces": [],
           "disagreements": {"modes_without_face": [], "faces_without_mode": []}}
    header = {"schema": SCHEMA, "dataset": "box", "config_digest": cfg.digest(), "config": to_dict(cfg)}
    write_atomic(root / "ground_truth.json", dumps_table(header, [obj]))
    return root


def test_box_flip_and_bbf_succeed_at_rank_one(box_table, tmp_path):
    cfg = EvalConfig(name="box", sets=[{"name": "box", "table": str(box_table), "split": "test"}],
                     methods=[{"name": "flip"}, {"name": "bbf"}], workers=1,
                     cache_dir=str(tmp_path / "verify"), results_dir=str(tmp_path / "results"))
    out = run(cfg, progress=False)
    assert out["objects"] == 1 and out["views"] == 24          # 6 placements x 4 views
    flip = json.loads((tmp_path / "results" / "box__flip.json").read_text())
    np.testing.assert_allclose(flip["success"]["mean"], 1.0, atol=MEAN_ATOL)
    np.testing.assert_allclose(flip["checks"]["mean"], 1.0, atol=MEAN_ATOL)
    # +z matches exactly one of the 5 alternatives of every placement, whatever k.
    np.testing.assert_allclose(flip["recall"]["mean"], 0.2, atol=MEAN_ATOL)
    assert flip["per_checkpoint"][0]["verifications"] == 24
    bbf = json.loads((tmp_path / "results" / "box__bbf.json").read_text())
    # Every BBF face of a box view is a box face, every face is stable: rank 1 always succeeds.
    assert bbf["success"]["mean"][0] == pytest.approx(1.0, abs=MEAN_ATOL)
    assert bbf["checks"]["mean"][-1] == pytest.approx(1.0, abs=MEAN_ATOL)
    # BBF's 5 proposals are the 5 non-support faces when the oriented box of the view is the box.
    # Golden (seeded, deterministic): on most views the oriented box of the view is the box, so
    # BBF's 5 proposals are the 5 non-support faces; on a few a face is off by more than 10 deg.
    np.testing.assert_allclose(bbf["recall"]["mean"], np.array([11, 22, 33, 44, 56]) / 60, atol=MEAN_ATOL)
    # 6 flip drops (one per placement, shared by its 4 views) + 12 new BBF rank-1 drops (BBF stops
    # at its first success); the other 30 of the 48 checks are cache hits.
    assert (out["drops"], out["cache_misses"], out["cache_hits"]) == (18, 18, 30)
    # A rerun is all cache hits, simulates nothing and writes the same numbers; it sweeps what a
    # worker killed while saving the object's cache file left.
    (cache_file,) = (tmp_path / "verify").glob("*/*.json")
    half = cache_file.parent / f".{cache_file.name}.k1ll3d.tmp"
    half.write_text('{"schema": ')
    os.utime(half, (time.time() - 7200,) * 2)
    again = run(cfg, progress=False)
    assert not half.exists()
    assert again["drops"] == 0 and again["hit_rate"] == 1.0
    assert json.loads((tmp_path / "results" / "box__bbf.json").read_text()) == bbf


# ---------------------------------------------------------------- end to end on the tiny table
@pytest.fixture
def checkpoint(tiny_checkpoint):
    return tiny_checkpoint


def test_cli_evaluate_tiny_writes_results_tables_and_figure(checkpoint, tmp_path):
    """The tiny config's methods plus the tiny checkpoint, on the first tiny OOD object (one set keeps
    this test short; the box test above covers a config's own set list)."""
    res = tmp_path / "results"
    cmd = [sys.executable, "-m", "fliptosee.cli", "evaluate", "--config", "configs/eval_tiny.yaml",
           "--checkpoint", str(checkpoint), "--name", "vmf", "--ranking", "density", "joint", "--hull", "--mirror",
           "--quiet",
           "--table", "data/tiny", "--split", "ood",
           "--set", "max_objects=1", f"cache_dir={tmp_path / 'verify'}", f"results_dir={res}"]
    out = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "hit rate" in out.stdout
    names = ("chsa", "bbf", "rpf", "flip", "random", "vmf", "vmf-joint-candidate_aligned", "vmf_hull",
             "vmf_hull-joint-candidate_aligned", "vmf_mirror", "vmf_mirror-joint-candidate_aligned")
    docs = {(s, v): json.loads((res / f"{s}__{v}.json").read_text()) for s in ("ood",) for v in names}
    for (s, v), d in docs.items():
        assert d["n_objects"] == 1 and d["n_objects_in_split"] == 2
        assert d["k"] == [1, 2, 3, 4, 5] and d["n_checkpoints"] == 1
        S, C = np.array(d["success"]["mean"]), np.array(d["checks"]["mean"])
        assert np.all(np.diff(S) >= -MEAN_ATOL) and np.all(C <= np.arange(1, 6) + MEAN_ATOL)
        # Per view Checks@1 = 1 always, so its hierarchical mean is exactly 1.
        assert C[0] == pytest.approx(1.0, abs=MEAN_ATOL)
        flip = docs[(s, "flip")]
        # One proposal: Success@k = Success@1 and Checks@k = S + k (1 - S) (linear, so it survives averaging).
        s1 = flip["success"]["mean"][0]
        np.testing.assert_allclose(flip["success"]["mean"], s1, atol=MEAN_ATOL)
        np.testing.assert_allclose(flip["checks"]["mean"], s1 + np.arange(1, 6) * (1 - s1), atol=1e-9)
    # The joint ranking reorders the same top-5 candidates: Recall@5 and Success@5 match
    # density.  (The hull check may swap candidates for hull faces, so it need not.)
    for s in ("ood",):
        a = docs[(s, "vmf")]
        for v in ("vmf-joint-candidate_aligned",):
            b = docs[(s, v)]
            assert a["recall"]["mean"][-1] == pytest.approx(b["recall"]["mean"][-1], abs=MEAN_ATOL)
            assert a["success"]["mean"][-1] == pytest.approx(b["success"]["mean"][-1], abs=MEAN_ATOL)
        assert docs[(s, "vmf_hull")]["hull"] and not a["hull"]
        assert docs[(s, "vmf_mirror")]["mirror"] and not docs[(s, "vmf_hull")]["mirror"]
    t1, t2 = (res / "table1.md").read_text(), (res / "table2.md").read_text()
    assert "| CHSA |" in t1 and "(paper 93.25)" in t1 and "Subset runs" in t1 and "| FlipToSee + hull check" in t1
    assert "| vMF-MDN + mirror average (ours) |" in t1 and "| FlipToSee + mirror average (ours) |" in t1
    assert "(paper 95.28)" in t2 and "| vMF-MDN | joint |" in t2
    assert (res / "curves_ood.png").stat().st_size > 10_000 and (res / "table2.png").stat().st_size > 10_000
    assert (res / "tiny.md").is_file()
    # Warm rerun on 2 spawned workers: no drops, and worker count changes nothing.
    cfg = with_user_inputs(load_config(EvalConfig, "configs/eval_tiny.yaml",
                                       ["max_objects=1", "workers=2", f"cache_dir={tmp_path / 'verify'}",
                                        f"results_dir={tmp_path / 'again'}"]),
                           checkpoints=(str(checkpoint),), name="vmf", rankings=("density", "joint"),
                           table="data/tiny", split="ood", hull=True, mirror=True)
    again = run(cfg, progress=False)
    assert again["drops"] == 0 and again["hit_rate"] == 1.0
    for (s, v), d in docs.items():
        assert json.loads((tmp_path / "again" / f"{s}__{v}.json").read_text()) == d


def test_outcomes_depend_neither_on_workers_nor_on_what_the_cache_held(tmp_path):
    """Both tiny OOD objects from a cold cache: inline in one process, vs CHSA's drops first and
    then every method on 2 spawned workers (another process per object; each object's scene
    skips CHSA's drops, so BBF's drops run on a fresh scene): the same documents."""
    def config(results, cache, workers=1, only=None):
        cfg = with_user_inputs(load_config(EvalConfig, "configs/eval_tiny.yaml",
                                           [f"workers={workers}", f"cache_dir={tmp_path / cache}",
                                            f"results_dir={tmp_path / results}"]), table="data/tiny", split="ood")
        return cfg if only is None else dataclasses.replace(cfg, methods=[m for m in cfg.methods if m.name == only])

    a = run(config("a", "cache_a"), progress=False)
    first = run(config("chsa", "cache_b", only="chsa"), progress=False)
    b = run(config("b", "cache_b", workers=2), progress=False)
    assert a["objects"] == b["objects"] == 2 and first["drops"] > 0
    assert b["drops"] == a["drops"] - first["drops"]
    names = sorted(p.name for p in (tmp_path / "a").glob("*__*.json"))
    assert len(names) == 5 and names == sorted(p.name for p in (tmp_path / "b").glob("*__*.json"))
    for name in names:
        assert json.loads((tmp_path / "a" / name).read_text()) == json.loads((tmp_path / "b" / name).read_text())


def test_cli_evaluate_bad_inputs(tmp_path, tiny_mlp_checkpoint):
    def evaluate(*extra):
        return subprocess.run([sys.executable, "-m", "fliptosee.cli", "evaluate", *extra],
                              check=False, capture_output=True, text=True, timeout=120)

    bad = evaluate("--config", "configs/eval_tiny.yaml", "--checkpoint", str(tmp_path / "none.pt"))
    assert bad.returncode == 2 and "checkpoint not found" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--table", str(tmp_path / "nope"), "--split", "test")
    assert bad.returncode == 2 and "does not exist" in bad.stderr
    bad = evaluate("--config", str(tmp_path / "missing.yaml"))
    assert bad.returncode == 2 and "config file not found" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--checkpoint", str(tiny_mlp_checkpoint),
                   "--name", "mine", "--hull")                       # caught before any work starts
    assert bad.returncode == 2 and "mlp regressor" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--checkpoint", str(tiny_mlp_checkpoint),
                   "--name", "mine", "--mirror")
    assert bad.returncode == 2 and "the mirror average scores candidates by a mixture prior's density" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--mirror")
    assert bad.returncode == 2 and "--mirror applies to a user checkpoint" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--ranking", "joint", "--name", "mine")
    assert bad.returncode == 2 and "--name, --ranking: options of --checkpoint, which is not given" in bad.stderr
    bad = evaluate("--config", "configs/eval_tiny.yaml", "--set", "ks=5")
    assert bad.returncode == 2 and "EvalConfig.ks must be a list" in bad.stderr


# Each case: --set overrides (over results_dir and cache_dir in the test's folder) and the one error line.
BAD_OUTPUTS = {
    "results_dir is a file": lambda t: ({"results_dir": t / "file"},
                                        f"EvalConfig.results_dir: {t / 'file'} is a file, not a directory"),
    "results_dir under a file": lambda t: ({"results_dir": t / "file" / "results"},
                                           f"EvalConfig.results_dir: cannot create {t / 'file' / 'results'}: "
                                           f"{t / 'file'} is a file, not a directory"),
    "a result file is a folder": lambda t: ({"results_dir": t / "taken"},
                                            f"EvalConfig.results_dir: {t / 'taken' / 'ood__flip.json'} is a "
                                            f"directory, not a file"),
    "cache_dir is a file": lambda t: ({"cache_dir": t / "file"},
                                      f"EvalConfig.cache_dir: {t / 'file'} is a file, not a directory"),
}


def _bad_output_case(tmp_path: Path, case: str) -> tuple[list[str], str]:
    """The --set overrides of a BAD_OUTPUTS case (over results_dir and cache_dir in ``tmp_path``) and its message."""
    (tmp_path / "file").write_text("not a folder")
    (tmp_path / "taken" / "ood__flip.json").mkdir(parents=True)
    overrides, message = BAD_OUTPUTS[case](tmp_path)
    overrides = {"results_dir": tmp_path / "results", "cache_dir": tmp_path / "cache", **overrides}
    return [f"{k}={v}" for k, v in overrides.items()], message


@pytest.mark.parametrize("case", list(BAD_OUTPUTS))
def test_unwritable_outputs_are_refused_before_any_object_is_evaluated(tmp_path, monkeypatch, case):
    """Issue 35: an unwritable output failed only after every object was evaluated."""
    sets, message = _bad_output_case(tmp_path, case)

    def never(*args):
        raise AssertionError("an object was evaluated")

    monkeypatch.setattr(runner, "evaluate_object", never)
    with pytest.raises(ValueError) as err:
        run(load_config(EvalConfig, "configs/eval_tiny.yaml", sets), progress=False)
    assert str(err.value) == message


def test_cli_evaluate_refuses_a_results_dir_that_is_a_file_before_evaluating(tmp_path):
    """Issue 35 as reported: a traceback after the whole run.  Now one line naming the path, exit 2,
    and nothing written (no result, no verification cache: no object was evaluated)."""
    sets, message = _bad_output_case(tmp_path, "results_dir is a file")
    bad = subprocess.run([sys.executable, "-m", "fliptosee.cli", "evaluate", "--config", "configs/eval_tiny.yaml",
                          "--quiet", "--set", *sets], check=False, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.splitlines() == [f"fliptosee: error: {message}"]
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == [tmp_path / "file"]
    assert {p.name for p in tmp_path.iterdir()} == {"file", "taken"}


def test_cli_evaluate_refuses_unreadable_checkpoints_and_ks_beyond_the_mixture(tmp_path, tiny_checkpoint):
    """Both are caught before any object is evaluated (they failed inside every worker)."""
    import torch

    def evaluate(checkpoint):
        return subprocess.run([sys.executable, "-m", "fliptosee.cli", "evaluate", "--config", "configs/eval_tiny.yaml",
                               "--set", f"results_dir={tmp_path}/results", f"cache_dir={tmp_path}/cache",
                               "--checkpoint", str(checkpoint)], check=False, capture_output=True, text=True,
                              timeout=120)

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    bad = evaluate(junk)
    assert bad.returncode == 2 and f"{junk} is not a readable checkpoint" in bad.stderr
    ck = torch.load(tiny_checkpoint, weights_only=True)
    ck["model_args"]["prior"]["n_components"] = 4      # as the M = 4 ablation prior, which has no heads
    small = tmp_path / "m4.pt"
    torch.save(ck, small)
    bad = evaluate(small)
    assert bad.returncode == 2 and "ks go up to 5" in bad.stderr and "only 4 mixture components" in bad.stderr
    assert not (tmp_path / "results").exists()
