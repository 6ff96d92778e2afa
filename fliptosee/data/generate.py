"""``fliptosee dataset generate``: sharded, resumable ground-truth generation.

The work unit is one object, run by :func:`fliptosee.executors.map_unordered`
(a local process pool, or Ray tasks with ``executor="ray"``).  Each finished
object is written atomically, by this process as its result arrives, to
``<out_dir>/shards/<id>.json`` together with the config digest (and, for a scan,
its mesh file's digest: the config names the mesh folder, not its contents); a
rerun skips finished shards, so a killed run loses at most the objects in flight, and an
object that raises loses only itself (a worker that dies breaks a local pool:
see :mod:`fliptosee.executors`).  Workers write nothing, so Ray workers on other
machines need no shared file system (YCB meshes excepted).  When
every shard is present they are merged, in a fixed order, into
``ground_truth.json``, which is byte-identical for the same config.  An existing table
is never replaced by one that lacks any of its objects or has another config digest
(a wrong mesh folder, a stray ``--set``) unless ``force`` is given.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fliptosee.atomic import remove_stale_temporaries, write_atomic
from fliptosee.config import DatasetConfig, to_dict
from fliptosee.data.table import SCHEMA, TABLE_NAME, TIMINGS_NAME, build_object, dumps_table
from fliptosee.executors import map_unordered
from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.polycubes import split_counts, unique_polycubes
from fliptosee.geometry.stable_faces import support_area
from fliptosee.geometry.ycb import list_ycb_ids, mesh_file, resolve_ycb_dir


def object_specs(config: DatasetConfig) -> list[dict]:
    """Every object of the dataset, in table order, with its split.

    Polycubes of each voxel count come from their own seed stream, so adding a
    voxel count never changes the shapes of another.  Shapes are unique within
    a count and counts differ between splits' sources, so no shape is in two splits.
    """
    specs = []
    if config.kind == "blocks":
        for counts, ood in ((config.id_counts, False), (config.ood_counts, True)):
            for n_vox, count in sorted(counts.items()):
                rng = np.random.default_rng(np.random.SeedSequence([config.seed, int(n_vox)]))
                shapes = unique_polycubes(int(n_vox), int(count), rng)
                if ood:
                    splits = ["ood"] * len(shapes)
                else:
                    n_tr, n_va, n_te = split_counts(len(shapes), config.split_fractions)
                    splits = ["train"] * n_tr + ["val"] * n_va + ["test"] * n_te
                    rng.shuffle(splits)
                for k, (vox, split) in enumerate(zip(shapes, splits)):
                    specs.append({"id": f"b{n_vox}_{k:04d}", "kind": "polycube", "split": split,
                                  "voxels": vox.tolist()})
    elif config.kind == "shapes":
        from fliptosee.geometry.shapes import shape_specs, split_shapes

        specs = split_shapes(shape_specs(config.seed, config.shape_counts), config.split_fractions, config.seed)
    else:
        ids = list(config.ycb_ids) or list_ycb_ids(resolve_ycb_dir(config.ycb_dir))
        specs = [{"id": i, "kind": "ycb", "split": "ycb", "voxels": None} for i in ids]
    return specs


def object_seed(config: DatasetConfig, object_id: str) -> int:
    """Seed of one object, from the base seed and its id (independent of order and workers)."""
    return int(np.random.SeedSequence([config.seed, zlib.crc32(object_id.encode())]).generate_state(1)[0])


def _shard_path(config: DatasetConfig, object_id: str) -> Path:
    return Path(config.out_dir) / "shards" / f"{object_id}.json"


def mesh_digest(config: DatasetConfig, spec: dict) -> str | None:
    """16 hex digits of the SHA-256 of a scan's mesh file; None for a polycube.

    The config digest leaves out ``ycb_dir`` (a path, not what it holds), so this is
    what tells a shard made from other meshes under the same ids.
    """
    if spec["kind"] != "ycb":
        return None
    return hashlib.sha256(mesh_file(spec["id"], config.ycb_dir).read_bytes()).hexdigest()[:16]


# What every shard holds (mesh_digest aside: shards from before it was kept lack it), and
# the keys object_ground_truth adds to a record beside the object's spec.
SHARD_KEYS = ("config_digest", "record", "wall_time_s")
GROUND_TRUTH_KEYS = ("analytic_faces", "disagreements", "drops", "mass", "modes")


def _read_shard(config: DatasetConfig, spec: dict, mesh: str | None) -> dict | None:
    """The object's shard, or None if not written yet; ``mesh``: its :func:`mesh_digest` now.

    Raises:
        ValueError: naming the shard file, if it is not a shard of this object (not JSON,
            keys missing, another object's record) or was made from another config or mesh.
    """
    path = _shard_path(config, spec["id"])
    if not path.is_file():
        return None
    try:
        shard = json.loads(path.read_bytes())
    except ValueError as err:   # JSONDecodeError, UnicodeDecodeError
        problem = f"not JSON ({err})"
    else:
        problem = _shard_problem(shard)
    if problem is None:
        if shard["config_digest"] != config.digest():
            raise ValueError(f"{path} was made with another config (digest {shard['config_digest']}, "
                             f"now {config.digest()}); use a fresh out_dir or delete the shards")
        if shard.get("mesh_digest") != mesh:
            was = "records no mesh digest (written before they were kept)" if "mesh_digest" not in shard \
                else f"was made from another mesh of {spec['id']!r} (mesh digest {shard['mesh_digest']}, now {mesh})"
            raise ValueError(f"{path} {was}; use a fresh out_dir or delete the shards")
        problem = _record_problem(shard["record"], spec)
    if problem is not None:
        raise ValueError(f"{path} is not a shard of {spec['id']}: {problem}; "
                         f"delete it and rerun to redo that object")
    return shard


def _shard_problem(shard) -> str | None:
    """What is wrong with a parsed shard's top level; None if nothing is."""
    if not isinstance(shard, dict):
        return f"a JSON {type(shard).__name__}, not an object"
    missing = [k for k in SHARD_KEYS if k not in shard]
    if missing:
        return f"no {', '.join(missing)}"
    if isinstance(shard["wall_time_s"], bool) or not isinstance(shard["wall_time_s"], (int, float)):
        return f"wall_time_s is {shard['wall_time_s']!r}, not a number"
    return None


def _record_problem(record, spec: dict) -> str | None:
    """What is wrong with a shard's record for ``spec``; None if nothing is."""
    if not isinstance(record, dict):
        return "its record is not a JSON object"
    wrong = [k for k in spec if k not in record or record[k] != spec[k]]
    if wrong:
        return f"its record's {', '.join(wrong)} differ from the object's"
    missing = [k for k in GROUND_TRUTH_KEYS if k not in record]
    if missing:
        return f"its record has no {', '.join(missing)}"
    return None


def _run_unit(config: DatasetConfig, spec: dict) -> str:
    """Worker: ground truth of one object, as the text of its shard."""
    from fliptosee.sim.ground_truth import object_ground_truth  # pydrake only in workers

    obj = build_object(spec, to_dict(config), config.ycb_dir)
    record, wall = object_ground_truth(obj, config, object_seed(config, spec["id"]))
    shard = {"config_digest": config.digest(), "mesh_digest": mesh_digest(config, spec),
             "wall_time_s": wall, "record": {**spec, **record}}
    return json.dumps(shard, sort_keys=True)


def ycb_filter(record: dict, config: DatasetConfig, obj: RigidObject) -> dict:
    """Keep a YCB object with >= N major modes (by frequency and support area) covering enough drops.

    A mode is major when its drop frequency and its support-polygon area (as a share
    of the hull's surface area, :func:`~fliptosee.geometry.stable_faces.support_area`
    on the contact points) both pass the config thresholds.
    """
    points = obj.contact_points_O(config.physics.max_contact_points)
    hull_area = obj.mesh_O.convex_hull.area
    areas = [support_area(points, m["normal_O"]) / hull_area for m in record["modes"]]
    major = [k for k, m in enumerate(record["modes"])
             if m["frequency"] >= config.ycb_major_frequency and areas[k] >= config.ycb_major_area_fraction]
    coverage = float(sum(record["modes"][k]["frequency"] for k in major))
    keep = len(major) >= config.ycb_min_major_modes and coverage >= config.ycb_min_major_coverage
    return {"keep": keep, "major_modes": major, "coverage": round(coverage, 6),
            "support_area_fraction": [round(a, 6) for a in areas]}


def generate(config: DatasetConfig, progress: bool = True, executor: str = "local",
             address: str | None = None, force: bool = False) -> Path:
    """Generate (or finish) the table for ``config``; returns the path of ``ground_truth.json``.

    ``executor`` and ``address`` pick where the objects run (see
    :func:`~fliptosee.executors.map_unordered`); the table does not depend on them.
    ``force``: replace an existing table even by one lacking some of its objects or with
    another config digest (shards from another config are still refused).

    Raises:
        ValueError: before any simulation, if the existing table would be replaced without
            ``force`` (see :func:`check_replaces`) or a shard is unusable (see ``_read_shard``).
    """
    specs = object_specs(config)
    if not force:
        check_replaces(Path(config.out_dir) / TABLE_NAME, config, specs)
    remove_stale_temporaries(Path(config.out_dir) / "shards")   # a killed driver's half-written shard
    meshes = {s["id"]: mesh_digest(config, s) for s in specs}    # each scan read once
    todo = [s for s in specs if _read_shard(config, s, meshes[s["id"]]) is None]
    if todo:
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=f"ground truth {config.name}",
                   unit="obj", disable=not progress)
        for spec, shard in map_unordered(partial(_run_unit, config), todo, config.workers, executor, address):
            write_atomic(_shard_path(config, spec["id"]), shard)
            bar.update()
        bar.close()
    return merge(config, specs, meshes)


def check_replaces(table: Path, config: DatasetConfig, specs: list[dict]) -> None:
    """Refuse to replace ``table`` by the one ``config`` makes if it would lack any of its
    objects (so also if it would hold fewer) or carry another config digest, or if the file
    there cannot be read as a table.

    Raises:
        ValueError: naming the table file and what differs, and saying ``--force``.
    """
    if not table.is_file():
        return
    try:
        old = json.loads(table.read_bytes())
        old_digest, old_ids = old["config_digest"], [o["id"] for o in old["objects"]]
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{table} exists but is not a readable table ({type(err).__name__}: {err}); "
                         f"pass --force to replace it") from None
    new_ids = {s["id"] for s in specs}
    lost = [i for i in old_ids if i not in new_ids]
    if lost:
        raise ValueError(f"{table} holds {len(old_ids)} objects and this run would write {len(specs)}, "
                         f"without {len(lost)} of them (e.g. {', '.join(lost[:5])}); check the config "
                         f"and ycb_dir, or pass --force to replace it")
    if old_digest != config.digest():
        raise ValueError(f"{table} was made with config digest {old_digest} and this run's is "
                         f"{config.digest()}; use another out_dir, or pass --force to replace it")


def merge(config: DatasetConfig, specs: list[dict], meshes: dict[str, str | None]) -> Path:
    """Merge all shards, in spec order, into the table and the timings file (``meshes``: each
    object's :func:`mesh_digest`, by id)."""
    records, timings = [], {}
    for spec in specs:
        shard = _read_shard(config, spec, meshes[spec["id"]])
        if shard is None:
            raise RuntimeError(f"shard for {spec['id']} is missing; rerun `fliptosee dataset generate`")
        record = shard["record"]
        if record["kind"] == "ycb":
            record["ycb_filter"] = ycb_filter(record, config, build_object(spec, to_dict(config), config.ycb_dir))
        records.append(record)
        timings[spec["id"]] = round(shard["wall_time_s"], 3)
    out = Path(config.out_dir)
    header = {"schema": SCHEMA, "dataset": config.name, "config_digest": config.digest(),
              "config": config.table_fields()}
    write_atomic(out / TABLE_NAME, dumps_table(header, records))
    write_atomic(out / TIMINGS_NAME, json.dumps({"wall_time_s": timings}, indent=0, sort_keys=True) + "\n")
    return out / TABLE_NAME
