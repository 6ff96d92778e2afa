"""The shipped example cloud and the shipped weights: reproducible, and `predict` runs on them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from fliptosee.geometry.cloud_files import read_cloud
from fliptosee.data.table import GroundTruthTable
from fliptosee.examples import EXAMPLE_CLOUD, EXAMPLE_OBJECT, EXAMPLE_PLACEMENT, render_example
from fliptosee.geometry.rotations import angle_between


def test_example_cloud_is_the_rendered_view():
    committed = read_cloud(EXAMPLE_CLOUD)
    assert committed.shape == (1024, 3)
    np.testing.assert_allclose(committed, render_example(), atol=1e-6)   # ASCII PLY keeps 6 digits


def test_predict_with_the_shipped_weights_finds_true_modes():
    """No --weights: the committed vMF prior, on the example view (golden for these weights).

    Measured: ranks 1, 2 and 3 ((0, 0, +1), (+1, 0, 0), (0, -1, 0)) are true alternatives
    (within 1.3 deg); ranks 4 and 5, (0, +1, 0) and (-1, 0, 0), are 44 deg from any: the hidden
    side of the block makes the opposite faces look alike from this camera.
    """
    out = subprocess.run([sys.executable, "-m", "fliptosee.cli", "predict", str(EXAMPLE_CLOUD), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    props = json.loads(out.stdout)["proposals"]
    assert len(props) == 5
    scores = [p["score"] for p in props]
    assert scores == sorted(scores, reverse=True)
    targets_C = GroundTruthTable.load("data/blocks")[EXAMPLE_OBJECT].placement(EXAMPLE_PLACEMENT).targets_C
    hits = [min(angle_between(np.array(p["normal"]), t) for t in targets_C) < np.radians(10) for p in props]
    assert hits == [True, True, True, False, False]
