"""Torch dataset of (object, placement, view) samples from a ground-truth table.

A sample is one partial view of an object resting in placement i, with the
support normals of its alternative placements j != i as targets (see
:meth:`fliptosee.data.table.ObjectRecord.placement`).

Frames.  ``points`` and ``targets`` of an item share one observation frame.  In
eval mode it is C of :mod:`fliptosee.data.views`.  In train mode it is A, the
copy of C yawed about +z by the augmentation rotation R_AC (``views.augment``);
A is world-aligned in z like C, so every target is still the normal that must
point along gravity, expressed in the frame of the points.

Randomness.  Every item draws from its own generator, so an item depends only
on (seed, object, placement, view) in eval mode and on (seed, epoch, index)
in train mode, never on worker count or order (in train mode ``index`` counts
the items of the selected splits, so it moves with that selection):

- eval: ``SeedSequence([seed, object_index, placement, view])`` seeds the
  downsampling; the views are the fixed ``views.EVAL_VIEWS``.
- train: ``SeedSequence([seed, epoch, index])`` picks one of the ``N_VIEWS``
  views, downsamples the render, then yaws and jitters it (``views.augment``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from fliptosee.data.table import GroundTruthTable
from fliptosee.data.views import EVAL_VIEWS, N_VIEWS, Observation, augment, observe
from fliptosee.geometry.objects import RigidObject

MODES = ("train", "eval")


@dataclass(frozen=True)
class PlacementEntry:
    """One usable placement, with its targets already cut to ``max_targets``."""

    object_index: int           # index into table.objects
    placement: int              # placement (mode) index i
    R_WO: np.ndarray            # (3, 3)
    targets_C: np.ndarray       # (T', 3), T' <= max_targets, most frequent modes first
    robustness: np.ndarray      # (T',)
    target_modes: np.ndarray    # (T',) mode index j of each target


@dataclass(frozen=True)
class Draw:
    """Everything behind one item, before padding and conversion to torch.

    Attributes:
        object_index, placement, view: which sample (object_index indexes ``table.objects``).
        observation: the un-augmented render; ``observation.points_C`` is (N, 3) in C.
        targets_C: (T', 3) un-augmented target normals in C.  robustness, target_modes: (T',).
        points_A: (N, 3) item points in A (train: yawed and jittered; eval: A = C, a copy).
        targets_A: (T', 3) item targets in A (R_AC applied, never jittered).
    """

    object_index: int
    placement: int
    view: int
    observation: Observation
    targets_C: np.ndarray
    robustness: np.ndarray
    target_modes: np.ndarray
    points_A: np.ndarray
    targets_A: np.ndarray


class PlacementDataset(Dataset):
    """Partial views of resting objects with padded alternative support normals.

    Only objects with ``record.kept`` are used (this drops filtered-out YCB
    objects), and placements without alternatives (T = 0) are skipped.  If an
    object has T > ``max_targets`` alternatives, the ``max_targets`` most
    frequent target modes (by drop frequency) are kept.  The default 14 is the
    paper's M and the 95th percentile of T over the placements of ``data/blocks``
    (max 22: 33 of its 1 260 objects lose their rarest alternatives); kept YCB
    objects have at most 7, ``data/tiny`` at most 11.

    Item (dict; torch's default collate stacks it):
        points: float32 (N, 3) in the item frame (C in eval mode, A in train mode).
        targets: float32 (max_targets, 3) unit normals in the same frame; rows past T' are 0.
        target_mask: bool (max_targets,), True for the first T' rows.
        robustness: float32 (max_targets,), 0 where masked.
        object_index: int (into ``table.objects``).  placement: int.  view: int in [0, N_VIEWS).

    Length: eval mode, 4 x placements (every view of ``EVAL_VIEWS``); train mode,
    one sample per placement per epoch.  In train mode call :meth:`set_epoch`
    before each epoch to draw new views and augmentations.
    """

    def __init__(self, table: GroundTruthTable, splits: Sequence[str] | str, mode: str = "train",
                 n_points: int = 1024, seed: int = 0, jitter_sigma: float = 0.01,
                 ycb_dir: str | Path | None = None, max_targets: int = 14):
        splits = (splits,) if isinstance(splits, str) else tuple(splits)
        valid = sorted(table.splits())
        bad = [s for s in splits if s not in valid]
        if bad or not splits:
            raise ValueError(f"splits {list(splits)!r}: unknown {bad!r}; valid splits are {valid}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        for name, value in (("n_points", n_points), ("max_targets", max_targets)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be an integer >= 0 (SeedSequence entropy), got {seed!r}")
        if not jitter_sigma >= 0:
            raise ValueError(f"jitter_sigma must be >= 0, got {jitter_sigma!r}")
        self.table, self.splits, self.mode = table, splits, mode
        self.n_points, self.seed, self.jitter_sigma = int(n_points), int(seed), float(jitter_sigma)
        self.ycb_dir, self.max_targets = ycb_dir, int(max_targets)
        self.epoch = 0
        self._objects: dict[str, RigidObject] = {}

        self.entries: list[PlacementEntry] = []
        for k, record in enumerate(table.objects):
            if record.split not in splits or not record.kept:
                continue
            frequencies = record.frequencies
            for p in record.placements():
                if len(p.targets_C) == 0:
                    continue
                # Stable sort: ties keep the table's order (modes are stored by count).
                keep = np.argsort(-frequencies[p.target_modes], kind="stable")[: self.max_targets]
                self.entries.append(PlacementEntry(k, p.index, p.R_WO, p.targets_C[keep],
                                           p.robustness[keep], p.target_modes[keep]))
        per_entry = EVAL_VIEWS if mode == "eval" else (None,)
        self.samples: list[tuple[int, int | None]] = [(e, v) for e in range(len(self.entries)) for v in per_entry]

    def set_epoch(self, epoch: int) -> None:
        """Select the train-mode randomness of epoch ``epoch`` (>= 0); no effect in eval mode.

        With DataLoader workers call it before iterating (each epoch's iterator
        copies the dataset into fresh workers); with ``persistent_workers=True``
        the workers keep the epoch they started with.
        """
        if int(epoch) != epoch or epoch < 0:
            raise ValueError(f"epoch must be an integer >= 0, got {epoch!r}")
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def rigid_object(self, object_index: int) -> RigidObject:
        """The (cached) geometry of ``table.objects[object_index]``."""
        object_id = self.table.objects[object_index].id
        if object_id not in self._objects:
            self._objects[object_id] = self.table.rigid_object(object_id, self.ycb_dir)
        return self._objects[object_id]

    def draw(self, index: int) -> Draw:
        """Render (and in train mode augment) sample ``index``; :meth:`__getitem__` pads this."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        e, view = self.samples[index]
        entry = self.entries[e]
        if self.mode == "eval":
            rng = np.random.default_rng(np.random.SeedSequence(
                [self.seed, entry.object_index, entry.placement, view]))
        else:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, index]))
            view = int(rng.integers(N_VIEWS))
        obs = observe(self.rigid_object(entry.object_index), entry.R_WO, view, self.n_points, rng)
        if self.mode == "eval":
            points_A, targets_A = obs.points_C.copy(), entry.targets_C.copy()
        else:
            points_A, targets_A = augment(obs.points_C, entry.targets_C, rng, self.jitter_sigma, rotate=True)
        return Draw(entry.object_index, entry.placement, int(view), obs, entry.targets_C,
                    entry.robustness, entry.target_modes, points_A, targets_A)

    def __getitem__(self, index: int) -> dict:
        d = self.draw(index)
        t = len(d.targets_A)
        targets = np.zeros((self.max_targets, 3), dtype=np.float32)
        targets[:t] = d.targets_A
        robustness = np.zeros(self.max_targets, dtype=np.float32)
        robustness[:t] = d.robustness
        return {"points": torch.from_numpy(d.points_A.astype(np.float32)),
                "targets": torch.from_numpy(targets),
                "target_mask": torch.arange(self.max_targets) < t,
                "robustness": torch.from_numpy(robustness),
                "object_index": d.object_index, "placement": d.placement, "view": d.view}
