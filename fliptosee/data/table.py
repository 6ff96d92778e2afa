"""The ground-truth table: schema, atomic I/O and the loader API.

File ``<out_dir>/ground_truth.json`` (schema ``fliptosee.ground_truth/1``)::

    {"schema": "fliptosee.ground_truth/1",
     "dataset": "blocks", "config_digest": "...", "config": {...DatasetConfig...},
     "objects": [                                   # one object per line
       {"id": "b7_0003", "kind": "polycube" | "ycb" | "shape", "split": "train|val|test|ood|ycb",
        "voxels": [[i, j, k], ...] | null,          # polycubes: integer voxel lattice
        "source", "family", "params": {...},        # shapes only: geometry.shapes.shape_object's spec
        "mass": kg,
        "drops": {"n": int, "settled": int, "mean_settle_time": s},
        "modes": [{"normal_O": [x, y, z],           # support normal in object frame O
                   "count": int, "frequency": float, # share of settled drops
                   "robustness": float,             # share of 16 tilt trials that return
                   "analytic_face": int,            # index into analytic_faces, -1: none
                   "support_area_fraction": float | null}, ...],   # sorted by count; the matched
                                                    # analytic face's area / all contact-hull faces' area
        "analytic_faces": [{"normal_O", "probability", "margin", "area", "mode"}, ...],
        "disagreements": {"modes_without_face": [...], "faces_without_mode": [...]},
        "ycb_filter": {"keep": bool, "major_modes": [...], "coverage": float,  # ycb only
                       "support_area_fraction": [...]}   # per mode, its support polygon / the
                                                    # full mesh hull's area (not the field above)
       }, ...]}

Frame O of a polycube: voxel lattice times the edge length, shifted to the
centre of mass.  Frame O of a YCB object: the scan frame shifted to the
centre of mass.  Placement i of an object is its mode i; its observation
frame C is world-aligned with the object at rest on ``normal_O`` (yaw given by
``resting_rotation``).  Timings live in ``timings.json`` so that the table
itself is byte-identical for a given seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import resting_rotation, unit
from fliptosee.geometry.ycb import ycb_object

SCHEMA = "fliptosee.ground_truth/1"
TABLE_NAME = "ground_truth.json"
TIMINGS_NAME = "timings.json"


def dumps_table(header: dict, objects: list[dict]) -> str:
    """Serialise deterministically: sorted keys, one object per line."""
    head = json.dumps(header, sort_keys=True, separators=(",", ":"))
    body = ",\n".join(json.dumps(o, sort_keys=True, separators=(",", ":")) for o in objects)
    return head[:-1] + ',"objects":[\n' + body + "\n]}\n"


@dataclass(frozen=True)
class Placement:
    """One stable placement i of an object and its alternatives (mode-balanced targets).

    Attributes:
        R_WO: (3, 3) canonical resting rotation of placement i.
        targets_C: (T, 3) n_ij = R_i R_j^T g for every other mode j, in frame C of i.
        robustness: (T,) robustness of each target mode.
        target_modes: (T,) mode index j of each target.
    """

    object_id: str
    index: int
    R_WO: np.ndarray
    targets_C: np.ndarray
    robustness: np.ndarray
    target_modes: np.ndarray


@dataclass(frozen=True)
class ObjectRecord:
    """Read-only view of one object's entry."""

    raw: dict

    @property
    def id(self) -> str:
        return self.raw["id"]

    @property
    def split(self) -> str:
        return self.raw["split"]

    @property
    def kind(self) -> str:
        return self.raw["kind"]

    @property
    def modes_O(self) -> np.ndarray:
        """(M, 3) unit support normals of the drop modes in O (re-normalised: stored to 6 decimals)."""
        return unit(np.array([m["normal_O"] for m in self.raw["modes"]], dtype=float).reshape(-1, 3))

    @property
    def frequencies(self) -> np.ndarray:
        return np.array([m["frequency"] for m in self.raw["modes"]])

    @property
    def robustness(self) -> np.ndarray:
        return np.array([m["robustness"] for m in self.raw["modes"]])

    @property
    def voxels(self) -> np.ndarray | None:
        v = self.raw.get("voxels")
        return None if v is None else np.array(v, dtype=int)

    def placement(self, i: int) -> Placement:
        """Placement i (mode i) with its mode-balanced alternative support normals."""
        modes = self.modes_O
        if not 0 <= i < len(modes):
            raise IndexError(f"{self.id}: placement {i} out of range (object has {len(modes)} modes)")
        R_i = resting_rotation(modes[i])
        others = np.array([j for j in range(len(modes)) if j != i], dtype=int)
        targets_C = (R_i @ modes[others].T).T if len(others) else np.zeros((0, 3))
        return Placement(self.id, i, R_i, targets_C, self.robustness[others], others)

    def placements(self) -> list[Placement]:
        return [self.placement(i) for i in range(len(self.raw["modes"]))]

    @property
    def kept(self) -> bool:
        """False only for YCB objects that the filter rejected (see ``ycb_filter``)."""
        return self.raw.get("ycb_filter", {"keep": True})["keep"]


def build_object(spec: dict, config: dict, ycb_dir: str | Path | None = None) -> RigidObject:
    """The :class:`RigidObject` of a table entry (or generation spec) under a dataset config dict."""
    if spec["kind"] == "polycube":
        return polycube_object(np.array(spec["voxels"]), config["voxel_edge"], config["density"], spec["id"])
    if spec["kind"] == "shape":
        from fliptosee.geometry.shapes import shape_object

        return shape_object(spec, spec["id"])
    if spec["kind"] == "ycb":
        return ycb_object(spec["id"], ycb_dir if ycb_dir is not None else config.get("ycb_dir"),
                          density=config["density"])
    raise ValueError(f"{spec['id']}: unknown object kind {spec['kind']!r}")


class GroundTruthTable:
    """A loaded ground-truth table.  ``GroundTruthTable.load("data/blocks")``."""

    def __init__(self, header: dict, objects: list[dict]):
        self.header = header
        self.objects = [ObjectRecord(o) for o in objects]
        self._by_id = {o.id: o for o in self.objects}

    @classmethod
    def load(cls, path: str | Path) -> "GroundTruthTable":
        """Load from a dataset directory or a ``ground_truth.json`` file."""
        path = Path(path)
        if path.is_dir():
            path = path / TABLE_NAME
        if not path.is_file():
            raise FileNotFoundError(f"no ground-truth table at {path}; run `fliptosee dataset generate` first")
        data = json.loads(path.read_text())
        if data.get("schema") != SCHEMA:
            raise ValueError(f"{path}: schema {data.get('schema')!r}, expected {SCHEMA!r}")
        objects = data.pop("objects")
        return cls(data, objects)

    @property
    def config(self) -> dict:
        return self.header["config"]

    def __getitem__(self, object_id: str) -> ObjectRecord:
        return self._by_id[object_id]

    def rigid_object(self, object_id: str, ycb_dir: str | Path | None = None) -> RigidObject:
        """Rebuild an object's geometry and mass properties exactly as generated."""
        return build_object(self[object_id].raw, self.config, ycb_dir)

    def __len__(self) -> int:
        return len(self.objects)

    def split(self, name: str) -> list[ObjectRecord]:
        """Objects of one split (``train``, ``val``, ``test``, ``ood`` or ``ycb``)."""
        return [o for o in self.objects if o.split == name]

    def splits(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for o in self.objects:
            out[o.split] = out.get(o.split, 0) + 1
        return out
