"""Every notebook runs top to bottom on the tiny config, and the committed ones carry full-run outputs."""

from __future__ import annotations

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("ablation_prior", "ablation_ranking", "regrasp_demo", "results")


def test_the_four_notebooks_are_committed_with_full_run_outputs():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)
    for name in NAMES:
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert all(c.execution_count is not None for c in code), f"{name}: not executed top to bottom"
        assert not [o for c in code for o in c.outputs if o.output_type == "error"], f"{name}: error output"
        first = "".join(o.get("text", "") for o in code[0].outputs)
        assert "scale: full" in first, f"{name}: committed outputs are not those of the full run"


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_the_tiny_config(name, monkeypatch):
    monkeypatch.setenv("FLIPTOSEE_NOTEBOOK_SCALE", "tiny")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    # Raises CellExecutionError (with the cell and traceback) on the first failing cell.
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    first = "".join(o.get("text", "") for o in nb.cells[1].outputs)
    assert "scale: tiny" in first
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert images, f"{name}: no figure"
