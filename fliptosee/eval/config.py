"""``EvalConfig``: what ``fliptosee evaluate`` runs (sets x methods), loaded from YAML.

Kept in the eval package (not ``fliptosee/config.py``) so that the evaluation
stage is self-contained; it is loaded with the shared
:func:`fliptosee.config.load_config`, so ``--set key=value`` overrides work as
for every other stage (``--set sets.0.table=DIR`` indexes a list).  The lists of
sets and methods are mappings of :class:`EvalSet` / :class:`MethodSpec` fields.
Relative tables, mesh folders and checkpoints in a config file are read from its
folder or its repository's root (the rule is in :mod:`fliptosee.config`), so
``fliptosee evaluate --config <repo>/configs/eval_tiny.yaml`` runs from anywhere;
``results_dir`` and ``cache_dir`` stay relative to the working directory.

Example (``configs/eval_blocks.yaml``)::

    name: blocks
    sets:
      - {name: id, table: data/blocks, split: test}
      - {name: ood, table: data/blocks, split: ood}
    methods:
      - {name: chsa}
      - {name: vmf, label: vMF-MDN, checkpoints: [fliptosee/weights/vmf_blocks.pt],
         rankings: [density, robustness, joint], heads: [mode_supervised, candidate_aligned]}
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

from fliptosee.baselines.geometric import GEOMETRIC_METHODS
from fliptosee.config import INPUT_PATH, check_device, from_dict

RANKINGS = ("density", "robustness", "joint")          # fliptosee.models.robustness.RANKINGS
HEADS = ("candidate_aligned", "mode_supervised")       # robustness heads in a model.pt
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True)
class EvalSet:
    """One evaluation set: a split of a ground-truth table.

    Attributes:
        name: label in tables and result file names; ``id``, ``ood`` and ``ycb``
            are the columns of the paper's tables.
        table: ground-truth table directory (``ground_truth.json``).
        split: the split to evaluate (``test``, ``ood``, ``ycb``, ...).
        ycb_dir: mesh folder of a ``ycb`` table (``<id>/textured.obj``); None:
            ``$FLIPTOSEE_YCB_DIR``.  Ignored for polycube tables.
    """

    name: str
    table: str = field(metadata=INPUT_PATH)
    split: str
    ycb_dir: str | None = field(default=None, metadata=INPUT_PATH)

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"EvalSet.name must match {_NAME.pattern}, got {self.name!r}")
        for f in ("table", "split"):
            if not isinstance(getattr(self, f), str) or not getattr(self, f):
                raise ValueError(f"EvalSet.{f} must be a non-empty string, got {getattr(self, f)!r}")


def _duplicates(items) -> list:
    """The items that occur more than once, sorted."""
    items = list(items)
    return sorted({x for x in items if items.count(x) > 1})


@dataclass(frozen=True)
class MethodSpec:
    """One method: a geometric baseline, or a learned prior given by checkpoints.

    Attributes:
        name: a key of ``GEOMETRIC_METHODS`` (chsa, bbf, rpf, flip, random) when
            ``checkpoints`` is empty; any label for a learned method.
        label: display name in tables (default: ``name``).
        checkpoints: ``model.pt`` files of ``fliptosee train``, one per training
            seed; results are reported as mean +- std over them.
        rankings: rankings to evaluate (density | robustness | joint); non-density
            rankings need a checkpoint with robustness heads (vmf, gmm).
        heads: robustness heads for the non-density rankings (candidate_aligned |
            mode_supervised).  The density ranking does not use a head, so it is
            evaluated once, whatever ``heads`` says.
        hull: the observed hull check on the prior's candidates
            (``PlacementPrior.propose_batch(hull=True)``; mixture priors only, a
            regressor's checkpoint errors when it is run).
        mirror: the mirror average (``PlacementPrior.propose_batch(mirror=True)``;
            mixture priors only, as ``hull``).
    """

    name: str
    label: str = ""
    checkpoints: tuple[str, ...] = field(default=(), metadata=INPUT_PATH)
    rankings: tuple[str, ...] = ("density",)
    heads: tuple[str, ...] = ("candidate_aligned",)
    hull: bool = False
    mirror: bool = False

    def __post_init__(self):
        for f in ("checkpoints", "rankings", "heads"):
            v = getattr(self, f)
            if isinstance(v, str):
                v = (v,)
            object.__setattr__(self, f, tuple(v))
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"MethodSpec.name must match {_NAME.pattern}, got {self.name!r}")
        dup = _duplicates(self.checkpoints)
        if dup:
            raise ValueError(f"MethodSpec {self.name!r}: checkpoints listed twice {dup} "
                             f"(each is one training seed of the mean +- std)")
        if not self.checkpoints and self.name not in GEOMETRIC_METHODS:
            raise ValueError(f"unknown method {self.name!r}: geometric methods are "
                             f"{sorted(GEOMETRIC_METHODS)}; a learned method needs checkpoints: [...]")
        if self.checkpoints and self.name in GEOMETRIC_METHODS:
            raise ValueError(f"MethodSpec {self.name!r} is a geometric method and takes no checkpoints")
        bad = [r for r in self.rankings if r not in RANKINGS]
        if bad or not self.rankings:
            raise ValueError(f"MethodSpec {self.name!r}: rankings must be a non-empty subset of "
                             f"{RANKINGS}, got {self.rankings}")
        bad = [h for h in self.heads if h not in HEADS]
        if bad or not self.heads:
            raise ValueError(f"MethodSpec {self.name!r}: heads must be a non-empty subset of {HEADS}, "
                             f"got {self.heads}")
        if not self.checkpoints and self.rankings != ("density",):
            raise ValueError(f"MethodSpec {self.name!r}: geometric methods have one ranking "
                             f"(their own score); leave rankings unset, got {self.rankings}")
        for f in ("hull", "mirror"):
            v = getattr(self, f)
            if v is not False and (v is not True or not self.checkpoints):
                raise ValueError(f"MethodSpec {self.name!r}: {f} must be true or false, and true only for a "
                                 f"learned method (checkpoints), got {v!r}")
        if not self.label:
            object.__setattr__(self, "label", self.name)

    @property
    def learned(self) -> bool:
        return bool(self.checkpoints)

    def variants(self) -> list[tuple[str, str, str | None]]:
        """(variant id, ranking, head) triples: ``vmf`` (density) and ``vmf-joint-candidate_aligned``."""
        out = []
        for r in self.rankings:
            if r == "density":
                out.append((self.name, r, None))
            else:
                out.extend((f"{self.name}-{r}-{h}", r, h) for h in self.heads)
        return out


@dataclass(frozen=True)
class EvalConfig:
    """An evaluation run (``fliptosee evaluate``).

    Attributes:
        name: run name (Markdown summary ``<results_dir>/<name>.md``).
        sets: :class:`EvalSet` mappings.  methods: :class:`MethodSpec` mappings.
        ks: the k of Success@k, Checks@k and Recall@k; each method proposes max(ks).
        workers: processes (spawned) across objects; 1 runs in this process.
        threads: torch threads per worker.
        cache_dir: verification cache root (outside git); "" disables it.
        results_dir: where ``<set>__<variant>.json``, the tables and the figures go.
        max_objects: evaluate n objects of each set, evenly spaced in table order (0: all).
        n_points: points per rendered view (the eval dataset's clouds; learned
            methods resample to their own ``n_points``).
        seed: seeds the eval views (as ``PlacementDataset`` in eval mode) and the random methods.
        stop_at_first_success: verify proposals in rank order only until one
            succeeds; the rest are recorded as False.  Success@k and Checks@k
            depend only on the first success, and Recall@k not on physics, so the
            metrics are unchanged; only the per-rank success counts are lost.
        max_targets: 0 (default): every alternative mode of a placement is a target, so
            Recall@k's denominator is all of them; n > 0: only the n most frequent, as in
            training (14 there), which leaves a placement's rarest modes out of Recall@k.
        device: where each worker runs the learned priors' encoder (``PlacementPrior.load``):
            ``cpu`` (the default: the Drake verification, on the CPU, is most of the time, and
            each worker on a GPU holds its own CUDA context), ``cuda`` (an error where there is
            none, before any work) or ``auto`` (CUDA where torch sees it).  The results do not
            depend on it beyond float rounding.
    """

    name: str = "eval"
    sets: tuple[EvalSet, ...] = ()
    methods: tuple[MethodSpec, ...] = ()
    ks: tuple[int, ...] = (1, 2, 3, 4, 5)
    workers: int = 2
    threads: int = 1
    cache_dir: str = "cache/verify"
    results_dir: str = "results"
    max_objects: int = 0
    n_points: int = 1024
    seed: int = 0
    stop_at_first_success: bool = True
    max_targets: int = 0
    device: str = "cpu"

    def __post_init__(self):
        # Mappings, as EvalConfig(sets=[{...}]) gives them (load_config gives EvalSets already).
        object.__setattr__(self, "sets", tuple(from_dict(EvalSet, s) for s in self.sets))
        object.__setattr__(self, "methods", tuple(from_dict(MethodSpec, m) for m in self.methods))
        if not isinstance(self.name, str) or not _NAME.match(self.name) or self.name in ("table1", "table2"):
            raise ValueError(f"EvalConfig.name must match {_NAME.pattern} and not be table1 or table2 "
                             f"(the tables' own files), got {self.name!r}")
        if not isinstance(self.ks, (list, tuple)):
            raise ValueError(f"EvalConfig.ks must be a list of k, e.g. [1, 2, 3, 4, 5], got {self.ks!r}")
        object.__setattr__(self, "ks", tuple(self.ks))
        if not self.sets:
            raise ValueError("EvalConfig.sets is empty: give at least one {name, table, split}")
        if not self.methods:
            raise ValueError("EvalConfig.methods is empty: give at least one method")
        for what, names in (("sets", [s.name for s in self.sets]), ("methods", [m.name for m in self.methods])):
            dup = _duplicates(names)
            if dup:
                raise ValueError(f"EvalConfig.{what}: duplicate names {dup}")
        dup = _duplicates([vid for m in self.methods for vid, _, _ in m.variants()])
        if dup:  # e.g. a method named "vmf-joint-candidate_aligned" beside method vmf's joint ranking
            raise ValueError(f"EvalConfig.methods: variant ids {dup} come from two methods "
                             f"(each names one result file); rename one of them")
        if not self.ks or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in self.ks) \
                or list(self.ks) != sorted(set(self.ks)):
            raise ValueError(f"EvalConfig.ks must be increasing positive integers, got {self.ks}")
        if max(self.ks) > 20:
            raise ValueError(f"EvalConfig.ks: max k is 20 (PlacementPrior's limit), got {max(self.ks)}")
        for fields, low in ((("workers", "threads", "n_points"), 1), (("max_objects", "seed", "max_targets"), 0)):
            for f in fields:
                v = getattr(self, f)
                if isinstance(v, bool) or not isinstance(v, int) or v < low:
                    raise ValueError(f"EvalConfig.{f} must be an integer >= {low}, got {v!r}")
        if not isinstance(self.stop_at_first_success, bool):
            raise ValueError(f"EvalConfig.stop_at_first_success must be true or false, got {self.stop_at_first_success!r}")
        if not self.results_dir:
            raise ValueError("EvalConfig.results_dir must be a directory, got ''")
        check_device(self.device, "EvalConfig.device")

    @property
    def k_max(self) -> int:
        return int(max(self.ks))


def with_user_inputs(config: EvalConfig, checkpoints: tuple = (), name: str = "user",
                     rankings: tuple = ("density",), heads: tuple = ("candidate_aligned",),
                     table: str | None = None, split: str | None = None,
                     mesh_dir: str | None = None, hull: bool = False, mirror: bool = False) -> EvalConfig:
    """The config plus a user checkpoint (a learned method) and/or a user table / mesh folder.

    Args:
        checkpoints: one or more ``model.pt`` (seeds of one method) to add as method ``name``.
        hull: also add it with the observed hull check, as method ``<name>_hull``.
        mirror: also add it with the mirror average, as method ``<name>_mirror``.
        table, split: replace the config's sets by this one split (set name = split).
        mesh_dir: YCB-style mesh folder for every set (``<id>/textured.obj``).
    """
    sets, methods = list(config.sets), list(config.methods)
    if checkpoints:
        methods = [m for m in methods if m.name not in (name, f"{name}_hull", f"{name}_mirror")]
        methods.append(MethodSpec(name=name, checkpoints=tuple(checkpoints), rankings=tuple(rankings),
                                  heads=tuple(heads)))
        for option, on, what in (("hull", hull, "hull check"), ("mirror", mirror, "mirror average")):
            if on:
                methods.append(MethodSpec(name=f"{name}_{option}", label=f"{name} + {what}",
                                          checkpoints=tuple(checkpoints), rankings=tuple(rankings),
                                          heads=tuple(heads), **{option: True}))
    elif hull or mirror:
        raise ValueError(f"--{'hull' if hull else 'mirror'} applies to a user checkpoint: give --checkpoint too")
    if (table is None) != (split is None):
        raise ValueError("give --table and --split together")
    if table is not None:
        sets = [EvalSet(name=split, table=table, split=split)]
    if mesh_dir is not None:
        sets = [dataclasses.replace(s, ycb_dir=mesh_dir) for s in sets]
    return dataclasses.replace(config, sets=tuple(sets), methods=tuple(methods))
