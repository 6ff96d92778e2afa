"""``PlacementPrior``: the pretrained prior on your own point clouds.

    from fliptosee import PlacementPrior
    prior = PlacementPrior.load()                      # or .load("runs/x/model.pt")
    for p in prior.propose(points_C, k=5, ranking="joint"):
        print(p.normal_C, p.density, p.robustness, p.score)

``points_C`` is an (N, 3) cloud of one object resting on a table, in a frame
whose +z points against gravity (any origin, any unit).  Non-finite points are
dropped, the rest resampled to the model's point count and normalised (zero
mean, unit max radius), so proposals are unit support normals n in that same
frame: rotate the object so that n points along gravity [0, 0, -1].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fliptosee.models.canonical import encode_in_K
from fliptosee.models.regression import RegressionNet
from fliptosee.models.robustness import RANKINGS, RobustnessHead
from fliptosee.models.train import build_net, load_checkpoint, save_checkpoint, write_model_card

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "vmf_blocks.pt"
MIN_POINTS = 32
HULL_TOL_RAD = float(np.deg2rad(10.0))   # the evaluation tolerance eps
HULL_FLOOR = 1e-3   # hull check: score += log(p_hull + HULL_FLOOR); a normal with no stable face drops ~7 nats


@dataclass(frozen=True)
class Proposal:
    """One ranked support-normal proposal.

    Attributes:
        normal_C: (3,) unit normal in the input frame.
        density: the mixture's density score of the component (log pi + log C3 + kappa for vMF).
        robustness: q in [0, 1] from the robustness head, or None without one.
        score: the ranking score (density, log q or their sum; plus log(hull + HULL_FLOOR)
            with the hull check).
        hull: with the hull check, the observed hull's landing probability for this normal.
    """

    normal_C: np.ndarray
    density: float
    robustness: float | None
    score: float
    hull: float | None = None

    def to_dict(self) -> dict:
        d = {"normal": [round(float(x), 6) for x in self.normal_C], "density": round(self.density, 6),
             "robustness": None if self.robustness is None else round(self.robustness, 6),
             "score": round(self.score, 6)}
        if self.hull is not None:
            d["hull"] = round(self.hull, 6)
        return d


def hull_probability(cloud: np.ndarray, normals_C: np.ndarray, tol_rad: float = HULL_TOL_RAD) -> np.ndarray:
    """The observed hull check: how likely each normal is a stable landing face of the visible hull.

    The visible points' convex hull stands in for the object and their centroid for its
    centre of mass (as CHSA does); a normal scores the quasi-static landing probability of
    the stable hull faces within ``tol_rad`` of it, leaving out the face the object rests
    on now (near gravity).  A degenerate (flat) cloud scores 0 everywhere.

    Args:
        cloud: (N, 3) points in C, e.g. :func:`prepare_cloud`'s.  normals_C: (K, 3) unit.
    Returns:
        (K,) probabilities in [0, 1].
    """
    from fliptosee.geometry.stable_faces import landing_probability, observed_hull_faces

    return landing_probability(observed_hull_faces(cloud), normals_C, tol_rad, exclude_O=np.array([0.0, 0.0, -1.0]))


def prepare_cloud(points: np.ndarray, n_points: int, seed: int = 0) -> np.ndarray:
    """Validate, clean, resample and normalise one cloud.

    Args:
        points: (N, 3) array-like.  n_points: output size.  seed: resampling seed.
    Returns:
        (n_points, 3) float32, zero mean, max radius 1.
    Raises:
        ValueError: wrong shape, fewer than 32 finite points, or all points identical.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"a point cloud must have shape (N, 3), got {points.shape}")
    finite = points[np.all(np.isfinite(points), axis=1)]
    if len(finite) < MIN_POINTS:
        raise ValueError(f"need at least {MIN_POINTS} finite points, got {len(finite)} "
                         f"(of {len(points)}; NaN/inf rows are dropped)")
    rng = np.random.default_rng(seed)
    if len(finite) >= n_points:
        idx = rng.choice(len(finite), n_points, replace=False)
    else:  # keep every point once, then repeat random ones
        idx = np.concatenate([np.arange(len(finite)), rng.choice(len(finite), n_points - len(finite))])
    cloud = finite[np.sort(idx)]
    cloud = cloud - cloud.mean(axis=0)
    radius = np.linalg.norm(cloud, axis=1).max()
    if radius < 1e-12:
        raise ValueError("all points are identical: the cloud has no extent")
    return (cloud / radius).astype(np.float32)


class PlacementPrior:
    """A trained network (vMF/GMM prior with an optional robustness head, or a regressor)."""

    def __init__(self, net: torch.nn.Module, checkpoint: dict, robustness: str | None, bf16: bool = False):
        self.net = net.eval()
        self.checkpoint = checkpoint
        self.robustness = robustness
        self.bf16 = bf16
        self.n_points = int(checkpoint["train_config"]["n_points"])

    @classmethod
    def load(cls, path: str | Path | None = None, robustness: str | None = "candidate_aligned",
             bf16: bool = False) -> "PlacementPrior":
        """Load a checkpoint (``model.pt`` of ``fliptosee train``); no path: the committed weights.

        Args:
            robustness: which robustness head to rank with (``candidate_aligned``,
                ``mode_supervised``) or None for density only.
            bf16: run the encoder under bfloat16 autocast, as it was trained (heads stay
                float32).  ~1.7x faster on CPUs with AMX / AVX512-BF16, slower on others;
                proposals move by a fraction of a degree (see BUILD-NOTES).
        """
        if path is None and not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"no committed weights at {DEFAULT_WEIGHTS} yet; train one with "
                                    f"`fliptosee train --config configs/train_vmf.yaml` and pass its model.pt")
        path = Path(path) if path is not None else DEFAULT_WEIGHTS
        ck = load_checkpoint(path)
        net = build_net(ck["model_args"])
        net.load_state_dict(ck["state_dict"])
        heads = ck.get("robustness_heads", {})
        if isinstance(net, RegressionNet) or not heads:
            robustness = None
        elif robustness is not None:
            if robustness not in heads:
                raise ValueError(f"{path} has robustness heads {sorted(heads)}, not {robustness!r}")
            head = RobustnessHead(net.config.encoder.feature_dim, net.config.robustness_hidden)
            head.load_state_dict(heads[robustness]["state_dict"])
            net.robustness = head.eval()
        return cls(net, ck, robustness, bf16)

    def _forward(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.net.decode(*encode_in_K(self.net.encoder, batch, None, self.bf16))

    @torch.no_grad()
    def propose_batch(self, clouds: Sequence[np.ndarray], k: int = 5, ranking: str = "joint",
                      seed: int = 0, hull: bool = False) -> list[list[Proposal]]:
        """Ranked proposals for each of several clouds (each (N_i, 3), any N_i).

        Args:
            hull: rerank the k candidates by score + log(p + HULL_FLOOR), where p is
                :func:`hull_probability` on the cloud: the prior says which faces exist,
                the visible hull which of them it can rest on (an extension of the paper;
                see BUILD-NOTES).
        """
        if ranking not in RANKINGS:
            raise ValueError(f"ranking must be one of {RANKINGS}, got {ranking!r}")
        if ranking != "density" and self.robustness is None:
            raise ValueError(f"ranking {ranking!r} needs a robustness head; this model has none "
                             f"(use ranking='density')")
        if not 1 <= k <= 20:
            raise ValueError(f"k must be in [1, 20], got {k}")
        batch = torch.from_numpy(np.stack([prepare_cloud(c, self.n_points, seed) for c in clouds]))
        out = self._forward(batch)
        p = {name: v.numpy() for name, v in self.net.propose(out, k=k, ranking=ranking).items()}
        q = np.exp(p["log_q"]) if "log_q" in p else None
        result = []
        for b in range(len(batch)):
            normals, scores = p["normals"][b].astype(float), p["scores"][b].astype(float)
            p_hull = None
            if hull:
                p_hull = hull_probability(batch[b].numpy(), normals)
                scores = scores + np.log(p_hull + HULL_FLOOR)
            order = np.argsort(-scores, kind="stable")
            result.append([Proposal(normals[j], float(p["density"][b, j]), None if q is None else float(q[b, j]),
                                    float(scores[j]), None if p_hull is None else float(p_hull[j]))
                           for j in order])
        return result

    def propose(self, points_C: np.ndarray, k: int = 5, ranking: str = "joint", seed: int = 0,
                hull: bool = False) -> list[Proposal]:
        """Ranked proposals for one cloud (N, 3) with +z against gravity (``hull``: see :meth:`propose_batch`)."""
        return self.propose_batch([points_C], k, ranking, seed, hull)[0]

    def mixture(self, points_C: np.ndarray, seed: int = 0) -> dict[str, np.ndarray] | None:
        """The mixture parameters for one cloud (None for regressors), e.g. for plotting."""
        if isinstance(self.net, RegressionNet):
            return None
        with torch.no_grad():
            out = self._forward(torch.from_numpy(prepare_cloud(points_C, self.n_points, seed))[None])
        return {k: v[0].numpy() for k, v in self.net.mixture_C(out).items()}


def publish(checkpoint: str | Path, name: str | None = None, weights_dir: str | Path = WEIGHTS_DIR) -> Path:
    """Copy a final checkpoint (``runs/<run>/model.pt``) into the package weights with its model card.

    Writes ``<weights_dir>/<name>.pt`` and ``<name>.json`` atomically; ``name`` defaults to
    ``<method>_<data folder>`` (``vmf_blocks``).  Only a final checkpoint (one with
    validation metrics, as ``fliptosee train`` writes it at the end) can be published.
    """
    ck = load_checkpoint(checkpoint)
    if "val" not in ck or "robustness_heads" not in ck:
        raise ValueError(f"{checkpoint} is not a final checkpoint (model.pt of a finished `fliptosee train`)")
    name = name or f"{ck['model_args']['method']}_{Path(ck['train_config']['data']).name}"
    out = Path(weights_dir) / f"{name}.pt"
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, ck)
    write_model_card(out.with_suffix(".json"), ck)
    return out
