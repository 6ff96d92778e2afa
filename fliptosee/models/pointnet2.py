"""PointNet++ single-scale-grouping encoder (Qi et al. 2017), channels-last, for CPUs.

The architecture is the SSG classification backbone:

    SA1  FPS 512 centres, ball r = 0.2, 32 neighbours, shared MLP  64-64-128
    SA2  FPS 128 centres, ball r = 0.4, 64 neighbours, shared MLP 128-128-256
    SA3  group all,                                    shared MLP 256-512-512
    h    max-pool over the 128 SA3 inputs  ->  (B, 512)

SA3 ends at ``feature_dim`` (512) rather than the classifier's 1024, so the
max-pooled feature is the 512-d global feature h the heads read.  Each layer is
Linear -> BatchNorm -> ReLU; every SA layer feeds ``[p_j - c, f_j]`` (the neighbour's
offset from its centre, then its features) to its MLP, and SA3 feeds
``[p_j, f_j]`` with the centre at the origin of the frame, as in the reference.
``PointNet2Config.width`` scales the hidden widths (0.5 gives the "lite" variant)
but never ``feature_dim``.

What is different from the classic implementation
(:mod:`fliptosee.models.pointnet2_reference`), and computes the same thing:

- Tensors are channels-last, (B, S, K, C); the shared MLP is ``nn.Linear`` on the
  last dim and BatchNorm over the flattened (B*S*K, C) rows, which normalises over
  exactly the elements BatchNorm2d normalises over on (B, C, K, S).  No permutes,
  no 1x1 convolutions.  The BatchNorm is :class:`~fliptosee.models.batchnorm.BatchNormReLU`,
  not ``nn.BatchNorm1d``, whose CPU kernel for this layout loses ~1e-4 in the batch
  variance (see that module); its state dict is BatchNorm1d's.
  ``PointNet2Config(fused_batchnorm=True)`` selects the fused kernel anyway (faster).
- FPS and ball-query indices are computed under ``no_grad`` by
  :meth:`PointNet2Encoder.indices` and may be passed in precomputed, so a
  caller can cache them per rendered view.  SA2's FPS of SA1's centres is their
  first ``npoint[1]`` (:func:`~fliptosee.models.sampling.farthest_point_sample_nested`):
  one FPS loop, not two.
- In inference (eval mode, no autograd) each BatchNorm is folded into the Linear
  before it (:meth:`BatchNormReLU.fold`, cached until the weights change), and the
  ReLUs run in place.
- Compiled in training, each SA layer's last BatchNorm + ReLU runs after its max-pool
  (:func:`~fliptosee.models.batchnorm.batch_norm_relu_max`): relu(BN(x)) is monotone in
  x per channel, so the pooled value is the normalised max (or min, for a negative
  scale).  Training steps ~1.15x faster (benchmarks/encoder_throughput.py).
- Grouping is one ``index_select`` on flattened rows (:func:`gather`).
- When a layer has input features (SA2; SA1 with normals), its first Linear is applied per point
  before grouping:  W [p_j - c; f_j] + b = (W_p p_j + W_f f_j + b) - W_p c.  That is
  N rows instead of S*K (512 vs 8192 in SA2); only rounding differs.

Frames.  ``points`` is (B, N, 3), zero mean and unit scale, +z up; the encoder is not
rotation invariant and encodes whatever frame it is given.  The prior gives it the
canonical yaw frame K of :mod:`fliptosee.models.canonical`, not C.

Normals (``PointNet2Config.normals_k`` > 0, off by default: the paper's input is xyz): each
point also carries its unit normal (:func:`~fliptosee.geometry.clouds.view_normals` over
``normals_k`` neighbours, in the same frame as the points), SA1's input features, so SA1's
MLP reads ``[p_j - c, n_j]`` (6 channels), the standard PointNet++ option.  The caller
computes them (training caches them per view); the encoder only reads them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fliptosee.models.batchnorm import BatchNormReLU
from fliptosee.models.sampling import ball_query, farthest_point_sample, farthest_point_sample_nested

BASE_MLPS = ((64, 64, 128), (128, 128, 256), (256, 512))   # SA3 then ends at feature_dim


@dataclass(frozen=True)
class PointNet2Config:
    """Encoder hyper-parameters (SA1 and SA2 in that order; SA3 groups all).

    Attributes:
        npoint: FPS centres per sampled layer.  radius: ball radii (units of the
        normalised cloud).  nsample: neighbours per ball.
        width: multiplier on hidden widths (1.0 = paper, 0.5 = lite).
        feature_dim: width of the global feature h (the last SA3 layer).
        fused_batchnorm: train-mode BatchNorm through ATen's fused kernel (faster on CPU,
        ~1e-4 less accurate batch variance; see :mod:`fliptosee.models.batchnorm`).
        normals_k: 0 (xyz only, the paper's input), or the neighbours of the
        :func:`~fliptosee.geometry.clouds.view_normals` each point carries as 3 more input
        channels (``TrainConfig.normals``; recorded so that prediction computes the same ones).
    """

    npoint: tuple[int, ...] = (512, 128)
    radius: tuple[float, ...] = (0.2, 0.4)
    nsample: tuple[int, ...] = (32, 64)
    width: float = 1.0
    feature_dim: int = 512
    fused_batchnorm: bool = False
    normals_k: int = 0

    def __post_init__(self):
        for name in ("npoint", "radius", "nsample"):                       # YAML gives lists
            object.__setattr__(self, name, tuple(getattr(self, name)))
        for name in ("npoint", "radius", "nsample"):
            if len(getattr(self, name)) != 2:
                raise ValueError(f"{name} must have 2 entries (SA1, SA2), got {getattr(self, name)!r}")
        for name in ("npoint", "nsample"):
            if any(int(v) != v or v < 1 for v in getattr(self, name)):
                raise ValueError(f"{name} entries must be integers >= 1, got {getattr(self, name)!r}")
        if any(not r > 0 for r in self.radius):
            raise ValueError(f"radius entries must be > 0, got {self.radius!r}")
        if self.npoint[1] > self.npoint[0]:
            raise ValueError(f"npoint must not increase (SA2 samples SA1's centres), got {self.npoint!r}")
        if not self.width > 0:
            raise ValueError(f"width must be > 0, got {self.width!r}")
        if int(self.feature_dim) != self.feature_dim or self.feature_dim < 1:
            raise ValueError(f"feature_dim must be an integer >= 1, got {self.feature_dim!r}")
        if not isinstance(self.fused_batchnorm, bool):
            raise ValueError(f"fused_batchnorm must be a bool, got {self.fused_batchnorm!r}")
        k = self.normals_k
        if isinstance(k, bool) or not isinstance(k, int) or not (k == 0 or k >= 3):
            raise ValueError(f"normals_k must be 0 (xyz only) or an integer >= 3, got {k!r}")

    @classmethod
    def lite(cls) -> PointNet2Config:
        """Half-width variant (same sampling, same 512-d h)."""
        return cls(width=0.5)

    def mlps(self) -> tuple[tuple[int, ...], ...]:
        """Output widths of every layer of SA1, SA2, SA3 (last one is ``feature_dim``)."""
        scaled = tuple(tuple(max(1, round(c * self.width)) for c in mlp) for mlp in BASE_MLPS)
        return scaled[:2] + (scaled[2] + (self.feature_dim,),)

    def to_dict(self) -> dict:
        return asdict(self)


class SAIndices(NamedTuple):
    """Indices of one sampled SA layer (a NamedTuple, so DataLoader collate stacks it).

    centres: (B, S) FPS indices into the layer's input points.
    neighbours: (B, S, K) ball-query indices into the layer's input points.
    """

    centres: Tensor
    neighbours: Tensor


def gather(x: Tensor, idx: Tensor) -> Tensor:
    """Rows of ``x`` picked per batch: (B, N, C), (B, *I) long -> (B, *I, C).

    One ``index_select`` on the (B*N, C) rows: on the CPU 8x faster than ``Tensor.gather``
    with an index expanded over C (which reads the index once per channel), same values.
    """
    B, N, C = x.shape
    flat = idx.reshape(B, -1)
    if B > 1:
        flat = flat + N * torch.arange(B, device=idx.device).unsqueeze(1)
    return x.reshape(B * N, C).index_select(0, flat.reshape(-1)).reshape(*idx.shape, C)


class SetAbstraction(nn.Module):
    """One SSG set-abstraction layer on channels-last tensors.

    ``npoint=None`` makes it a group-all layer (one group of every input point,
    centred at the origin), which returns (B, C_out) instead of centres and features.
    """

    def __init__(self, in_features: int, mlp: Sequence[int], npoint: int | None = None,
                 radius: float | None = None, nsample: int | None = None, fused_batchnorm: bool = False):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        widths = [3 + in_features, *mlp]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.norms = nn.ModuleList(BatchNormReLU(c, fused=fused_batchnorm) for c in mlp)
        self._fold_cache: tuple | None = None      # (sources, their stamps, folded pairs): _affines

    @torch.no_grad()
    def indices(self, xyz: Tensor, centres: Tensor | None = None) -> SAIndices:
        """FPS centres and their ball neighbourhoods: xyz (B, N, 3) -> SAIndices.

        ``centres``: (B, S) FPS indices into ``xyz`` if known, else computed here.
        Autocast is switched off here: a bf16 ``bmm`` in the ball query would move
        points across the ball boundary.
        """
        with torch.autocast(xyz.device.type, enabled=False):
            xyz = xyz.float() if xyz.dtype in (torch.float16, torch.bfloat16) else xyz
            centres = farthest_point_sample(xyz, self.npoint) if centres is None else centres
            neighbours = ball_query(xyz, gather(xyz, centres), self.radius, self.nsample)
        return SAIndices(centres, neighbours)

    def _folded(self) -> bool:
        """Inference (eval mode, no autograd): every BatchNorm is folded into its Linear."""
        return not self.training and not torch.is_grad_enabled()

    def _affines(self) -> list[tuple[Tensor, Tensor]]:
        """Weight and bias of every layer; in inference with its BatchNorm folded in.

        The folded pairs are cached until any of their source tensors is replaced,
        written to (``_version``) or given new storage (``data_ptr``): folding every
        call cost ~0.4 ms of a ~10 ms batch-1 prediction.  The cache holds the sources,
        so their addresses cannot be reused while it lives.  It reads them from the
        modules' parameter and buffer dicts, once a layer: ``Module.__getattr__`` and
        ``ModuleList`` indexing take 1-3 us a lookup, and the per-Linear lookups had cost
        0.1-0.4 ms of a batch-1 encoder pass (~3 ms).
        """
        if not self._folded():
            return [(linear.weight, linear.bias) for linear in self.linears]
        sources = []
        for linear, norm in zip(self.linears, self.norms):
            lin, bn, stats = linear._parameters, norm._parameters, norm._buffers
            sources += (lin["weight"], lin["bias"], bn["weight"], bn["bias"],
                        stats["running_mean"], stats["running_var"])
        stamp = [(t._version, t.data_ptr()) for t in sources]
        cached = self._fold_cache
        if cached is None or cached[1] != stamp or any(a is not b for a, b in zip(cached[0], sources)):
            folded = [norm.fold(*sources[6 * i:6 * i + 2]) for i, norm in enumerate(self.norms)]
            cached = self._fold_cache = (sources, stamp, folded)
        return cached[2]

    def _mlp_pool(self, x: Tensor, dim: int, affines: list[tuple[Tensor, Tensor]]) -> Tensor:
        """Layers 1.. of the shared MLP on the first layer's pre-activation (..., C1), then
        the max over ``dim`` (:meth:`BatchNormReLU.max_pool`: compiled in training, the last
        BatchNorm runs after the pooling).  ``affines``: :meth:`_affines`."""
        if self._folded():
            for weight, bias in affines[1:]:
                x = F.linear(x.relu_(), weight, bias)
            return x.amax(dim=dim).relu_()             # max of relu = relu of max: fewer rows
        for linear, norm in zip(self.linears[1:], self.norms[:-1]):
            x = linear(norm(x))
        return self.norms[-1].max_pool(x, dim)

    def forward(self, xyz: Tensor, features: Tensor | None,
                idx: SAIndices | None = None) -> tuple[Tensor, Tensor] | Tensor:
        """
        Args:
            xyz: (B, N, 3) input points.  features: (B, N, C) or None.
            idx: precomputed :meth:`indices` of ``xyz``; computed here if None.
        Returns:
            sampled layer: (new_xyz (B, S, 3), new_features (B, S, C_out)).
            group-all layer: (B, C_out).
        """
        affines = self._affines()
        weight, bias = affines[0]
        if self.npoint is None:
            x = xyz if features is None else torch.cat([xyz, features], dim=-1)   # (B, N, 3 + C)
            return self._mlp_pool(F.linear(x, weight, bias), 1, affines)
        if idx is None:
            idx = self.indices(xyz)
        new_xyz = gather(xyz, idx.centres)                                       # (B, S, 3)
        if features is None:
            offsets = gather(xyz, idx.neighbours) - new_xyz.unsqueeze(2)         # (B, S, K, 3)
            x = F.linear(offsets, weight, bias)
        else:
            # First layer per point, before grouping (see the module docstring).
            W_p, W_f = weight[:, :3], weight[:, 3:]
            per_point = F.linear(xyz, W_p) + F.linear(features, W_f, bias)       # (B, N, C1)
            x = gather(per_point, idx.neighbours) - F.linear(new_xyz, W_p).unsqueeze(2)
        return new_xyz, self._mlp_pool(x, 2, affines)                           # max over K


class PointNet2Encoder(nn.Module):
    """PointNet++ SSG encoder: points (B, N, 3) in C -> global feature h (B, feature_dim)."""

    def __init__(self, config: PointNet2Config | None = None):
        super().__init__()
        self.config = config = config or PointNet2Config()
        m1, m2, m3 = config.mlps()
        fused = config.fused_batchnorm
        self.sa1 = SetAbstraction(3 if config.normals_k else 0, m1, config.npoint[0], config.radius[0],
                                  config.nsample[0], fused)
        self.sa2 = SetAbstraction(m1[-1], m2, config.npoint[1], config.radius[1], config.nsample[1], fused)
        self.sa3 = SetAbstraction(m2[-1], m3, fused_batchnorm=fused)
        self.feature_dim = config.feature_dim

    @torch.no_grad()
    def indices(self, points: Tensor) -> tuple[SAIndices, SAIndices]:
        """All FPS / ball-query indices of ``points`` (B, N, 3), for caching.

        Returns:
            (SA1 indices into ``points``, SA2 indices into SA1's centres), those of
            ``sa1.indices(points)`` and ``sa2.indices(gather(points, idx1.centres))``.
        """
        with torch.autocast(points.device.type, enabled=False):
            points = points.float() if points.dtype in (torch.float16, torch.bfloat16) else points
            centres1, centres2 = farthest_point_sample_nested(points, self.config.npoint)
            idx1 = self.sa1.indices(points, centres1)
            return idx1, self.sa2.indices(gather(points, centres1), centres2)

    def forward(self, points: Tensor, indices: Sequence[SAIndices] | None = None,
                normals: Tensor | None = None) -> Tensor:
        """
        Args:
            points: (B, N, 3) in the observation frame C.
            indices: :meth:`indices` of these points (e.g. cached), or None to compute them.
            normals: (B, N, 3) their unit normals in the same frame, exactly when
                ``config.normals_k`` > 0.
        Returns:
            h: (B, feature_dim).
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got shape {tuple(points.shape)}")
        if (normals is not None) != bool(self.config.normals_k):
            raise ValueError(f"this encoder takes {'normals' if self.config.normals_k else 'no normals'} "
                             f"(normals_k = {self.config.normals_k}), got {'none' if normals is None else 'some'}")
        if normals is not None and normals.shape != points.shape:
            raise ValueError(f"normals must be shaped like the points {tuple(points.shape)}, "
                             f"got {tuple(normals.shape)}")
        idx1, idx2 = indices if indices is not None else self.indices(points)
        xyz1, f1 = self.sa1(points, normals, idx1)
        xyz2, f2 = self.sa2(xyz1, f1, idx2)
        return self.sa3(xyz2, f2)
