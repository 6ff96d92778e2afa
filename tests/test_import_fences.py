"""Import fences: the layers import one way, and the light paths load nothing heavy.

Run-time fences are checked in a fresh interpreter, since this test process may already hold
any module; the layer order is checked on the source (every import, module-level and inside
functions).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fliptosee"
HEAVY = ("torch", "pydrake")


def loaded(modules: list[str], watch: tuple[str, ...] = HEAVY) -> dict:
    code = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"print(json.dumps({{h: h in sys.modules for h in {list(watch)!r}}}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_geometry_and_config_are_light():
    modules = ["fliptosee.geometry.polycubes", "fliptosee.geometry.stable_faces", "fliptosee.geometry.modes",
               "fliptosee.geometry.objects", "fliptosee.geometry.rotations", "fliptosee.geometry.ycb",
               "fliptosee.geometry.clouds", "fliptosee.geometry.cloud_files", "fliptosee.config"]
    assert loaded(modules) == {h: False for h in HEAVY}


def test_cloud_preparation_and_files_are_numpy_only():
    """The one home of cloud preparation and the file readers load numpy and nothing else heavy."""
    watch = ("torch", "pydrake", "open3d", "scipy", "trimesh", "fliptosee.data")
    assert loaded(["fliptosee.geometry.clouds", "fliptosee.geometry.cloud_files"], watch) == {h: False for h in watch}


def test_table_and_generation_driver_do_not_load_drake():
    # generate.py imports pydrake only inside its workers, so the driver and the table
    # loader stay light; the CLI imports each stage lazily.
    modules = ["fliptosee.data.table", "fliptosee.data.generate", "fliptosee.cli"]
    assert loaded(modules) == {h: False for h in HEAVY}


INFERENCE_NEVER = ("open3d", "fliptosee.data", "fliptosee.models.train", "scipy", "trimesh", "pydrake")


def test_the_prior_loads_no_training_dataset_or_open3d():
    assert loaded(["fliptosee.prior"], INFERENCE_NEVER) == {m: False for m in INFERENCE_NEVER}


def test_a_npy_prediction_loads_no_training_dataset_or_open3d(tiny_checkpoint, tmp_path):
    """``fliptosee predict x.npy --json`` end to end, in its own process: what it loaded."""
    cloud = tmp_path / "x.npy"
    np.save(cloud, np.random.default_rng(0).uniform(-1, 1, (500, 3)) * [0.05, 0.03, 0.02])
    argv = ["predict", str(cloud), "--json", "--weights", str(tiny_checkpoint)]
    code = ("import json, sys\nfrom fliptosee.cli import main\n"
            f"rc = main({argv!r})\n"
            "prefixes = {m.split('.')[0] for m in sys.modules} | set(sys.modules)\n"
            f"print(json.dumps({{'rc': rc, **{{m: m in prefixes for m in {list(INFERENCE_NEVER)!r}}}}}), file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(proc.stdout)["proposals"]) == 5
    assert json.loads(proc.stderr.strip().splitlines()[-1]) == {"rc": 0, **{m: False for m in INFERENCE_NEVER}}


# The layers, first to last; a module may import its own layer and earlier ones, and eval and
# robot (one layer) not each other.  The first layer also holds the modules every stage shares
# (config, atomic writes, malloc settings, executors).  The package root (``fliptosee``) is the
# lazy facade ``from fliptosee import PlacementPrior``, so it sits with the CLI at the end.
LAYERS = (
    ("geometry", ("fliptosee.geometry", "fliptosee.config", "fliptosee.atomic", "fliptosee.memory",
                  "fliptosee.executors", "fliptosee.named_weights")),
    ("sim", ("fliptosee.sim",)),
    ("data", ("fliptosee.data", "fliptosee.examples")),
    ("models", ("fliptosee.models", "fliptosee.baselines")),
    ("prior", ("fliptosee.prior", "fliptosee.rescoring")),
    ("eval / robot", ("fliptosee.eval", "fliptosee.robot")),
    ("cli", ("fliptosee.cli", "fliptosee")),
)
# Imports that break the order on purpose, with why: none today.
EXCEPTIONS: dict[tuple[str, str], str] = {}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path) -> set[str]:
    """Every fliptosee module ``path`` imports, anywhere in it (``from a import b`` names a.b
    where b is a module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            out |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module
                    for a in node.names}
    return {m for m in out if m == "fliptosee" or m.startswith("fliptosee.")}


def layer(module: str) -> tuple[int, str]:
    matches = [(len(prefix), i, prefix) for i, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes
               if module == prefix or module.startswith(prefix + ".")]
    assert matches, f"{module} is in no layer"
    _, i, prefix = max(matches)
    return i, prefix


def test_every_module_imports_only_its_own_and_earlier_layers():
    wrong = []
    for name, path in MODULES.items():
        here, top = layer(name)
        for other in sorted(imports(path)):
            there, other_top = layer(other)
            siblings = here == there and top != other_top and LAYERS[here][0] == "eval / robot"
            if (there > here or siblings) and (name, other) not in EXCEPTIONS:
                wrong.append(f"{name} ({LAYERS[here][0]}) imports {other} ({LAYERS[there][0]})")
    assert not wrong, "\n".join(wrong)


def test_the_inference_path_imports_no_training_or_dataset_code():
    """Statically, over every import (module-level and inside functions) reachable from the
    prior's modules: no training loop, no dataset code."""
    seen, todo = set(), ["fliptosee.prior", "fliptosee.rescoring", "fliptosee.models.checkpoint",
                         "fliptosee.geometry.clouds", "fliptosee.geometry.cloud_files"]
    while todo:
        m = todo.pop()
        if m not in seen and m in MODULES:
            seen.add(m)
            todo += imports(MODULES[m])
    assert not [m for m in seen if m == "fliptosee.models.train" or m.startswith("fliptosee.data")], sorted(seen)
