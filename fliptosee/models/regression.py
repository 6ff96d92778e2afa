"""The learned regression baselines as whole networks: PointNet++ + MLP or latent set generator."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from fliptosee.models.baselines import LatentSetGenerator, MlpRegressor
from fliptosee.models.canonical import encode_in_K, to_C
from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder, SAIndices

REGRESSORS = ("mlp", "lsg")


class RegressionNet(nn.Module):
    """points_C (B, N, 3) -> h -> unit normal hypotheses (B, K, 3) (K = 1 for ``mlp``).

    Hypotheses carry no density, so their rank is their output order.  Like the
    mixture priors, the network works in the canonical yaw frame K and maps its
    hypotheses back to C.
    """

    has_density = False   # hypotheses, no density to score other normals by (PlacementPriorNet.has_density)

    def __init__(self, method: str, encoder: PointNet2Config, n_hypotheses: int = 5):
        super().__init__()
        if method not in REGRESSORS:
            raise ValueError(f"method must be one of {REGRESSORS}, got {method!r}")
        self.method = method
        self.encoder = PointNet2Encoder(encoder)
        D = encoder.feature_dim
        self.head = MlpRegressor(D) if method == "mlp" else LatentSetGenerator(D, n_hypotheses)

    def indices(self, points: Tensor) -> tuple[SAIndices, SAIndices]:
        return self.encoder.indices(points)

    def forward(self, points: Tensor, indices: Sequence[SAIndices] | None = None) -> dict[str, Tensor]:
        return self.decode(*encode_in_K(self.encoder, points, indices))

    def decode(self, h: Tensor, R_CK: Tensor) -> dict[str, Tensor]:
        """The outputs of :meth:`forward` from the feature h (B, D) of ``points_K``: hypotheses in C."""
        hyps = self.head(h)
        hyps = hyps.unsqueeze(1) if hyps.dim() == 2 else hyps
        return {"h": h, "R_CK": R_CK, "hypotheses": to_C(hyps, R_CK)}

    def nll(self, out: dict[str, Tensor], targets: Tensor, mask: Tensor) -> Tensor:
        """The method's own training loss (cosine-to-all or cosine-Chamfer), named ``nll`` for the loop."""
        hyps = out["hypotheses"]
        return self.head.loss(hyps[:, 0] if self.method == "mlp" else hyps, targets, mask)

    def propose(self, out: dict[str, Tensor], k: int = 5, ranking: str = "density") -> dict[str, Tensor]:
        """Hypotheses in output order; ``scores`` decrease with rank."""
        if ranking != "density":
            raise ValueError(f"{self.method} has no robustness head; ranking must be 'density', got {ranking!r}")
        normals = out["hypotheses"][:, :k]
        B, K = normals.shape[:2]
        scores = -torch.arange(K, dtype=normals.dtype).expand(B, K)
        return {"normals": normals, "scores": scores, "density": scores}
