"""The example cloud and plate shipped for the README and the CLI tests.

``block_view.ply``: Block-ID test polycube ``b7_0026`` (7 voxels, 11 stable modes)
resting in its placement 0 on the table, seen from evaluation camera ``EVAL_VIEWS[0]``:
1024 points in metres, in a world-aligned frame (+z against gravity), *not*
normalised, the way a user's segmented depth cloud would arrive.  Its ground-truth
alternative support normals are ``table["b7_0026"].placement(0).targets_C``.
:func:`render_example` re-renders it; a test checks the committed file against it.

``plate.stl``: a flat plate for the station, a 32-sided disc 18 cm across and 2 cm thick, in
metres (:func:`write_plate` wrote it).  No grasp from any side turns it over in the middle of
the table; the demo slides it to the table edge and pinches the overhang
(``fliptosee demo --set station.object=<its path>``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

EXAMPLE_CLOUD = Path(__file__).with_name("block_view.ply")
EXAMPLE_OBJECT, EXAMPLE_PLACEMENT, EXAMPLE_SEED = "b7_0026", 0, 0
EXAMPLE_PLATE = Path(__file__).with_name("plate.stl")


def render_example(table_dir: str | Path = "data/blocks") -> np.ndarray:
    """(1024, 3) points in metres of the example view, re-rendered from the ground-truth table."""
    from fliptosee.data.table import GroundTruthTable
    from fliptosee.data.views import EVAL_VIEWS, observe

    table = GroundTruthTable.load(table_dir)
    obj = table.rigid_object(EXAMPLE_OBJECT)
    R_WO = table[EXAMPLE_OBJECT].placement(EXAMPLE_PLACEMENT).R_WO
    obs = observe(obj, R_WO, EVAL_VIEWS[0], 1024, np.random.default_rng(EXAMPLE_SEED))
    return obs.points_C * obs.scale + obs.centroid_W


def write_example(path: str | Path = EXAMPLE_CLOUD, table_dir: str | Path = "data/blocks") -> Path:
    """Write :func:`render_example` as an ASCII PLY (what was committed)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(render_example(table_dir)))
    o3d.io.write_point_cloud(str(path), cloud, write_ascii=True)
    return Path(path)


def write_plate(path: str | Path = EXAMPLE_PLATE) -> Path:
    """Write the example plate (binary STL; what was committed)."""
    import trimesh

    trimesh.creation.cylinder(radius=0.09, height=0.02, sections=32).export(path)
    return Path(path)
