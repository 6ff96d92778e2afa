"""End-to-end training on the tiny table (CLI, checkpoint contents, resume, the lr schedule), and
the committed weights' configs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import torch

from fliptosee.config import TrainConfig, load_config
from fliptosee.models.checkpoint import build_net, load_checkpoint
from fliptosee.models.train import run


def test_cli_train_writes_a_complete_checkpoint(tmp_path):
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "train", "--config", "configs/train_tiny.yaml",
                          "--set", f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "max_epochs=2",
                          "head_epochs=1", "--quiet"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    ck = load_checkpoint(tmp_path / "runs/tiny_vmf/model.pt")   # weights_only=True
    assert set(ck["robustness_heads"]) == {"candidate_aligned", "mode_supervised"}
    assert ck["train_config"]["method"] == "vmf" and ck["table_digest"]
    net = build_net(ck["model_args"])
    net.load_state_dict(ck["state_dict"])
    card = json.loads((tmp_path / "runs/tiny_vmf/model.json").read_text())
    assert card["table_digest"] == ck["table_digest"] and card["seed"] == 0
    assert 0 <= card["val"]["prior"]["success1"] <= 1 and "robustness_candidate_aligned" in card["val"]
    assert card["command"].startswith("fliptosee train --config configs/train_tiny.yaml --set out_dir=")
    for name in ("log.csv", "curve.png", "best.pt", "last.pt"):
        assert (tmp_path / "runs/tiny_vmf" / name).is_file()
    # The CLI trains what run() trains for that config and seed, in another process: the same weights.
    api = load_checkpoint(run(load_config(TrainConfig, "configs/train_tiny.yaml",
                                          [f"out_dir={tmp_path}/api", f"cache_dir={tmp_path}/cache", "max_epochs=2",
                                           "head_epochs=1"]), progress=False))
    for name, value in ck["state_dict"].items():
        assert torch.equal(value, api["state_dict"][name]), name
    for kind, head in ck["robustness_heads"].items():
        for name, value in head["state_dict"].items():
            assert torch.equal(value, api["robustness_heads"][kind]["state_dict"][name]), (kind, name)


def test_resume_continues_where_it_stopped(tmp_path):
    base = ["configs/train_tiny.yaml"]
    over = [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "head_epochs=1", "method=gmm"]

    caller_rng = torch.random.get_rng_state()
    run(load_config(TrainConfig, *base, over + ["max_epochs=1"]), progress=False)
    assert torch.equal(torch.random.get_rng_state(), caller_rng)   # the run seeds itself, not the caller
    first = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    stale = tmp_path / "runs/tiny_vmf/.last.pt.k1ll3d.tmp"   # as a leg killed mid-save leaves it
    stale.write_bytes(b"half a checkpoint")
    os.utime(stale, (time.time() - 7200,) * 2)
    run(load_config(TrainConfig, *base, over + ["max_epochs=2"]), progress=False)
    assert not stale.exists()
    second = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    assert first["epoch"] == 0 and second["epoch"] == 1
    # The resumed run kept the first epoch's log row and continued the step count.
    assert second["log"][0] == first["log"][0] and second["step"] > first["step"]


def test_resume_refuses_another_setup_and_a_stopped_run_trains_no_further(tmp_path):
    import pytest

    base = ["configs/train_tiny.yaml"]
    over = [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "robustness_heads=false",
            "time_budget_min=0.0001", "max_epochs=6"]   # the budget is spent after one epoch
    run(load_config(TrainConfig, *base, over), progress=False)
    first = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    assert first["epoch"] == 0 and first["table_digest"]
    run(load_config(TrainConfig, *base, over), progress=False)   # the same command again
    again = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    assert again["epoch"] == 0 and again["log"] == first["log"]
    with pytest.raises(ValueError, match=r"cannot resume .*last.pt with a different batch_size: 8 -> 4"):
        run(load_config(TrainConfig, *base, over + ["batch_size=4", "time_budget_min=0"]), progress=False)
    run(load_config(TrainConfig, *base, over + ["time_budget_min=0", "max_epochs=2"]), progress=False)
    assert load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")["epoch"] == 1   # a changed budget continues it


def test_resume_may_change_top_k_except_for_lsg_whose_hypotheses_it_counts():
    import dataclasses

    import pytest

    from fliptosee.config import to_dict
    from fliptosee.models.train import _check_resume

    for method in ("vmf", "lsg"):
        cfg = load_config(TrainConfig, "configs/train_tiny.yaml", [f"method={method}"])
        ck = {"train_config": to_dict(cfg)}
        _check_resume(ck, dataclasses.replace(cfg, max_epochs=cfg.max_epochs + 1), None, "last.pt")
        if method == "vmf":
            _check_resume(ck, dataclasses.replace(cfg, top_k=3), None, "last.pt")
        else:
            with pytest.raises(ValueError, match="cannot resume last.pt with a different top_k: 5 -> 3"):
                _check_resume(ck, dataclasses.replace(cfg, top_k=3), None, "last.pt")


def test_a_non_finite_loss_stops_training_with_its_epoch_and_step(tmp_path, monkeypatch):
    import pytest

    from fliptosee.models.prior import PlacementPriorNet

    monkeypatch.setattr(PlacementPriorNet, "nll",
                        lambda self, out, targets, mask: next(iter(out.values())).sum() * float("nan"))
    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/c"])
    with pytest.raises(FloatingPointError, match="non-finite training loss .* at epoch 0, step 0"):
        run(cfg, progress=False)


def test_bad_train_config_names_the_field(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="method"):
        TrainConfig(method="flow")
    with pytest.raises(ValueError, match="npoint"):
        TrainConfig(n_points=256)
    for bad, match in (("batch_size=16.5", "batch_size must be an integer"),
                       ("batch_size='16'", "batch_size must be an integer"),
                       ("robustness_heads='false'", "robustness_heads must be true or false"),
                       ("lr=fast", "lr must be a number"), ("batch_size=1", "batch_size must be >= 2"),
                       ("top_k=20", r"top_k \(20\) must be <= n_components \(14\)")):
        with pytest.raises(ValueError, match=match):
            load_config(TrainConfig, "configs/train_tiny.yaml", [bad])
    assert load_config(TrainConfig, "configs/train_tiny.yaml", ["name=2024"]).name == "2024"
    # A bad model setting fails before any view is rendered.
    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", [f"out_dir={tmp_path}/runs",
                                                              f"cache_dir={tmp_path}/cache", "kappa_max=5"])
    with pytest.raises(ValueError, match="kappa_init < kappa_max"):
        run(cfg, progress=False)
    assert not (tmp_path / "cache").exists()
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_checkpoint("nope.pt")


def test_cli_publish_copies_weights_and_card(tiny_checkpoint, tmp_path):
    import pytest

    from fliptosee.prior import PlacementPrior, publish

    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "publish", str(tiny_checkpoint),
                          "--weights-dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    pt, card = tmp_path / "vmf_tiny.pt", tmp_path / "vmf_tiny.json"   # <method>_<data folder>
    assert out.stdout.split() == [str(pt), str(card)]
    assert json.loads(card.read_text()) == json.loads((tiny_checkpoint.parent / "model.json").read_text())
    assert PlacementPrior.load(pt).robustness == "candidate_aligned"
    with pytest.raises(ValueError, match="not a final checkpoint"):
        publish(tiny_checkpoint.parent / "last.pt", "x", tmp_path)


def test_committed_weights_are_what_their_configs_train():
    """Each committed model card's train config is ``configs/train_<method>.yaml`` (with
    ``seed=<s>`` for a ``_s<s>`` seed replicate) up to the run name, the thread count (rounding
    only) and what ``bf16: auto`` resolved to on the machine that trained it, and the weights
    file carries the same config: the README's reproduce loops train what is committed."""
    import dataclasses

    from fliptosee.config import from_dict
    from fliptosee.prior import WEIGHTS_DIR

    cards = sorted(WEIGHTS_DIR.glob("*_blocks*.json"))
    assert [c.stem for c in cards] == ["gmm_blocks", "gmm_blocks_s1", "gmm_blocks_s2", "lsg_blocks", "lsg_blocks_s1",
                                       "lsg_blocks_s2", "mlp_blocks", "mlp_blocks_s1", "mlp_blocks_s2", "vmf_blocks",
                                       "vmf_blocks_s1", "vmf_blocks_s2"]
    for path in cards:
        card = json.loads(path.read_text())
        trained = from_dict(TrainConfig, card["train_config"])
        seed = card["seed"]
        assert path.stem == f"{card['method']}_blocks" + (f"_s{seed}" if seed else ""), path.name
        config = load_config(TrainConfig, f"configs/train_{card['method']}.yaml", [f"seed={seed}"])
        assert config.bf16 == "auto" and isinstance(trained.bf16, bool), path.name
        assert dataclasses.replace(trained, name=config.name, threads=config.threads, bf16="auto") == config, \
            path.name
        assert card["command"].startswith(f"fliptosee train --config configs/train_{card['method']}.yaml")
        assert load_checkpoint(path.with_suffix(".pt"))["train_config"] == card["train_config"], path.name


def test_prior_only_run_has_no_heads_and_ranks_by_density(tmp_path):
    """(With ``bf16: auto``, the checkpoint records the precision it resolved to.)"""
    import numpy as np
    import pytest

    from fliptosee.models.precision import native_bf16
    from fliptosee.prior import PlacementPrior

    cfg = load_config(TrainConfig, "configs/train_tiny.yaml",
                      [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "max_epochs=1",
                       "robustness_heads=false", "bf16=auto"])
    ck = load_checkpoint(run(cfg, progress=False))
    assert ck["robustness_heads"] == {}
    assert ck["train_config"]["bf16"] is native_bf16()   # what ran, not "auto"
    prior = PlacementPrior.load(tmp_path / "runs/tiny_vmf/model.pt")
    cloud = np.random.default_rng(0).normal(size=(300, 3)) * [0.1, 0.05, 0.03]
    assert len(prior.propose(cloud, k=3, ranking="density")) == 3
    with pytest.raises(ValueError, match="ranking 'joint' needs a robustness head"):
        prior.propose(cloud, ranking="joint")


def test_cosine_decay_and_its_restart_resume_exactly(tmp_path):
    """A constant-lr run resumed with ``cosine_from_epoch`` = its length, then that finished
    cosine run resumed with a restart (and the mirror augmentation) at its length, train what
    one run would."""
    import math

    base = ["configs/train_tiny.yaml"]
    over = [f"cache_dir={tmp_path}/cache", "robustness_heads=false", "warmup_steps=0", "lr=1e-3"]
    restart = ["max_epochs=4", "cosine_from_epoch=1", "cosine_restarts=[3]", "restart_lr=[5e-4]",
               "mirror_from_epoch=3"]
    run(load_config(TrainConfig, *base, over + [f"out_dir={tmp_path}/one"] + restart), progress=False)
    legs = over + [f"out_dir={tmp_path}/legs"]
    run(load_config(TrainConfig, *base, legs + ["max_epochs=1"]), progress=False)
    run(load_config(TrainConfig, *base, legs + ["max_epochs=3", "cosine_from_epoch=1"]), progress=False)
    run(load_config(TrainConfig, *base, legs + restart), progress=False)
    a, b = (load_checkpoint(tmp_path / d / "tiny_vmf/last.pt") for d in ("one", "legs"))
    assert [r["lr"] for r in a["log"]] == [r["lr"] for r in b["log"]]
    for k, v in a["state_dict"].items():
        torch.testing.assert_close(v, b["state_dict"][k], rtol=1e-5, atol=1e-6)
    # Epoch 0 at the constant lr; the last step of epoch 2 sits just before the first cosine's
    # end, the last of epoch 3 just before the restart's end.
    steps = a["log"][2]["step"] - a["log"][0]["step"]   # steps in the two decay epochs
    assert a["log"][0]["lr"] == 1e-3 and a["decay_lr"] == 1e-3
    assert math.isclose(a["log"][2]["lr"], 1e-3 * 0.5 * (1 + math.cos(math.pi * (steps - 1) / steps)))
    assert math.isclose(a["log"][1]["lr"], 1e-3 * 0.5 * (1 + math.cos(math.pi * (steps / 2 - 1) / steps)))
    per_epoch = steps // 2
    assert math.isclose(a["log"][3]["lr"], 5e-4 * 0.5 * (1 + math.cos(math.pi * (per_epoch - 1) / per_epoch)))


def test_cosine_lr_cycles():
    import dataclasses
    import math

    import pytest

    from fliptosee.models.train import cosine_lr

    cfg = TrainConfig(max_epochs=10, cosine_from_epoch=2, cosine_restarts=(6,), restart_lr=5e-4)
    assert cosine_lr(cfg, 1e-3, 2, 0, 4) == 1e-3
    assert math.isclose(cosine_lr(cfg, 1e-3, 4, 0, 4), 0.5e-3)            # half way through the first cycle
    assert math.isclose(cosine_lr(cfg, 1e-3, 5, 3, 4), 1e-3 * 0.5 * (1 + math.cos(math.pi * 15 / 16)))
    assert cosine_lr(cfg, 1e-3, 6, 0, 4) == 5e-4                          # the restart
    assert math.isclose(cosine_lr(cfg, 1e-3, 8, 0, 4), 2.5e-4)
    assert cosine_lr(dataclasses.replace(cfg, restart_lr=0.0), 1e-3, 6, 0, 4) == 1e-3
    for bad in ({"cosine_from_epoch": -1}, {"cosine_restarts": (6, 6)}, {"cosine_restarts": (10,)},
                {"cosine_restarts": (2,)}):
        with pytest.raises(ValueError, match="cosine_restarts"):
            dataclasses.replace(cfg, **bad)
    with pytest.raises(ValueError, match="restart_lr"):
        dataclasses.replace(cfg, restart_lr=-1.0)
    # One lr per restart: a later restart can start lower while the earlier ones stay what ran.
    two = dataclasses.replace(cfg, cosine_restarts=(6, 8), restart_lr=(5e-4, 2e-4))
    assert two.restart_lrs() == (5e-4, 2e-4)
    assert cosine_lr(two, 1e-3, 6, 0, 4) == 5e-4 and cosine_lr(two, 1e-3, 8, 0, 4) == 2e-4
    assert dataclasses.replace(cfg, cosine_restarts=(6, 8)).restart_lrs() == (5e-4, 5e-4)
    with pytest.raises(ValueError, match=r"one per restart \(2\)"):
        dataclasses.replace(two, restart_lr=(5e-4,))
    # YAML writes them as a list, numbers without a dot as strings; both are read.
    assert load_config(TrainConfig, None, ["max_epochs=10", "cosine_from_epoch=2", "cosine_restarts=[6,8]",
                                           "restart_lr=[5e-4, 2e-4]"]).restart_lr == (5e-4, 2e-4)
    with pytest.raises(ValueError, match="restart_lr must be a number"):
        load_config(TrainConfig, None, ["max_epochs=10", "cosine_from_epoch=2", "cosine_restarts=[6]",
                                        "restart_lr=[fast]"])


def test_yaw_batch_mirrors_on_a_fair_coin_and_otherwise_draws_what_it_did():
    """Each sample's map is a yaw, or with ``mirror`` on a coin a yaw after x -> -x: points and
    targets alike, z kept; the angles are drawn first, so the unmirrored samples equal the
    ``mirror=False`` batch of the same seed."""
    from fliptosee.models.train import yaw_batch

    g = torch.Generator().manual_seed(3)
    points, targets = torch.randn(400, 6, 3, generator=g), torch.randn(400, 2, 3, generator=g)
    both = torch.cat([points, targets], 1)

    def maps(mirror):   # (B, 3, 3) Q with out = both @ Q, from one seed
        out = yaw_batch(points, targets, torch.Generator().manual_seed(0), jitter=0.0, mirror=mirror)
        return torch.linalg.lstsq(both, torch.cat(out, 1)).solution

    plain, mirrored = maps(False), maps(True)
    eye, up = torch.eye(3).expand(400, 3, 3), torch.tensor([0.0, 0.0, 1.0]).expand(400, 3)
    for Q in (plain, mirrored):
        torch.testing.assert_close(Q @ Q.transpose(1, 2), eye, atol=1e-5, rtol=0)   # orthogonal
        torch.testing.assert_close(Q[:, :, 2], up, atol=1e-5, rtol=0)               # z kept
    assert torch.allclose(torch.linalg.det(plain), torch.ones(400), atol=1e-4)      # yaws only
    flipped = torch.linalg.det(mirrored) < 0
    assert 160 < int(flipped.sum()) < 240                     # a fair coin: 200 +- 4 sigma
    torch.testing.assert_close(mirrored[~flipped], plain[~flipped], atol=1e-5, rtol=0)
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))            # the flipped ones: x -> -x, then the same yaw
    torch.testing.assert_close(mirrored[flipped], M @ plain[flipped], atol=1e-5, rtol=0)


def test_bf16_setting_resolves_against_the_cpu(monkeypatch):
    """``auto`` is bf16 exactly where the CPU has native bf16; ``true`` stays true but warns
    where it is emulated (many times slower); anything else is refused by name."""
    import pytest

    from fliptosee.models import precision

    for native in (False, True):
        monkeypatch.setattr(precision, "native_bf16", lambda native=native: native)
        assert precision.resolve_bf16("auto") is native
        assert precision.resolve_bf16(False) is False
    monkeypatch.setattr(precision, "native_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="without native bf16"):
        assert precision.resolve_bf16(True) is True
    with pytest.raises(ValueError, match="bf16 must be true, false or auto"):
        precision.resolve_bf16("fast")
    with pytest.raises(ValueError, match="TrainConfig.bf16 must be true, false or auto"):
        load_config(TrainConfig, "configs/train_tiny.yaml", ["bf16=fast"])
    assert load_config(TrainConfig, "configs/train_vmf.yaml").bf16 == "auto"


def test_robustness_head_training_keeps_the_global_rng_and_names_a_never_finite_val_bce(tmp_path, monkeypatch):
    import pytest

    from fliptosee.models import train

    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", [f"cache_dir={tmp_path}/cache", "head_epochs=2"])
    caches = train.view_caches(cfg, train.training_tables(cfg), progress=False)
    net = build_net(train.model_args(cfg)).eval()
    features = train.head_features(cfg, net, caches, progress=False)
    state = torch.random.get_rng_state()
    heads = [train.train_robustness_head(cfg, net, caches["train"], caches["val"], "candidate_aligned", features,
                                         progress=False)[0] for _ in range(2)]
    assert torch.equal(torch.random.get_rng_state(), state)
    for a, b in zip(heads[0].state_dict().values(), heads[1].state_dict().values()):
        assert torch.equal(a, b)                      # seeded by cfg.seed alone
    real = train.robustness_bce
    monkeypatch.setattr(train, "robustness_bce",     # finite in training, NaN on validation (under no_grad)
                        lambda *a: real(*a) if torch.is_grad_enabled() else real(*a) * float("nan"))
    with pytest.raises(FloatingPointError, match="validation BCE was never finite in 2 epochs"):
        train.train_robustness_head(cfg, net, caches["train"], caches["val"], "candidate_aligned", features,
                                    progress=False)


def test_a_fine_tune_starts_from_its_checkpoint_and_refuses_another_network(tmp_path, tiny_checkpoint, monkeypatch):
    """``init_from``: the prior's weights when training starts are the checkpoint's (a fresh
    start's are not); a checkpoint of another network, or none, is one error naming the key,
    before any cache is rendered."""
    import pytest

    from fliptosee.models import train

    class Started(Exception):
        pass

    def started(cfg, net, *args, **kwargs):
        seen.append({k: v.clone() for k, v in net.state_dict().items()})
        raise Started

    seen = []
    monkeypatch.setattr(train, "train_prior", started)
    sets = [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "max_epochs=1", "name=tuned"]
    for extra in ([f"init_from={tiny_checkpoint}"], []):
        with pytest.raises(Started):
            run(load_config(TrainConfig, "configs/train_tiny.yaml", sets + extra), progress=False)
    tuned, fresh = seen
    start = load_checkpoint(tiny_checkpoint)["state_dict"]
    assert tuned.keys() == start.keys()
    assert all(torch.equal(tuned[k], start[k]) for k in start)
    assert not all(torch.equal(fresh[k], start[k]) for k in start)

    monkeypatch.setattr(train, "view_caches", lambda *a, **k: pytest.fail("caches rendered for a bad init_from"))
    other = load_config(TrainConfig, "configs/train_tiny.yaml", sets + [f"init_from={tiny_checkpoint}", "kappa_max=50"])
    with pytest.raises(ValueError, match=r"^TrainConfig.init_from: .* has prior.kappa_max = 150.0, this config 50.0"):
        run(other, progress=False)
    missing = load_config(TrainConfig, "configs/train_tiny.yaml", sets + [f"init_from={tmp_path}/none.pt"])
    with pytest.raises(ValueError, match="^TrainConfig.init_from: checkpoint not found"):
        run(missing, progress=False)


def test_extra_data_trains_on_every_table_and_resumes_only_on_them(tmp_path):
    """``extra_data``: each split is the tables' own caches one after another, every entry still
    pointing at its own targets; the run's data digest covers both tables, so a leg without the
    extra table is refused, and so is one table named twice."""
    import dataclasses

    import numpy as np
    import pytest

    from fliptosee.models import train

    sets = [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache", "robustness_heads=false", "max_epochs=1"]
    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", sets + ["extra_data=[data/shapes_tiny]"])
    tables = train.training_tables(cfg)
    assert [t.header["dataset"] for t in tables] == ["tiny", "shapes_tiny"]
    both = train.view_caches(cfg, tables, progress=False)
    for split in ("train", "val"):
        a, b = (train.view_caches(cfg, [t], progress=False)[split] for t in tables)
        joint = both[split]
        assert len(joint) == len(a) + len(b) and len(joint.targets_C) == len(a.targets_C) + len(b.targets_C)
        np.testing.assert_array_equal(joint.points_C[len(a):], b.points_C)
        np.testing.assert_array_equal(joint.targets_C[joint.entry], np.concatenate([a.targets_C[a.entry],
                                                                                    b.targets_C[b.entry]]))
        np.testing.assert_array_equal(joint.object_index[len(a.targets_C):], b.object_index + len(tables[0].objects))

    run(cfg, progress=False)
    ck = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    assert ck["table_digest"] == train.data_digest(tables) != tables[0].header["config_digest"]
    with pytest.raises(ValueError, match=r"was trained on table .*the data changed"):
        run(load_config(TrainConfig, "configs/train_tiny.yaml", sets[:-1] + ["max_epochs=2"]), progress=False)
    with pytest.raises(ValueError, match=r"^TrainConfig.extra_data: .* name one table twice"):
        train.training_tables(dataclasses.replace(cfg, extra_data=("data/tiny",)))


def test_a_killed_leg_leaves_its_log_with_its_last_checkpoint(tmp_path, monkeypatch):
    """``log.csv`` is written with ``last.pt`` each epoch, so a leg killed during an epoch (at a
    session's end) leaves both at the epoch before."""
    import csv

    import pytest

    from fliptosee.models import train

    class Killed(Exception):
        pass

    def kill_in_epoch_2(path, payload):
        if payload.get("epoch") == 2:
            raise Killed
        save(path, payload)

    save = train.save_checkpoint
    monkeypatch.setattr(train, "save_checkpoint", kill_in_epoch_2)
    cfg = load_config(TrainConfig, "configs/train_tiny.yaml", [f"out_dir={tmp_path}/runs", f"cache_dir={tmp_path}/cache",
                                                               "robustness_heads=false", "max_epochs=3"])
    with pytest.raises(Killed):
        run(cfg, progress=False)
    rows = list(csv.DictReader((tmp_path / "runs/tiny_vmf/log.csv").open()))
    last = load_checkpoint(tmp_path / "runs/tiny_vmf/last.pt")
    assert [int(r["epoch"]) for r in rows] == [r["epoch"] for r in last["log"]] == [0, 1]
    assert [float(r["val_loss"]) for r in rows] == pytest.approx([r["val_loss"] for r in last["log"]])
