"""``fliptosee evaluate``: every method on every view, verified in Drake, scored as the paper does.

For each set (a split of a ground-truth table) and each object in it, one task:

1. Render the object's eval views: placements with at least one alternative,
   the 4 fixed cameras ``EVAL_VIEWS``, each seeded by
   ``SeedSequence([seed, object_index, placement, view])``.  They are drawn by
   ``PlacementDataset(..., "eval")`` itself, so they are exactly the eval
   dataset's (and the eval render cache's) clouds, with its targets: every
   alternative mode of the placement (``max_targets`` 0), the denominator of
   Recall@k.
2. Propose max(ks) normals per view with every method variant: geometric
   baselines (seeded per view and method), learned priors (one per checkpoint
   and ranking / robustness head, batched over the object's views; one encoder
   pass per checkpoint, which every ranking, head and hull check reranks, on views
   prepared once, whose sampling indices and hull faces every checkpoint shares).
3. Verify the proposals in rank order with
   :func:`fliptosee.sim.drops.verify_proposal` on the true object at its
   placement, through the persistent :mod:`~fliptosee.eval.verify_cache`.  With
   ``stop_at_first_success`` the ranks after the first success are not
   verified and recorded as False: Success@k and Checks@k depend only on the
   first success, Recall@k not on physics, so no metric changes.
4. Keep ``ViewRecord``\\ s; after all objects, :func:`evaluate_views` per (set,
   variant, checkpoint) and mean +- std over checkpoints.

Objects run through :func:`fliptosee.executors.map_unordered`: a spawned process
pool (``workers``) or Ray tasks (``executor="ray"``); results do not depend on the
executor, worker count or order.  A failed object does not stop the others; its
error is raised after them, and since every finished object's verifications are
in the cache (``cache_dir``), a rerun simulates little more than the failed
objects' drops.  Outputs (all written atomically): ``<results_dir>/
<set>__<variant>.json`` per (set, variant), then the tables and figures of
:mod:`fliptosee.eval.report` over every result file in ``results_dir``.
"""

from __future__ import annotations

import dataclasses
import json
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fliptosee.atomic import check_output_path, remove_stale_temporaries, write_atomic
from fliptosee.config import to_dict
from fliptosee.data.table import GroundTruthTable
from fliptosee.eval.config import EvalConfig, MethodSpec
from fliptosee.eval.metrics import ViewRecord, evaluate_views
from fliptosee.eval.verify_cache import ObjectVerifier, table_folder
from fliptosee.executors import map_unordered

RESULT_SCHEMA = "fliptosee.eval_result/1"


@dataclass(frozen=True)
class Variant:
    """One scored column of a method: (method, ranking, head), over its checkpoints.

    Attributes:
        id: ``vmf`` for density ranking, ``vmf-joint-candidate_aligned`` otherwise.
        method: the :class:`MethodSpec`.  ranking, head: as evaluated (head None for density).
    """

    id: str
    method: MethodSpec
    ranking: str
    head: str | None


def variants(config: EvalConfig) -> list[Variant]:
    """Every (method, ranking, head) of the config, in config order."""
    return [Variant(vid, m, r, h) for m in config.methods for vid, r, h in m.variants()]


# ---------------------------------------------------------------- preflight (main process)
def _ycb_dir_for(eval_set, table: GroundTruthTable):
    """The mesh folder a YCB table needs, or None for polycube tables; raises if it cannot be found."""
    if not any(o.kind == "ycb" for o in table.objects):
        return None
    from fliptosee.geometry.ycb import resolve_ycb_dir

    return str(resolve_ycb_dir(eval_set.ycb_dir or table.config.get("ycb_dir")))


def check_inputs(config: EvalConfig) -> dict[str, GroundTruthTable]:
    """Fail fast, before any process starts: output folders and result files, tables, splits,
    mesh folders and checkpoints.

    Returns:
        the loaded table of each set, by set name.
    Raises:
        FileNotFoundError: a missing table, mesh folder or checkpoint.
        ValueError: ``results_dir``, a result file or ``cache_dir`` that cannot be written, an
            unknown split, a ranking the checkpoint cannot do, ks beyond a mixture's component
            count, or the hull check on a regressor.
    """
    check_output_path(config.results_dir, "EvalConfig.results_dir", folder=True)
    for s in config.sets:
        for v in variants(config):
            check_output_path(result_path(config.results_dir, s.name, v.id), "EvalConfig.results_dir")
    if config.cache_dir:
        check_output_path(config.cache_dir, "EvalConfig.cache_dir", folder=True)
    tables = {}
    for s in config.sets:
        if not Path(s.table).exists():
            raise FileNotFoundError(f"set {s.name!r}: table directory {s.table} does not exist")
        table = GroundTruthTable.load(s.table)
        if s.split not in table.splits():
            raise ValueError(f"set {s.name!r}: split {s.split!r} is not in {s.table} "
                             f"(splits: {sorted(table.splits())})")
        _ycb_dir_for(s, table)
        tables[s.name] = table
    for m in config.methods:
        for path in m.checkpoints:
            if not Path(path).is_file():
                raise FileNotFoundError(f"method {m.name!r}: checkpoint not found: {path}")
        if not m.learned:
            continue
        from fliptosee.models.regression import REGRESSORS
        from fliptosee.models.checkpoint import load_checkpoint

        for path in m.checkpoints:
            ck = load_checkpoint(path)
            method = ck["model_args"]["method"]
            for option, what in ((m.hull, "the hull check"), (m.mirror, "the mirror average")):
                if option and method in REGRESSORS:
                    raise ValueError(f"method {m.name!r}: {what} scores candidates by a mixture "
                                     f"prior's density; {path} is a {method} regressor")
            if method not in REGRESSORS and config.k_max > ck["model_args"]["prior"]["n_components"]:
                raise ValueError(f"method {m.name!r}: ks go up to {config.k_max}, but {path} has only "
                                 f"{ck['model_args']['prior']['n_components']} mixture components "
                                 f"(its candidates are their means)")
            heads = ck.get("robustness_heads", {})
            missing = [h for h in m.heads if h not in heads] if m.rankings != ("density",) else []
            if missing:
                raise ValueError(f"method {m.name!r}: {path} has robustness heads {sorted(heads)}; "
                                 f"rankings {list(m.rankings)} need {missing} (use rankings: [density])")
    return tables


def select_objects(config: EvalConfig, table: GroundTruthTable, split: str) -> list[int]:
    """Indices into ``table.objects`` evaluated for a split: kept, with >= 1 alternative mode,
    in table order; with ``max_objects`` n > 0, n of them evenly spaced over that order (the
    first, the last and every (len / n)-th between), so a subset spans every voxel count."""
    out = [k for k, o in enumerate(table.objects)
           if o.split == split and o.kept and len(o.raw["modes"]) >= 2]
    if not config.max_objects or config.max_objects >= len(out):
        return out
    if config.max_objects == 1:
        return out[:1]
    picks = np.linspace(0, len(out) - 1, config.max_objects).round().astype(int)
    return [out[i] for i in picks]


# ---------------------------------------------------------------- worker
_STATE: dict = {}


def _init_worker(config: EvalConfig) -> None:
    import torch

    torch.set_num_threads(config.threads)
    _STATE.clear()
    _STATE["config"] = config


def _dataset(set_index: int):
    """The eval-mode PlacementDataset of a set (cached per worker)."""
    key = ("dataset", set_index)
    if key not in _STATE:
        from fliptosee.data.dataset import PlacementDataset

        config: EvalConfig = _STATE["config"]
        s = config.sets[set_index]
        table = GroundTruthTable.load(s.table)
        every = max(len(o.raw["modes"]) - 1 for o in table.objects)
        _STATE[key] = PlacementDataset(table, s.split, "eval", config.n_points, config.seed,
                                       ycb_dir=_ycb_dir_for(s, table),
                                       max_targets=config.max_targets or max(every, 1))
    return _STATE[key]


def _prior(path: str, head: str | None):
    key = ("prior", path, head)
    if key not in _STATE:
        from fliptosee.prior import PlacementPrior

        _STATE[key] = PlacementPrior.load(path, robustness=head, device=_STATE["config"].device)
    return _STATE[key]


def _method_rng(seed: int, object_index: int, placement: int, view: int, method: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(
        [seed, object_index, placement, view, zlib.crc32(method.encode())]))


def _propose(config: EvalConfig, variant: Variant, checkpoint: str | None, draws,
             prepared: dict, encoded: dict) -> list[np.ndarray]:
    """(K_v, 3) ranked proposals in C for each draw (view) of one object.

    ``encoded`` maps a checkpoint to its encoding of these draws: every variant of a
    checkpoint (rankings, heads, the hull check) ranks the one encoder pass (with the
    draws' mirror images too where any method averages over them).  ``prepared``
    maps a point count to the draws' :class:`~fliptosee.prior.PreparedClouds`: every
    checkpoint encodes them, so their FPS / ball-query indices and hull faces are computed once.
    """
    k = config.k_max
    if checkpoint is None:
        from fliptosee.baselines.geometric import GEOMETRIC_METHODS

        propose = GEOMETRIC_METHODS[variant.method.name]
        return [np.asarray(propose(d.observation.points_C, k,
                                   rng=_method_rng(config.seed, d.object_index, d.placement, d.view,
                                                   variant.method.name))[0], dtype=float).reshape(-1, 3)
                for d in draws]
    prior = _prior(checkpoint, variant.head)
    if checkpoint not in encoded:
        from fliptosee.prior import PreparedClouds

        if prior.n_points not in prepared:
            # The views are sampled as the training views are (FPS, random order): used in their order.
            prepared[prior.n_points] = PreparedClouds([d.observation.points_C for d in draws], prior.n_points,
                                                      seed=config.seed, keep_order=True)
        mirror = any(m.mirror and checkpoint in m.checkpoints for m in config.methods)
        encoded[checkpoint] = prior.encode(prepared[prior.n_points], mirror=mirror)
    batch = prior.propose_encoded(encoded[checkpoint], k, variant.ranking, hull=variant.method.hull,
                                  mirror=variant.method.mirror)
    return [np.array([p.normal_C for p in props], dtype=float).reshape(-1, 3) for props in batch]


def evaluate_object(set_index: int, object_index: int) -> dict:
    """All views x variants x checkpoints of one object (runs in a worker, or inline).

    Returns:
        {"set", "object_index", "object_id", "rows": {(variant id, checkpoint #): [per-view dict]},
         "hits", "misses", "drops", "seconds"}; a per-view dict holds placement, view,
         success (K,), proposals_C (K, 3), targets_C (T, 3) and n_verified.
    """
    t0 = time.perf_counter()
    config: EvalConfig = _STATE["config"]
    ds = _dataset(set_index)
    table = ds.table
    record = table.objects[object_index]
    draws = [ds.draw(i) for i, (e, _) in enumerate(ds.samples) if ds.entries[e].object_index == object_index]
    verify = ObjectVerifier(ds, object_index, config.cache_dir)

    rows: dict[tuple[str, int], list[dict]] = {}
    prepared: dict = {}
    encoded: dict = {}
    try:
        for v in variants(config):
            for c, checkpoint in enumerate(v.method.checkpoints or (None,)):
                out = []
                for d, P in zip(draws, _propose(config, v, checkpoint, draws, prepared, encoded)):
                    success = np.zeros(len(P), dtype=bool)
                    n_verified = 0
                    for i, n_C in enumerate(P):
                        n_verified += 1
                        success[i] = verify(d.placement, n_C)
                        if success[i] and config.stop_at_first_success:
                            break
                    out.append({"placement": d.placement, "view": d.view, "success": success,
                                "proposals_C": P, "targets_C": np.asarray(d.targets_C, dtype=float),
                                "n_verified": n_verified})
                rows[(v.id, c)] = out
    except Exception as exc:
        unsaved = ""
        try:
            verify.cache.flush()  # keep the drops made before the error
        except Exception as flush_exc:  # said in the message: it crosses the process boundary
            unsaved = f" (and its verification cache could not be saved: {flush_exc!r})"
        raise RuntimeError(f"set {config.sets[set_index].name!r}, object {record.id!r}: {exc}{unsaved}") from exc
    verify.cache.flush()
    return {"set": set_index, "object_index": object_index, "object_id": record.id, "rows": rows,
            "hits": verify.cache.hits, "misses": verify.cache.misses, "drops": verify.drops,
            "seconds": time.perf_counter() - t0}


def _evaluate_task(task: tuple[int, int]) -> dict:
    return evaluate_object(*task)


# ---------------------------------------------------------------- main
def _summarise(config: EvalConfig, set_index: int, variant: Variant, objects: list[dict],
               eps_rad: float, n_total: int, table: GroundTruthTable) -> dict:
    """The result document of one (set, variant): metrics per checkpoint, mean and std."""
    per_checkpoint = []
    n_ck = max(1, len(variant.method.checkpoints))
    for c in range(n_ck):
        records, n_verified = [], 0
        for o in objects:
            for r in o["rows"][(variant.id, c)]:
                records.append(ViewRecord(o["object_id"], r["placement"], r["success"], r["proposals_C"],
                                          r["targets_C"]))
                n_verified += r["n_verified"]
        m = evaluate_views(records, config.ks, eps_rad)
        per_checkpoint.append({"checkpoint": variant.method.checkpoints[c] if variant.method.learned else None,
                               "success": m["success"].tolist(), "checks": m["checks"].tolist(),
                               "recall": m["recall"].tolist(), "verifications": n_verified})
    stats = {}
    for name in ("success", "checks", "recall"):
        a = np.array([p[name] for p in per_checkpoint])
        stats[name] = {"mean": a.mean(axis=0).tolist(),
                       "std": (a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(a.shape[1])).tolist()}
    s = config.sets[set_index]
    n_views = sum(len(o["rows"][(variant.id, 0)]) for o in objects)
    return {"schema": RESULT_SCHEMA, "set": s.name, "table": s.table, "split": s.split,
            "table_digest": table.header["config_digest"], "variant": variant.id,
            "method": variant.method.name, "label": variant.method.label, "learned": variant.method.learned,
            "ranking": variant.ranking, "head": variant.head, "hull": variant.method.hull,
            "mirror": variant.method.mirror, "k": list(config.ks),
            "n_checkpoints": n_ck, "n_objects": len(objects), "n_objects_in_split": n_total,
            "n_placements": len({(o["object_id"], r["placement"]) for o in objects
                                 for r in o["rows"][(variant.id, 0)]}),
            "n_views": n_views, "seed": config.seed, "n_points": config.n_points,
            "max_targets": config.max_targets,
            "stop_at_first_success": config.stop_at_first_success,
            **stats, "per_checkpoint": per_checkpoint}


def result_path(results_dir: str | Path, set_name: str, variant_id: str) -> Path:
    return Path(results_dir) / f"{set_name}__{variant_id}.json"


def run(config: EvalConfig, progress: bool = True, executor: str = "local", address: str | None = None) -> dict:
    """Evaluate every set x method of ``config``; write results, tables and figures.

    ``executor`` and ``address`` pick where the objects run (see
    :func:`~fliptosee.executors.map_unordered`); the results do not depend on them.

    Returns:
        {"results": [json paths], "reports": [md/png paths], "objects": n evaluated,
         "objects_in_sets": n without max_objects, "object_seconds": summed per-object task time, "views": n,
         "drops": verifications simulated, "cache_hits": n, "cache_misses": n,
         "hit_rate": hits / (hits + misses), "seconds": wall time,
         "summary_seconds": of it, after the last object (metrics, result files, reports)}.
    """
    t0 = time.perf_counter()
    if config.device != "cpu":   # `cuda` without one fails before any work
        from fliptosee.models.precision import resolve_device

        resolve_device(config.device, "EvalConfig.device")
    tables = check_inputs(config)
    if config.cache_dir:   # what workers killed mid-write left (a rerun redoes their drops); sets may share a table
        for digest in {t.header["config_digest"] for t in tables.values()}:
            remove_stale_temporaries(table_folder(config.cache_dir, digest))
    tasks = []
    totals = {}
    for si, s in enumerate(config.sets):
        table = tables[s.name]
        chosen = select_objects(config, table, s.split)
        totals[si] = len(select_objects(dataclasses.replace(config, max_objects=0), table, s.split))
        if not chosen:
            raise ValueError(f"set {s.name!r}: no object of split {s.split!r} has two or more modes")
        tasks.extend((si, k) for k in chosen)
    bar = tqdm(total=len(tasks), desc=f"evaluate {config.name}", unit="obj", disable=not progress)
    done: list[dict] = []
    inline = executor == "local" and config.workers == 1
    if inline:
        import torch

        threads = torch.get_num_threads()
    try:
        for _, result in map_unordered(_evaluate_task, tasks, config.workers, executor, address,
                                       initializer=_init_worker, initargs=(config,),
                                       cpus_per_unit=config.threads):
            done.append(result)
            bar.update()
    finally:
        if inline:  # _init_worker ran in this process
            torch.set_num_threads(threads)
            _STATE.clear()
    bar.close()
    t_summary = time.perf_counter()
    done.sort(key=lambda o: (o["set"], o["object_index"]))

    paths = []
    for si, s in enumerate(config.sets):
        objects = [o for o in done if o["set"] == si]
        eps_rad = float(np.deg2rad(tables[s.name].config["eps_deg"]))
        for v in variants(config):
            doc = _summarise(config, si, v, objects, eps_rad, totals[si], tables[s.name])
            path = result_path(config.results_dir, s.name, v.id)
            write_atomic(path, json.dumps(doc, indent=1) + "\n")
            paths.append(path)
    from fliptosee.eval.report import write_reports

    hits, misses = sum(o["hits"] for o in done), sum(o["misses"] for o in done)
    summary = {"results": [str(p) for p in paths], "objects": len(done), "objects_in_sets": sum(totals.values()),
               "object_seconds": sum(o["seconds"] for o in done),
               "views": sum(len(o["rows"][next(iter(o["rows"]))]) for o in done),
               "drops": sum(o["drops"] for o in done), "cache_hits": hits, "cache_misses": misses,
               "hit_rate": hits / max(hits + misses, 1), "seconds": time.perf_counter() - t0,
               "config": to_dict(config)}
    summary["reports"] = [str(p) for p in write_reports(config.results_dir, config.name,
                                                         [s.name for s in config.sets])]
    summary["seconds"] = time.perf_counter() - t0
    summary["summary_seconds"] = time.perf_counter() - t_summary
    return summary
