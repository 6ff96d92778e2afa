"""Canonical yaw: a frame K of the cloud, fixed by its own shape, so the prior is yaw-equivariant.

Gravity fixes z, so the only free symmetry of the task is a yaw about z: turning
the object by phi must turn every support normal by phi.  PointNet++ is not
equivariant, and learning equivariance from yaw augmentation alone is what held
the first CPU runs back (see BUILD-NOTES, "Why the first CPU runs plateaued").  Instead the
network sees the cloud in a frame K that turns with the cloud:

    theta = 0.5 atan2(2 S_xy, S_xx - S_yy)         principal axis of the xy scatter
    theta += pi  if  sum_i (x_i . e_theta)^3 < 0     the heavier tail along +x_K

    R_CK = rot_z(theta),   p_K = R_CK^T p_C,   n_C = R_CK n_K.

Under a yaw R_z(phi) of the input, theta becomes theta + phi exactly, so
predictions made in K and mapped back to C rotate with the input; only clouds
whose xy scatter is isotropic (S_xx = S_yy, S_xy = 0) or whose third moment
vanishes leave theta ill-conditioned, and there the prediction is still defined
but not smooth in phi.  No gradient flows through R_CK.
"""

from __future__ import annotations

import torch
from torch import Tensor


@torch.no_grad()
def canonical_yaw(points_C: Tensor) -> Tensor:
    """R_CK, the rotation about z from the cloud's canonical frame K to C.

    Args:
        points_C: (B, N, 3) clouds in C (+z against gravity).
    Returns:
        (B, 3, 3) rotations about z; ``points_C @ R_CK`` gives the points in K.
    """
    xy = points_C[..., :2].float()
    xy = xy - xy.mean(dim=1, keepdim=True)
    sxx, syy = xy[..., 0].square().mean(1), xy[..., 1].square().mean(1)
    sxy = (xy[..., 0] * xy[..., 1]).mean(1)
    theta = 0.5 * torch.atan2(2.0 * sxy, sxx - syy)
    along = xy[..., 0] * torch.cos(theta).unsqueeze(1) + xy[..., 1] * torch.sin(theta).unsqueeze(1)
    theta = torch.where(along.pow(3).sum(1) < 0, theta + torch.pi, theta)
    c, s = torch.cos(theta), torch.sin(theta)
    R = torch.zeros(points_C.shape[0], 3, 3, dtype=points_C.dtype, device=points_C.device)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def to_K(v_C: Tensor, R_CK: Tensor) -> Tensor:
    """Vectors (B, T, 3) in C -> in K (``v_K = R_CK^T v_C``)."""
    return v_C @ R_CK


def to_C(v_K: Tensor, R_CK: Tensor) -> Tensor:
    """Vectors (B, T, 3) in K -> in C (``v_C = R_CK v_K``)."""
    return v_K @ R_CK.transpose(1, 2)


def encode_in_K(encoder, points_C: Tensor, indices=None, bf16: bool = False,
                R_CK: Tensor | None = None, normals_C: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Run ``encoder`` on the cloud in its canonical frame: (h (B, D) float32, R_CK (B, 3, 3)).

    ``bf16`` runs the encoder under bfloat16 autocast (training); h is returned in float32.
    ``indices`` (FPS / ball query) are those of ``points_C``: a yaw keeps every distance.
    ``R_CK``: :func:`canonical_yaw` of ``points_C`` if the caller has it, else computed here.
    ``normals_C``: (B, N, 3) the points' unit normals in C, for an encoder that takes them
    (``PointNet2Config.normals_k``); directions, so they go to K as the points do (``n_K = R_CK^T n_C``).
    """
    R_CK = canonical_yaw(points_C) if R_CK is None else R_CK
    inputs = (to_K(points_C, R_CK), indices) + (() if normals_C is None else (to_K(normals_C, R_CK),))
    with torch.autocast(points_C.device.type, dtype=torch.bfloat16, enabled=bf16):
        h = encoder(*inputs)
    return h.float(), R_CK
