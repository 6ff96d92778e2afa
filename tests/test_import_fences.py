"""Import fences: the geometry and config layers load without torch or pydrake.

Checked in a fresh interpreter, since this test process may already hold either.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "pydrake")


def loaded_heavy(modules: list[str]) -> dict:
    code = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"print(json.dumps({{h: h in sys.modules for h in {list(HEAVY)!r}}}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_geometry_and_config_are_light():
    modules = ["fliptosee.geometry.polycubes", "fliptosee.geometry.stable_faces", "fliptosee.geometry.modes",
               "fliptosee.geometry.objects", "fliptosee.geometry.rotations", "fliptosee.geometry.ycb",
               "fliptosee.config"]
    assert loaded_heavy(modules) == {h: False for h in HEAVY}


def test_table_and_generation_driver_do_not_load_drake():
    # generate.py imports pydrake only inside its workers, so the driver and the table
    # loader stay light; the CLI imports each stage lazily.
    modules = ["fliptosee.data.table", "fliptosee.data.generate", "fliptosee.cli"]
    assert loaded_heavy(modules) == {h: False for h in HEAVY}
