"""The Success@k / Recall@k figures: one colour and one marker per method, the paper's values
as hollow markers, and a legend that covers no curve."""

from pathlib import Path

import pytest

from fliptosee.config import load_config
from fliptosee.eval.config import EvalConfig
from fliptosee.eval.report import (
    CURVE_STYLES,
    FLIPTOSEE,
    LABELS,
    PAPER,
    _table_one_rows,
    curve_styles,
    curves_figure,
)

REPO = Path(__file__).resolve().parents[1]
EVAL_CONFIGS = sorted((REPO / "configs").glob("eval_*.yaml"))


def _table_one_rows_of(config_path: Path) -> list[str]:
    """The Table I rows (hence the curves) that a run of this eval config draws."""
    config = load_config(EvalConfig, config_path)
    results = {("id", vid): {"ranking": ranking} for m in config.methods for vid, ranking, _ in m.variants()}
    return [v for v in _table_one_rows(results) if ("id", v) in results]


def _results(rows: list[str], set_name: str = "id") -> dict:
    """Result documents for ``rows`` with made-up curves (row i at 10 i + k %)."""
    ks = [1, 2, 3, 4, 5]
    curve = {v: {"mean": [(10 * i + k) / 100 for k in ks], "std": [0.01] * 5} for i, v in enumerate(rows)}
    return {(set_name, v): {"k": ks, "success": curve[v], "recall": curve[v], "ranking": "density", "label": v,
                            "n_objects": 4, "n_objects_in_split": 4, "table": "data/blocks", "split": "test"}
            for v in rows}


@pytest.mark.parametrize("config_path", EVAL_CONFIGS, ids=lambda p: p.stem)
def test_every_method_of_the_eval_configs_has_its_own_colour_and_its_own_marker(config_path):
    rows = _table_one_rows_of(config_path)
    assert rows and set(rows) <= set(CURVE_STYLES)          # each drawn row has a chosen style
    styles = curve_styles(rows)
    colours, markers = zip(*styles.values())
    assert len(set(colours)) == len(rows), styles           # CHSA and the mirror average shared a blue
    assert len(set(markers)) == len(rows), styles


def test_the_blocks_config_draws_the_thirteen_table_one_rows():
    rows = _table_one_rows_of(REPO / "configs" / "eval_blocks.yaml")
    assert len(rows) == 13 and rows[0] == "chsa" and rows[-2:] == ["flip", "random"]


def test_other_methods_get_styles_no_known_row_has():
    rows = [*CURVE_STYLES, "new_a", "new_b", "new_c"]
    styles = curve_styles(rows)
    assert len(set(styles.values())) == len(rows)
    assert styles["new_a"] not in CURVE_STYLES.values()


def test_curves_figure_draws_each_style_marks_the_paper_values_and_keeps_the_legend_beside_the_panels():
    rows = list(CURVE_STYLES)
    fig = curves_figure(_results(rows), "id")
    fig.draw_without_rendering()
    success_ax, recall_ax, legend_ax = fig.axes
    for ax in (success_ax, recall_ax):
        assert ax.get_legend() is None
        filled = [(line.get_color(), line.get_marker()) for line in ax.get_lines()
                  if line.get_marker() not in ("None", "", "_") and line.get_markerfacecolor() != "none"]
        assert sorted(filled) == sorted(CURVE_STYLES.values())
    # The paper's values: hollow markers in the row's colour and shape, where PAPER gives them.
    hollow = {(ax_name, line.get_color(), line.get_marker(), *map(float, xy))
              for ax_name, ax in (("success", success_ax), ("recall", recall_ax))
              for line in ax.get_lines() if line.get_markerfacecolor() == "none" for xy in line.get_xydata()}
    expected = {(key[2].split("@")[0], *CURVE_STYLES[key[0]], float(key[2].split("@")[1]), value)
                for key, value in PAPER.items() if key[1] == "id" and not key[2].startswith("checks")}
    assert hollow == expected
    assert ("recall", *CURVE_STYLES[FLIPTOSEE], 5.0, 52.18) in hollow and len(hollow) == 3
    legend = legend_ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[labels.index(LABELS[FLIPTOSEE]) + 1] == f"{LABELS[FLIPTOSEE]}: paper"
    assert f"{LABELS['vmf']}: paper" in labels and len(labels) == len(rows) + 2
    box = legend.get_window_extent()
    assert not legend_ax.axison
    assert not any(box.overlaps(ax.get_window_extent()) for ax in (success_ax, recall_ax))
