"""``fliptosee train``: the prior, then its robustness heads, top to bottom.

1. Render caches (train: ``train_views`` views per placement; val: the 4 eval views),
   then the FPS / ball-query indices of every cached cloud, once.  Both depend on
   distances only, so they stay valid under the yaw and mirror augmentations; the jitter is
   applied after them (it perturbs the points, not the neighbourhoods).  With ``normals``,
   each cached cloud's :func:`~fliptosee.geometry.clouds.view_normals` too, once (the
   resampled cloud, as prediction computes them on its prepared cloud); they are directions,
   turned with the yaw and mirror, and, like the indices, not recomputed after the jitter.
2. Prior: Adam + linear warm-up + ReduceLROnPlateau (x0.5 on val loss), optionally
   a cosine decay to 0 over the last epochs (``cosine_from_epoch``; warm restarts at
   ``cosine_restarts``), + early stopping; one epoch = one random cached view of every training placement,
   yawed about gravity (and, from ``mirror_from_epoch``, mirrored on a fair coin) and
   jittered, with targets yawed identically.  The encoder
   may run compiled and under bf16 autocast (``bf16: auto``: where the CPU has native
   bf16, :mod:`~fliptosee.models.precision`); heads and losses stay float32.
3. Robustness heads (vMF and GMM priors only), the prior frozen: its float32
   features and top-k candidates of every cached view are computed once, then one
   head is trained on candidate-aligned targets and one mode-supervised.
Each epoch writes ``last.pt`` (resumable), ``log.csv`` and the best one ``best.pt``; a
checkpoint (:mod:`fliptosee.models.checkpoint`) carries the model args, the train
config, the RNG states and the table digest.  ``log.csv`` and ``curve.png`` (at the end) record the run:
per epoch, ``time_s`` is the wall-clock seconds of training so far and ``cpu_hours`` the
CPU-hours so far, defined as core-hours: each leg's wall-clock hours times its torch
intra-op threads (``torch.get_num_threads()``), summed over the resumed legs (both continue
from ``last.pt``); ``process_hours`` the CPU time the training process itself used
(``time.process_time()``: every thread's user and system time, summed over ranks and legs),
which, unlike ``cpu_hours``, does not grow when other work shares the cores; ``cpu_kind`` names the machine of the epoch
(:func:`~fliptosee.models.precision.device_kind`: ``AMX``, ``AVX512-BF16``, ``AVX2``, or
``CUDA <GPU>``).  Both clocks count the epochs (training, validation, checkpoints), not the
one-off render caches and indices that runs share.  ``benchmarks/learning_curve.py`` plots
runs against CPU-hours.

Device (``TrainConfig.device``, :func:`~fliptosee.models.precision.resolve_device`): the
encoder, nearly all of the work, runs there; in one process, the heads, losses, augmentation, RNG and
cached indices stay on the CPU, so the data path and the random draws are the same on every
device, and checkpoints hold CPU tensors (a run from CUDA loads and resumes on a CPU).  Per
device: ``bf16: auto`` asks the GPU on CUDA; ``torch.compile`` and the fused (torch's)
BatchNorm apply on both as set (cuDNN's BatchNorm is the fused one on CUDA); the thread count
still sets the CPU's share.  On CUDA ``cpu_hours`` is still wall-clock hours times threads:
compare curves of one ``cpu_kind`` only.

Several GPUs: ``torchrun --nproc_per_node=N -m fliptosee.cli train --config ...`` starts N
processes (ranks; :func:`torchrun_ranks` reads torchrun's environment, and a process without it
is the single-process run, unchanged) in one process group: nccl on CUDA, rank on
``cuda:LOCAL_RANK``, or gloo on the CPU.  Each epoch's batches are the single-process run's, in
its seeded order, dealt round-robin to the ranks; DistributedDataParallel (DDP) averages the
gradients, so an optimiser step takes ``batch_size x N`` samples, the effective batch, and an
epoch N times fewer steps (warm-up and cosine count steps).  ``lr`` is not scaled: scale it
yourself (``--set lr=...``) for the linear-scaling rule.  BatchNorm normalises each rank's
``batch_size`` samples, as a plain run does (no SyncBatchNorm); rank 0's running statistics are
broadcast before every step and at each epoch's end.  Validation is sharded, each rank scoring
1/N of the clouds with the sums all-reduced: 1/N of the cost, and every rank takes the same
plateau, early-stopping and best-checkpoint decisions (validating on rank 0 alone would leave the
others idle and need those decisions broadcast).  Rank 0 alone renders the caches (the others
wait, then read them), writes the checkpoints, ``log.csv`` and ``curve.png``, shows progress and
trains the robustness heads (small, on CPU features).  Every rank resumes from ``last.pt``, with
as many ranks as wrote it.  ``cpu_hours`` counts every rank's threads and ``cpu_kind`` says
`` xN``.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import timedelta
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from fliptosee.atomic import atomic_open, remove_stale_temporaries, save_png, write_atomic
from fliptosee.config import TrainConfig, to_dict
from fliptosee.data.cache import ViewCache, build_view_cache
from fliptosee.data.table import GroundTruthTable
from fliptosee.geometry.clouds import view_normals
from fliptosee.models.canonical import encode_in_K, to_K
from fliptosee.models.checkpoint import build_net, load_checkpoint, model_args, save_checkpoint, write_model_card
from fliptosee.models.pointnet2 import PointNet2Config, SAIndices
from fliptosee.models.precision import device_kind, resolve_bf16, resolve_device, to_device
from fliptosee.models.prior import PlacementPriorNet, PriorConfig
from fliptosee.models.regression import REGRESSORS
from fliptosee.models.robustness import (RobustnessHead, candidate_aligned_targets, mode_supervised_targets,
                                         robustness_bce)

ROBUSTNESS_TARGETS = ("candidate_aligned", "mode_supervised")
T = TypeVar("T")


def _yaw_draws(B: int, N: int, gen: torch.Generator, jitter: float, mirror: bool
               ) -> tuple[Tensor, Tensor, Tensor | None]:
    """The random draws of one :func:`yaw_batch` of B clouds of N points, in its order.

    Returns:
        (B,) yaw angles, (B,) mirror signs (all 1 without ``mirror``: nothing drawn) and
        (B, N, 3) jitter offsets (None for ``jitter`` 0: nothing drawn).
    """
    a = torch.rand(B, generator=gen) * (2 * math.pi)
    flip = torch.where(torch.rand(B, generator=gen) < 0.5, -1.0, 1.0) if mirror else torch.ones(B)
    noise = jitter * torch.randn((B, N, 3), generator=gen) if jitter > 0 else None
    return a, flip, noise


def yaw_batch(points: Tensor, targets: Tensor, gen: torch.Generator, jitter: float,
              mirror: bool = False, normals: Tensor | None = None) -> tuple[Tensor, ...]:
    """Rotate each sample by a random yaw about +z (points and targets alike) and jitter the points.

    With ``mirror``, each sample is first mirrored (x -> -x) on a fair coin, so with the yaw
    it is reflected through a random vertical plane; gravity is unchanged, and the mirror
    image of a resting object rests on the mirrored faces.  The coins are drawn after the
    angles, so ``mirror=False`` draws what it always did.

    Args:
        points: (B, N, 3).  targets: (B, T, 3).  normals: (B, N, 3) the points' normals, or None.
    Returns:
        (points, targets), and with ``normals`` those turned alike (not jittered) as a third.
    """
    B, N = points.shape[:2]
    a, flip, noise = _yaw_draws(B, N, gen, jitter, mirror)
    c, s = torch.cos(a), torch.sin(a)
    R = torch.zeros(B, 3, 3)   # yaw(a) @ diag(flip, 1, 1)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = flip * c, -s, flip * s, c, 1.0
    points = points @ R.transpose(1, 2)
    if noise is not None:
        points = points + noise
    if normals is not None:
        return points, targets @ R.transpose(1, 2), normals @ R.transpose(1, 2)
    return points, targets @ R.transpose(1, 2)


def success_at_1(net: nn.Module, out: dict, targets: Tensor, mask: Tensor, eps_rad: float,
                 ranking: str = "density", candidates: int = 1) -> Tensor:
    """(B,) bool: the top-1 proposal lies within eps of a valid target (the val Success@1 proxy).

    ``ranking`` other than density reranks the top ``candidates`` by density, as
    :class:`~fliptosee.prior.PlacementPrior` does with its ``top_k``."""
    if ranking == "density":
        top = net.propose(out, k=1)["normals"][:, 0]     # (B, 3)
    else:
        top = net.propose(out, k=1, ranking=ranking, candidates=candidates)["normals"][:, 0]
    cos = torch.einsum("bc,btc->bt", top, targets).masked_fill(~mask, -2.0)
    return cos.max(dim=1).values >= math.cos(eps_rad)


def _batches(n: int, size: int, rng: np.random.Generator | None):
    order = rng.permutation(n) if rng is not None else np.arange(n)
    for i in range(0, n, size):
        yield order[i:i + size]


def _train_batches(n: int, size: int, rng: np.random.Generator | None):
    """:func:`_batches` without a last batch of one (BatchNorm needs two samples)."""
    return (b for b in _batches(n, size, rng) if len(b) >= 2)


def _views_per_entry(cache: ViewCache) -> list[np.ndarray]:
    """Cache rows of each placement entry, for drawing one view per placement per epoch."""
    return [np.flatnonzero(cache.entry == e) for e in range(len(cache.targets_C))]


def _pick_views(views_of: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """(E,) one random cached view (cache row) per placement."""
    return np.array([v[rng.integers(len(v))] for v in views_of])


@torch.no_grad()
def cache_indices(net: nn.Module, points: np.ndarray, chunk: int = 256, progress: bool = False,
                  desc: str = "indices", root: str | Path | None = None) -> tuple[np.ndarray, ...]:
    """FPS / ball-query indices of every cloud (S, N, 3), as int16 arrays (c1, n1, c2, n2).

    With ``root``, they are kept in ``root/indices-<hash>.npz``, keyed by the clouds' bytes
    and the encoder's sampling settings, so runs on the same cache compute them once.
    """
    if points.shape[1] > np.iinfo(np.int16).max:
        raise ValueError(f"clouds of {points.shape[1]} points do not fit int16 indices")
    path = None
    if root is not None:
        c = net.encoder.config
        key = hashlib.sha256(points.tobytes() + repr((c.npoint, c.radius, c.nsample)).encode()).hexdigest()[:16]
        path = Path(root) / f"indices-{key}.npz"
        if path.is_file():
            with np.load(path) as f:
                return tuple(f[name] for name in ("c1", "n1", "c2", "n2"))
    parts: list[list[np.ndarray]] = [[], [], [], []]
    for i in tqdm(range(0, len(points), chunk), desc=desc, unit="chunk", disable=not progress):
        idx1, idx2 = net.indices(torch.from_numpy(points[i:i + chunk]))
        for part, t in zip(parts, (*idx1, *idx2)):
            part.append(t.to(torch.int16).numpy())
    out = tuple(np.concatenate(p) for p in parts)
    if path is not None:
        with atomic_open(path) as f:   # runs sharing a cache may race
            np.savez(f, **dict(zip(("c1", "n1", "c2", "n2"), out)))
    return out


def take_indices(cached: tuple[np.ndarray, ...], rows: np.ndarray) -> tuple[SAIndices, SAIndices]:
    """The cached indices of some clouds, as the encoder takes them."""
    c1, n1, c2, n2 = (torch.from_numpy(a[rows]).long() for a in cached)
    return SAIndices(c1, n1), SAIndices(c2, n2)


def cache_normals(net: nn.Module, points: np.ndarray, progress: bool = False, desc: str = "normals",
                  root: str | Path | None = None) -> np.ndarray | None:
    """(S, N, 3) float32 :func:`~fliptosee.geometry.clouds.view_normals` of every cloud (S, N, 3),
    for an encoder that takes normals (``normals_k`` > 0); None for one that takes xyz only.

    With ``root``, they are kept in ``root/normals-<hash>.npz``, keyed by the clouds' bytes and k,
    as :func:`cache_indices` keeps the indices.
    """
    k = net.encoder.config.normals_k
    if not k:
        return None
    path = None
    if root is not None:
        key = hashlib.sha256(points.tobytes() + repr(("view_normals", k)).encode()).hexdigest()[:16]
        path = Path(root) / f"normals-{key}.npz"
        if path.is_file():
            with np.load(path) as f:
                return f["normals"]
    out = np.stack([view_normals(c, k).astype(np.float32)
                    for c in tqdm(points, desc=desc, unit="cloud", disable=not progress)])
    if path is not None:
        with atomic_open(path) as f:   # runs sharing a cache may race
            np.savez(f, normals=out)
    return out


def take_normals(cached: np.ndarray | None, rows: np.ndarray) -> Tensor | None:
    """The cached normals of some clouds (:func:`cache_normals`; None stays None)."""
    return None if cached is None else torch.from_numpy(cached[rows])


def forward(net: nn.Module, encoder, points: Tensor, indices, bf16: bool,
            device: torch.device = torch.device("cpu"), normals: Tensor | None = None) -> dict[str, Tensor]:
    """``net(points, indices)`` through ``encoder`` (e.g. compiled), optionally under bf16 autocast;
    ``normals``: the points' (B, N, 3), for an encoder that takes them.

    Autocast covers the encoder only: the heads and losses run in float32.  The encoder runs
    on ``device`` (where the caller put it); its feature goes to where the heads are: the CPU,
    where the heads and losses run (on the CPU every move is a no-op), or ``device`` too in a
    distributed run (:func:`train_prior`).
    """
    h, R_CK = encode_in_K(encoder, points.to(device), to_device(indices, device), bf16,
                          normals_C=None if normals is None else normals.to(device))
    heads = next(net.head.parameters()).device
    return net.decode(h.to(heads), R_CK.to(heads))


class _TrainStep(nn.Module):
    """:func:`forward` as a module: the one :class:`DistributedDataParallel` wraps (it must see the forward
    whose backward it averages); a plain run calls it unwrapped.  ``encoder`` is ``net.encoder``, or
    that compiled (the same parameters)."""

    def __init__(self, net: nn.Module, encoder: nn.Module, bf16: bool, device: torch.device):
        super().__init__()
        self.net, self.encoder, self.bf16, self.device = net, encoder, bf16, device

    def forward(self, points: Tensor, indices: tuple[SAIndices, SAIndices],
                normals: Tensor | None = None) -> dict[str, Tensor]:
        return forward(self.net, self.encoder, points, indices, self.bf16, self.device, normals)


def _val_sums(net: nn.Module, cache: ViewCache, eps_rad: float, rows: np.ndarray,
              indices: tuple[np.ndarray, ...] | None, bf16: bool, batch_size: int,
              normals: np.ndarray | None = None) -> tuple[float, Tensor]:
    """The summed val loss and the (S,) Success@1 hits of the S cache ``rows`` (the caller sets eval mode;
    ``normals``: :func:`cache_normals` of exactly those rows, for an encoder that takes them, else computed)."""
    if normals is None:
        normals = cache_normals(net, cache.points_C[rows])
    device = next(net.encoder.parameters()).device
    heads = next(net.head.parameters()).device
    losses, hits = [], []
    for b in _batches(len(rows), batch_size, None):
        idx = rows[b]
        points = torch.from_numpy(cache.points_C[idx])
        e = cache.entry[idx]
        targets = torch.from_numpy(cache.targets_C[e]).to(heads)
        mask = torch.from_numpy(cache.target_mask[e]).to(heads)
        out = forward(net, net.encoder, points, take_indices(indices, b) if indices else None, bf16, device,
                      take_normals(normals, b))
        losses.append(float(net.nll(out, targets, mask)) * len(idx))
        hits.append(success_at_1(net, out, targets, mask, eps_rad))
    return sum(losses), torch.cat(hits) if hits else torch.zeros(0, dtype=torch.bool)


@torch.no_grad()
def evaluate(net: nn.Module, cache: ViewCache, eps_rad: float, rows: np.ndarray | None = None,
             indices: tuple[np.ndarray, ...] | None = None, bf16: bool = False, batch_size: int = 64,
             normals: np.ndarray | None = None) -> dict:
    """Mean val loss and Success@1 proxy over cached clouds (eval mode, no augmentation).

    Args:
        rows: the cache rows to evaluate (default all).  indices, normals: :func:`cache_indices`
            and :func:`cache_normals` of exactly those rows, in that order (default: computed here).
    The encoder runs where its parameters are (:func:`forward`).
    """
    net.eval()
    rows = np.arange(len(cache)) if rows is None else rows
    loss, hits = _val_sums(net, cache, eps_rad, rows, indices, bf16, batch_size, normals)
    return {"loss": loss / len(rows), "success1": float(hits.float().mean())}


@torch.no_grad()
def evaluate_sharded(net: nn.Module, cache: ViewCache, eps_rad: float, rows: np.ndarray,
                     indices: tuple[np.ndarray, ...], bf16: bool, ranks: Ranks, batch_size: int = 64,
                     normals: np.ndarray | None = None) -> dict:
    """:func:`evaluate` of ``rows`` under torchrun: rank r scores rows r, r + W, ... of the W ranks, and the sums
    are all-reduced, so each rank scores 1/W of the clouds and every rank gets the same metrics of all of them
    (its plateau rule, early stopping and best checkpoint agree with rank 0's)."""
    net.eval()
    mine = slice(ranks.rank, None, ranks.world_size)
    loss, hits = _val_sums(net, cache, eps_rad, rows[mine], tuple(a[mine] for a in indices), bf16, batch_size,
                           None if normals is None else normals[mine])
    loss, n_hits, n = _all_sum([loss, float(hits.sum()), len(hits)], next(net.parameters()).device)
    return {"loss": loss / n, "success1": n_hits / n}


def val_rows(cfg: TrainConfig, val: ViewCache) -> np.ndarray:
    """The fixed, seeded val subset checked every epoch (``cfg.val_clouds``; all if 0)."""
    if not cfg.val_clouds or cfg.val_clouds >= len(val):
        return np.arange(len(val))
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3]))
    return np.sort(rng.choice(len(val), cfg.val_clouds, replace=False))


def _rng_state(np_rng: np.random.Generator, gen: torch.Generator) -> dict:
    return {"numpy": json.dumps(np_rng.bit_generator.state), "torch": gen.get_state(),
            "torch_global": torch.get_rng_state()}


def _set_rng_state(state: dict, np_rng: np.random.Generator, gen: torch.Generator) -> None:
    np_rng.bit_generator.state = json.loads(state["numpy"])
    gen.set_state(state["torch"])
    torch.set_rng_state(state["torch_global"])


def _plot_curve(rows: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure   # no pyplot: never touches the caller's backend

    ep = [r["epoch"] for r in rows]
    fig = Figure(figsize=(9, 3.2))
    ax = fig.subplots(1, 2)
    ax[0].plot(ep, [r["train_loss"] for r in rows], label="train")
    ax[0].plot(ep, [r["val_loss"] for r in rows], label="val")
    ax[0].set_xlabel("epoch"), ax[0].set_ylabel("loss"), ax[0].legend()
    ax[1].plot(ep, [100 * r["val_success1"] for r in rows])
    ax[1].set_xlabel("epoch"), ax[1].set_ylabel("val Success@1 proxy (%)")
    fig.tight_layout()
    save_png(fig, path)


def cosine_lr(cfg: TrainConfig, start_lr: float, epoch: int, i: int, steps_per_epoch: int) -> float:
    """The cosine schedule's lr at step ``i`` of ``epoch`` (>= ``cfg.cosine_from_epoch``).

    The cycles run between ``cosine_from_epoch``, each of ``cosine_restarts`` and
    ``max_epochs``; each falls from its starting lr (``start_lr`` for the first,
    ``restart_lr`` or else ``start_lr`` for the restarts) to 0 at its end.
    """
    bounds = cfg.cosine_bounds()
    c = max(j for j in range(len(bounds) - 1) if bounds[j] <= epoch)
    peak = (cfg.restart_lrs()[c - 1] or start_lr) if c else start_lr
    done = ((epoch - bounds[c]) * steps_per_epoch + i) / ((bounds[c + 1] - bounds[c]) * steps_per_epoch)
    return peak * 0.5 * (1 + math.cos(math.pi * done))


# What a resumed run may change: the run's place, its machine settings, the schedule (lr, mirroring) from here on,
# when to stop and the heads.  Anything else (data, model, optimiser, sampling) must be the checkpoint's.
RESUMABLE_CHANGES = frozenset({
    "name", "out_dir", "cache_dir", "threads", "workers", "device", "compile", "bf16", "max_epochs", "cosine_from_epoch",
    "cosine_restarts", "restart_lr", "mirror_from_epoch", "time_budget_min", "early_stop_patience", "plateau_patience",
    "robustness_heads", "head_epochs", "head_lr", "head_patience", "top_k", "init_from"})   # top_k: not for LSG (below)


def _check_resume(ck: dict, cfg: TrainConfig, table_digest: str | None, path: Path) -> None:
    """Refuse to resume ``path`` under another table or a config that trains something else.

    ``data`` (and ``extra_data``) are paths as the leg's working directory saw them (a config
    read from elsewhere gives them absolute): where both digests are known, the same digest
    (:func:`data_digest`) is the same data wherever the tables are found; without them the
    paths must match.
    """
    if table_digest and ck.get("table_digest") and ck["table_digest"] != table_digest:
        raise ValueError(f"{path} was trained on table {ck['table_digest']}, not {table_digest}: "
                         f"the data changed; use another run name (or delete the run) to start afresh")
    now = to_dict(cfg)
    # An LSG's top_k is its number of hypotheses, a shape of the network.
    resumable = RESUMABLE_CHANGES - {"top_k"} if cfg.method in REGRESSORS else RESUMABLE_CHANGES
    if table_digest and ck.get("table_digest"):   # equal: checked above
        resumable = resumable | {"data", "extra_data"}
    was = {**to_dict(TrainConfig()), **ck["train_config"]}   # a setting added since it was written: its default ran
    changed = sorted(k for k in set(now) | set(was) if k not in resumable and now.get(k) != was.get(k))
    if changed:
        diff = ", ".join(f"{k}: {was.get(k)!r} -> {now.get(k)!r}" for k in changed)
        raise ValueError(f"cannot resume {path} with a different {diff}; use another run name "
                         f"(or delete the run) to start afresh")


TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
# The other ranks wait at a barrier while rank 0 renders the view caches (hours for a first full render); a longer
# wait than the default 10 (nccl) / 30 (gloo) minutes.  A rank that fails ends the others through torchrun.
PROCESS_GROUP_TIMEOUT = timedelta(hours=6)


@dataclass(frozen=True)
class Ranks:
    """This process's place in a ``torchrun`` launch: ``rank`` of ``world_size``, ``local_rank`` on its node."""

    rank: int
    world_size: int
    local_rank: int


def torchrun_ranks(environ: Mapping[str, str]) -> Ranks | None:
    """The launch that torchrun's environment describes; None in a plain process (no RANK, WORLD_SIZE, LOCAL_RANK).

    Raises:
        ValueError: some of :data:`TORCHRUN_VARS` set but not all of them, or not integers with
            0 <= RANK, LOCAL_RANK < WORLD_SIZE.
    """
    if not any(k in environ for k in TORCHRUN_VARS[:3]):
        return None
    how = "launch with torchrun --nproc_per_node=N -m fliptosee.cli train ... (README), or unset them"
    missing = [k for k in TORCHRUN_VARS if not environ.get(k)]
    if missing:
        given = [k for k in TORCHRUN_VARS if environ.get(k)]
        raise ValueError(f"distributed training needs {', '.join(TORCHRUN_VARS)}; {', '.join(given) or 'none'} "
                         f"set, {', '.join(missing)} not: {how}")
    values = {k: environ[k] for k in TORCHRUN_VARS[:3]}
    try:
        rank, world, local = (int(v) for v in values.values())
    except ValueError:
        raise ValueError(f"RANK, WORLD_SIZE and LOCAL_RANK must be integers, got {values}: {how}") from None
    if not (0 <= rank < world and 0 <= local < world):
        raise ValueError(f"RANK and LOCAL_RANK must be in [0, WORLD_SIZE), got {values}: {how}")
    return Ranks(rank, world, local)


def _rank_device(device: torch.device, ranks: Ranks | None) -> torch.device:
    """A distributed run's CUDA device is ``cuda:LOCAL_RANK``: one GPU per process."""
    if ranks is None or device.type != "cuda":
        return device
    if ranks.local_rank >= torch.cuda.device_count():
        raise ValueError(f"LOCAL_RANK is {ranks.local_rank}, but torch sees {torch.cuda.device_count()} CUDA "
                         f"device(s): start at most that many processes per node (torchrun --nproc_per_node)")
    return torch.device("cuda", ranks.local_rank)


@contextlib.contextmanager
def _process_group(ranks: Ranks | None, device: torch.device) -> Iterator[None]:
    """torch.distributed's default group for a torchrun launch (nccl on CUDA, gloo on the CPU), left by all
    ranks at once and destroyed on the way out, on an error too; nothing for a plain process."""
    if ranks is None:
        yield
        return
    cuda = device.type == "cuda"
    if cuda:
        torch.cuda.set_device(device)
    dist.init_process_group("nccl" if cuda else "gloo", rank=ranks.rank, world_size=ranks.world_size,
                            timeout=PROCESS_GROUP_TIMEOUT, device_id=device if cuda else None)
    try:
        yield
        # The ranks leave together, once rank 0 has trained the heads and written model.pt: a rank that tore
        # its group down and exited while rank 0 still worked aborted once ("terminate called without an
        # active exception", a CI run).  A failed rank skips this; torchrun ends the others.
        dist.barrier()
    finally:
        dist.destroy_process_group()


def _rank0_first(ranks: Ranks | None, make: Callable[[], T]) -> T:
    """``make()`` on rank 0, then on the other ranks, which so read the files (caches) rank 0 wrote."""
    if ranks is not None and ranks.rank != 0:
        dist.barrier()
    out = make()
    if ranks is not None and ranks.rank == 0:
        dist.barrier()
    return out


def _all_sum(values: list[float], device: torch.device) -> list[float]:
    """The sums over all ranks of each value (float64; ``device``: the process group's, for nccl a GPU)."""
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


def _from_rank0(value: T) -> T:
    """Rank 0's ``value`` on every rank (a decision each rank must take alike, e.g. to stop on its clock)."""
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def check_replicas_agree(state: dict[str, Tensor], epoch: int) -> None:
    """Raise on every rank unless all ranks hold the same ``state`` (their CPU state dicts), bit for bit.

    DDP keeps the replicas equal (same start, same averaged gradients, same optimiser), and
    each epoch ends with rank 0's buffers broadcast; a divergence is a bug that would leave
    rank 0's checkpoints describing another model than the others trained, so it stops the run.
    """
    h = hashlib.sha256()
    for name, t in state.items():
        h.update(name.encode())
        h.update(t.contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    digests: list = [None] * dist.get_world_size()
    dist.all_gather_object(digests, h.hexdigest())
    if len(set(digests)) > 1:
        raise RuntimeError(f"the ranks' models diverged after epoch {epoch}: state digests by rank {digests}")


def train_prior(cfg: TrainConfig, net: nn.Module, train: ViewCache, val: ViewCache, run_dir: Path,
                progress: bool = True, table_digest: str | None = None, ranks: Ranks | None = None) -> dict:
    """Train ``net`` (resuming from ``run_dir/last.pt`` if present); returns the best val metrics.

    A resumed run must train the same thing (:data:`RESUMABLE_CHANGES` lists what may differ)
    on the same table (``table_digest``, recorded in every checkpoint); a run that has
    already stopped (early stopping, time budget, ``max_epochs``) trains no further epoch.
    ``net.encoder`` moves to ``cfg.device``; the rest of ``net`` stays on the CPU.

    With ``ranks`` (a torchrun launch, its process group initialised: :func:`run`), the whole
    net moves to the device, as one :class:`DistributedDataParallel` replica per rank: DDP
    averages the gradients of every parameter it wraps, bucket by bucket on one device, and the
    heads train too, so they are wrapped with the encoder (the single-process split, heads on the
    CPU, would leave their gradients unaveraged or mix a CPU bucket into nccl).  On return the
    net is in the single-process layout again.  Each epoch's batches are the plain run's (same
    seeded order); rank r trains batches r, r + W, ... (W ranks; the last ``n_batches mod W``
    are left out so that every rank steps alike), and every rank draws the augmentation of
    every batch, so all ranks' RNGs stay in step and rank 0's checkpoint resumes them all.
    """
    eps = math.radians(cfg.eps_deg)
    device = _rank_device(resolve_device(cfg.device, "TrainConfig.device"), ranks)
    rank, world = (ranks.rank, ranks.world_size) if ranks else (0, 1)
    lead = rank == 0   # writes the checkpoints and the log, and shows progress
    progress = progress and lead
    if ranks:
        net.to(device)
    else:
        net.encoder.to(device)
    auto = cfg.bf16 == "auto"
    cfg = replace(cfg, bf16=resolve_bf16(cfg.bf16, device))   # the checkpoints (and so the model card) record what ran
    if auto and progress:
        tqdm.write(f"bf16: auto -> {'bf16 autocast' if cfg.bf16 else f'float32 (no native bf16 on this {device.type})'}")
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=cfg.plateau_patience)
    np_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
    gen = torch.Generator().manual_seed(cfg.seed)
    start_epoch, step, best, since_best, rows = 0, 0, {"loss": math.inf, "success1": 0.0, "epoch": -1}, 0, []
    elapsed0 = 0.0   # training seconds of the earlier legs (the time budget spans them)
    cpu_hours0 = 0.0   # and their CPU-hours (wall-clock hours x threads, leg by leg)
    process_hours0 = 0.0   # and the CPU time their processes used
    decay_lr = None   # the lr the cosine starts from (set when it starts)
    last = run_dir / "last.pt"
    if lead:
        remove_stale_temporaries(run_dir)   # a checkpoint a killed leg was writing
    if last.is_file():   # every rank resumes from it (none is written before every rank has read it: DDP's start)
        ck = load_checkpoint(last)
        _check_resume(ck, cfg, table_digest, last)
        if ck.get("world_size", 1) != world:   # like batch_size, the effective batch must stay the checkpoint's
            raise ValueError(f"{last} was trained by {ck.get('world_size', 1)} process(es), not {world}: the "
                             f"effective batch (batch_size x processes) would change; resume with as many "
                             f"(torchrun --nproc_per_node, or no torchrun for 1), or use another run name")
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        plateau.load_state_dict(ck["plateau"])
        _set_rng_state(ck["rng"], np_rng, gen)
        start_epoch, step, best, since_best, rows = (ck["epoch"] + 1, ck["step"], ck["best"], ck["since_best"],
                                                    ck["log"])
        decay_lr = ck.get("decay_lr")
        elapsed0 = ck.get("elapsed_s", rows[-1]["time_s"] if rows else 0.0)   # the log's time_s is rounded
        cpu_hours0 = ck.get("cpu_hours", elapsed0 / 3600 * ck["train_config"]["threads"])   # a run from before
        process_hours0 = ck.get("process_hours", cpu_hours0)   # a run from before the column: its best estimate
    n_entries = len(train.targets_C)
    n_batches = sum(1 for _ in _train_batches(n_entries, cfg.batch_size, None))
    if n_batches < world:
        raise ValueError(f"{n_entries} training placements make {n_batches} batches of batch_size {cfg.batch_size}, "
                         f"fewer than the {world} ranks: lower batch_size or start fewer processes")
    steps_per_epoch = n_batches // world
    views_of = _views_per_entry(train)
    vrows = val_rows(cfg, val)
    train_idx, val_idx = _rank0_first(ranks, lambda: (
        cache_indices(net, train.points_C, progress=progress, desc="train indices", root=cfg.cache_dir),
        cache_indices(net, val.points_C[vrows], progress=progress, desc="val indices", root=cfg.cache_dir)))
    train_normals, val_normals = _rank0_first(ranks, lambda: (   # None, None for an xyz-only encoder
        cache_normals(net, train.points_C, progress=progress, desc="train normals", root=cfg.cache_dir),
        cache_normals(net, val.points_C[vrows], progress=progress, desc="val normals", root=cfg.cache_dir)))
    encoder = torch.compile(net.encoder) if cfg.compile else net.encoder   # shares parameters
    model = _TrainStep(net, encoder, cfg.bf16, device)
    if ranks:   # after the resume: DDP starts every replica from rank 0's state
        model = DistributedDataParallel(model, device_ids=[device] if device.type == "cuda" else None)
    # CPU-hours count every rank's threads; the kind says how many ranks shared the work.
    threads, kind = torch.get_num_threads() * world, device_kind(device) + (f" x{world}" if world > 1 else "")
    t0, p0 = time.perf_counter(), time.process_time()
    bar = tqdm(range(start_epoch, cfg.max_epochs), desc=f"train {cfg.name}", unit="ep", disable=not progress)
    for epoch in bar:
        elapsed = elapsed0 + time.perf_counter() - t0
        stop = since_best >= cfg.early_stop_patience or (cfg.time_budget_min and elapsed > 60 * cfg.time_budget_min)
        if _from_rank0(stop) if ranks else stop:   # rank 0's clock decides for all
            break   # checked before the epoch, so resuming a run that has stopped trains nothing more
        net.train()
        pick = _pick_views(views_of, np_rng)
        total, count = 0.0, 0
        cosine = 0 <= cfg.cosine_from_epoch <= epoch
        mirror = 0 <= cfg.mirror_from_epoch <= epoch
        if cosine and decay_lr is None:   # the plateau rule's lr, or the peak if still warming up
            decay_lr = opt.param_groups[0]["lr"] if step >= cfg.warmup_steps else cfg.lr
        for j, idx in enumerate(_train_batches(n_entries, cfg.batch_size, np_rng)):
            i, other = divmod(j, world)
            if other != rank or i >= steps_per_epoch:   # another rank's batch, or one left over: its draws only
                _yaw_draws(len(idx), train.points_C.shape[1], gen, cfg.jitter_sigma, mirror)
                continue
            if cfg.warmup_steps and step < cfg.warmup_steps:
                for g in opt.param_groups:
                    g["lr"] = cfg.lr * (step + 1) / cfg.warmup_steps
            elif cosine:
                for g in opt.param_groups:
                    g["lr"] = cosine_lr(cfg, decay_lr, epoch, i, steps_per_epoch)
            s = pick[idx]
            # normals: [] for an xyz-only encoder, else [their (B, N, 3)], turned with the points
            points, targets, *normals = yaw_batch(torch.from_numpy(train.points_C[s]),
                                                  torch.from_numpy(train.targets_C[idx]), gen, cfg.jitter_sigma,
                                                  mirror, take_normals(train_normals, s))
            mask = torch.from_numpy(train.target_mask[idx])
            out = model(points, take_indices(train_idx, s), *normals)
            heads = out["h"].device   # the CPU, or the device in a distributed run
            loss = net.nll(out, targets.to(heads), mask.to(heads))
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{cfg.name}: non-finite training loss ({loss.item()}) at epoch {epoch}, "
                                         f"step {step}; lower lr or check the data")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            total, count = total + loss.item() * len(idx), count + len(idx)
        if ranks:
            for b in net.buffers():   # BatchNorm's running statistics: each rank's last batch moved its own
                dist.broadcast(b, src=0)
            total, count = _all_sum([total, count], device)
            metrics = evaluate_sharded(net, val, eps, vrows, val_idx, cfg.bf16, ranks, normals=val_normals)
        else:
            metrics = evaluate(net, val, eps, vrows, val_idx, cfg.bf16, normals=val_normals)
        if not cosine:
            plateau.step(metrics["loss"])
        elapsed = elapsed0 + time.perf_counter() - t0
        cpu_hours = cpu_hours0 + (elapsed - elapsed0) / 3600 * threads
        process_s = time.process_time() - p0
        process_hours = process_hours0 + (_all_sum([process_s], device)[0] if ranks else process_s) / 3600
        rows.append({"epoch": epoch, "step": step, "lr": opt.param_groups[0]["lr"], "train_loss": total / max(count, 1),
                     "val_loss": metrics["loss"], "val_success1": metrics["success1"], "time_s": round(elapsed, 1),
                     "cpu_hours": round(cpu_hours, 6), "process_hours": round(process_hours, 6), "cpu_kind": kind})
        improved = metrics["loss"] < best["loss"]
        if improved:
            best, since_best = {**metrics, "epoch": epoch}, 0
        else:
            since_best += 1
        state = to_device(net.state_dict(), "cpu")
        if ranks:
            check_replicas_agree(state, epoch)
        if lead:
            payload = {"model_args": model_args(cfg), "train_config": to_dict(cfg), "state_dict": state,
                       "optimizer": to_device(opt.state_dict(), "cpu"), "plateau": plateau.state_dict(),
                       "rng": _rng_state(np_rng, gen), "epoch": epoch, "step": step, "best": best,
                       "since_best": since_best, "log": rows, "decay_lr": decay_lr, "table_digest": table_digest,
                       "elapsed_s": elapsed, "cpu_hours": cpu_hours, "process_hours": process_hours,
                       "world_size": world}
            save_checkpoint(last, payload)
            _write_log(rows, run_dir / "log.csv")   # each epoch: a leg killed mid-run leaves it with last.pt
            if improved:
                save_checkpoint(run_dir / "best.pt", payload)
        bar.set_postfix(loss=f"{rows[-1]['train_loss']:.3f}", val=f"{metrics['loss']:.3f}",
                        s1=f"{metrics['success1']:.3f}")
    if ranks:
        net.cpu()   # the single-process layout, for what follows on rank 0
        net.encoder.to(device)
    if lead:
        _write_log(rows, run_dir / "log.csv")
        _plot_curve(rows, run_dir / "curve.png")
    return best


def _write_log(rows: list[dict], path: Path) -> None:
    """The run's log rows as CSV, atomically."""
    log = io.StringIO(newline="")
    # Every column of any row: a run resumed from before a column existed leaves its first rows blank there.
    writer = csv.DictWriter(log, fieldnames=list(dict.fromkeys(k for r in rows for k in r)), restval="")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, log.getvalue())


@dataclass(frozen=True)
class Features:
    """The frozen prior's float32 outputs on every cloud of a cache (robustness-head inputs).

    h: (S, D) global features.  candidates_C: (S, k, 3) its top-k candidate normals (density
    order) in C.  R_CK: (S, 3, 3) the canonical yaw frames; the head reads normals in K.
    """

    h: Tensor
    candidates_C: Tensor
    R_CK: Tensor


@torch.no_grad()
def prior_features(net: PlacementPriorNet, cache: ViewCache, k: int, batch_size: int = 128,
                   progress: bool = False, desc: str = "features", root: str | Path | None = None) -> Features:
    """Features of every cached cloud, float32 and un-augmented, as at inference, on the CPU.

    Args:
        root: where :func:`cache_indices` and :func:`cache_normals` keep the clouds' indices and
            normals (computed if absent).
    """
    device = next(net.encoder.parameters()).device
    net.eval()
    indices = cache_indices(net, cache.points_C, root=root)
    normals = cache_normals(net, cache.points_C, root=root)
    hs, cands, frames = [], [], []
    for idx in tqdm(list(_batches(len(cache), batch_size, None)), desc=desc, unit="batch", disable=not progress):
        out = forward(net, net.encoder, torch.from_numpy(cache.points_C[idx]), take_indices(indices, idx), False,
                      device, take_normals(normals, idx))
        hs.append(out["h"])
        cands.append(net.propose(out, k=k)["normals"])
        frames.append(out["R_CK"])
    return Features(torch.cat(hs), torch.cat(cands), torch.cat(frames))


def training_tables(cfg: TrainConfig) -> list[GroundTruthTable]:
    """The tables a run trains on: ``cfg.data``, then each of ``cfg.extra_data``.

    Raises:
        ValueError: two of them are one table (the same config digest).
    """
    tables = [GroundTruthTable.load(path) for path in (cfg.data, *cfg.extra_data)]
    digests = [t.header["config_digest"] for t in tables]
    if len(set(digests)) < len(digests):
        raise ValueError(f"TrainConfig.extra_data: {[cfg.data, *cfg.extra_data]} name one table twice")
    return tables


def data_digest(tables: Sequence[GroundTruthTable]) -> str:
    """What a run's data is, recorded in its checkpoints: one table's config digest, or for
    several (``extra_data``) a digest of theirs in order."""
    digests = [t.header["config_digest"] for t in tables]
    if len(digests) == 1:
        return digests[0]
    return hashlib.sha256("+".join(digests).encode()).hexdigest()[:16]


def view_caches(cfg: TrainConfig, tables: Sequence[GroundTruthTable], progress: bool = True) -> dict[str, ViewCache]:
    """A run's ``train`` (``cfg.train_views`` per placement) and ``val`` (the eval views) caches,
    each the tables' own, one after another (:meth:`ViewCache.concat`)."""
    def split_cache(split: str, views: int | None, patterns: tuple[str, ...]) -> ViewCache:
        caches = [build_view_cache(t, [split], views, cfg.n_points, cfg.seed, cfg.cache_dir, cfg.workers,
                                   progress=progress, patterns=patterns) for t in tables]
        return caches[0] if len(caches) == 1 else ViewCache.concat(caches, [len(t.objects) for t in tables])

    return {"train": split_cache("train", cfg.train_views, tuple(cfg.view_patterns)),
            "val": split_cache("val", None, ("fps",))}


def head_features(cfg: TrainConfig, net: PlacementPriorNet, caches: dict[str, ViewCache],
                  progress: bool = True) -> tuple[Features, Features]:
    """:func:`prior_features` of the train and val caches: the robustness heads' inputs."""
    return tuple(prior_features(net, caches[split], cfg.top_k, progress=progress, desc=f"{split} features",
                                root=cfg.cache_dir) for split in ("train", "val"))


def train_robustness_head(cfg: TrainConfig, net: PlacementPriorNet, train: ViewCache, val: ViewCache,
                          targets_kind: str, features: tuple[Features, Features], progress: bool = True
                          ) -> tuple[RobustnessHead, dict]:
    """Train one robustness head by BCE with the prior frozen; returns it and its best val BCE.

    ``candidate_aligned``: inputs are the prior's top-k candidates, labelled with the
    robustness of the nearest valid target within eps (else 0).  ``mode_supervised``:
    inputs are the ground-truth target normals, labelled with their robustness.
    One epoch draws one cached view per training placement.

    Args:
        features: :func:`prior_features` of ``train`` and ``val``.
    """
    if targets_kind not in ROBUSTNESS_TARGETS:
        raise ValueError(f"targets_kind must be one of {ROBUSTNESS_TARGETS}, got {targets_kind!r}")
    eps = math.radians(cfg.eps_deg)
    with torch.random.fork_rng():   # seeded init; the caller's global RNG is left as it was
        torch.manual_seed(cfg.seed)
        head = RobustnessHead(net.config.encoder.feature_dim, net.config.robustness_hidden)
    opt = torch.optim.Adam(head.parameters(), lr=cfg.head_lr)
    np_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2]))

    def batch(cache: ViewCache, feats: Features, rows: np.ndarray):
        e = cache.entry[rows]
        targets, mask = torch.from_numpy(cache.targets_C[e]), torch.from_numpy(cache.target_mask[e])
        robustness = torch.from_numpy(cache.robustness[e])
        h, R_CK = feats.h[rows], feats.R_CK[rows]
        if targets_kind == "candidate_aligned":
            c_C = feats.candidates_C[rows]
            return h, to_K(c_C, R_CK), candidate_aligned_targets(c_C, targets, mask, robustness, eps), None
        c_C, labels, m = mode_supervised_targets(targets, mask, robustness)
        return h, to_K(c_C, R_CK), labels, m

    def val_bce() -> float:
        head.eval()
        with torch.no_grad():
            h, c, labels, m = batch(val, features[1], np.arange(len(val)))
            return float(robustness_bce(head(h, c), labels, m))

    views_of = _views_per_entry(train)
    best, best_state, since = math.inf, None, 0
    for _ in tqdm(range(cfg.head_epochs), desc=f"robustness head ({targets_kind})", unit="ep", disable=not progress):
        head.train()
        pick = _pick_views(views_of, np_rng)
        for idx in _batches(len(pick), cfg.batch_size, np_rng):
            h, c, labels, m = batch(train, features[0], pick[idx])
            loss = robustness_bce(head(h, c), labels, m)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{cfg.name}: non-finite {targets_kind} head loss ({loss.item()}); "
                                         f"lower head_lr or check the prior's features")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        v = val_bce()
        if v < best:
            best, best_state, since = v, {k: t.clone() for k, t in head.state_dict().items()}, 0
        else:
            since += 1
            if since >= cfg.head_patience:
                break
    if best_state is None:
        raise FloatingPointError(f"{cfg.name}: the {targets_kind} head's validation BCE was never finite "
                                 f"in {cfg.head_epochs} epochs; check the prior's features")
    head.load_state_dict(best_state)
    return head, {"val_bce": best}


def initial_state(path: str | Path, args: dict) -> dict:
    """The prior weights of checkpoint ``path`` that start a fine-tune (``TrainConfig.init_from``).

    Raises:
        ValueError: naming ``TrainConfig.init_from``: no such file, not a checkpoint, or one
            whose network differs from ``args`` (:func:`model_args`), naming the first setting
            that does.
    """
    try:
        ck = load_checkpoint(path)
    except (FileNotFoundError, ValueError) as e:
        raise ValueError(f"TrainConfig.init_from: {e}") from None
    mine, other = _flat(_with_defaults(args)), _flat(_with_defaults(ck["model_args"]))
    if mine != other:
        key = next(k for k in sorted(set(mine) | set(other)) if mine.get(k) != other.get(k))
        raise ValueError(f"TrainConfig.init_from: {path} has {key} = {other.get(key)!r}, this config "
                         f"{mine.get(key)!r}: a fine-tune keeps the network")
    return ck["state_dict"]


def _with_defaults(args: dict) -> dict:
    """:func:`model_args` data with every default filled in: a checkpoint from before an option
    (``normals_k``) is the network it loads as."""
    if args["method"] in REGRESSORS:
        return {**args, "encoder": PointNet2Config(**args["encoder"]).to_dict()}
    return {**args, "prior": PriorConfig.from_dict(args["prior"]).to_dict()}


def _flat(node: dict, prefix: str = "") -> dict:
    """A nested dict's leaves by dotted key."""
    out = {}
    for k, v in node.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else
                   {f"{prefix}{k}": list(v) if isinstance(v, tuple) else v})
    return out


def run(cfg: TrainConfig, progress: bool = True, command: str | None = None) -> Path | None:
    """Train everything ``cfg`` asks for; returns the path of the final checkpoint (``model.pt``).

    Launched by ``torchrun`` (its environment: :func:`torchrun_ranks`), every rank trains the
    prior in one process group (:func:`train_prior`); rank 0 then trains the robustness heads
    and writes ``model.pt`` alone, and the other ranks return None.

    Args:
        command: the command line that asked for it, recorded in the model card.
    """
    ranks = torchrun_ranks(os.environ)   # a bad launch, or `cuda` without one, fails before any work
    device = _rank_device(resolve_device(cfg.device, "TrainConfig.device"), ranks)
    lead = ranks is None or ranks.rank == 0
    progress = progress and lead
    with _process_group(ranks, device), torch.random.fork_rng(devices=[]):   # the fork seeds the run, then
        torch.set_num_threads(cfg.threads)                                    # gives the caller its global RNG back
        torch.manual_seed(cfg.seed)
        tables = training_tables(cfg)
        digest = data_digest(tables)
        run_dir = Path(cfg.out_dir) / cfg.name
        run_dir.mkdir(parents=True, exist_ok=True)
        args = model_args(cfg)   # a bad model setting fails here, before the caches are rendered
        start = None if (run_dir / "last.pt").is_file() or not cfg.init_from else initial_state(cfg.init_from, args)
        caches = _rank0_first(ranks, lambda: view_caches(cfg, tables, progress))
        net = build_net(args)
        if start is not None:
            net.load_state_dict(start)
        train_prior(cfg, net, caches["train"], caches["val"], run_dir, progress, digest, ranks)
        if not lead:
            return None
        ck = load_checkpoint(run_dir / "best.pt")
        net.load_state_dict(ck["state_dict"])
        # The card's val metrics: float32 (as at inference) on every val cloud.
        val_idx = cache_indices(net, caches["val"].points_C, root=cfg.cache_dir)   # reused by prior_features
        val_normals = cache_normals(net, caches["val"].points_C, root=cfg.cache_dir)   # so are these
        val = {**evaluate(net, caches["val"], math.radians(cfg.eps_deg), indices=val_idx, normals=val_normals),
               "epoch": ck["best"]["epoch"]}
        final = {"model_args": ck["model_args"], "train_config": ck["train_config"], "state_dict": ck["state_dict"],
                 "table_digest": digest, "val": val, "robustness_heads": {},
                 "command": command}
        if cfg.method not in REGRESSORS and cfg.robustness_heads:
            features = head_features(cfg, net, caches, progress)
            for kind in ROBUSTNESS_TARGETS:
                head, metrics = train_robustness_head(cfg, net, caches["train"], caches["val"], kind, features,
                                                      progress)
                final["robustness_heads"][kind] = {"state_dict": head.state_dict(), "val": metrics}
        save_checkpoint(run_dir / "model.pt", final)
        write_model_card(run_dir / "model.json", final)
        return run_dir / "model.pt"
