"""Checkpoints: what a network is (model args), how to rebuild it, and its file and model card.

Training (:mod:`fliptosee.models.train`) and inference (:class:`fliptosee.prior.PlacementPrior`,
the evaluation, the station) both import this module, and it imports no training loop, no
dataset code and no open3d, so a prediction loads only what it runs.

A checkpoint is a dict saved by :func:`save_checkpoint`; :func:`load_checkpoint` checks the
keys inference reads (:data:`REQUIRED`) and names the file and the missing key if one is absent.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

from fliptosee.atomic import atomic_open, write_atomic
from fliptosee.geometry.clouds import NORMALS_K
from fliptosee.models.pointnet2 import PointNet2Config
from fliptosee.models.prior import HEADS, PlacementPriorNet, PriorConfig
from fliptosee.models.regression import REGRESSORS, RegressionNet

if TYPE_CHECKING:
    from fliptosee.config import TrainConfig

# The keys inference reads, by method: model_args rebuilds the network, state_dict fills it,
# train_config gives the point count and the candidates the robustness heads were trained on.
REQUIRED = {
    **{m: ("model_args.encoder", "model_args.n_hypotheses") for m in REGRESSORS},
    **{m: ("model_args.prior",) for m in HEADS},
}
REQUIRED_ALWAYS = ("state_dict", "train_config", "train_config.n_points", "train_config.top_k")


def model_args(cfg: TrainConfig) -> dict:
    """Constructor arguments of the network, as stored in checkpoints.

    ``cfg.normals`` records the neighbours of its input normals (``encoder.normals_k``:
    :data:`~fliptosee.geometry.clouds.NORMALS_K`), so prediction computes the same ones; a
    checkpoint from before the option has no ``normals_k`` and loads as xyz only (0).
    """
    encoder = PointNet2Config(npoint=tuple(cfg.npoint), nsample=tuple(cfg.nsample), width=cfg.width,
                              fused_batchnorm=cfg.fused_batchnorm, normals_k=NORMALS_K if cfg.normals else 0)
    if cfg.method in REGRESSORS:
        return {"method": cfg.method, "encoder": encoder.to_dict(), "n_hypotheses": cfg.top_k}
    prior = PriorConfig(encoder=encoder, head=cfg.method, n_components=cfg.n_components, kappa_max=cfg.kappa_max)
    return {"method": cfg.method, "prior": prior.to_dict()}


def build_net(args: dict) -> nn.Module:
    """Rebuild a network from :func:`model_args`."""
    if args["method"] in REGRESSORS:
        return RegressionNet(args["method"], PointNet2Config(**args["encoder"]), args["n_hypotheses"])
    return PlacementPriorNet(PriorConfig.from_dict(args["prior"]))


def save_checkpoint(path: Path, payload: dict) -> None:
    """torch.save through an atomic write, so a killed run never leaves a half-written checkpoint."""
    with atomic_open(path) as f:
        torch.save(payload, f)


def _has(ck: dict, dotted: str) -> bool:
    node = ck
    for key in dotted.split("."):
        if not isinstance(node, dict) or key not in node:
            return False
        node = node[key]
    return True


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint safely (``weights_only=True``) and check the keys inference reads.

    Raises:
        FileNotFoundError: no such file.  ValueError: a directory; a file torch cannot load
            that way (not a checkpoint, truncated, or one holding arbitrary pickled objects);
            or one without ``model_args`` (with a known ``method``), ``state_dict`` or
            ``train_config`` (``n_points``, ``top_k``), naming the first missing key.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a checkpoint file")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:   # torch raises pickle, zip and runtime errors alike for a bad file
        first = (str(e).strip().splitlines() or [""])[0]
        raise ValueError(f"{path} is not a readable checkpoint ({type(e).__name__}: {first})") from e
    if not isinstance(ck, dict) or not isinstance(ck.get("model_args"), dict):
        raise ValueError(f"{path} is not a fliptosee checkpoint (no model_args)")
    method = ck["model_args"].get("method")
    if method not in REQUIRED:
        raise ValueError(f"{path}: model_args.method is {method!r}, not one of {sorted(REQUIRED)}")
    missing = [key for key in (*REQUIRED[method], *REQUIRED_ALWAYS) if not _has(ck, key)]
    if missing:
        raise ValueError(f"{path} is not a complete fliptosee checkpoint: no {missing[0]} "
                         f"(a {method} checkpoint needs {', '.join((*REQUIRED[method], *REQUIRED_ALWAYS))})")
    return ck


def load_net(ck: dict, path: str | Path) -> nn.Module:
    """The network of a :func:`load_checkpoint` dict, its weights loaded.

    Raises:
        ValueError: naming ``path``, if its model args do not build a network or its
            state dict does not fit the network they build.
    """
    try:
        net = build_net(ck["model_args"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: its model_args do not build a network ({e})") from e
    try:
        net.load_state_dict(ck["state_dict"])
    except RuntimeError as e:
        first = (str(e).strip().splitlines() or [""])[0]
        raise ValueError(f"{path}: its state_dict does not fit its model_args ({first})") from e
    return net


def model_card(checkpoint: dict) -> dict:
    """The JSON model card of a final checkpoint: data version, config, seed, metrics, command.

    ``command`` is the command line that trained it (``run(command=...)``); without one, a
    command that sets every config value explicitly.
    """
    cfg = checkpoint["train_config"]
    overrides = " ".join(f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted(cfg.items()))
    return {
        "method": checkpoint["model_args"]["method"],
        "data": cfg["data"], "table_digest": checkpoint["table_digest"], "seed": cfg["seed"],
        "val": {"prior": checkpoint["val"],
                **{f"robustness_{k}": v["val"] for k, v in checkpoint["robustness_heads"].items()}},
        "train_config": cfg, "model_args": checkpoint["model_args"],
        "command": checkpoint.get("command") or f"fliptosee train --config configs/train_tiny.yaml --set {overrides}",
    }


def write_model_card(path: Path, checkpoint: dict) -> None:
    """Write :func:`model_card` of a final checkpoint as JSON, atomically."""
    write_atomic(path, json.dumps(model_card(checkpoint), indent=1, sort_keys=True) + "\n")
