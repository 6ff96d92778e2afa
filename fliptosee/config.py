"""Typed, validated configs loaded from YAML (``configs/*.yaml``) with CLI overrides.

Each stage has one dataclass.  :func:`from_dict` checks every value against its
field's type hint before the dataclass is built (``tuple[float, float]`` is a list
of two numbers, ``tuple[str, ...]`` a list of strings, ``dict[int, int]`` a mapping,
a nested dataclass a mapping of its fields) and names the key, dotted, in the error;
``__post_init__`` then raises ``ValueError`` naming a bad value.

Paths (:func:`load_config`): a relative path that a run *reads* (a field with
``metadata=INPUT_PATH``: tables, checkpoints, training data, mesh folders) written
in a config file is read from that file's folder, else from the repository root
the file lives in (the nearest folder above it with a ``pyproject.toml``): the
first that exists, else the repository root (the file's folder outside a
repository).  Paths a run *writes* (``out_dir``, ``results_dir``, ``cache_dir``,
``html``) stay relative to the working directory, so a run started elsewhere never
writes into the repository, and so do the values of ``--set``, typed on a command
line.  A resolved path inside the working directory stays relative, so from the
repository root every committed config loads as it is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from fliptosee.geometry.modes import EPS_DEG

INPUT_PATH = {"path": "input"}
"""Field metadata of a path the run reads: :func:`load_config` resolves it against the config file.
A field that holds a path only for some values adds ``"when": predicate`` (e.g. an object
name that may be a mesh file); other values are left as written."""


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
        kind: ``blocks`` (polycubes), ``ycb`` (meshes from ``ycb_dir``) or ``shapes`` (the
            procedural training shapes of :mod:`fliptosee.geometry.shapes`, per ``shape_counts``).
        seed: base seed; every object and drop derives its own seed from it.
        out_dir: where ``ground_truth.json`` and the resumable shards are written.
        voxel_edge: polycube voxel edge length (m).  4 cm makes 7-10 voxel blocks
            8-20 cm long, the size of YCB objects, and 1-3 voxels wide fit the
            RG6's 160 mm stroke.
        density: kg/m^3 (uniform).  Scales mass only; stable poses do not depend on it.
        id_counts: voxel count -> number of Block-ID shapes (split train/val/test).
        ood_counts: voxel count -> number of Block-OOD shapes (all in split ``ood``).
        split_fractions: train/val/test fractions of each Block-ID voxel count (of each shape
            family for ``shapes``).
        shape_counts: shape family -> number of objects (``kind: shapes`` only).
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
    id_counts: dict[int, int] = field(default_factory=lambda: {7: 400, 8: 400, 9: 400})
    ood_counts: dict[int, int] = field(default_factory=lambda: {10: 60})
    split_fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)
    shape_counts: dict[str, int] = field(default_factory=dict)
    ycb_dir: str | None = field(default=None, metadata=INPUT_PATH)
    ycb_ids: tuple[str, ...] = ()
    n_drops: int = 1000
    clearance: float = 0.01
    eps_deg: float = EPS_DEG
    tilts_deg: tuple[float, ...] = (2.5, 5.0, 7.5, 10.0)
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
        if self.kind not in ("blocks", "ycb", "shapes"):
            raise ValueError(f"DatasetConfig.kind must be 'blocks', 'ycb' or 'shapes', got {self.kind!r}")
        if (self.kind == "shapes") != bool(self.shape_counts):
            raise ValueError(f"DatasetConfig.shape_counts must be given for kind 'shapes' and only then, "
                             f"got {self.shape_counts} for kind {self.kind!r}")
        if self.shape_counts:
            from fliptosee.geometry.shapes import FAMILIES   # here: the config module stays free of trimesh

            unknown = sorted(set(self.shape_counts) - set(FAMILIES))
            if unknown or min(self.shape_counts.values()) < 0:
                raise ValueError(f"DatasetConfig.shape_counts must map families of {list(FAMILIES)} to counts "
                                 f">= 0, got {self.shape_counts}")
        _require_positive(self, "voxel_edge", "density", "n_drops", "clearance", "eps_deg",
                          "n_tilt_dirs", "perturb_clearance", "workers")
        for name in ("id_counts", "ood_counts"):
            counts = getattr(self, name)
            if any(int(k) < 1 or int(v) < 0 for k, v in counts.items()):
                raise ValueError(f"DatasetConfig.{name} must map voxel counts >= 1 to counts >= 0, got {counts}")
        if not self.tilts_deg or min(self.tilts_deg) <= 0:
            raise ValueError(f"DatasetConfig.tilts_deg must be a non-empty list of positive angles, "
                             f"got {list(self.tilts_deg)}")
        if len(self.split_fractions) != 3 or abs(sum(self.split_fractions) - 1.0) > 1e-9 \
                or min(self.split_fractions) < 0:
            raise ValueError(f"DatasetConfig.split_fractions must be 3 non-negative numbers summing to 1, "
                             f"got {self.split_fractions}")
        if set(map(int, self.id_counts)) & set(map(int, self.ood_counts)):
            raise ValueError(f"DatasetConfig: id_counts {self.id_counts} and ood_counts {self.ood_counts} "
                             f"share a voxel count, so a shape could land in both ID and OOD")

    def table_fields(self) -> dict:
        """Every field that changes the table, as the table's header records it: not ``workers``,
        ``out_dir`` or ``ycb_dir``, nor an empty ``shape_counts`` (added with the shapes: the blocks
        and YCB tables keep their bytes and digests)."""
        d = to_dict(self)
        for k in ("workers", "out_dir", "ycb_dir"):
            d.pop(k)
        if not d["shape_counts"]:
            d.pop("shape_counts")
        return d

    def digest(self) -> str:
        """Hash of :meth:`table_fields`."""
        return hashlib.sha256(json.dumps(self.table_fields(), sort_keys=True).encode()).hexdigest()[:16]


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


DEVICES = ("auto", "cpu", "cuda")


def check_device(value, name: str = "device") -> None:
    """Raise unless ``value`` is a ``device`` setting: ``auto``, ``cpu`` or ``cuda`` (see
    :func:`fliptosee.models.precision.resolve_device`)."""
    if not isinstance(value, str) or value not in DEVICES:
        raise ValueError(f"{name} must be auto, cpu or cuda, got {value!r}")


def to_dict(cfg) -> dict:
    """Plain, JSON-able dict of a (nested) config dataclass."""
    d = dataclasses.asdict(cfg)
    return json.loads(json.dumps(d, default=list))


class _Mismatch(ValueError):
    """A value of the wrong type or shape for its field's hint (caught by union hints)."""


def _describe(hint, plural: bool = False) -> str:
    """What a value of ``hint`` looks like in YAML: ``a list of 2 numbers``, ``a string or null``."""
    words = {float: ("a number", "numbers"), int: ("an integer", "integers"), str: ("a string", "strings"),
             bool: ("true or false", "booleans"), type(None): ("null", "nulls"), tuple: ("a list", "lists"),
             dict: ("a mapping", "mappings")}
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in words:
        return words[hint][plural]
    if dataclasses.is_dataclass(hint):
        return f"{'mappings' if plural else 'a mapping'} of {hint.__name__} fields"
    if origin is types.UnionType:
        return " or ".join(_describe(a, plural) for a in args)
    if origin is dict:
        return f"{'mappings' if plural else 'a mapping'} of {_describe(args[0], True)} to {_describe(args[1], True)}"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _describe(args[0], True)
        elif len(set(args)) == 1:
            inner = f"{len(args)} {_describe(args[0], True)}"
        else:
            inner = ", ".join(_describe(a) for a in args)
        return f"{'lists' if plural else 'a list'} of {inner}"
    return getattr(hint, "__name__", str(hint))


def _coerce(hint, value, key: str):
    """``value`` (as YAML or :func:`to_dict` writes it) as the type ``hint`` says, e.g. a list as a
    tuple; raises :class:`_Mismatch` naming ``key`` (``DemoConfig.station.object_xy``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    bad = _Mismatch(f"{key} must be {_describe(hint)}, got {value!r}")
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, key)
    if origin is types.UnionType:   # the first member that fits
        for member in args:
            try:
                return _coerce(member, value, key)
            except _Mismatch:
                pass
        raise bad
    if hint is float:
        if is_number:
            return float(value)
        if isinstance(value, str):
            try:   # YAML 1.1 reads "2e-4" (no dot) as a string
                return float(value)
            except ValueError:
                pass
        raise bad
    if hint is int:
        if not (is_number and isinstance(value, int)):
            raise bad
        return value
    if hint is bool or hint is type(None):
        if type(value) is not hint:
            raise bad
        return value
    if hint is str:
        if not (isinstance(value, str) or is_number):
            raise bad
        return str(value)   # e.g. --set name=2024
    if hint is tuple or origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad
        if not args:
            return tuple(value)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise bad
        return tuple(_coerce(a, v, f"{key}.{i}") for i, (a, v) in enumerate(zip(args, value)))
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise bad
        if not args:
            return dict(value)
        out = {}
        for k, v in value.items():
            if args[0] is int and isinstance(k, str) and k.strip().lstrip("+-").isdigit():
                k = int(k)   # JSON (to_dict) writes integer keys as strings
            try:
                k = _coerce(args[0], k, key)
            except _Mismatch:
                raise bad from None
            out[k] = _coerce(args[1], v, f"{key}.{k}")
        return out
    return value


def _required(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]


def _build(cls, data, key: str):
    """``cls`` from a mapping; a ``ValueError`` of a nested config is prefixed by its ``key``."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise _Mismatch(f"{key} must be {_describe(cls)}, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = [k for k in data if k not in hints]
    if unknown:
        raise ValueError(f"{key}: unknown field(s) {sorted(map(str, unknown))}; valid: {sorted(hints)}")
    missing = [name for name in _required(cls) if name not in data]
    if missing:
        raise ValueError(f"{key}: missing field(s) {missing}")
    kwargs = {k: _coerce(hints[k], v, f"{key}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ValueError as exc:
        if key == cls.__name__:   # the top level: its message names the class already
            raise
        raise ValueError(f"{key}: {exc}") from exc


def from_dict(cls, data: dict):
    """Build ``cls`` from a plain mapping, as :func:`to_dict` or YAML writes it (nested mappings,
    lists for tuples); a field the mapping lacks (one added since it was written) takes its default.

    Raises:
        ValueError: a value does not fit its field's type hint (the message names the key,
            e.g. ``DemoConfig.station.object_xy``), an unknown or missing field, a bad value.
    """
    return _build(cls, data, cls.__name__)


def _child_hint(hint, key):
    """The type hint of ``hint``'s entry ``key`` (field name, list index or mapping key), or None."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return typing.get_type_hints(hint).get(key)
    if origin is types.UnionType:
        return next((h for h in (_child_hint(a, key) for a in args) if h is not None), None)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0]
    if origin is tuple and isinstance(key, int) and key < len(args):
        return args[key]
    if origin is dict and args:
        return args[1]
    return None


def _field_default(hint, key):
    """The default of field ``key`` of dataclass ``hint`` as :func:`to_dict` writes it, else ``{}``."""
    fields = {f.name: f for f in dataclasses.fields(hint)} if dataclasses.is_dataclass(hint) else {}
    f = fields.get(key)
    if f is None or (f.default_factory is dataclasses.MISSING and f.default is dataclasses.MISSING):
        return {}
    value = f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
    return json.loads(json.dumps(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value,
                                 default=list))


def _set_dotted(cls, data: dict, dotted: str, value) -> None:
    """``data[a][b]... = value`` for ``dotted`` = ``a.b...``: a number indexes a list
    (``sets.0.table``); a mapping the data lacks starts from the field's default, so
    ``station.object_xy.0`` or ``id_counts.11`` change one entry and keep the rest."""
    keys = dotted.split(".")
    if not all(keys):
        raise ValueError(f"--set {dotted}=...: empty key")
    node, hint = data, cls
    for depth, key in enumerate(keys):
        above = ".".join(keys[:depth]) or cls.__name__
        if isinstance(node, list):
            if not (key.isdigit() and int(key) < len(node)):
                indices = f"an index 0..{len(node) - 1}" if node else "an index, but the list is empty"
                raise ValueError(f"--set {dotted}: {above} is a list of {len(node)}, so {key!r} must be {indices}")
            key = int(key)
        elif isinstance(node, dict):
            key = next((k for k in node if str(k) == key), key)   # a YAML mapping's integer keys
            if key not in node and depth < len(keys) - 1:
                node[key] = _field_default(hint, key)
        else:
            raise ValueError(f"--set {dotted}: {above} is {node!r}, which has no entry {key!r}")
        hint = _child_hint(hint, key)
        if depth == len(keys) - 1:
            node[key] = value
        else:
            node = node[key]


def _unshared(node):
    """A copy of YAML data with fresh containers: YAML anchors (``*vmf_seeds``) share one list."""
    if isinstance(node, dict):
        return {k: _unshared(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_unshared(v) for v in node]
    return node


def _repository_root(folder: Path) -> Path | None:
    return next((d for d in (folder, *folder.parents) if (d / "pyproject.toml").is_file()), None)


def _resolved(value, bases: list[Path]):
    """A relative path string (or list of them) found against ``bases``, in order: the first that
    exists, else the last base; relative to the working directory if inside it, else absolute."""
    if isinstance(value, list):
        return [_resolved(v, bases) for v in value]
    if not isinstance(value, str) or not value or os.path.isabs(value):
        return value
    candidates = [Path(os.path.abspath(base / value)) for base in bases]
    path = next((c for c in candidates if c.exists()), candidates[-1])
    cwd = Path.cwd()
    return str(path.relative_to(cwd)) if path.is_relative_to(cwd) else str(path)


def _resolve_input_paths(hint, node, bases: list[Path]) -> None:
    """Resolve in place every ``INPUT_PATH`` field of the YAML data ``node`` of type ``hint``."""
    if dataclasses.is_dataclass(hint) and isinstance(node, dict):
        paths = {f.name: f.metadata.get("when") for f in dataclasses.fields(hint) if f.metadata.get("path") == "input"}
        for key, value in node.items():
            if key in paths and (paths[key] is None or paths[key](value)):   # "when": only values that are paths
                node[key] = _resolved(value, bases)
            else:
                _resolve_input_paths(_child_hint(hint, key), value, bases)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            _resolve_input_paths(_child_hint(hint, i), value, bases)


def _yaml_problem(exc) -> str:
    """PyYAML's message on one line, without its "<unicode string>" marks."""
    context, mark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
    if context and mark is not None:
        context += f" from line {mark.line + 1}, column {mark.column + 1}"
    parts = [context, getattr(exc, "problem", None)]
    return ": ".join(p for p in parts if p) or type(exc).__name__


def _read_yaml(path: Path) -> dict:
    import yaml   # here, not at import: prediction reads no YAML (models/precision imports this module)

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
        raise ValueError(f"{where}: invalid YAML ({_yaml_problem(exc)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of config keys, got {type(data).__name__} {data!r}")
    return data


def load_config(cls, path: str | Path | None = None, overrides: typing.Sequence[str] = ()):
    """Build ``cls`` from a YAML file plus ``key=value`` overrides (dotted keys nest, and a number
    indexes a list: ``sets.0.table=x``; values are YAML).

    A relative input path in the file (``INPUT_PATH`` fields) is read from the file's folder,
    else from its repository's root; output paths and override values stay relative to the
    working directory (the module docstring has the rule).

    Raises:
        FileNotFoundError: the YAML file is missing.  ValueError: malformed YAML (naming the file
            and line), a bad override, or a bad field or value (naming the key).
    """
    import yaml

    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        data = _unshared(_read_yaml(path))
        folder = Path(os.path.abspath(path.parent))
        root = _repository_root(folder)
        _resolve_input_paths(cls, data, [folder] if root in (None, folder) else [folder, root])
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like key=value")
        key, raw = (s.strip() for s in item.split("=", 1))
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ValueError(f"--set {key}: invalid YAML value {raw!r} ({_yaml_problem(exc)})") from None
        _set_dotted(cls, data, key, value)
    return from_dict(cls, data)


@dataclass(frozen=True)
class TrainConfig:
    """Training of a placement prior (``fliptosee train``).

    Attributes:
        name: run name; checkpoint and logs go to ``out_dir/name``.
        data: ground-truth table directory (an input path: see the module docstring).
        extra_data: more table directories whose train and val splits join ``data``'s (the
            general prior: ``data/blocks`` with ``data/shapes``); each split is the tables' views
            one after another, so the val proxy averages over all their val clouds.
        method: ``vmf`` (the paper's vMF-MDN), ``gmm``, ``mlp`` or ``lsg``.
        width: encoder width multiplier (1.0 = PointNet++ SSG; 0.5 = lite).
        npoint, nsample: FPS centres and ball neighbours of the two sampled encoder layers.
        normals: feed each point's estimated surface normal as 3 more input channels
            (:func:`~fliptosee.geometry.clouds.view_normals`, camera-free; prediction computes the
            same); false: xyz only, the paper's recipe.
        fused_batchnorm: PyTorch's built-in BatchNorm (faster in training) instead of the
            exact two-pass one of ``models/batchnorm.py``; see BUILD-NOTES "Encoder and heads".
        compile: ``torch.compile`` the encoder for training steps (compiled once per run).
        bf16: run the encoder under bfloat16 autocast in training (the heads and losses stay
            float32): ``true``, ``false``, or ``auto``: bf16 where the CPU has native bf16
            (AMX / AVX512-BF16, where it is faster), float32 elsewhere (emulated bf16 was 8.8x
            slower; :mod:`fliptosee.models.precision`).  A run records what it resolved to.
        n_points: points per cloud.
        n_components: mixture components M.  kappa_max: vMF concentration cap.
        train_views: cached views per training placement (of the 32-camera lattice).
        init_from: a checkpoint (a ``model.pt``, or committed weights such as
            ``fliptosee/weights/vmf_blocks.pt``) whose prior weights start this run: a fine-tune
            (say with new ``view_patterns``).  Its model settings must be this config's.  None:
            a fresh start.  A resumed run starts from its ``last.pt`` and reads it no more.
        view_patterns: how each cached training view is sampled, one pattern per view drawn
            from its seed (:mod:`fliptosee.geometry.patterns`: ``fps``, ``pixels``, ``voxel``, or
            ``<noise|holes|grazing>+<sampler>``): the clouds users have.  ``[fps]``: the
            renderer's farthest points, the paper's.  The val views stay ``fps``.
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
        device: where the encoder trains: ``auto`` (CUDA where torch sees it, else the CPU),
            ``cpu`` or ``cuda`` (an error where there is none, before any work).  The heads,
            losses and augmentation stay on the CPU (:mod:`fliptosee.models.train`).  A machine
            setting: a resumed run may change it, and the config records it as given.
    """

    name: str = "tiny_vmf"
    data: str = field(default="data/tiny", metadata=INPUT_PATH)
    extra_data: tuple[str, ...] = field(default=(), metadata=INPUT_PATH)
    out_dir: str = "runs"
    method: str = "vmf"
    width: float = 0.5
    npoint: tuple[int, int] = (512, 128)
    nsample: tuple[int, int] = (32, 64)
    normals: bool = False
    fused_batchnorm: bool = True
    compile: bool = False
    bf16: bool | str = False
    n_points: int = 1024
    n_components: int = 14
    kappa_max: float = 150.0
    train_views: int = 8
    init_from: str | None = field(default=None, metadata=INPUT_PATH)
    view_patterns: tuple[str, ...] = ("fps",)
    batch_size: int = 16
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup_steps: int = 0
    plateau_patience: int = 50
    cosine_from_epoch: int = -1
    cosine_restarts: tuple[int, ...] = ()
    restart_lr: float | tuple[float, ...] = 0.0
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
    device: str = "auto"

    def __post_init__(self):
        if self.method not in ("vmf", "gmm", "mlp", "lsg"):
            raise ValueError(f"TrainConfig.method must be vmf|gmm|mlp|lsg, got {self.method!r}")
        _require_positive(self, "width", "n_points", "n_components", "kappa_max", "train_views",
                          "batch_size", "lr", "plateau_patience", "early_stop_patience", "max_epochs",
                          "head_epochs", "head_lr", "head_patience", "eps_deg", "top_k", "threads", "workers")
        check_bf16(self.bf16, "TrainConfig.bf16")
        check_device(self.device, "TrainConfig.device")
        if not isinstance(self.normals, bool):
            raise ValueError(f"TrainConfig.normals must be true or false, got {self.normals!r}")
        if not self.view_patterns:
            raise ValueError("TrainConfig.view_patterns must name at least one pattern, e.g. [fps]")
        from fliptosee.geometry.patterns import check_pattern   # numpy only

        for pattern in self.view_patterns:
            try:
                check_pattern(pattern)
            except ValueError as e:
                raise ValueError(f"TrainConfig.view_patterns: {e}") from None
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
