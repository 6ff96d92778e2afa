"""Rescorings beside the paper's ranking: the observed hull check and the mirror average.

The paper ranks the prior's own k candidates (component means) by density, robustness or
both.  A :class:`Rescoring` widens that: it adds candidates of its own to each cloud's and
changes how every candidate scores.  :func:`rescore` runs one or several of them in order
(the mirror average, then the hull check, as :class:`~fliptosee.prior.PlacementPrior` composes
them): the candidates are the prior's k, then each rescoring's additions; every candidate is
scored by the network (:meth:`~fliptosee.models.prior.PlacementPriorNet.score_normals`), then
by each rescoring in turn, and the best k are returned.

- :class:`HullCheck`: the visible points' convex hull says which faces the object can rest
  on.  It adds the hull's stable faces that the candidates miss and adds log(p + HULL_FLOOR)
  to every score, p the hull's landing probability of the normal (:func:`hull_probability`).
- :class:`MirrorAverage`: physics is mirror-symmetric (x -> -x, gravity kept) and the network
  is not.  It adds the mirror image's proposals (mirrored back) that name other faces and
  scores every candidate by the log of the two mixtures' mean density, plus the mean of the
  two heads' log q.

Both need a network with a density (``net.has_density``).  See README and BUILD-NOTES for
what each buys.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import torch
from torch import Tensor, nn

from fliptosee.geometry.modes import EPS_RAD, pick_distinct
from fliptosee.geometry.rotations import GRAVITY_C
from fliptosee.models.robustness import rank

HULL_FLOOR = 1e-3   # hull check: score += log(p_hull + HULL_FLOOR); a normal with no stable face drops ~7 nats
# The mirror average: x -> -x keeps gravity, and the mirror image of a resting object rests on the mirrored faces.
MIRROR = torch.tensor([-1.0, 1.0, 1.0])


def hull_probability(cloud: np.ndarray, normals_C: np.ndarray, tol_rad: float = EPS_RAD) -> np.ndarray:
    """The observed hull check: how likely each normal is a stable landing face of the visible hull.

    The visible points' convex hull stands in for the object and their centroid for its
    centre of mass (as CHSA does); a normal scores the quasi-static landing probability of
    the stable hull faces within ``tol_rad`` of it, leaving out the face the object rests
    on now (near gravity).  A degenerate (flat) cloud scores 0 everywhere.

    Args:
        cloud: (N, 3) points in C, e.g. :func:`~fliptosee.geometry.clouds.prepare_cloud`'s.
        normals_C: (K, 3) unit.
    Returns:
        (K,) probabilities in [0, 1].
    """
    from fliptosee.geometry.stable_faces import observed_hull_faces

    return hull_face_probability(observed_hull_faces(cloud), normals_C, tol_rad)


def hull_face_probability(faces: list, normals_C: np.ndarray, tol_rad: float = EPS_RAD) -> np.ndarray:
    """:func:`hull_probability` given the cloud's observed hull faces (K,)."""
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


class Rescoring(Protocol):
    """Adds candidates to each cloud's and rescores every candidate (see the module docstring)."""

    def add_candidates(self, normals: list[np.ndarray], k: int) -> list[np.ndarray]:
        """Each cloud's candidates (K_b, 3) float64 in C, with up to ``k`` of this rescoring's after them."""

    def score(self, U: Tensor, normals: list[np.ndarray], scores: dict[str, Tensor], ranking: str
              ) -> dict[str, Tensor]:
        """The candidates' scores after this rescoring.

        Args:
            U: (B, W, 3) every cloud's candidates, padded to W with copies of its first.
            normals: each cloud's candidates as scored (U[b, :K_b] in float64).
            scores: ``density``, ``scores`` (B, W) and ``log_q`` (B, W, with a robustness
                head) so far.  ranking: as :func:`~fliptosee.models.robustness.rank`.
        Returns:
            the same keys (and any of its own, per candidate), (B, W).
        """


class HullCheck:
    """The observed hull check, given each cloud's observed hull faces (``PreparedClouds.hull_faces``)."""

    def __init__(self, faces: Sequence[list]):
        self.faces = faces

    def add_candidates(self, normals: list[np.ndarray], k: int) -> list[np.ndarray]:
        return [np.vstack([n, hull_candidates(f, n, k)]) for f, n in zip(self.faces, normals)]

    def score(self, U: Tensor, normals: list[np.ndarray], scores: dict[str, Tensor], ranking: str
              ) -> dict[str, Tensor]:
        """Adds log(p + HULL_FLOOR) to ``scores`` (float64 from here on) and puts p under ``hull``."""
        p = np.zeros(U.shape[:2])
        term = np.zeros(U.shape[:2])
        for b, (f, n) in enumerate(zip(self.faces, normals)):
            p[b, :len(n)] = hull_face_probability(f, n)
            term[b, :len(n)] = np.log(p[b, :len(n)] + HULL_FLOOR)
        return {**scores, "scores": scores["scores"].double() + torch.from_numpy(term), "hull": torch.from_numpy(p)}


class MirrorAverage:
    """The mirror average, given the network, its outputs on the clouds' mirror images
    (``PreparedClouds.mirrored``) and the images' k proposals (B, k, 3) in the image frame."""

    def __init__(self, net: nn.Module, out_mirror: dict[str, Tensor], image_normals: Tensor):
        self.net, self.out_mirror = net, out_mirror
        self.back = (image_normals * MIRROR).numpy().astype(float)   # the reflection is its own inverse

    def add_candidates(self, normals: list[np.ndarray], k: int) -> list[np.ndarray]:
        return [np.vstack([n, m[pick_distinct(m, k, n)]]) for n, m in zip(normals, self.back)]

    def score(self, U: Tensor, normals: list[np.ndarray], scores: dict[str, Tensor], ranking: str
              ) -> dict[str, Tensor]:
        """Replaces the density by the log of the two images' mean density and log q by their mean."""
        image = self.net.score_normals(self.out_mirror, U * MIRROR, ranking)
        density = torch.logaddexp(scores["density"], image["density"]) - math.log(2.0)
        log_q = (scores["log_q"] + image["log_q"]) / 2 if "log_q" in scores else None
        out = {"density": density, "scores": rank(density, log_q, ranking)[0]}
        if log_q is not None:
            out["log_q"] = log_q
        return out


def rescore(net: nn.Module, out: dict[str, Tensor], prior_normals: Tensor, k: int, ranking: str,
            rescorings: Sequence[Rescoring]) -> list[dict[str, np.ndarray]]:
    """The best k candidates of each cloud under ``rescorings``, applied in order.

    Args:
        net: a network with a density (``net.has_density``).  out: its outputs on the clouds.
        prior_normals: (B, k, 3) its k proposals per cloud, in C.
    Returns:
        per cloud, in rank order: ``normals`` (k', 3), ``density``, ``scores``, and ``q``
        (with a robustness head) and each rescoring's own keys (``hull``), (k',) float64.
    """
    normals = list(prior_normals.numpy().astype(float))
    for r in rescorings:
        normals = r.add_candidates(normals, k)
    width = max(len(n) for n in normals)   # pad with a copy of the first: a unit normal, never returned
    U = torch.from_numpy(np.stack([np.vstack([n, np.repeat(n[:1], width - len(n), axis=0)]) for n in normals]))
    U = U.to(prior_normals.dtype)
    normals = [U[b, :len(n)].numpy().astype(float) for b, n in enumerate(normals)]   # as scored
    s = net.score_normals(out, U, ranking)
    for r in rescorings:
        s = r.score(U, normals, s, ranking)
    s = {name: v.numpy().astype(float) for name, v in s.items()}
    result = []
    for b, n in enumerate(normals):
        best = np.argsort(-s["scores"][b, :len(n)], kind="stable")[:k]
        ranked = {"normals": n[best], **{name: v[b, best] for name, v in s.items() if name != "log_q"}}
        if "log_q" in s:
            ranked["q"] = np.exp(s["log_q"][b, best])
        result.append(ranked)
    return result
