"""Tests for dataset generation: object specs and splits, config validation, the committed
tiny table (golden), resumability, worker-count independence and the table loader."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fliptosee.cli import main as cli_main
from fliptosee.config import DatasetConfig, PhysicsConfig, SettleCriteria, load_config
from fliptosee.data.generate import check_replaces, generate, object_seed, object_specs
from fliptosee.data.table import SCHEMA, TABLE_NAME, GroundTruthTable, dumps_table
from fliptosee.geometry.polycubes import canonical_form
from fliptosee.geometry.rotations import resting_rotation, support_normal_for_placement

ROOT = Path(__file__).resolve().parents[1]
TINY_YAML = ROOT / "configs" / "tiny.yaml"
COMMITTED = ROOT / "data" / "tiny" / TABLE_NAME
needs_committed = pytest.mark.skipif(not COMMITTED.is_file(), reason=f"{COMMITTED} not present")


def tiny(**overrides) -> DatasetConfig:
    return replace(load_config(DatasetConfig, TINY_YAML), **overrides)


def mini(out_dir, **overrides) -> DatasetConfig:
    """Three small objects with a handful of drops: a second or two of simulation."""
    base = dict(name="mini", out_dir=str(out_dir), id_counts={5: 2}, ood_counts={6: 1},
                split_fractions=(0.5, 0.5, 0.0), n_drops=6, tilts_deg=(5.0,), n_tilt_dirs=1)
    return DatasetConfig(**{**base, **overrides})


# ------------------------------------------------------------------ specs and splits
def test_tiny_object_specs_counts_and_splits():
    config = tiny()
    specs = object_specs(config)
    assert len(specs) == 4 + 3 + 3 + 2
    by_split = {}
    for s in specs:
        by_split.setdefault(s["split"], []).append(s)
    # split_counts at 0.5/0.25/0.25: 4 -> (2, 1, 1), 3 -> (1, 1, 1).
    assert {k: len(v) for k, v in by_split.items()} == {"train": 4, "val": 3, "test": 3, "ood": 2}
    for n_vox, want in {7: (2, 1, 1), 8: (1, 1, 1), 9: (1, 1, 1)}.items():
        got = tuple(sum(1 for s in specs if len(s["voxels"]) == n_vox and s["split"] == sp)
                    for sp in ("train", "val", "test"))
        assert got == want, n_vox
    assert all(len(s["voxels"]) == 10 for s in by_split["ood"])
    assert len({s["id"] for s in specs}) == len(specs)
    for s in specs:
        assert s["id"] == f"b{len(s['voxels'])}_{int(s['id'].split('_')[1]):04d}"


def test_no_shape_in_two_splits():
    specs = object_specs(tiny())
    keys = [canonical_form(np.array(s["voxels"])) for s in specs]
    assert len(set(keys)) == len(keys)  # all shapes distinct, so none is in two splits
    split_of = {}
    for key, s in zip(keys, specs):
        assert split_of.setdefault(key, s["split"]) == s["split"]


def test_object_specs_deterministic_and_independent_per_voxel_count():
    a = object_specs(tiny())
    assert a == object_specs(tiny())
    # Adding a voxel count (6) never changes the shapes or splits of the others.
    b = object_specs(tiny(id_counts={6: 2, 7: 4, 8: 3, 9: 3}))
    b_by_id = {s["id"]: s for s in b}
    assert all(b_by_id[s["id"]] == s for s in a)
    # ...and another seed gives other shapes.
    c = object_specs(tiny(seed=1))
    assert [s["voxels"] for s in a] != [s["voxels"] for s in c]


def test_object_seed_depends_on_id_and_seed_only():
    config = tiny()
    assert object_seed(config, "b7_0000") == object_seed(tiny(workers=1, out_dir="/elsewhere"), "b7_0000")
    assert object_seed(config, "b7_0000") != object_seed(config, "b7_0001")
    assert object_seed(config, "b7_0000") != object_seed(tiny(seed=1), "b7_0000")


# ------------------------------------------------------------------ config validation
@pytest.mark.parametrize("override, field", [
    ("kind=bogus", "kind"),
    ("n_drops=-5", "n_drops"),
    ("n_drops=0", "n_drops"),
    ("workers=0", "workers"),
    ("ood_counts={9: 2}", "share a voxel count"),
    ("split_fractions=[0.5, 0.5, 0.5]", "split_fractions"),
    ("id_counts={0: 3}", "id_counts"),
    ("physics.time_step=-0.01", "time_step"),
    ("physics.contact_approximation=tamsi", "contact_approximation"),
    ("physics.max_contact_points=3", "max_contact_points"),
    ("settle.hold_time=20.0", "hold_time"),
    ("bogus_key=1", "bogus_key"),
    ("physics.bogus=1", "bogus"),
    ("n_drops", "key=value"),
], ids=lambda x: x if isinstance(x, str) else None)
def test_config_errors_name_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        load_config(DatasetConfig, TINY_YAML, [override])


def test_unknown_yaml_key_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY_YAML.read_text() + "n_drop: 5\n")
    with pytest.raises(ValueError, match="n_drop"):
        load_config(DatasetConfig, bad)
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        load_config(DatasetConfig, tmp_path / "missing.yaml")


def test_config_loads_and_overrides():
    config = load_config(DatasetConfig, TINY_YAML, ["n_drops=7", "physics.friction=0.8", "tilts_deg=[1.0]"])
    assert config.n_drops == 7 and config.physics.friction == 0.8 and config.tilts_deg == (1.0,)
    assert config.id_counts == {7: 4, 8: 3, 9: 3} and config.split_fractions == (0.5, 0.25, 0.25)
    assert isinstance(config.physics, PhysicsConfig) and isinstance(config.settle, SettleCriteria)
    # The digest ignores where and how fast the table is made, not what is in it.
    base = load_config(DatasetConfig, TINY_YAML)
    assert base.digest() == tiny(workers=1, out_dir="/x").digest()
    assert base.digest() != tiny(n_drops=41).digest()
    assert base.digest() != replace(base, physics=PhysicsConfig(friction=0.6)).digest()


def test_cli_reports_config_errors(capsys):
    rc = cli_main(["dataset", "generate", "--config", str(TINY_YAML), "--set", "kind=bogus", "--quiet"])
    assert rc == 2
    assert "kind" in capsys.readouterr().err
    rc = cli_main(["dataset", "generate", "--config", str(TINY_YAML), "--set", "n_drops", "--quiet"])
    assert rc == 2
    assert "key=value" in capsys.readouterr().err


# ------------------------------------------------------------------ golden: the committed tiny table
@pytest.fixture(scope="module")
def tiny_regenerated(tmp_path_factory):
    """The tiny table regenerated by the CLI, in a subprocess, with the pool (workers: 2)."""
    out = tmp_path_factory.mktemp("tiny") / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "fliptosee.cli", "dataset", "generate", "--config", str(TINY_YAML),
         "--set", f"out_dir={out}", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)  # a hang guard, not a speed check
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(out / TABLE_NAME)
    return out


@needs_committed
def test_tiny_table_is_byte_identical_to_committed(tiny_regenerated):
    """Golden check: regenerating the tiny table reproduces data/tiny/ground_truth.json byte for byte.

    Regenerating the committed file is legitimate only when the physics or
    ground-truth code (fliptosee/sim/*, stable_faces, modes, polycubes, the table
    format) or configs/tiny.yaml changes on purpose; then regenerate it with
    `python -m fliptosee.cli dataset generate --config configs/tiny.yaml` and say why
    in the change.  Any other difference is a reproducibility bug.
    """
    out = tiny_regenerated
    assert (out / TABLE_NAME).read_bytes() == COMMITTED.read_bytes()


def test_resume_after_losing_shards_and_table(tiny_regenerated, tmp_path):
    out = tiny_regenerated
    work = tmp_path / "resume"
    shutil.copytree(out, work)
    reference = (out / TABLE_NAME).read_bytes()
    shards = sorted((work / "shards").glob("*.json"))
    assert len(shards) == 12
    lost = [shards[0], shards[5]]
    kept = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in shards if p not in lost}
    for p in lost:
        p.unlink()
    (work / TABLE_NAME).unlink()
    half = work / "shards" / f".{lost[0].name}.x7q2.tmp"   # the driver was killed writing it
    half.write_text('{"config_digest": ')
    os.utime(half, (time.time() - 7200,) * 2)
    # The first run used the pool; redo the lost objects serially (cheaper, and shows a
    # serial shard merges byte-identically with pool-made ones).
    path = generate(tiny(out_dir=str(work), workers=1), progress=False)
    assert path == work / TABLE_NAME
    assert path.read_bytes() == reference
    for p in lost:
        assert p.is_file()
    assert not half.exists()
    for p, (mtime, data) in kept.items():  # finished shards were skipped, not redone
        assert p.stat().st_mtime_ns == mtime and p.read_bytes() == data
    timings = json.loads((work / "timings.json").read_text())["wall_time_s"]
    assert sorted(timings) == sorted(p.stem for p in shards)


def test_shard_from_another_config_raises(tiny_regenerated, tmp_path):
    out = tiny_regenerated
    work = tmp_path / "stale"
    shutil.copytree(out / "shards", work / "shards")
    with pytest.raises(ValueError, match="another config"):
        generate(tiny(out_dir=str(work), n_drops=41), progress=False)


def test_shard_from_another_mesh_raises(tmp_path):
    """A scan's shard remembers its mesh file: other meshes under the same id are refused, not reused."""
    import trimesh

    from fliptosee.geometry.ycb import MESH_FILENAME

    def write_box(root, extents):
        (root / "box").mkdir(parents=True, exist_ok=True)
        trimesh.creation.box(extents=extents).export(root / "box" / MESH_FILENAME)

    write_box(tmp_path / "meshes", (0.04, 0.06, 0.10))
    config = DatasetConfig(name="scan", kind="ycb", ycb_dir=str(tmp_path / "meshes"), ycb_ids=("box",),
                           out_dir=str(tmp_path / "table"), n_drops=6, tilts_deg=(5.0,), n_tilt_dirs=1, workers=1)
    first = generate(config, progress=False).read_bytes()
    shard_path = tmp_path / "table" / "shards" / "box.json"
    assert len(json.loads(shard_path.read_text())["mesh_digest"]) == 16
    written = shard_path.stat().st_mtime_ns
    assert generate(config, progress=False).read_bytes() == first      # the same mesh: the shard is reused
    assert shard_path.stat().st_mtime_ns == written
    write_box(tmp_path / "meshes", (0.04, 0.06, 0.12))
    with pytest.raises(ValueError, match="another mesh of 'box'"):
        generate(config, progress=False)
    shard = json.loads(shard_path.read_text())
    del shard["mesh_digest"]                     # a shard from before the digests were kept
    shard_path.write_text(json.dumps(shard))
    with pytest.raises(ValueError, match="records no mesh digest"):
        generate(config, progress=False)


def _box_scan(path: Path, extents=(0.04, 0.06, 0.10)) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=extents).export(path)


def test_ycb_table_from_the_google_16k_layout(tmp_path):
    """The YCB download's layout is read, and gives the table that ours gives (shards reused)."""
    from fliptosee.geometry.ycb import MESH_FILENAME

    _box_scan(tmp_path / "download" / "box" / "google_16k" / MESH_FILENAME)
    config = DatasetConfig(name="scan", kind="ycb", ycb_dir=str(tmp_path / "download"),
                           out_dir=str(tmp_path / "table"), n_drops=6, tilts_deg=(5.0,), n_tilt_dirs=1, workers=1)
    path = generate(config, progress=False)
    table = GroundTruthTable.load(path)
    assert [o.id for o in table.objects] == ["box"] and table.splits() == {"ycb": 1}
    first, shard = path.read_bytes(), path.parent / "shards" / "box.json"
    written = shard.stat().st_mtime_ns
    (tmp_path / "ours" / "box").mkdir(parents=True)
    shutil.copy(tmp_path / "download" / "box" / "google_16k" / MESH_FILENAME, tmp_path / "ours" / "box")
    assert generate(replace(config, ycb_dir=str(tmp_path / "ours")), progress=False).read_bytes() == first
    assert shard.stat().st_mtime_ns == written   # same mesh bytes, same shard: nothing redone


def _fake_table(path: Path, digest: str, ids: list[str]) -> bytes:
    """A table file with the given digest and object ids (nothing else is read before replacing)."""
    text = dumps_table({"schema": SCHEMA, "dataset": "old", "config_digest": digest}, [{"id": i} for i in ids])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path.read_bytes()


def test_ycb_folder_without_meshes_is_an_error_and_the_table_stands(tmp_path, monkeypatch, capsys):
    """The README's command with a folder holding no mesh in a known layout: exit 2, one line
    naming the folder and the layouts, the table untouched (it used to be replaced by 0 objects)."""
    wrong = tmp_path / "ycb"
    (wrong / "003_cracker_box" / "poisson").mkdir(parents=True)
    _box_scan(wrong / "003_cracker_box" / "poisson" / "textured.obj")
    monkeypatch.setenv("FLIPTOSEE_YCB_DIR", str(wrong))
    out = tmp_path / "out"
    before = _fake_table(out / TABLE_NAME, "4f93ac5e88d43780", ["003_cracker_box", "004_sugar_box"])
    rc = cli_main(["dataset", "generate", "--config", str(ROOT / "configs" / "ycb.yaml"),
                   "--set", f"out_dir={out}", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == (f"fliptosee: error: no YCB meshes in {wrong}: none of its 1 sub-folders is laid out as "
                   f"<ycb_id>/textured.obj or <ycb_id>/google_16k/textured.obj\n")
    assert (out / TABLE_NAME).read_bytes() == before and not (out / "shards").exists()


def test_google_16k_layout_of_the_real_scans_lists_the_committed_ycb_table(ycb_root, tmp_path):
    """The 78 scans laid out as the YCB download unpacks give the committed table's ids and
    digest, so regenerating data/ycb from such a folder is allowed (and from ours, too)."""
    from fliptosee.geometry.ycb import list_ycb_ids, mesh_file

    committed = ROOT / "data" / "ycb" / TABLE_NAME
    if not committed.is_file():
        pytest.skip(f"{committed} not present")
    for ycb_id in list_ycb_ids(ycb_root):
        (tmp_path / ycb_id / "google_16k").mkdir(parents=True)
        (tmp_path / ycb_id / "google_16k" / "textured.obj").symlink_to(mesh_file(ycb_id, ycb_root))
    for root in (tmp_path, ycb_root):
        config = load_config(DatasetConfig, ROOT / "configs" / "ycb.yaml", [f"ycb_dir={root}"])
        specs = object_specs(config)
        assert [s["id"] for s in specs] == [o.id for o in GroundTruthTable.load(committed).objects]
        check_replaces(committed, config, specs)   # raises if it would refuse


def test_generate_refuses_to_replace_a_table_it_would_shrink_or_change(tmp_path):
    """Before anything runs, and naming the table, what differs and --force."""
    config = mini(tmp_path)
    ids = [s["id"] for s in object_specs(config)]
    table = tmp_path / TABLE_NAME
    cases = [
        (config.digest(), ids + ["b5_0002"],
         f"{table} holds 4 objects and this run would write 3, without 1 of them (e.g. b5_0002)"),
        (config.digest(), ids[:2] + ["b9_0000"], "without 1 of them (e.g. b9_0000)"),  # as many, one other
        ("0123456789abcdef", ids,
         f"{table} was made with config digest 0123456789abcdef and this run's is {config.digest()}"),
    ]
    for digest, old_ids, message in cases:
        before = _fake_table(table, digest, old_ids)
        with pytest.raises(ValueError, match=re.escape(message) + ".*--force"):
            generate(config, progress=False)
        assert table.read_bytes() == before and not (tmp_path / "shards").exists()
    table.write_text('{"schema": ')
    with pytest.raises(ValueError, match=re.escape(f"{table} exists but is not a readable table") + ".*--force"):
        generate(config, progress=False)


def test_cli_force_replaces_the_table(tmp_path, capsys):
    yaml = tmp_path / "mini.yaml"
    yaml.write_text("name: mini\nkind: blocks\nid_counts: {5: 2}\nood_counts: {6: 1}\n"
                    "split_fractions: [0.5, 0.5, 0.0]\nn_drops: 6\ntilts_deg: [5.0]\nn_tilt_dirs: 1\nworkers: 1\n")
    out = tmp_path / "out"
    config = load_config(DatasetConfig, yaml, [f"out_dir={out}"])
    before = _fake_table(out / TABLE_NAME, "0123456789abcdef", ["b5_0000"])
    argv = ["dataset", "generate", "--config", str(yaml), "--set", f"out_dir={out}", "--quiet"]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fliptosee: error: {out / TABLE_NAME} was made with config digest 0123456789abcdef")
    assert err.count("\n") == 1 and "--force" in err
    assert (out / TABLE_NAME).read_bytes() == before
    assert cli_main(argv + ["--force"]) == 0
    assert capsys.readouterr().out.strip() == str(out / TABLE_NAME)
    table = GroundTruthTable.load(out)
    assert table.header["config_digest"] == config.digest() and len(table) == 3


def _shard(config: DatasetConfig, record) -> dict:
    return {"config_digest": config.digest(), "mesh_digest": None, "wall_time_s": 1.5, "record": record}


GROUND_TRUTH = {"mass": 0.3, "drops": {"n": 6, "settled": 6, "mean_settle_time": 1.0}, "modes": [],
                "analytic_faces": [], "disagreements": {"modes_without_face": [], "faces_without_mode": []}}
# (a shard's bytes from the config and its object specs, what the error says is wrong)
BAD_SHARDS = {
    "empty object": (lambda c, specs: b"{}", "no config_digest, record, wall_time_s"),
    "truncated": (lambda c, specs: b'{"config_digest": "', "not JSON (Unterminated string"),
    "not UTF-8": (lambda c, specs: b'{"config_digest": "\xff"}', "not JSON ('utf-8' codec can't decode"),
    "a list": (lambda c, specs: b"[1, 2]", "a JSON list, not an object"),
    "wrong keys": (lambda c, specs: b'{"digest": "x", "record": {}, "wall_time_s": 1.0}', "no config_digest"),
    "record not an object": (lambda c, specs: json.dumps(_shard(c, [])).encode(), "its record is not a JSON object"),
    "another object's record": (lambda c, specs: json.dumps(_shard(c, {**specs[1], **GROUND_TRUTH})).encode(),
                                "its record's id, split, voxels differ from the object's"),
    "spec only": (lambda c, specs: json.dumps(_shard(c, specs[0])).encode(),
                  "its record has no analytic_faces, disagreements, drops, mass, modes"),
    "wall time a string": (lambda c, specs: json.dumps({**_shard(c, {**specs[0], **GROUND_TRUTH}),
                                                         "wall_time_s": "soon"}).encode(),
                           "wall_time_s is 'soon', not a number"),
}


@pytest.mark.parametrize("case", sorted(BAD_SHARDS))
def test_unusable_shard_is_named_before_anything_runs(tmp_path, case):
    make, problem = BAD_SHARDS[case]
    config = mini(tmp_path)
    specs = object_specs(config)
    shard = tmp_path / "shards" / f"{specs[0]['id']}.json"
    shard.parent.mkdir()
    shard.write_bytes(make(config, specs))
    with pytest.raises(ValueError) as err:
        generate(config, progress=False)
    assert str(err.value).startswith(f"{shard} is not a shard of {specs[0]['id']}: {problem}")
    assert str(err.value).endswith("; delete it and rerun to redo that object")
    assert sorted(p.name for p in shard.parent.iterdir()) == [shard.name]   # nothing ran
    assert not (tmp_path / TABLE_NAME).exists()


def test_cli_empty_shard_is_one_line(tmp_path, capsys):
    shard = tmp_path / "shards" / f"{object_specs(tiny())[0]['id']}.json"
    shard.parent.mkdir()
    shard.write_text("{}")
    rc = cli_main(["dataset", "generate", "--config", str(TINY_YAML), "--set", f"out_dir={tmp_path}", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == (f"fliptosee: error: {shard} is not a shard of {shard.stem}: no config_digest, record, "
                   f"wall_time_s; delete it and rerun to redo that object\n")


def test_workers_1_and_2_give_identical_bytes(tmp_path):
    p1 = generate(mini(tmp_path / "w1", workers=1), progress=False)
    p2 = generate(mini(tmp_path / "w2", workers=2), progress=False)
    assert p1.read_bytes() == p2.read_bytes()
    table = GroundTruthTable.load(p1)
    assert table.splits() == {"train": 1, "val": 1, "ood": 1}
    assert table.header["config_digest"] == mini(tmp_path).digest()
    assert all(o.raw["drops"]["n"] == 6 for o in table.objects)


# ------------------------------------------------------------------ the table loader
def test_load_missing_and_wrong_schema(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset generate"):
        GroundTruthTable.load(tmp_path)
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        GroundTruthTable.load(tmp_path / "nothing.json")
    bad = tmp_path / TABLE_NAME
    bad.write_text(json.dumps({"schema": "fliptosee.ground_truth/0", "objects": []}))
    with pytest.raises(ValueError, match="schema"):
        GroundTruthTable.load(tmp_path)
    bad.write_text(json.dumps({"objects": []}))
    with pytest.raises(ValueError, match="expected 'fliptosee.ground_truth/1'"):
        GroundTruthTable.load(bad)


def test_dumps_table_round_trips():
    header = {"schema": SCHEMA, "dataset": "x", "config": {"a": 1}}
    objects = [{"id": "o1", "modes": []}, {"id": "o2", "modes": [{"normal_O": [0.0, 0.0, -1.0]}]}]
    text = dumps_table(header, objects)
    assert json.loads(text) == {**header, "objects": objects}
    assert text.count("\n") == len(objects) + 2  # one object per line
    assert json.loads(dumps_table(header, [])) == {**header, "objects": []}


@pytest.fixture(scope="module")
def committed_table():
    if not COMMITTED.is_file():
        pytest.skip(f"{COMMITTED} not present")
    return GroundTruthTable.load(COMMITTED.parent)


def test_committed_table_contents(committed_table):
    t = committed_table
    config = tiny()
    assert t.header["schema"] == SCHEMA and t.header["config_digest"] == config.digest()
    assert len(t) == 12 and t.splits() == {"train": 4, "val": 3, "test": 3, "ood": 2}
    assert [o.id for o in t.objects] == [s["id"] for s in object_specs(config)]
    for o in t.objects:
        d = o.raw["drops"]
        assert d["n"] == config.n_drops and 0 < d["settled"] <= d["n"]
        assert sum(m["count"] for m in o.raw["modes"]) == d["settled"]
        # Frequencies and probabilities are stored to 6 decimals: sums are 1 to ~n x 5e-7.
        assert o.frequencies.sum() == pytest.approx(1.0, abs=1e-5)
        assert sum(f["probability"] for f in o.raw["analytic_faces"]) == pytest.approx(1.0, abs=1e-5)
        # Robustness is a fraction of len(tilts) x n_tilt_dirs = 4 trials.
        assert np.all(np.isin(o.robustness, [0.0, 0.25, 0.5, 0.75, 1.0]))
        stored = np.array([m["normal_O"] for m in o.raw["modes"]])
        np.testing.assert_allclose(np.linalg.norm(stored, axis=1), 1.0, atol=1e-5)  # 6-decimal rounding
        np.testing.assert_allclose(o.modes_O, stored, atol=1e-5)  # ...which modes_O re-normalises away
        np.testing.assert_allclose(np.linalg.norm(o.modes_O, axis=1), 1.0, atol=1e-12)
        assert canonical_form(o.voxels) == tuple(map(tuple, o.voxels.tolist()))
        assert o.kept


def test_placement_targets_are_R_i_R_j_T_g(committed_table):
    for o in committed_table.objects:
        modes = o.modes_O
        Rs = [resting_rotation(n) for n in modes]
        for i, p in enumerate(o.placements()):
            assert p.index == i and p.object_id == o.id
            np.testing.assert_allclose(p.R_WO, Rs[i], atol=1e-12)
            others = [j for j in range(len(modes)) if j != i]
            assert p.target_modes.tolist() == others
            expected = np.array([support_normal_for_placement(Rs[i], Rs[j]) for j in others]).reshape(-1, 3)
            np.testing.assert_allclose(p.targets_C, expected, atol=1e-12)  # float64 products of unit matrices
            if len(others):
                np.testing.assert_allclose(np.linalg.norm(p.targets_C, axis=1), 1.0, atol=1e-12)
            np.testing.assert_array_equal(p.robustness, o.robustness[others])
        with pytest.raises(IndexError, match="out of range"):
            o.placement(len(modes))


def test_rigid_object_rebuilds_the_generated_mass(committed_table):
    for o in committed_table.objects[:3]:
        obj = committed_table.rigid_object(o.id)
        cfg = committed_table.config
        # Same product of the same float64 numbers: only operation-order round-off.
        assert obj.mass == pytest.approx(len(o.voxels) * cfg["density"] * cfg["voxel_edge"] ** 3, rel=1e-12)
        assert round(obj.mass, 6) == o.raw["mass"]


def test_cli_dataset_summary_counts_the_committed_tiny_table():
    raw = json.loads((ROOT / "data/tiny/ground_truth.json").read_text())
    objects = raw["objects"]
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "dataset", "summary", "data/tiny"],
                         capture_output=True, text=True, timeout=120, check=True, cwd=ROOT).stdout
    placements = sum(len(o["modes"]) for o in objects)
    drops = sum(o["drops"]["n"] for o in objects)
    unsettled = drops - sum(o["drops"]["settled"] for o in objects)
    assert f"== tiny (data/tiny, digest {raw['config_digest']})" in out
    assert f"objects {len(objects)}  " in out and f"placements {placements}\n" in out
    assert f"drops {drops}, non-settling {unsettled} " in out
    alternatives = np.mean([len(o["modes"]) - 1 for o in objects for _ in o["modes"]])
    assert f"alternative modes per placement: mean {alternatives:.2f}," in out


# ------------------------------------------------------------------ golden: the committed tiny shapes table
def test_tiny_shapes_table_is_byte_identical_to_committed(tmp_path):
    """Golden check: `configs/shapes_tiny.yaml` (one or two objects of every shape family) regenerates
    data/shapes_tiny/ground_truth.json byte for byte.

    Regenerate the committed file only when the shapes (fliptosee/geometry/shapes.py), the
    physics or ground-truth code, or configs/shapes_tiny.yaml change on purpose, with
    `python -m fliptosee.cli dataset generate --config configs/shapes_tiny.yaml --force`, and say
    why in the change; a shapes change also invalidates data/shapes/shards.
    """
    out = tmp_path / "out"
    assert cli_main(["dataset", "generate", "--config", str(ROOT / "configs" / "shapes_tiny.yaml"),
                     "--set", f"out_dir={out}", "--quiet"]) == 0
    committed = ROOT / "data" / "shapes_tiny" / TABLE_NAME
    assert (out / TABLE_NAME).read_bytes() == committed.read_bytes()
    table = GroundTruthTable.load(out)
    families = {o.raw["family"] for o in table.objects}
    assert len(families) == 9 and {o.split for o in table.objects} == {"train", "val"}


def test_shapes_kind_needs_its_counts_and_keeps_the_other_digests():
    with pytest.raises(ValueError, match="shape_counts"):
        load_config(DatasetConfig, None, ["kind=shapes"])
    with pytest.raises(ValueError, match="shape_counts"):
        load_config(DatasetConfig, TINY_YAML, ["shape_counts={box: 2}"])
    with pytest.raises(ValueError, match="shape_counts"):
        load_config(DatasetConfig, None, ["kind=shapes", "shape_counts={teapot: 2}"])
    # the field came after the blocks and YCB tables: their digests (and shards) stand
    assert GroundTruthTable.load(COMMITTED).header["config_digest"] == tiny().digest()
