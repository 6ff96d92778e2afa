"""``PlacementPrior``: the pretrained prior on your own point clouds.

    from fliptosee import PlacementPrior
    prior = PlacementPrior.load()                      # or .load("runs/x/model.pt")
    for p in prior.propose(points_C, k=5, ranking="joint"):
        print(p.normal_C, p.density, p.robustness, p.score)

``points_C`` is an (N, 3) cloud of one object resting on a table, in a frame
whose +z points against gravity (any origin, any unit).  Non-finite points and
isolated far outliers are dropped, the rest resampled to the model's point count
and normalised (zero mean, unit max radius; :func:`fliptosee.geometry.clouds.prepare_cloud`),
so proposals are unit support normals n in that same frame: rotate the object so
that n points along gravity [0, 0, -1].  Weights trained with ``normals`` also read each
prepared cloud's :func:`~fliptosee.geometry.clouds.view_normals` (no camera needed).  The
hull check and the mirror average are in :mod:`fliptosee.rescoring`; checkpoints in
:mod:`fliptosee.models.checkpoint`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from fliptosee.geometry.clouds import prepare_cloud, view_normals
from fliptosee.memory import retain_freed_memory
from fliptosee.models.calibration import Calibration, read_calibration
from fliptosee.models.canonical import canonical_yaw, encode_in_K, to_K
from fliptosee.models.checkpoint import load_checkpoint, load_net, save_checkpoint, write_model_card
from fliptosee.models.pointnet2 import PointNet2Encoder
from fliptosee.models.precision import resolve_bf16, resolve_device, to_device
from fliptosee.models.robustness import RANKINGS, RobustnessHead
from fliptosee.named_weights import WEIGHTS_DIR, weights_path
from fliptosee.rescoring import MIRROR, HullCheck, MirrorAverage, Rescoring, rescore

DEFAULT_WEIGHTS = WEIGHTS_DIR / "vmf_blocks.pt"


@dataclass(frozen=True)
class Proposal:
    """One ranked support-normal proposal.

    Attributes:
        normal_C: (3,) unit normal in the input frame.
        density: the mixture's density score of the component (log pi + log C3 + kappa for vMF);
            with the hull check, the mixture's log density at the normal; with the mirror
            average, the log of the mean of the two mixtures' densities there
            (:mod:`fliptosee.rescoring`).
        robustness: q in [0, 1] from the robustness head (the geometric mean of the two with
            the mirror average), or None without one.
        score: the ranking score (density, log q or their sum; plus log(hull + HULL_FLOOR)
            with the hull check).
        hull: with the hull check, the observed hull's landing probability for this normal.
        p_stable: the probability that the normal is a stable face of the object, from the
            calibration of these scores in the weights' model card
            (:mod:`fliptosee.models.calibration`); None without one, with the mirror average
            (other scores than were calibrated) or without the robustness head it was fitted on.
    """

    normal_C: np.ndarray
    density: float
    robustness: float | None
    score: float
    hull: float | None = None
    p_stable: float | None = None

    def to_dict(self) -> dict:
        d = {"normal": [round(float(x), 6) for x in self.normal_C], "density": round(self.density, 6),
             "robustness": None if self.robustness is None else round(self.robustness, 6),
             "score": round(self.score, 6)}
        if self.hull is not None:
            d["hull"] = round(self.hull, 6)
        if self.p_stable is not None:
            d["p_stable"] = round(self.p_stable, 6)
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


class PreparedClouds:
    """Clouds as :func:`prepare_cloud` returns them, and what depends on their points alone.

    The encoder's FPS / ball-query indices (per sampling configuration), the observed
    hull faces and, for a prior that takes them, the points' normals (:meth:`normals`) are
    computed on first use and kept, so encoding the same clouds with several priors
    (:meth:`PlacementPrior.encode`; the evaluation runs 12 checkpoints on each object's
    views) computes them once.  Nothing kept depends on the weights, and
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

    def _keep(self, batch: torch.Tensor, mirror_of: PreparedClouds | None = None) -> None:
        self.batch = batch
        self._mirror_of = mirror_of   # the clouds these are the mirror images of, if they are
        self.n_points = batch.shape[1]
        self.R_CK = canonical_yaw(batch)
        self._indices: dict[tuple, tuple] = {}
        self._hull_faces: list | None = None
        self._normals: dict[int, torch.Tensor] = {}   # by k

    @cached_property
    def mirrored(self) -> PreparedClouds:
        """The clouds' mirror images (x -> -x, gravity kept), for the mirror average; made once.

        They have their own canonical frame, indices and hull faces: a reflection turns the
        frame K into a left-handed one, so the encoder sees other points, not the same ones.
        """
        mirrored = PreparedClouds.__new__(PreparedClouds)
        mirrored._keep(self.batch * MIRROR, mirror_of=self)
        return mirrored

    def normals(self, k: int) -> torch.Tensor:
        """(B, n_points, 3) float32 :func:`~fliptosee.geometry.clouds.view_normals` (k neighbours) of
        each cloud in C, for a prior that takes them; once per k.  The mirror images' are the
        clouds' mirrored (x -> -x), as training mirrors them (the convention is mirror-symmetric)."""
        if k not in self._normals:
            if self._mirror_of is not None:
                self._normals[k] = self._mirror_of.normals(k) * MIRROR
            else:
                self._normals[k] = torch.from_numpy(np.stack([view_normals(c, k).astype(np.float32)
                                                              for c in self.batch.numpy()]))
        return self._normals[k]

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
    """A trained network (vMF/GMM prior with an optional robustness head, or a regressor).

    Its encoder runs on :attr:`device`; the clouds' preparation, FPS / ball-query indices,
    heads, ranking and rescoring stay on the CPU, so every output is a CPU tensor or numpy array.
    """

    def __init__(self, net: torch.nn.Module, checkpoint: dict, robustness: str | None, bf16: bool | str = False,
                 device: str = "cpu"):
        self.device = resolve_device(device)
        self.net = net.eval()
        self.net.encoder.to(self.device)
        self.checkpoint = checkpoint
        self.robustness = robustness
        self.bf16 = resolve_bf16(bf16, self.device)
        self.n_points = int(checkpoint["train_config"]["n_points"])
        self.top_k = int(checkpoint["train_config"]["top_k"])   # the candidates the robustness heads were trained on
        self.calibration: dict[str, Calibration] = {}   # by variant; load() reads the model card's

    @classmethod
    def load(cls, path: str | Path | None = None, robustness: str | None = "candidate_aligned",
             bf16: bool | str = False, retain_memory: bool = True, device: str = "cpu",
             calibration: bool = True) -> "PlacementPrior":
        """Load a checkpoint (``model.pt`` of ``fliptosee train``); no path: the committed weights.

        Args:
            path: a checkpoint file, or the name of committed weights (``"vmf_blocks"``, the
                paper's protocol: blocks only; :mod:`fliptosee.named_weights`); None: the default.
            robustness: which robustness head to rank with (``candidate_aligned``,
                ``mode_supervised``) or None for density only.
            bf16: run the encoder under bfloat16 autocast, as it was trained (heads stay
                float32).  ~1.7x faster on CPUs with AMX / AVX512-BF16, many times slower on
                others (True warns there; ``"auto"`` uses it only where it is native);
                proposals move by a fraction of a degree (see BUILD-NOTES).
            retain_memory: let glibc keep freed memory for reuse, for the whole process
                (:func:`fliptosee.memory.retain_freed_memory`), so that a batch-1 call
                stops faulting its activations back in (BUILD-NOTES, "Speed: prediction").
            device: where the encoder runs: ``cpu`` (the default: a batch-1 prediction is
                milliseconds there), ``cuda``, or ``auto`` (CUDA where torch sees it).  On CUDA,
                ``bf16="auto"`` asks the GPU.  The checkpoint is read onto the CPU whatever
                device saved it.
            calibration: read the model card's calibration (:func:`card_calibration`), so that
                proposals carry ``p_stable``; False: none (``fliptosee calibrate`` refits it).

        Raises:
            ValueError: ``device`` is not auto, cpu or cuda, or ``cuda`` where there is none
                (before the checkpoint is read); a model card whose calibration is malformed or stale.
            FileNotFoundError: no such checkpoint, or no committed weights of that name.
        """
        resolve_device(device)
        if path is None and not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"no committed weights at {DEFAULT_WEIGHTS} yet; train one with "
                                    f"`fliptosee train --config configs/train_vmf.yaml` and pass its model.pt")
        path = weights_path(path) if path is not None else DEFAULT_WEIGHTS
        ck = load_checkpoint(path)
        net = load_net(ck, path)
        heads = ck.get("robustness_heads", {})
        if not net.has_density or not heads:
            robustness = None
        elif robustness is not None:
            if robustness not in heads:
                raise ValueError(f"{path} has robustness heads {sorted(heads)}, not {robustness!r}")
            head = RobustnessHead(net.config.encoder.feature_dim, net.config.robustness_hidden)
            try:
                head.load_state_dict(heads[robustness]["state_dict"])
            except (KeyError, TypeError, RuntimeError) as e:
                raise ValueError(f"{path}: robustness_heads.{robustness} is not a robustness head of this "
                                 f"network ({type(e).__name__}: {(str(e).strip().splitlines() or [''])[0]})") from e
            net.robustness = head.eval()
        if retain_memory:
            retain_freed_memory()
        prior = cls(net, ck, robustness, bf16, device)
        if calibration:
            prior.calibration = card_calibration(path)
        return prior

    @cached_property
    def weights_digest(self) -> str:
        """What an encoding depends on (every weight but the robustness head's, the point count,
        bf16), hashed on first use: of the weights as they were then."""
        h = hashlib.sha256(f"{self.n_points}:{self.bf16}".encode())
        for name, value in self.net.state_dict().items():
            if not name.startswith("robustness."):
                h.update(name.encode())
                h.update(value.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]

    def _forward(self, batch: torch.Tensor, indices: tuple | None = None,
                 R_CK: torch.Tensor | None = None, normals_C: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The network on prepared clouds (B, n_points, 3); ``indices``, ``R_CK``: theirs, if known;
        ``normals_C``: their :meth:`PreparedClouds.normals`, exactly for a prior that takes them.

        The encoder runs on :attr:`device`, the heads on the CPU (moves to the CPU are no-ops)."""
        h, R_CK = encode_in_K(self.net.encoder, batch.to(self.device), to_device(indices, self.device), self.bf16,
                              to_device(R_CK, self.device), to_device(normals_C, self.device))
        return self.net.decode(h.cpu(), R_CK.cpu())

    def _check_request(self, k: int, ranking: str, hull: bool, mirror: bool) -> None:
        if ranking not in RANKINGS:
            raise ValueError(f"ranking must be one of {RANKINGS}, got {ranking!r}")
        if ranking != "density" and self.robustness is None:
            raise ValueError(f"ranking {ranking!r} needs a robustness head; this model has none "
                             f"(use ranking='density')")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"k must be a whole number of proposals, got {k!r}")
        if self.net.has_density and not 1 <= k <= self.net.config.n_components:
            m = self.net.config.n_components
            raise ValueError(f"k must be in [1, {m}]: the prior has {m} mixture components and its candidates "
                             f"are their means; got {k}")
        if k < 1:
            raise ValueError(f"k must be >= 1 (a {self.net.method} regressor returns up to its hypotheses), got {k}")
        if (hull or mirror) and not self.net.has_density:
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
            seed, keep_order: see :func:`~fliptosee.geometry.clouds.prepare_cloud`.
            hull: the observed hull check (:class:`fliptosee.rescoring.HullCheck`; an
                extension of the paper; see BUILD-NOTES).
                The candidates are the prior's k plus up to k stable faces of the visible
                hull that they miss (:func:`~fliptosee.rescoring.hull_candidates`); every candidate is scored
                by the prior (:meth:`PlacementPriorNet.score_normals`: the mixture's log
                density, plus log q per ``ranking``) plus log(p + HULL_FLOOR), p its
                :func:`~fliptosee.rescoring.hull_probability`, and the best k are returned.  The prior says
                which faces exist, the visible hull which of them it can rest on.
            mirror: the mirror average (:class:`fliptosee.rescoring.MirrorAverage`; an
                extension of the paper; see BUILD-NOTES).  The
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
        k = self.net.encoder.config.normals_k   # 0: the paper's xyz input
        return self._forward(clouds.batch, indices, clouds.R_CK, clouds.normals(k) if k else None)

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
        rescorings: list[Rescoring] = []
        if out_mirror is not None:
            rescorings.append(MirrorAverage(self.net, out_mirror, self._propose_net(out_mirror, k, ranking)["normals"]))
        if hull:
            rescorings.append(HullCheck(clouds.hull_faces()))
        if rescorings:
            return self._with_p_stable([_proposals(r["normals"], r["density"], r.get("q"), r["scores"], r.get("hull"))
                                        for r in rescore(self.net, out, p["normals"], k, ranking, rescorings)],
                                       hull, out_mirror is not None)
        p = {name: v.numpy() for name, v in p.items()}
        q = np.exp(p["log_q"]) if "log_q" in p else None
        return self._with_p_stable([_proposals(p["normals"][b], p["density"][b], None if q is None else q[b],
                                               p["scores"][b]) for b in range(len(clouds))], hull, False)

    def _with_p_stable(self, batch: list[list[Proposal]], hull: bool, mirror: bool) -> list[list[Proposal]]:
        """The proposals with ``p_stable`` from the calibration of their variant (``hull`` or
        ``plain``) where this prior ranks with the head it was fitted on; the mirror average has none."""
        cal = None if mirror else self.calibration.get("hull" if hull else "plain")
        if cal is None or cal.head != self.robustness:
            return batch
        return [[replace(p, p_stable=cal.probability(p.density, p.robustness, p.hull)) for p in props]
                for props in batch]

    def _propose_net(self, out: dict[str, torch.Tensor], k: int, ranking: str) -> dict[str, torch.Tensor]:
        """The network's k proposals: a mixture prior reranks the heads' K candidates, then cuts to
        k (k = 1 is then the reranked top-1)."""
        if not self.net.has_density:
            return self.net.propose(out, k=k, ranking=ranking)
        candidates = min(max(k, self.top_k), self.net.config.n_components)   # an M < top_k prior has M
        return self.net.propose(out, k=k, ranking=ranking, candidates=candidates)

    def propose(self, points_C: np.ndarray, k: int = 5, ranking: str = "joint", seed: int = 0,
                hull: bool = False, keep_order: bool = False, mirror: bool = False) -> list[Proposal]:
        """Ranked proposals for one cloud (N, 3) with +z against gravity (the options: see :meth:`propose_batch`)."""
        return self.propose_batch([points_C], k, ranking, seed, hull, keep_order, mirror)[0]

    def mixture(self, points_C: np.ndarray, seed: int = 0) -> dict[str, np.ndarray] | None:
        """The mixture parameters for one cloud (None for regressors), e.g. for plotting."""
        if not self.net.has_density:
            return None
        with torch.no_grad():
            out = self._encode([points_C], seed, keep_order=False, mirror=False)[1]
        return {k: v[0].numpy() for k, v in self.net.mixture_C(out).items()}


def card_calibration(path: Path) -> dict[str, Calibration]:
    """The calibrations in the model card beside a checkpoint (``<path>.json``), by variant; {} without one.

    Raises:
        ValueError: naming the card, if its calibration is malformed or was fitted for other
            weights (its ``fit.weights_sha256`` is not the checkpoint file's).
    """
    import json

    card_path = path.with_suffix(".json")
    if not card_path.is_file():
        return {}
    try:
        card = json.loads(card_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{card_path}: not a JSON model card ({e})") from e
    calibration = read_calibration(card, str(card_path))
    if calibration:
        fitted = card["calibration"].get("fit", {}).get("weights_sha256")
        if fitted != hashlib.sha256(path.read_bytes()).hexdigest():
            raise ValueError(f"{card_path}: its calibration was fitted for other weights than {path} "
                             f"(rerun `fliptosee calibrate --weights {path}`)")
    return calibration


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
