"""The same PointNet++ SSG encoder written in the classic style, as a reference.

This follows the widely used PyTorch port of PointNet++ (Conv2d 1x1 + BatchNorm2d
on (B, C, K, S) tensors, permutes between layers, FPS and ball query inside
``forward``, a sort-based ball query).  It exists to check and to benchmark
:class:`fliptosee.models.pointnet2.PointNet2Encoder`: :func:`copy_weights` moves
parameters and BatchNorm statistics between the two, after which both give the
same h up to float rounding (``tests/test_models_pointnet2.py``).

It shares :func:`fliptosee.models.sampling.square_distance` (the distance formula
decides which points lie on a ball's boundary) but not the FPS or ball-query code.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder
from fliptosee.models.sampling import square_distance


def index_points(points: Tensor, idx: Tensor) -> Tensor:
    """(B, N, C), (B, *I) long -> (B, *I, C)."""
    B = points.shape[0]
    view_shape = [B] + [1] * (idx.dim() - 1)
    batch = torch.arange(B, device=points.device).view(view_shape).expand_as(idx)
    return points[batch, idx, :]


def farthest_point_sample(xyz: Tensor, npoint: int) -> Tensor:
    """Classic FPS loop from index 0: (B, N, 3) -> (B, npoint) long."""
    B, N, _ = xyz.shape
    centroids = torch.zeros(B, npoint, dtype=torch.long, device=xyz.device)
    distance = torch.ones(B, N, dtype=xyz.dtype, device=xyz.device) * 1e10
    farthest = torch.zeros(B, dtype=torch.long, device=xyz.device)
    batch = torch.arange(B, dtype=torch.long, device=xyz.device)
    for i in range(npoint):
        centroids[:, i] = farthest
        centroid = xyz[batch, farthest, :].view(B, 1, 3)
        dist = torch.sum((xyz - centroid) ** 2, -1)
        mask = dist < distance
        distance[mask] = dist[mask]
        farthest = torch.max(distance, -1)[1]
    return centroids


def query_ball_point(radius: float, nsample: int, xyz: Tensor, new_xyz: Tensor) -> Tensor:
    """Sort-based ball query: (B, N, 3), (B, S, 3) -> (B, S, nsample) long."""
    B, N, _ = xyz.shape
    S = new_xyz.shape[1]
    group_idx = torch.arange(N, dtype=torch.long, device=xyz.device).view(1, 1, N).repeat(B, S, 1)
    sqrdists = square_distance(new_xyz, xyz)
    group_idx[sqrdists >= radius * radius] = N              # strict inside, as the CUDA kernel
    group_idx = group_idx.sort(dim=-1)[0][:, :, :nsample]
    group_first = group_idx[:, :, 0].view(B, S, 1).repeat(1, 1, nsample)
    mask = group_idx == N
    group_idx[mask] = group_first[mask]
    return group_idx


class PointNetSetAbstraction(nn.Module):
    """Classic SA layer: inputs (B, 3, N) and (B, C, N), outputs (B, 3, S) and (B, C', S)."""

    def __init__(self, npoint: int | None, radius: float | None, nsample: int | None,
                 in_channel: int, mlp: Sequence[int], group_all: bool):
        super().__init__()
        self.npoint, self.radius, self.nsample, self.group_all = npoint, radius, nsample, group_all
        self.mlp_convs = nn.ModuleList()
        self.mlp_bns = nn.ModuleList()
        last_channel = in_channel
        for out_channel in mlp:
            self.mlp_convs.append(nn.Conv2d(last_channel, out_channel, 1))
            self.mlp_bns.append(nn.BatchNorm2d(out_channel))
            last_channel = out_channel

    def forward(self, xyz: Tensor, points: Tensor | None) -> tuple[Tensor, Tensor]:
        xyz = xyz.permute(0, 2, 1)
        if points is not None:
            points = points.permute(0, 2, 1)
        if self.group_all:
            B, N, C = xyz.shape
            new_xyz = torch.zeros(B, 1, C, device=xyz.device, dtype=xyz.dtype)
            grouped = xyz.view(B, 1, N, C)
            new_points = grouped if points is None else torch.cat([grouped, points.view(B, 1, N, -1)], dim=-1)
        else:
            fps_idx = farthest_point_sample(xyz, self.npoint)
            new_xyz = index_points(xyz, fps_idx)
            idx = query_ball_point(self.radius, self.nsample, xyz, new_xyz)
            grouped_xyz = index_points(xyz, idx)
            grouped_xyz_norm = grouped_xyz - new_xyz.view(new_xyz.shape[0], self.npoint, 1, 3)
            new_points = (grouped_xyz_norm if points is None
                          else torch.cat([grouped_xyz_norm, index_points(points, idx)], dim=-1))
        new_points = new_points.permute(0, 3, 2, 1)                       # (B, C, K, S)
        for conv, bn in zip(self.mlp_convs, self.mlp_bns):
            new_points = F.relu(bn(conv(new_points)))
        new_points = torch.max(new_points, 2)[0]
        return new_xyz.permute(0, 2, 1), new_points


class PointNet2Reference(nn.Module):
    """Classic-style PointNet++ SSG encoder: (B, N, 3) -> h (B, feature_dim)."""

    def __init__(self, config: PointNet2Config | None = None):
        super().__init__()
        self.config = config = config or PointNet2Config()
        m1, m2, m3 = config.mlps()
        self.sa1 = PointNetSetAbstraction(config.npoint[0], config.radius[0], config.nsample[0], 3, m1, False)
        self.sa2 = PointNetSetAbstraction(config.npoint[1], config.radius[1], config.nsample[1],
                                          m1[-1] + 3, m2, False)
        self.sa3 = PointNetSetAbstraction(None, None, None, m2[-1] + 3, m3, True)

    def forward(self, points: Tensor) -> Tensor:
        xyz = points.permute(0, 2, 1)
        l1_xyz, l1_points = self.sa1(xyz, None)
        l2_xyz, l2_points = self.sa2(l1_xyz, l1_points)
        _, l3_points = self.sa3(l2_xyz, l2_points)
        return l3_points.view(points.shape[0], -1)


def _reference_name(name: str) -> str:
    """Parameter/buffer name in PointNet2Reference for a name in either class."""
    return name.replace(".linears.", ".mlp_convs.").replace(".norms.", ".mlp_bns.")


@torch.no_grad()
def copy_weights(src: PointNet2Encoder | PointNet2Reference, dst: PointNet2Encoder | PointNet2Reference) -> None:
    """Copy every parameter and BatchNorm buffer from ``src`` to ``dst`` (any pair of the two classes).

    Linear weights (C_out, C_in) and Conv2d 1x1 weights (C_out, C_in, 1, 1) are reshaped.
    Raises ValueError if the two do not have the same architecture.
    """
    src_state = {_reference_name(k): v for k, v in src.state_dict().items()}
    dst_state = dst.state_dict()
    dst_keys = {_reference_name(k): k for k in dst_state}
    if set(src_state) != set(dst_keys):
        raise ValueError(f"architectures differ: {sorted(set(src_state) ^ set(dst_keys))}")
    for ref_name, dst_name in dst_keys.items():
        value, target = src_state[ref_name], dst_state[dst_name]
        if value.numel() != target.numel():
            raise ValueError(f"{dst_name}: {tuple(value.shape)} vs {tuple(target.shape)}")
        target.copy_(value.reshape(target.shape))
