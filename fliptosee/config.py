"""Typed, validated configs loaded from YAML (``configs/*.yaml``) with CLI overrides.

Each stage has one dataclass.  ``__post_init__`` raises ``ValueError`` naming
the bad field and value.  Nested dataclasses are built from nested mappings.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fliptosee.geometry.modes import EPS_DEG


@dataclass(frozen=True)
class PhysicsConfig:
    """Contact and integration settings of the drop plant (see ``fliptosee.sim.plant``).

    Attributes:
        time_step: discrete step (s).
        contact_approximation: Drake discrete solver: ``sap``, ``lagged`` or ``similar``.
        friction: Coulomb friction between object and table (static = dynamic).
        sphere_radius: radius (m) of the contact spheres at hull vertices.
        point_stiffness: point-contact stiffness (N/m) of each sphere.
        dissipation: Hunt-Crossley dissipation (s/m), used by ``lagged`` and ``similar``
            only: SAP ignores it and damps contact by the relaxation time, left at
            SceneGraph's default of 0.1 s (the committed tables' physics; see BUILD-NOTES).
        max_contact_points: hull vertices kept as contact spheres (see
            ``RigidObject.contact_points_O``); the analytic faces use the same points.
    """

    time_step: float = 0.01
    contact_approximation: str = "sap"
    friction: float = 0.5
    sphere_radius: float = 1e-3
    point_stiffness: float = 2e4
    dissipation: float = 5.0
    max_contact_points: int = 96

    def __post_init__(self):
        _require_positive(self, "time_step", "friction", "sphere_radius", "point_stiffness", "dissipation")
        if self.max_contact_points < 4:
            raise ValueError(f"PhysicsConfig.max_contact_points must be >= 4, got {self.max_contact_points}")
        if self.contact_approximation not in ("sap", "lagged", "similar"):
            raise ValueError(f"PhysicsConfig.contact_approximation must be sap|lagged|similar, "
                             f"got {self.contact_approximation!r}")


@dataclass(frozen=True)
class SettleCriteria:
    """When a simulated object counts as resting.

    Stable means: within ``max_time`` (s) the object keeps table contact for
    ``hold_time`` (s) with |v| < ``v_tol`` (m/s) and |w| < ``w_tol`` (rad/s).
    The state is sampled every ``check_every`` steps, so ``hold_time`` is met to
    that resolution.  Contact means the lowest hull point is within
    ``contact_tol`` (m) of touching.
    """

    max_time: float = 10.0
    hold_time: float = 1.0
    v_tol: float = 1e-3
    w_tol: float = 1e-2
    contact_tol: float = 2e-3
    check_every: int = 4

    def __post_init__(self):
        _require_positive(self, "max_time", "hold_time", "v_tol", "w_tol", "contact_tol", "check_every")
        if self.hold_time >= self.max_time:
            raise ValueError(f"SettleCriteria.hold_time ({self.hold_time}) must be shorter than "
                             f"max_time ({self.max_time})")


@dataclass(frozen=True)
class DatasetConfig:
    """Ground-truth generation for one object set.

    Attributes:
        name: dataset name; the table goes to ``out_dir``.
        kind: ``blocks`` (polycubes) or ``ycb`` (meshes from ``ycb_dir``).
        seed: base seed; every object and drop derives its own seed from it.
        out_dir: where ``ground_truth.json`` and the resumable shards are written.
        voxel_edge: polycube voxel edge length (m).  4 cm makes 7-10 voxel blocks
            8-20 cm long, the size of YCB objects, and 1-3 voxels wide fit the
            RG6's 160 mm stroke.
        density: kg/m^3 (uniform).  Scales mass only; stable poses do not depend on it.
        id_counts: voxel count -> number of Block-ID shapes (split train/val/test).
        ood_counts: voxel count -> number of Block-OOD shapes (all in split ``ood``).
        split_fractions: train/val/test fractions of each Block-ID voxel count.
        ycb_dir: YCB mesh root (else ``$FLIPTOSEE_YCB_DIR``); ``kind: ycb`` only.
        ycb_ids: the YCB objects to process (empty: all found).
        n_drops: random-orientation drops per object.
        clearance: release height (m) of the lowest point above the table.
        eps_deg: angular tolerance (deg) of modes, robustness and verification.
        tilts_deg: robustness perturbation tilt angles (deg).
        n_tilt_dirs: evenly spaced horizontal tilt directions per angle.
        perturb_clearance: release height (m) of tilted poses.
        face_margin: COM-projection margin (m) of an analytic stable face.
        coplanar_tol_deg: hull triangles within this angle are merged into one face.
        ycb_major_frequency: a YCB mode is major if its drop frequency is at least this ...
        ycb_major_area_fraction: ... and its support face has this share of the hull area.
        ycb_min_major_modes: keep a YCB object with at least this many major modes ...
        ycb_min_major_coverage: ... that together cover this share of the settled drops.
        workers: processes for generation.
    """

    name: str = "tiny"
    kind: str = "blocks"
    seed: int = 0
    out_dir: str = "data/tiny"
    voxel_edge: float = 0.04
    density: float = 1000.0
    id_counts: dict = field(default_factory=lambda: {7: 400, 8: 400, 9: 400})
    ood_counts: dict = field(default_factory=lambda: {10: 60})
    split_fractions: tuple = (0.70, 0.15, 0.15)
    ycb_dir: str | None = None
    ycb_ids: tuple = ()
    n_drops: int = 1000
    clearance: float = 0.01
    eps_deg: float = EPS_DEG
    tilts_deg: tuple = (2.5, 5.0, 7.5, 10.0)
    n_tilt_dirs: int = 4
    perturb_clearance: float = 0.001
    face_margin: float = 1e-3
    coplanar_tol_deg: float = 1.0
    ycb_major_frequency: float = 0.10
    ycb_major_area_fraction: float = 0.05
    ycb_min_major_modes: int = 2
    ycb_min_major_coverage: float = 0.80
    workers: int = 2
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    settle: SettleCriteria = field(default_factory=SettleCriteria)

    def __post_init__(self):
        if self.kind not in ("blocks", "ycb"):
            raise ValueError(f"DatasetConfig.kind must be 'blocks' or 'ycb', got {self.kind!r}")
        _require_positive(self, "voxel_edge", "density", "n_drops", "clearance", "eps_deg",
                          "n_tilt_dirs", "perturb_clearance", "workers")
        for name in ("id_counts", "ood_counts"):
            counts = getattr(self, name)
            if any(int(k) < 1 or int(v) < 0 for k, v in counts.items()):
                raise ValueError(f"DatasetConfig.{name} must map voxel counts >= 1 to counts >= 0, got {counts}")
        if len(self.split_fractions) != 3 or abs(sum(self.split_fractions) - 1.0) > 1e-9 \
                or min(self.split_fractions) < 0:
            raise ValueError(f"DatasetConfig.split_fractions must be 3 non-negative numbers summing to 1, "
                             f"got {self.split_fractions}")
        if set(map(int, self.id_counts)) & set(map(int, self.ood_counts)):
            raise ValueError(f"DatasetConfig: id_counts {self.id_counts} and ood_counts {self.ood_counts} "
                             f"share a voxel count, so a shape could land in both ID and OOD")

    def digest(self) -> str:
        """Hash of every field that changes the table (not ``workers`` or ``out_dir``)."""
        d = to_dict(self)
        for k in ("workers", "out_dir", "ycb_dir"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _require_positive(cfg, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not value > 0:
            raise ValueError(f"{type(cfg).__name__}.{name} must be positive, got {value!r}")


def check_bf16(value, name: str = "bf16") -> None:
    """Raise unless ``value`` is a ``bf16`` setting: true, false or ``"auto"`` (see
    :func:`fliptosee.models.precision.resolve_bf16`)."""
    if not (isinstance(value, bool) or value == "auto"):
        raise ValueError(f"{name} must be true, false or auto, got {value!r}")


def to_dict(cfg) -> dict:
    """Plain, JSON-able dict of a (nested) config dataclass."""
    d = dataclasses.asdict(cfg)
    return json.loads(json.dumps(d, default=list))


def _number(cls, key: str, value) -> float:
    # YAML 1.1 reads "2e-4" (no dot) as a string.
    try:
        if isinstance(value, bool):
            raise ValueError
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{cls.__name__}.{key} must be a number, got {value!r}") from None


def from_dict(cls, data: dict):
    """Build ``cls`` from a plain mapping, as :func:`to_dict` writes it (nested, lists for
    tuples); a field the mapping lacks (one added since it was written) takes its default."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {sorted(unknown)}; valid: {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            value = from_dict(hint, value)
        elif hint is tuple and isinstance(value, list):
            value = tuple(value)
        elif hint is dict and isinstance(value, dict):
            value = {int(k): int(v) for k, v in value.items()}
        elif hint is float:
            value = _number(cls, key, value)
        elif hint == float | tuple:   # one number, or a list of numbers
            value = (tuple(_number(cls, key, v) for v in value) if isinstance(value, (list, tuple))
                     else _number(cls, key, value))
        elif hint is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise ValueError(f"{cls.__name__}.{key} must be an integer, got {value!r}")
        elif hint is bool and not isinstance(value, bool):
            raise ValueError(f"{cls.__name__}.{key} must be true or false, got {value!r}")
        elif hint is str and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = str(value)   # e.g. --set name=2024
        elif hint is str and not isinstance(value, str):
            raise ValueError(f"{cls.__name__}.{key} must be a string, got {value!r}")
        kwargs[key] = value
    return cls(**kwargs)


def _set_dotted(data: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        data = data.setdefault(k, {})
    data[keys[-1]] = value


def load_config(cls, path: str | Path | None = None, overrides: typing.Sequence[str] = ()):
    """Build ``cls`` from a YAML file plus ``key=value`` overrides (dotted keys nest; values are YAML).

    Raises:
        FileNotFoundError: the YAML file is missing.  ValueError: a bad field or value.
    """
    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        data = yaml.safe_load(path.read_text()) or {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        _set_dotted(data, key.strip(), yaml.safe_load(raw))
    return from_dict(cls, data)


@dataclass(frozen=True)
class TrainConfig:
    """Training of a placement prior (``fliptosee train``).

    Attributes:
        name: run name; checkpoint and logs go to ``out_dir/name``.
        data: ground-truth table directory.
        method: ``vmf`` (the paper's vMF-MDN), ``gmm``, ``mlp`` or ``lsg``.
        width: encoder width multiplier (1.0 = PointNet++ SSG; 0.5 = lite).
        npoint, nsample: FPS centres and ball neighbours of the two sampled encoder layers.
        fused_batchnorm: PyTorch's built-in BatchNorm (faster in training) instead of the
            exact two-pass one of ``models/batchnorm.py``; see BUILD-NOTES "Prior and training".
        compile: ``torch.compile`` the encoder for training steps (compiled once per run).
        bf16: run the encoder under bfloat16 autocast in training (the heads and losses stay
            float32): ``true``, ``false``, or ``auto``: bf16 where the CPU has native bf16
            (AMX / AVX512-BF16, where it is faster), float32 elsewhere (emulated bf16 was 8.8x
            slower; :mod:`fliptosee.models.precision`).  A run records what it resolved to.
        n_points: points per cloud.
        n_components: mixture components M.  kappa_max: vMF concentration cap.
        train_views: cached views per training placement (of the 32-camera lattice).
        batch_size, lr, weight_decay: Adam settings.  warmup_steps: linear lr warm-up.
        plateau_patience: epochs without val improvement before the lr halves.
        cosine_from_epoch: from this epoch on, the lr follows a cosine from its value then
            to 0 at ``max_epochs``, per step, in place of the plateau rule (-1: never, the
            paper's schedule).  Resuming a finished constant-lr run with a larger
            ``max_epochs`` and this set to its epoch count continues it exactly.
        cosine_restarts: epochs at which the cosine starts again (warm restarts), from
            ``restart_lr``; each cycle ends at 0 at the next restart or at ``max_epochs``.
            Resuming a finished cosine run with a larger ``max_epochs`` and its epoch count
            here continues it exactly.
        restart_lr: the lr each restart starts from (0: the first cycle's starting lr); one
            number for every restart, or a list of one per restart (a later restart can start
            lower while the earlier ones stay what ran).
        early_stop_patience: epochs without val improvement before stopping.
        max_epochs: hard cap.  time_budget_min: wall-clock cap (0: none).
        jitter_sigma: Gaussian point jitter (cloud units).
        mirror_from_epoch: from this epoch on, half the training clouds (a fair coin each) are
            mirrored through a vertical plane, their targets alike (-1: never).  Physics is
            mirror-symmetric and the network is not (BUILD-NOTES, "The mirror average").
        robustness_heads: train both robustness heads after the prior (false: prior only,
            as the prior ablations do; such a checkpoint ranks by density alone).
        head_epochs, head_lr, head_patience: robustness-head training (prior frozen).
        eps_deg: tolerance of the val Success@1 proxy and candidate-aligned targets.
        val_clouds: validate each epoch on this many val clouds (a fixed seeded subset; 0: all).
        top_k: candidates per cloud (those the robustness heads are trained and rerank on);
            for ``lsg`` the number of hypotheses, a shape of the network.  seed: the one seed of the run.
        threads: torch intra-op threads.  workers: render-cache processes.
        cache_dir: where rendered view caches live (outside git).
    """

    name: str = "tiny_vmf"
    data: str = "data/tiny"
    out_dir: str = "runs"
    method: str = "vmf"
    width: float = 0.5
    npoint: tuple = (512, 128)
    nsample: tuple = (32, 64)
    fused_batchnorm: bool = True
    compile: bool = False
    bf16: bool | str = False
    n_points: int = 1024
    n_components: int = 14
    kappa_max: float = 150.0
    train_views: int = 8
    batch_size: int = 16
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup_steps: int = 0
    plateau_patience: int = 50
    cosine_from_epoch: int = -1
    cosine_restarts: tuple = ()
    restart_lr: float | tuple = 0.0
    early_stop_patience: int = 150
    max_epochs: int = 2000
    time_budget_min: float = 0.0
    jitter_sigma: float = 0.01
    mirror_from_epoch: int = -1
    robustness_heads: bool = True
    head_epochs: int = 200
    head_lr: float = 2e-4
    head_patience: int = 50
    eps_deg: float = EPS_DEG
    val_clouds: int = 0
    top_k: int = 5
    seed: int = 0
    threads: int = 2
    workers: int = 2
    cache_dir: str = "cache"

    def __post_init__(self):
        if self.method not in ("vmf", "gmm", "mlp", "lsg"):
            raise ValueError(f"TrainConfig.method must be vmf|gmm|mlp|lsg, got {self.method!r}")
        _require_positive(self, "width", "n_points", "n_components", "kappa_max", "train_views",
                          "batch_size", "lr", "plateau_patience", "early_stop_patience", "max_epochs",
                          "head_epochs", "head_lr", "head_patience", "eps_deg", "top_k", "threads", "workers")
        check_bf16(self.bf16, "TrainConfig.bf16")
        if self.batch_size < 2:
            raise ValueError(f"TrainConfig.batch_size must be >= 2 (BatchNorm needs two samples), got {self.batch_size}")
        if self.method in ("vmf", "gmm") and self.robustness_heads and self.top_k > self.n_components:
            raise ValueError(f"TrainConfig.top_k ({self.top_k}) must be <= n_components ({self.n_components}) "
                             f"for the robustness heads: their candidates are component means")
        if len(self.npoint) != 2 or len(self.nsample) != 2 or max(self.npoint) > self.n_points:
            raise ValueError(f"TrainConfig.npoint {self.npoint} and nsample {self.nsample} need two entries "
                             f"each, with npoint <= n_points ({self.n_points})")
        if self.train_views > 32:
            raise ValueError(f"TrainConfig.train_views must be <= 32 (the camera lattice), got {self.train_views}")
        if not -1 <= self.cosine_from_epoch < self.max_epochs:
            raise ValueError(f"TrainConfig.cosine_from_epoch must be -1 (off) or in [0, max_epochs = "
                             f"{self.max_epochs}), got {self.cosine_from_epoch}")
        bounds = self.cosine_bounds()
        if self.cosine_restarts and (self.cosine_from_epoch < 0 or any(a >= b for a, b in zip(bounds, bounds[1:]))):
            raise ValueError(f"TrainConfig.cosine_restarts must rise strictly between cosine_from_epoch "
                             f"({self.cosine_from_epoch}, which must be >= 0) and max_epochs ({self.max_epochs}), "
                             f"got {list(self.cosine_restarts)}")
        lrs = tuple(self.restart_lr) if isinstance(self.restart_lr, (list, tuple)) else (self.restart_lr,)
        if min(lrs, default=0.0) < 0 or len(self.restart_lrs()) != len(self.cosine_restarts):
            raise ValueError(f"TrainConfig.restart_lr must be >= 0: one number, or one per restart "
                             f"({len(self.cosine_restarts)}), got {self.restart_lr!r}")
        if not -1 <= self.mirror_from_epoch < self.max_epochs:
            raise ValueError(f"TrainConfig.mirror_from_epoch must be -1 (off) or in [0, max_epochs = "
                             f"{self.max_epochs}), got {self.mirror_from_epoch}")
        if self.val_clouds < 0:
            raise ValueError(f"TrainConfig.val_clouds must be >= 0, got {self.val_clouds}")
        if self.time_budget_min < 0 or self.warmup_steps < 0 or self.weight_decay < 0 or self.jitter_sigma < 0:
            raise ValueError("TrainConfig: time_budget_min, warmup_steps, weight_decay and jitter_sigma "
                             f"must be >= 0, got {self.time_budget_min}, {self.warmup_steps}, "
                             f"{self.weight_decay}, {self.jitter_sigma}")

    def cosine_bounds(self) -> list[int]:
        """The epochs where the cosine cycles start and end: ``cosine_from_epoch``, each of
        ``cosine_restarts``, ``max_epochs``."""
        return [self.cosine_from_epoch, *self.cosine_restarts, self.max_epochs]

    def restart_lrs(self) -> tuple[float, ...]:
        """The starting lr of each restart (``restart_lr`` spread over them if one number)."""
        if isinstance(self.restart_lr, (list, tuple)):
            return tuple(self.restart_lr)
        return (self.restart_lr,) * len(self.cosine_restarts)
