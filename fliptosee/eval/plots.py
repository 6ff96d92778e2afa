"""Figures a person would rather look at than read."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fliptosee.atomic import save_png


def plot_prediction(points_C: np.ndarray, proposals: list, mixture: dict | None, path: str | Path) -> Path:
    """The cloud with ranked proposal arrows, and the vMF mixture density on the sphere.

    Args:
        points_C: (N, 3) normalised cloud.  proposals: ranked :class:`fliptosee.prior.Proposal`.
        mixture: ``PlacementPrior.mixture`` output (vMF: log_weights, means, kappa) or None.
    """
    from matplotlib import colormaps
    from matplotlib.figure import Figure   # no pyplot: never touches the caller's backend

    from fliptosee.geometry.rotations import fibonacci_sphere

    fig = Figure(figsize=(10, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(*points_C.T, s=2, c=points_C[:, 2], cmap="viridis")
    for rank, p in enumerate(proposals):
        n = p.normal_C
        ax.quiver(0, 0, 0, *(1.4 * n), color=colormaps["autumn"](rank / max(len(proposals), 1)), linewidth=2)
        ax.text(*(1.55 * n), f"{rank + 1}", fontsize=9)
    ax.set_title("cloud (C) and ranked support normals")
    for lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        lim(-1.6, 1.6)
    ax.set_box_aspect((1, 1, 1))
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    sphere = fibonacci_sphere(4000)
    if mixture is not None and "kappa" in mixture:
        from fliptosee.models.vmf import vmf_log_density

        import torch

        logp = vmf_log_density(torch.from_numpy(sphere).float()[None], torch.from_numpy(mixture["means"])[None],
                               torch.from_numpy(mixture["kappa"])[None])[0] + torch.from_numpy(mixture["log_weights"])
        density = torch.logsumexp(logp, dim=-1).exp().numpy()
        sc = ax2.scatter(*sphere.T, c=density, s=4, cmap="magma")
        fig.colorbar(sc, ax=ax2, shrink=0.6, label="p(n)")
    else:
        ax2.scatter(*sphere.T, s=1, c="lightgrey")
    for p in proposals:
        ax2.scatter(*p.normal_C, s=60, c="cyan", edgecolors="k")
    ax2.set_title("mixture density over the support normal")
    ax2.set_box_aspect((1, 1, 1))
    fig.tight_layout()
    return save_png(fig, path)
