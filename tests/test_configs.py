"""Every shipped YAML config loads and validates; overrides, errors and paths behave."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fliptosee.cli import main as cli_main
from fliptosee.config import DatasetConfig, TrainConfig, from_dict, load_config, to_dict
from fliptosee.eval.config import EvalConfig
from fliptosee.robot.config import DemoConfig

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "configs").glob("*.yaml"))
assert CONFIGS, "no configs/*.yaml beside tests/"


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_config_loads(path):
    prefix = path.stem.split("_")[0]
    cls = {"train": TrainConfig, "eval": EvalConfig, "demo": DemoConfig}.get(prefix, DatasetConfig)
    cfg = load_config(cls, path)   # raises on unknown keys and invalid values
    assert isinstance(cfg, cls) and getattr(cfg, "name", path.stem)


def test_overrides_nest_and_parse_yaml():
    cfg = load_config(DatasetConfig, "configs/tiny.yaml", ["physics.time_step=0.005", "tilts_deg=[1, 2]"])
    assert cfg.physics.time_step == 0.005 and cfg.tilts_deg == (1, 2)
    # YAML 1.1 reads "2e-3" as a string; float fields take it as the number.
    assert load_config(TrainConfig, None, ["lr=2e-3"]).lr == 0.002
    with pytest.raises(ValueError, match="TrainConfig.lr must be a number"):
        load_config(TrainConfig, None, ["lr=fast"])


def test_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown field"):
        load_config(DatasetConfig, "configs/tiny.yaml", ["n_drop=3"])
    with pytest.raises(ValueError, match="PhysicsConfig.time_step"):
        load_config(DatasetConfig, None, ["physics.time_step=-1"])
    with pytest.raises(FileNotFoundError, match="config file not found"):
        load_config(TrainConfig, "configs/nope.yaml")


# ---------------------------------------------------------------- types and shapes (issue 35)
@pytest.mark.parametrize("cls, override, message", [
    (DatasetConfig, "tilts_deg=5", "DatasetConfig.tilts_deg must be a list of numbers, got 5"),
    (DatasetConfig, "ycb_ids=003_cracker_box", "DatasetConfig.ycb_ids must be a list of strings, got '003_cracker_box'"),
    (DemoConfig, "station.object_xy=0.5", "DemoConfig.station.object_xy must be a list of 2 numbers, got 0.5"),
    (TrainConfig, "npoint=[64, 16, 4]", "TrainConfig.npoint must be a list of 2 integers, got [64, 16, 4]"),
    (EvalConfig, "methods.0.checkpoints=a.pt", "EvalConfig.methods.0.checkpoints must be a list of strings"),
    (EvalConfig, "ks=[1, 2.5]", "EvalConfig.ks.1 must be an integer, got 2.5"),
], ids=["tilts_deg", "ycb_ids", "station.object_xy", "npoint", "checkpoints", "ks"])
def test_a_single_value_or_a_wrong_shape_is_refused_naming_the_key(cls, override, message):
    path = {DatasetConfig: "tiny", DemoConfig: "demo_tiny", TrainConfig: "train_tiny", EvalConfig: "eval_tiny"}[cls]
    with pytest.raises(ValueError) as err:
        load_config(cls, REPO / "configs" / f"{path}.yaml", [override])
    assert str(err.value).startswith(message)


def test_nested_configs_are_checked_to_the_leaf():
    tiny = REPO / "configs" / "demo_tiny.yaml"
    with pytest.raises(ValueError, match=r"^DemoConfig\.station\.camera\.position_W must be a list of 3 numbers"):
        load_config(DemoConfig, tiny, ["station.camera.position_W=[1.0, 0.5]"])
    with pytest.raises(ValueError, match=r"^DemoConfig\.station must be a mapping of StationConfig fields, got 3"):
        load_config(DemoConfig, tiny, ["station=3"])
    with pytest.raises(ValueError, match=r"^DemoConfig\.station: unknown field\(s\) \['objet'\]"):
        load_config(DemoConfig, tiny, ["station.objet=l_block"])
    # A nested __post_init__ error says where the nested config sits.
    with pytest.raises(ValueError, match=r"^DemoConfig\.station: StationConfig\.grip_force must be within"):
        load_config(DemoConfig, tiny, ["station.grip_force=10"])
    with pytest.raises(ValueError, match=r"^DatasetConfig\.id_counts\.7 must be an integer, got 'many'"):
        load_config(DatasetConfig, None, ["id_counts.7=many"])
    with pytest.raises(ValueError, match=r"^DatasetConfig\.id_counts must be a mapping of integers to integers"):
        load_config(DatasetConfig, None, ["id_counts={seven: 4}"])
    with pytest.raises(ValueError, match=r"^EvalConfig\.sets\.0: missing field\(s\) \['split'\]"):
        load_config(EvalConfig, REPO / "configs" / "eval_tiny.yaml", ["sets.0={name: id, table: data/tiny}"])
    # Dotted keys change one entry of a list or mapping and keep the defaults around it.
    cfg = load_config(DemoConfig, None, ["station.object_xy.0=0.7", "station.camera.width=100"])
    assert cfg.station.object_xy == (0.7, 0.0) and cfg.station.camera.width == 100
    assert cfg.station.camera.height == 300 and cfg.station.object == "l_block"
    assert load_config(DatasetConfig, None, ["id_counts.11=5"]).id_counts == {7: 400, 8: 400, 9: 400, 11: 5}


def test_every_shipped_config_round_trips_and_the_table_digests_hold():
    """to_dict -> from_dict gives the same config; the committed tables' digests are the configs'."""
    for path in CONFIGS:
        prefix = path.stem.split("_")[0]
        cls = {"train": TrainConfig, "eval": EvalConfig, "demo": DemoConfig}.get(prefix, DatasetConfig)
        cfg = load_config(cls, path)
        assert from_dict(cls, json.loads(json.dumps(to_dict(cfg)))) == cfg, path.name
    for name in ("tiny", "blocks", "ycb", "shapes_tiny", "shapes"):
        header = json.loads((REPO / "data" / name / "ground_truth.json").read_text())   # objects follow the header
        assert load_config(DatasetConfig, REPO / "configs" / f"{name}.yaml").digest() == header["config_digest"]
        assert from_dict(DatasetConfig, header["config"]).digest() == header["config_digest"]


# ---------------------------------------------------------------- one-line errors (issue 35)
def test_malformed_yaml_names_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsets: [{name: id, table: data/tiny\nworkers: 1\n")
    with pytest.raises(ValueError) as err:
        load_config(EvalConfig, bad)
    message = str(err.value)
    assert message.startswith(f"{bad}:3:") and "invalid YAML" in message and "from line 2" in message
    assert "<unicode string>" not in message and "\n" not in message
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=f"^{listed}: expected a mapping of config keys, got list"):
        load_config(EvalConfig, listed)


def test_malformed_override_names_the_key():
    with pytest.raises(ValueError, match=r"^--set tilts_deg: invalid YAML value '\[5, 10' \(while parsing a flow"):
        load_config(DatasetConfig, None, ["tilts_deg=[5, 10"])
    with pytest.raises(ValueError, match=r"^--set name\.x: name is 'tiny_vmf', which has no entry 'x'"):
        load_config(TrainConfig, None, ["name.x=1"])


def test_dotted_keys_index_lists():
    tiny = REPO / "configs" / "eval_tiny.yaml"
    cfg = load_config(EvalConfig, tiny, ["sets.0.table=x", "sets.1.split=test", "ks.4=6"])
    assert [(s.name, s.table, s.split) for s in cfg.sets] == [("id", "x", "test"), ("ood", "data/tiny", "test")]
    assert cfg.ks == (1, 2, 3, 4, 6)   # ks is not in the file: the index goes into the default
    with pytest.raises(ValueError, match=r"^--set sets\.2\.table: sets is a list of 2, so '2' must be an index 0\.\.1"):
        load_config(EvalConfig, tiny, ["sets.2.table=x"])
    with pytest.raises(ValueError, match=r"^--set sets\.id\.table: sets is a list of 2, so 'id' must be an index"):
        load_config(EvalConfig, tiny, ["sets.id.table=x"])
    # YAML anchors share one list (eval_blocks' *vmf_seeds): an override changes one method only.
    blocks = load_config(EvalConfig, REPO / "configs" / "eval_blocks.yaml", ["methods.6.checkpoints.0=mine.pt"])
    assert blocks.methods[6].name == "vmf" and blocks.methods[6].checkpoints[0] == "mine.pt"
    assert blocks.methods[7].name == "vmf_hull" and blocks.methods[7].checkpoints[0] == "fliptosee/weights/vmf_blocks.pt"


def test_cli_errors_are_one_line_naming_file_or_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [x\n")
    for argv, expected in (
            (["--config", str(bad)], f"fliptosee: error: {bad}:2:1: invalid YAML"),
            (["--config", "configs/eval_tiny.yaml", "--set", "sets.9.table=x"],
             "fliptosee: error: --set sets.9.table: sets is a list of 2"),
            (["--config", "configs/eval_tiny.yaml", "--set", "workers=[1"], "fliptosee: error: --set workers: invalid YAML")):
        assert cli_main(["evaluate", *argv, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(expected) and err.count("\n") == 1, err


# ---------------------------------------------------------------- paths (issue 35)
def test_input_paths_resolve_against_the_config_file_then_its_repository(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / "configs").mkdir(parents=True)
    (repo / "pyproject.toml").write_text("")
    for d in ("data/t", "configs/local", "weights"):
        (repo / d).mkdir(parents=True, exist_ok=True)
    (repo / "weights" / "a.pt").write_text("")
    (repo / "configs" / "train.yaml").write_text("data: data/t\nout_dir: runs\ncache_dir: cache\n")
    (repo / "configs" / "local.yaml").write_text("data: local\n")
    (repo / "configs" / "missing.yaml").write_text("data: data/none\n")
    (repo / "configs" / "eval.yaml").write_text(
        "sets: [{name: id, table: data/t, split: test}]\n"
        "methods: [{name: m, checkpoints: &w [weights/a.pt, /abs/b.pt]}, {name: n, checkpoints: *w}]\n"
        "results_dir: results\ncache_dir: cache\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    train = load_config(TrainConfig, repo / "configs" / "train.yaml")
    assert train.data == str(repo / "data" / "t")                       # the repository root
    assert (train.out_dir, train.cache_dir) == ("runs", "cache")        # outputs stay cwd-relative
    assert load_config(TrainConfig, repo / "configs" / "local.yaml").data == str(repo / "configs" / "local")
    assert load_config(TrainConfig, repo / "configs" / "missing.yaml").data == str(repo / "data" / "none")
    assert load_config(TrainConfig, repo / "configs" / "train.yaml", ["data=mine"]).data == "mine"   # --set: cwd
    assert load_config(TrainConfig, None, ["data=data/t"]).data == "data/t"
    ev = load_config(EvalConfig, repo / "configs" / "eval.yaml")
    assert ev.sets[0].table == str(repo / "data" / "t") and ev.results_dir == "results"
    assert ev.methods[0].checkpoints == ev.methods[1].checkpoints == (str(repo / "weights" / "a.pt"), "/abs/b.pt")
    # Outside any repository: the file's folder.
    (tmp_path / "solo.yaml").write_text("data: tables/x\n")
    assert load_config(TrainConfig, tmp_path / "solo.yaml").data == str(tmp_path / "tables" / "x")
    # Inside the working directory a resolved path stays relative.
    monkeypatch.chdir(repo)
    assert load_config(TrainConfig, "configs/train.yaml").data == "data/t"


def test_shipped_configs_load_as_written_from_the_repository_root(monkeypatch):
    monkeypatch.chdir(REPO)
    for path in CONFIGS:
        prefix = path.stem.split("_")[0]
        cls = {"train": TrainConfig, "eval": EvalConfig, "demo": DemoConfig}.get(prefix, DatasetConfig)
        assert load_config(cls, path) == from_dict(cls, yaml.safe_load(path.read_text())), path.name


def test_cli_evaluate_from_another_directory_reads_the_repository_and_writes_here(tmp_path):
    """``fliptosee evaluate --config <repo>/configs/eval_tiny.yaml`` from a tmp cwd: the tiny table comes
    from the repository, results and the verification cache go under the cwd."""
    cmd = [sys.executable, "-m", "fliptosee.cli", "evaluate", "--config", str(REPO / "configs" / "eval_tiny.yaml"),
           "--quiet", "--set", "max_objects=1", "workers=1", "methods=[{name: flip}]", "ks=[1]"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "cache" / "eval_tiny" / "ood__flip.json").read_text())
    assert result["table"] == str(REPO / "data" / "tiny") and result["n_objects"] == 1
    assert (tmp_path / "cache" / "verify").is_dir()
