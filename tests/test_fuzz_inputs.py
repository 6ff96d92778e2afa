"""Seeded fuzz of what users hand us: every bad input is one line naming it, or a correct result.

Three front doors: the config loader (every field of every stage's config, given values of
the wrong type, shape or range through ``--set``), ``PlacementPrior.propose`` (arrays of
wrong shapes, dtypes and values) and ``fliptosee predict`` (truncated, garbled and
mistyped cloud files; checkpoints with keys missing).  Each case must either fail as a user
error (a ValueError or OSError whose message is one line naming the key or the file; the
CLI's exit code 2) or give a result that is right by construction.  Anything else (another
exception, a traceback, a NaN normal) fails the test.  The seeds fix the cases, so a
failure replays exactly.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path

import numpy as np
import pytest
import torch

from fliptosee.cli import main
from fliptosee.config import DatasetConfig, TrainConfig, load_config
from fliptosee.eval.config import EvalConfig
from fliptosee.robot.config import DemoConfig

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_PLY = ROOT / "fliptosee" / "examples" / "block_view.ply"

# --set values of every kind: scalars of each type, lists, mappings, null, malformed YAML.
RAW_VALUES = ["5", "-3", "0", "2.5", "-1e9", ".nan", ".inf", "abc", "''", "true", "null", "[]", "[1, 2]",
              "[a, b, c]", "[1.5, 2.5, 3.5]", "{a: 1}", "{7: 3}", "[[1, 2]]", "[1,", "{a: [", "'unclosed"]


def _fields(cls, prefix: str = "") -> list[tuple[str, object]]:
    """(dotted key, type hint) of every leaf field of a config dataclass, nested ones included."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            out += _fields(hint, f"{prefix}{f.name}.")
        else:
            out.append((f"{prefix}{f.name}", hint))
    return out


def _conforms(value, hint) -> bool:
    """Whether a built config value has its field's type (an independent twin of the loader's check)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, float)
    if hint is str:
        return isinstance(value, str)
    if dataclasses.is_dataclass(hint):
        return isinstance(value, hint)
    if origin is tuple or hint is tuple:
        if not isinstance(value, tuple):
            return False
        if not args:
            return True
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(v, args[0]) for v in value)
        return len(value) == len(args) and all(_conforms(v, a) for v, a in zip(value, args))
    if origin is dict or hint is dict:
        return isinstance(value, dict) and (not args or all(
            _conforms(k, args[0]) and _conforms(v, args[1]) for k, v in value.items()))
    raise AssertionError(f"the fuzz twin does not know the hint {hint!r}")


def _get(cfg, dotted: str):
    for key in dotted.split("."):
        cfg = getattr(cfg, key)
    return cfg


def _one_line_naming(exc: BaseException, *names: str) -> None:
    text = str(exc)
    assert "\n" not in text.strip(), f"not one line: {text!r}"
    assert any(n in text for n in names), f"{text!r} names none of {names}"


CONFIGS = [(DatasetConfig, None), (TrainConfig, None), (DemoConfig, None),
           (EvalConfig, ROOT / "configs" / "eval_tiny.yaml")]


@pytest.mark.parametrize("cls,path", CONFIGS, ids=lambda c: getattr(c, "__name__", ""))
def test_every_config_field_refuses_or_types_every_value(cls, path):
    """Every leaf field, every kind of value (plus seeded random numbers): a ValueError naming the
    field, or a config whose value has the field's type."""
    rng = np.random.default_rng([35, len(cls.__name__)])
    fields = _fields(cls)
    assert len(fields) > 10
    refused = accepted = 0
    for key, hint in fields:
        raws = RAW_VALUES + [repr(float(x)) for x in rng.normal(0, 100, 2)] + [str(int(x)) for x in rng.integers(-9, 99, 2)]
        for raw in raws:
            try:
                cfg = load_config(cls, path, [f"{key}={raw}"])
            except ValueError as exc:
                _one_line_naming(exc, key, key.rsplit(".", 1)[-1])
                refused += 1
            else:
                assert _conforms(_get(cfg, key), hint), (key, raw, _get(cfg, key))
                accepted += 1
    assert refused > accepted > 0   # most of these are wrong for most fields; some are right


def test_malformed_override_syntax_is_one_line():
    for item in ("noequals", "=5", "a..b=1", "sets.x.table=d", "sets.99.table=d", "name.x=1"):
        with pytest.raises(ValueError) as info:
            load_config(EvalConfig, ROOT / "configs" / "eval_tiny.yaml", [item])
        assert "\n" not in str(info.value).strip()


def test_cli_config_errors_exit_2_with_one_line(tmp_path, capsys):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("name: [unclosed\n")
    cases = [["dataset", "generate", "--config", str(bad_yaml)],
             ["dataset", "generate", "--config", str(ROOT / "configs" / "tiny.yaml"), "--set", "tilts_deg=5"],
             ["dataset", "generate", "--config", str(ROOT / "configs" / "tiny.yaml"), "--set", "ycb_ids=003_x"],
             ["train", "--config", str(ROOT / "configs" / "train_tiny.yaml"), "--set", "npoint=7"],
             ["demo", "--set", "station.object_xy=0.5"],
             ["evaluate", "--config", str(ROOT / "configs" / "eval_tiny.yaml"), "--set", "sets.0.table=[1"]]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("fliptosee: error: "), (argv, err)


# ------------------------------------------------------------------ clouds and checkpoints
def _bad_cloud_files(folder: Path, rng: np.random.Generator) -> list[Path]:
    """Seeded malformed cloud files: truncated, garbled, mistyped, misshapen, non-finite."""
    ply = EXAMPLE_PLY.read_bytes()
    files = {}
    for cut in sorted(rng.integers(1, len(ply) - 1, 6)):
        files[f"cut{cut}.ply"] = ply[:cut]
    for suffix in (".ply", ".pcd", ".npy", ".xyz"):
        files[f"garbage{suffix}"] = rng.integers(0, 256, 600, dtype=np.uint8).tobytes()
        files[f"empty{suffix}"] = b""
    files["header_only.ply"] = ply[:ply.index(b"end_header") + len(b"end_header\n")]
    files["short_line.xyz"] = b"0 0 0\n1 1\n"
    files["words.xyz"] = b"a b c\n" * 50
    files["cloud.txt"] = b"0 0 0\n"
    arrays = {"ints.npy": rng.integers(0, 9, (200, 3)), "bools.npy": rng.random((200, 3)) > 0.5,
              "complex.npy": rng.random((200, 3)) + 1j, "flat.npy": rng.random(600), "two.npy": rng.random((200, 2)),
              "deep.npy": rng.random((200, 3, 1)), "none.npy": np.zeros((0, 3)), "few.npy": rng.random((10, 3)),
              "nan.npy": np.full((200, 3), np.nan), "inf.npy": np.full((200, 3), np.inf),
              "point.npy": np.ones((200, 3)), "strings.npy": np.array([["a", "b", "c"]] * 50)}
    for name, a in arrays.items():
        with open(folder / name, "wb") as f:
            np.save(f, a)
    with open(folder / "object.npy", "wb") as f:
        np.save(f, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)
    (folder / "a_folder.ply").mkdir()
    return sorted(folder.iterdir()) + [folder / "missing.npy"]


def _good_cloud_files(folder: Path, rng: np.random.Generator) -> list[Path]:
    """Clouds that are fine, if odd: a few NaN rows, float32, many points, metres or millimetres."""
    box = rng.uniform(-1, 1, (1500, 3)) * [0.08, 0.04, 0.02] + [0, 0, 0.02]
    with_nan = box.copy()
    with_nan[rng.choice(len(box), 40, replace=False)] = np.nan
    arrays = {"box.npy": box, "box_f32.npy": box.astype(np.float32), "box_mm.npy": box * 1000,
              "with_nan.npy": with_nan, "dense.npy": np.repeat(box, 20, axis=0)}
    for name, a in arrays.items():
        np.save(folder / name, a)
    np.savetxt(folder / "box.xyz", box)
    return [folder / n for n in [*arrays, "box.xyz"]] + [EXAMPLE_PLY]


def test_predict_on_bad_files_exits_2_naming_each_and_on_good_ones_gives_unit_normals(tiny_checkpoint, tmp_path,
                                                                                      capsys):
    rng = np.random.default_rng(35)
    (tmp_path / "bad").mkdir()
    (tmp_path / "good").mkdir()
    for path in _bad_cloud_files(tmp_path / "bad", rng):
        assert main(["predict", str(path), "--json", "--weights", str(tiny_checkpoint)]) == 2, path
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert out == "" and len(lines) == 1 and lines[0].startswith("fliptosee: error: ") and path.name in lines[0], \
            (path.name, err)
    good = _good_cloud_files(tmp_path / "good", rng)
    assert main(["predict", *map(str, good), "--json", "--weights", str(tiny_checkpoint)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert [json.loads(line)["file"] for line in out] == [str(p) for p in good]   # stdout is JSON only
    for line in out:
        normals = np.array([p["normal"] for p in json.loads(line)["proposals"]])
        assert normals.shape == (5, 3) and np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)


def test_checkpoints_missing_keys_are_named(tiny_checkpoint, tmp_path, capsys):
    ck = torch.load(tiny_checkpoint, map_location="cpu", weights_only=False)
    cloud = tmp_path / "c.npy"
    np.save(cloud, np.random.default_rng(0).uniform(-1, 1, (500, 3)) * [0.08, 0.04, 0.02])
    broken = {"no_model_args": {k: v for k, v in ck.items() if k != "model_args"},
              "no_prior": {**ck, "model_args": {k: v for k, v in ck["model_args"].items() if k != "prior"}},
              "no_state": {k: v for k, v in ck.items() if k != "state_dict"},
              "no_train_config": {k: v for k, v in ck.items() if k != "train_config"},
              "not_a_dict": [1, 2, 3]}
    for name, content in broken.items():
        path = tmp_path / f"{name}.pt"
        torch.save(content, path)
        assert main(["predict", str(cloud), "--json", "--weights", str(path)]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and path.name in err[0], (name, err)
    (tmp_path / "text.pt").write_text("not a checkpoint")
    assert main(["predict", str(cloud), "--weights", str(tmp_path / "text.pt")]) == 2
    assert "text.pt" in capsys.readouterr().err


def test_propose_refuses_or_answers_every_array(tiny_checkpoint):
    from fliptosee.prior import PlacementPrior

    prior = PlacementPrior.load(tiny_checkpoint)
    rng = np.random.default_rng(36)
    cases = [rng.random((300, 3)), rng.random((300, 2)), rng.random(900), rng.random((300, 3, 1)), np.zeros((0, 3)),
             np.full((300, 3), np.nan), np.ones((300, 3)), rng.random((20, 3)), rng.integers(0, 5, (300, 3)),
             rng.random((300, 3)).astype(np.float16), [[0.1, 0.2, 0.3]] * 300, "not a cloud", None,
             np.where(rng.random((300, 1)) < 0.5, np.inf, rng.random((300, 3)))]
    answered = 0
    for points in cases:
        try:
            proposals = prior.propose(points, k=3)
        except ValueError as exc:
            assert "\n" not in str(exc).strip()
        else:
            normals = np.array([p.normal_C for p in proposals])
            assert normals.shape == (3, 3) and np.all(np.isfinite(normals))
            assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)
            answered += 1
    assert 0 < answered < len(cases)
    for kwargs in ({"k": 0}, {"k": 99}, {"ranking": "best"}, {"k": 2.5}):
        with pytest.raises(ValueError):
            prior.propose(cases[0], **kwargs)
