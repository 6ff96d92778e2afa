"""Pre-rendered view caches for training: render once, then train at encoder speed.

Rendering a view costs ~10-20 ms, far more than a lite encoder step per
sample, so training reads clouds from a cache built here and only applies the
cheap augmentations (yaw about gravity, jitter) on the fly.  Views are drawn
per placement from ``SeedSequence([seed, object_index, placement])`` and each
render is seeded by ``SeedSequence([seed, object_index, placement, view])``,
the same seed :class:`~fliptosee.data.dataset.PlacementDataset` uses in eval
mode, so an eval cache holds exactly the eval dataset's clouds.

The cache is a plain ``.npz`` outside git (``cache/`` by default), named by
the table digest, every setting that changes its content and the renderer's
constants (:data:`~fliptosee.data.views.RENDER_SETTINGS`).
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import multiprocessing as mp
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fliptosee.atomic import atomic_open
from fliptosee.data.dataset import PlacementDataset
from fliptosee.data.table import GroundTruthTable, build_object
from fliptosee.data.views import EVAL_VIEWS, N_VIEWS, RENDER_SETTINGS, lattice_view, observe
from fliptosee.geometry.clouds import normalise
from fliptosee.geometry.patterns import PATTERN_SETTINGS, check_pattern, sample_view

RENDERER_OWN = ("fps",)   # the patterns of observe()'s own sampling: the caches from before patterns


@dataclass(frozen=True)
class ViewCache:
    """Rendered clouds and their padded targets.

    Attributes:
        points_C: (S, N, 3) float32 clouds in their observation frames.
        entry: (S,) index of each cloud's placement entry.  view: (S,) camera index.
        targets_C: (E, T, 3) float32 padded target normals per entry.
        target_mask: (E, T) bool.  robustness: (E, T) float32.
        object_index: (E,) into ``table.objects`` (of a :meth:`concat`: into the tables'
            objects one after another).  placement: (E,) mode index.
    """

    points_C: np.ndarray
    entry: np.ndarray
    view: np.ndarray
    targets_C: np.ndarray
    target_mask: np.ndarray
    robustness: np.ndarray
    object_index: np.ndarray
    placement: np.ndarray

    def __len__(self) -> int:
        return len(self.points_C)

    @classmethod
    def concat(cls, caches: Sequence[ViewCache], n_objects: Sequence[int]) -> ViewCache:
        """The caches of several tables as one (training on blocks and shapes together): clouds
        and entries in order, each cache's ``entry`` shifted past the earlier caches' entries and
        its ``object_index`` past the earlier tables' ``n_objects`` (their object counts)."""
        if len(caches) != len(n_objects):
            raise ValueError(f"{len(caches)} caches but {len(n_objects)} object counts")
        if len({c.targets_C.shape[1:] for c in caches}) > 1:
            raise ValueError(f"caches padded to different target counts: {[c.targets_C.shape[1] for c in caches]}")
        entry_shift = np.cumsum([0, *(len(c.targets_C) for c in caches[:-1])])
        object_shift = np.cumsum([0, *n_objects[:-1]])
        return cls(np.concatenate([c.points_C for c in caches]),
                   np.concatenate([c.entry + s for c, s in zip(caches, entry_shift)]),
                   np.concatenate([c.view for c in caches]),
                   np.concatenate([c.targets_C for c in caches]),
                   np.concatenate([c.target_mask for c in caches]),
                   np.concatenate([c.robustness for c in caches]),
                   np.concatenate([c.object_index + s for c, s in zip(caches, object_shift)]),
                   np.concatenate([c.placement for c in caches]))


def _views_for(seed: int, object_index: int, placement: int, n_views: int | None) -> list[int]:
    if n_views is None:
        return list(EVAL_VIEWS)
    rng = np.random.default_rng(np.random.SeedSequence([seed, object_index, placement]))
    return sorted(rng.choice(N_VIEWS, size=n_views, replace=False).tolist())


def _render_object(raw: dict, config: dict, ycb_dir, jobs: list[tuple[int, int, np.ndarray, list[int]]],
                   n_points: int, seed: int, patterns: tuple[str, ...] = RENDERER_OWN) -> list[np.ndarray]:
    obj = build_object(raw, config, ycb_dir)
    clouds = []
    for object_index, placement, R_WO, views in jobs:
        for view in views:
            rng = np.random.default_rng(np.random.SeedSequence([seed, object_index, placement, view]))
            if tuple(patterns) == RENDERER_OWN:
                clouds.append(observe(obj, R_WO, view, n_points, rng).points_C.astype(np.float32))
                continue
            pattern = patterns[int(rng.integers(len(patterns)))]
            points_W = sample_view(lattice_view(obj, R_WO, view), pattern, n_points, rng)
            clouds.append(normalise(points_W)[0].astype(np.float32))
    return clouds


def cache_path(table: GroundTruthTable, splits, n_views: int | None, n_points: int, seed: int,
               root: str | Path = "cache", patterns: tuple[str, ...] = RENDERER_OWN) -> Path:
    key = f"{table.header['config_digest']}|{sorted(splits)}|{n_views}|{n_points}|{seed}|{sorted(RENDER_SETTINGS.items())}"
    if tuple(patterns) != RENDERER_OWN:
        key += f"|{list(patterns)}|{PATTERN_SETTINGS}"
    name = f"{table.header['dataset']}-{'-'.join(sorted(splits))}-{n_views or 'eval'}v-" \
           f"{hashlib.sha256(key.encode()).hexdigest()[:10]}.npz"
    return Path(root) / name


def build_view_cache(table: GroundTruthTable, splits, n_views: int | None, n_points: int = 1024,
                     seed: int = 0, root: str | Path = "cache", workers: int = 2,
                     ycb_dir: str | Path | None = None, max_targets: int = 14,
                     progress: bool = True, patterns: tuple[str, ...] = RENDERER_OWN) -> ViewCache:
    """Load the cache for these settings, rendering it first if it does not exist.

    Args:
        n_views: views per placement drawn from the 32-camera lattice; ``None``
            renders the four fixed evaluation views.
        patterns: how each view's cloud is sampled (:mod:`fliptosee.geometry.patterns`): one of
            them per view, drawn from the view's own seed; ``("fps",)`` is the renderer's
            farthest-point sampling (:func:`~fliptosee.data.views.observe`).
    """
    if n_views is not None and not 1 <= n_views <= N_VIEWS:
        raise ValueError(f"n_views must be in [1, {N_VIEWS}] or None, got {n_views}")
    for pattern in patterns:
        check_pattern(pattern)
    path = cache_path(table, splits, n_views, n_points, seed, root, patterns)
    ds = PlacementDataset(table, splits, "eval", n_points, seed, ycb_dir=ycb_dir, max_targets=max_targets)
    if not path.is_file():
        by_object: dict[int, list] = {}
        for e in ds.entries:
            by_object.setdefault(e.object_index, []).append(
                (e.object_index, e.placement, e.R_WO, _views_for(seed, e.object_index, e.placement, n_views)))
        order = sorted(by_object)
        config = table.config
        bar = tqdm(total=len(order), desc=f"render {path.name}", unit="obj", disable=not progress)
        results: dict[int, list] = {}
        with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_render_object, table.objects[k].raw, config, ycb_dir, by_object[k],
                                   n_points, seed, tuple(patterns)): k for k in order}
            for f in cf.as_completed(futures):
                results[futures[f]] = f.result()
                bar.update()
        bar.close()
        points, entry, view = [], [], []
        index_of = {(e.object_index, e.placement): i for i, e in enumerate(ds.entries)}
        for k in order:
            clouds = iter(results[k])
            for object_index, placement, _, views in by_object[k]:
                for v in views:
                    points.append(next(clouds))
                    entry.append(index_of[(object_index, placement)])
                    view.append(v)
        with atomic_open(path) as f:
            np.savez(f, points_C=np.stack(points), entry=np.array(entry, np.int32), view=np.array(view, np.int8))
    data = np.load(path)
    T = max_targets
    E = len(ds.entries)
    targets = np.zeros((E, T, 3), np.float32)
    mask = np.zeros((E, T), bool)
    rob = np.zeros((E, T), np.float32)
    for i, e in enumerate(ds.entries):
        t = len(e.targets_C)
        targets[i, :t], mask[i, :t], rob[i, :t] = e.targets_C, True, e.robustness
    return ViewCache(data["points_C"], data["entry"], data["view"].astype(int), targets, mask, rob,
                     np.array([e.object_index for e in ds.entries]), np.array([e.placement for e in ds.entries]))
