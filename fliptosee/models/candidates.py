"""Top-k candidate support normals from mixture components, by density score.

(Named ``candidates`` rather than ``modes`` so it is not confused with
:mod:`fliptosee.geometry.modes`, which clusters simulated normals.)
"""

from __future__ import annotations

from torch import Tensor


def top_k_candidates(means: Tensor, scores: Tensor, k: int = 5) -> tuple[Tensor, Tensor, Tensor]:
    """The k components with the highest scores, best first (ties: lower component index first).

    Args:
        means: (B, M, 3) unit component normals in the frame of the points.
        scores: (B, M) density scores (e.g. ``VmfMdnHead.scores``).  k: 1 <= k <= M.
    Returns:
        normals: (B, k, 3).  scores: (B, k) descending.  idx: (B, k) long component indices.
    """
    M = scores.shape[1]
    if not 1 <= k <= M:
        raise ValueError(f"k must be in [1, M={M}], got {k}")
    idx = scores.sort(dim=1, descending=True, stable=True).indices[:, :k]
    normals = means.gather(1, idx.unsqueeze(-1).expand(-1, -1, 3))
    return normals, scores.gather(1, idx), idx
