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

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from fliptosee.geometry.modes import EPS_RAD, pick_distinct
from fliptosee.geometry.rotations import GRAVITY_C
from fliptosee.memory import retain_freed_memory
from fliptosee.models.canonical import canonical_yaw, encode_in_K, to_K
from fliptosee.models.pointnet2 import PointNet2Encoder
from fliptosee.models.precision import resolve_bf16
from fliptosee.models.regression import RegressionNet
from fliptosee.models.robustness import RANKINGS, RobustnessHead, rank
from fliptosee.models.train import build_net, load_checkpoint, save_checkpoint, write_model_card

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "vmf_blocks.pt"
MIN_POINTS = 32
HULL_FLOOR = 1e-3   # hull check: score += log(p_hull + HULL_FLOOR); a normal with no stable face drops ~7 nats
# The mirror average: x -> -x keeps gravity, and the mirror image of a resting object rests on the mirrored faces.
MIRROR = torch.tensor([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class Proposal:
    """One ranked support-normal proposal.

    Attributes:
        normal_C: (3,) unit normal in the input frame.
        density: the mixture's density score of the component (log pi + log C3 + kappa for vMF);
            with the hull check, the mixture's log density at the normal; with the mirror
            average, the log of the mean of the two mixtures' densities there.
        robustness: q in [0, 1] from the robustness head (the geometric mean of the two with
            the mirror average), or None without one.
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


@dataclass(frozen=True)
class EncodedClouds:
    """Prepared clouds and the network's outputs on them (:meth:`PlacementPrior.encode`).

    Rank them any number of ways with :meth:`PlacementPrior.propose_encoded`, on the prior
    that encoded them or on another load of the same weights with another robustness head:
    the encoder and mixture do not depend on the head.

    Attributes:
        clouds: the :class:`PreparedClouds` (``clouds.batch``: (B, n_points, 3)).
        out: the network's outputs (feature, canonical frame, mixture or hypotheses).
        weights: :attr:`PlacementPrior.weights_digest` of the prior that encoded them.
        out_mirror: its outputs on ``clouds.mirrored`` (``encode(..., mirror=True)``), else None.
    """

    clouds: PreparedClouds
    out: dict[str, torch.Tensor]
    weights: str
    out_mirror: dict[str, torch.Tensor] | None = None


def _proposals(normals: np.ndarray, density: np.ndarray, q: np.ndarray | None, scores: np.ndarray,
               hull: np.ndarray | None = None) -> list[Proposal]:
    """One cloud's proposals from per-candidate arrays (first axis), already in rank order."""
    return [Proposal(normals[j].astype(float), float(density[j]), None if q is None else float(q[j]),
                     float(scores[j]), None if hull is None else float(hull[j])) for j in range(len(normals))]


def hull_probability(cloud: np.ndarray, normals_C: np.ndarray, tol_rad: float = EPS_RAD) -> np.ndarray:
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
    from fliptosee.geometry.stable_faces import observed_hull_faces

    return _landing_probability(observed_hull_faces(cloud), normals_C, tol_rad)


def _landing_probability(faces: list, normals_C: np.ndarray, tol_rad: float = EPS_RAD) -> np.ndarray:
    """:func:`hull_probability` given the cloud's observed hull faces."""
    from fliptosee.geometry.stable_faces import landing_probability

    return landing_probability(faces, normals_C, tol_rad, exclude_O=GRAVITY_C)


def hull_candidates(faces: list, normals_C: np.ndarray, k: int, tol_rad: float = EPS_RAD) -> np.ndarray:
    """Up to ``k`` stable faces of the observed hull that ``normals_C`` miss, for the hull check.

    Most probable first; none within ``tol_rad`` of the current support (-z), of a normal
    in ``normals_C`` (K, 3) or of another pick.

    Args:
        faces: :func:`~fliptosee.geometry.stable_faces.observed_hull_faces` of the cloud.
    Returns:
        (k', 3) unit normals in C, k' <= k.
    """
    ranked = np.array([f.normal_O for f in sorted(faces, key=lambda f: -f.probability)])  # stable sort
    avoid = np.vstack([np.asarray(normals_C, dtype=float).reshape(-1, 3), GRAVITY_C])
    return ranked[pick_distinct(ranked, k, avoid, tol_rad, tol_rad)].reshape(-1, 3)


def prepare_cloud(points: np.ndarray, n_points: int, seed: int = 0, keep_order: bool = False) -> np.ndarray:
    """Validate, clean, resample and normalise one cloud, in a seeded random order.

    The order matters: the encoder's ball query takes the *first* neighbours by index
    and its FPS starts at index 0, and the training clouds come in random order.  A
    raster-ordered cloud (a depth camera's) fed as is biases both; on dense rendered
    val views the Success@1 proxy fell from 0.89 to 0.72 (``benchmarks/point_order.py``).
    So the points are put in a random order drawn from ``seed`` (a permutation of the
    input order: turning the cloud about z keeps the proposals exactly equivariant).

    Args:
        points: (N, 3) array-like.  n_points: output size.  seed: resampling and order seed.
        keep_order: keep the input order (after the subsampling) instead, for clouds
            already sampled as the training views are (FPS, random order), e.g. the
            evaluation's views.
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
        idx = rng.choice(len(finite), n_points, replace=False)          # in random order
        idx = np.sort(idx) if keep_order else idx
    else:  # keep every point once, then repeat random ones
        idx = np.concatenate([np.arange(len(finite)), rng.choice(len(finite), n_points - len(finite))])
        idx = idx if keep_order else rng.permutation(idx)
    cloud = finite[idx]
    cloud = cloud - cloud.mean(axis=0)
    radius = np.linalg.norm(cloud, axis=1).max()
    if radius < 1e-12:
        raise ValueError("all points are identical: the cloud has no extent")
    return (cloud / radius).astype(np.float32)


class PreparedClouds:
    """Clouds as :func:`prepare_cloud` returns them, and what depends on their points alone.

    The encoder's FPS / ball-query indices (per sampling configuration) and the observed
    hull faces are computed on first use and kept, so encoding the same clouds with
    several priors (:meth:`PlacementPrior.encode`; the evaluation runs 12 checkpoints on
    each object's views) computes them once.  Nothing kept depends on the weights, and
    the indices are those the encoder computes itself, to the last bit: of the clouds in
    their canonical frame K, in float32.

    Attributes:
        batch: (B, n_points, 3) float32.  n_points: the point count they were prepared for.
        R_CK: (B, 3, 3) their :func:`~fliptosee.models.canonical.canonical_yaw`.
    """

    def __init__(self, clouds: Sequence[np.ndarray], n_points: int, seed: int = 0, keep_order: bool = False):
        """Prepare each cloud with :func:`prepare_cloud` (``seed``, ``keep_order``: see there)."""
        if len(clouds) == 0:
            raise ValueError("need at least one cloud, got none")
        self._keep(torch.from_numpy(np.stack([prepare_cloud(c, n_points, seed, keep_order) for c in clouds])))

    def _keep(self, batch: torch.Tensor) -> None:
        self.batch = batch
        self.n_points = batch.shape[1]
        self.R_CK = canonical_yaw(batch)
        self._indices: dict[tuple, tuple] = {}
        self._hull_faces: list | None = None

    @cached_property
    def mirrored(self) -> PreparedClouds:
        """The clouds' mirror images (x -> -x, gravity kept), for the mirror average; made once.

        They have their own canonical frame, indices and hull faces: a reflection turns the
        frame K into a left-handed one, so the encoder sees other points, not the same ones.
        """
        mirrored = PreparedClouds.__new__(PreparedClouds)
        mirrored._keep(self.batch * MIRROR)
        return mirrored

    def __len__(self) -> int:
        return len(self.batch)

    def indices(self, encoder: PointNet2Encoder) -> tuple:
        """:meth:`PointNet2Encoder.indices` of the clouds in K, once per sampling configuration."""
        c = encoder.config
        key = (c.npoint, c.radius, c.nsample)
        if key not in self._indices:
            self._indices[key] = encoder.indices(to_K(self.batch, self.R_CK))
        return self._indices[key]

    def hull_faces(self) -> list[list]:
        """:func:`~fliptosee.geometry.stable_faces.observed_hull_faces` of each cloud, once."""
        if self._hull_faces is None:
            from fliptosee.geometry.stable_faces import observed_hull_faces

            self._hull_faces = [observed_hull_faces(c) for c in self.batch.numpy().astype(float)]
        return self._hull_faces


class PlacementPrior:
    """A trained network (vMF/GMM prior with an optional robustness head, or a regressor)."""

    def __init__(self, net: torch.nn.Module, checkpoint: dict, robustness: str | None, bf16: bool | str = False):
        self.net = net.eval()
        self.checkpoint = checkpoint
        self.robustness = robustness
        self.bf16 = resolve_bf16(bf16)
        self.n_points = int(checkpoint["train_config"]["n_points"])
        self.top_k = int(checkpoint["train_config"]["top_k"])   # the candidates the robustness heads were trained on

    @classmethod
    def load(cls, path: str | Path | None = None, robustness: str | None = "candidate_aligned",
             bf16: bool | str = False, retain_memory: bool = True) -> "PlacementPrior":
        """Load a checkpoint (``model.pt`` of ``fliptosee train``); no path: the committed weights.

        Args:
            robustness: which robustness head to rank with (``candidate_aligned``,
                ``mode_supervised``) or None for density only.
            bf16: run the encoder under bfloat16 autocast, as it was trained (heads stay
                float32).  ~1.7x faster on CPUs with AMX / AVX512-BF16, many times slower on
                others (True warns there; ``"auto"`` uses it only where it is native);
                proposals move by a fraction of a degree (see BUILD-NOTES).
            retain_memory: let glibc keep freed memory for reuse, for the whole process
                (:func:`fliptosee.memory.retain_freed_memory`), so that a batch-1 call
                stops faulting its activations back in (BUILD-NOTES, "Speed: prediction").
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
        if retain_memory:
            retain_freed_memory()
        return cls(net, ck, robustness, bf16)

    @cached_property
    def weights_digest(self) -> str:
        """What an encoding depends on (every weight but the robustness head's, the point count,
        bf16), hashed on first use: of the weights as they were then."""
        h = hashlib.sha256(f"{self.n_points}:{self.bf16}".encode())
        for name, value in self.net.state_dict().items():
            if not name.startswith("robustness."):
                h.update(name.encode())
                h.update(value.detach().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]

    def _forward(self, batch: torch.Tensor, indices: tuple | None = None,
                 R_CK: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The network on prepared clouds (B, n_points, 3); ``indices``, ``R_CK``: theirs, if known."""
        return self.net.decode(*encode_in_K(self.net.encoder, batch, indices, self.bf16, R_CK))

    def _check_request(self, k: int, ranking: str, hull: bool, mirror: bool) -> None:
        if ranking not in RANKINGS:
            raise ValueError(f"ranking must be one of {RANKINGS}, got {ranking!r}")
        if ranking != "density" and self.robustness is None:
            raise ValueError(f"ranking {ranking!r} needs a robustness head; this model has none "
                             f"(use ranking='density')")
        if not 1 <= k <= 20:
            raise ValueError(f"k must be in [1, 20], got {k}")
        if not isinstance(self.net, RegressionNet) and k > self.net.config.n_components:
            raise ValueError(f"k must be <= the prior's {self.net.config.n_components} mixture components "
                             f"(its candidates are their means), got {k}")
        if (hull or mirror) and isinstance(self.net, RegressionNet):
            raise ValueError(f"the {'hull check' if hull else 'mirror average'} scores candidates by the "
                             f"prior's density; a {self.net.method} regressor has none")

    @torch.no_grad()
    def propose_batch(self, clouds: Sequence[np.ndarray], k: int = 5, ranking: str = "joint",
                      seed: int = 0, hull: bool = False, keep_order: bool = False,
                      mirror: bool = False) -> list[list[Proposal]]:
        """Ranked proposals for each of several clouds (each (N_i, 3), any N_i).

        Args:
            k: proposals per cloud.  A mixture prior reranks its max(k, top_k) density
                candidates (top_k: those its robustness heads were trained on, 5; at most
                its M components) and returns the first k, so the top-1 of every ranking
                is the top-1 of k = 5.
            seed, keep_order: see :func:`prepare_cloud`.
            hull: the observed hull check (an extension of the paper; see BUILD-NOTES).
                The candidates are the prior's k plus up to k stable faces of the visible
                hull that they miss (:func:`hull_candidates`); every candidate is scored
                by the prior (:meth:`PlacementPriorNet.score_normals`: the mixture's log
                density, plus log q per ``ranking``) plus log(p + HULL_FLOOR), p its
                :func:`hull_probability`, and the best k are returned.  The prior says
                which faces exist, the visible hull which of them it can rest on.
            mirror: the mirror average (an extension of the paper; see BUILD-NOTES).  The
                prior also runs on each cloud's mirror image (:attr:`PreparedClouds.mirrored`;
                physics is mirror-symmetric, the network is not), whose candidates, mirrored
                back, join the prior's where they name other faces; every candidate is scored
                by the mean of the two mixtures' densities (log of it) plus, per ``ranking``,
                the mean of the two heads' log q.  Twice the encoder's work.  With ``hull``,
                the hull's faces join these candidates.
        """
        self._check_request(k, ranking, hull, mirror)   # before the encoder runs
        return self._rank(*self._encode(clouds, seed, keep_order, mirror), k, ranking, hull)

    @torch.no_grad()
    def encode(self, clouds: Sequence[np.ndarray] | PreparedClouds, seed: int = 0,
               keep_order: bool = False, mirror: bool = False) -> EncodedClouds:
        """Prepare several clouds (each (N_i, 3)) and run the network on them once.

        :meth:`propose_encoded` then ranks them per ranking, head and hull check without
        running the encoder again (the evaluation does so for its many variants).  Given
        :class:`PreparedClouds` (``seed`` and ``keep_order`` then unused), their kept
        indices and hull faces serve every prior that encodes them.  ``mirror``: also run
        the network on their mirror images, for ``propose_encoded(..., mirror=True)``.

        Raises:
            ValueError: prepared clouds of another point count than this prior's.
        """
        clouds, out, out_mirror = self._encode(clouds, seed, keep_order, mirror)
        return EncodedClouds(clouds, out, self.weights_digest, out_mirror)

    def _encode(self, clouds: Sequence[np.ndarray] | PreparedClouds, seed: int, keep_order: bool, mirror: bool
                ) -> tuple[PreparedClouds, dict[str, torch.Tensor], dict[str, torch.Tensor] | None]:
        """:meth:`encode` without the weights digest, which only :meth:`propose_encoded` reads."""
        if not isinstance(clouds, PreparedClouds):
            clouds = PreparedClouds(clouds, self.n_points, seed, keep_order)
        elif clouds.n_points != self.n_points:
            raise ValueError(f"these clouds were prepared for {clouds.n_points} points; this prior "
                             f"takes {self.n_points}")
        return clouds, self._forward_prepared(clouds), self._forward_prepared(clouds.mirrored) if mirror else None

    def _forward_prepared(self, clouds: PreparedClouds) -> dict[str, torch.Tensor]:
        # bf16 autocast rounds the K-frame points the encoder samples from: it computes its own.
        indices = None if self.bf16 else clouds.indices(self.net.encoder)
        return self._forward(clouds.batch, indices, clouds.R_CK)

    @torch.no_grad()
    def propose_encoded(self, encoded: EncodedClouds, k: int = 5, ranking: str = "joint",
                        hull: bool = False, mirror: bool = False) -> list[list[Proposal]]:
        """:meth:`propose_batch` on clouds :meth:`encode` ran through these weights (any head).

        Raises:
            ValueError: ``encoded`` came from other weights (or point count, or precision), or
                ``mirror`` on clouds encoded without their mirror images.
        """
        self._check_request(k, ranking, hull, mirror)
        if encoded.weights != self.weights_digest:
            raise ValueError(f"these clouds were encoded by other weights ({encoded.weights}); "
                             f"this prior's are {self.weights_digest}")
        if mirror and encoded.out_mirror is None:
            raise ValueError("the mirror average needs the clouds' mirror images encoded too: "
                             "encode(..., mirror=True)")
        return self._rank(encoded.clouds, encoded.out, encoded.out_mirror if mirror else None, k, ranking, hull)

    def _rank(self, clouds: PreparedClouds, out: dict[str, torch.Tensor], out_mirror: dict[str, torch.Tensor] | None,
              k: int, ranking: str, hull: bool) -> list[list[Proposal]]:
        """:meth:`propose_encoded` once the request and the encoding are checked (``out_mirror``:
        the outputs on the mirror images, for the mirror average)."""
        p = self._propose_net(out, k, ranking)
        if hull or out_mirror is not None:
            return self._rescore(clouds, out, p["normals"], k, ranking, hull, out_mirror)
        p = {name: v.numpy() for name, v in p.items()}
        q = np.exp(p["log_q"]) if "log_q" in p else None
        return [_proposals(p["normals"][b], p["density"][b], None if q is None else q[b], p["scores"][b])
                for b in range(len(clouds))]

    def _propose_net(self, out: dict[str, torch.Tensor], k: int, ranking: str) -> dict[str, torch.Tensor]:
        """The network's k proposals: a mixture prior reranks the heads' K candidates, then cuts to
        k (k = 1 is then the reranked top-1)."""
        if isinstance(self.net, RegressionNet):
            return self.net.propose(out, k=k, ranking=ranking)
        candidates = min(max(k, self.top_k), self.net.config.n_components)   # an M < top_k prior has M
        return self.net.propose(out, k=k, ranking=ranking, candidates=candidates)

    def _rescore(self, clouds: PreparedClouds, out: dict[str, torch.Tensor], prior_normals: torch.Tensor,
                 k: int, ranking: str, hull: bool, out_mirror: dict[str, torch.Tensor] | None
                 ) -> list[list[Proposal]]:
        """:meth:`propose_batch` with the hull check and / or the mirror average, given the prior's
        k proposals (B, k, 3): the candidates are those, then the mirror images' that name other
        faces, then the visible hull's stable faces that all of them miss."""
        normals = list(prior_normals.numpy().astype(float))
        if out_mirror is not None:   # the reflection is its own inverse
            back = (self._propose_net(out_mirror, k, ranking)["normals"] * MIRROR).numpy().astype(float)
            normals = [np.vstack([n, m[pick_distinct(m, k, n)]]) for n, m in zip(normals, back)]
        if hull:
            faces = clouds.hull_faces()
            normals = [np.vstack([n, hull_candidates(f, n, k)]) for f, n in zip(faces, normals)]
        width = max(len(n) for n in normals)   # pad with a copy of the first: a unit normal, never returned
        U = torch.from_numpy(np.stack([np.vstack([n, np.repeat(n[:1], width - len(n), axis=0)]) for n in normals]))
        U = U.to(prior_normals.dtype)
        normals = [U[b, :len(n)].numpy().astype(float) for b, n in enumerate(normals)]   # as scored
        s = self.net.score_normals(out, U, ranking)
        if out_mirror is not None:
            s_mirror = self.net.score_normals(out_mirror, U * MIRROR, ranking)
            density = torch.logaddexp(s["density"], s_mirror["density"]) - math.log(2.0)
            log_q = (s["log_q"] + s_mirror["log_q"]) / 2 if "log_q" in s else None
            s = {"density": density, "scores": rank(density, log_q, ranking)[0]}
            if log_q is not None:
                s["log_q"] = log_q
        s = {name: v.numpy().astype(float) for name, v in s.items()}
        result = []
        for b, n in enumerate(normals):
            p_hull = _landing_probability(faces[b], n) if hull else None
            scores = s["scores"][b, :len(n)] + (np.log(p_hull + HULL_FLOOR) if hull else 0.0)
            best = np.argsort(-scores, kind="stable")[:k]
            q = np.exp(s["log_q"][b, best]) if "log_q" in s else None
            result.append(_proposals(n[best], s["density"][b, best], q, scores[best],
                                     None if p_hull is None else p_hull[best]))
        return result

    def propose(self, points_C: np.ndarray, k: int = 5, ranking: str = "joint", seed: int = 0,
                hull: bool = False, keep_order: bool = False, mirror: bool = False) -> list[Proposal]:
        """Ranked proposals for one cloud (N, 3) with +z against gravity (the options: see :meth:`propose_batch`)."""
        return self.propose_batch([points_C], k, ranking, seed, hull, keep_order, mirror)[0]

    def mixture(self, points_C: np.ndarray, seed: int = 0) -> dict[str, np.ndarray] | None:
        """The mixture parameters for one cloud (None for regressors), e.g. for plotting."""
        if isinstance(self.net, RegressionNet):
            return None
        with torch.no_grad():
            out = self._encode([points_C], seed, keep_order=False, mirror=False)[1]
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
