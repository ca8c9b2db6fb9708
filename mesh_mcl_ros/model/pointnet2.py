"""PointNet++ encoder (Qi et al. 2017; paper Sec. III-B): set abstraction layers, then group-all.

Paper configuration (``ModelConfig`` defaults): SA1 2048 centroids, radius 0.5 m -> 128
features; SA2 512, 1.0 m -> 256; SA3 64, 2.0 m -> 256; group-all -> 256-d global feature.

Choices where the paper is silent (documented in ``ModelConfig``):

* neighbours per ball (``sa_nsamples``) and inner MLP widths (``sa_mlps``);
* every MLP layer is Linear (a 1x1 convolution on channel-last tensors) + BatchNorm + ReLU;
* neighbour coordinates are taken relative to their centroid and divided by the ball radius,
  so every level sees coordinates in ``[-1, 1]``; the group-all layer sees the SA3 centroids'
  sensor-frame coordinates divided by ``model.global_xyz_scale_m``;
* the first layer of each SA is applied to the ``(N, C)`` input features *before* gathering
  (``W [dx; f_j] = W_x dx + W_f f_j``): the same result as the concatenated input, with
  fewer multiplications since every point belongs to ``k`` balls on average.

Grouping indices come from :mod:`mesh_mcl_ros.model.grouping` (precomputed in data workers
for training; pure torch in :meth:`PointNet2Encoder.forward`).
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import nn
import torch.nn.functional as F

from mesh_mcl_ros.config import ModelConfig
from mesh_mcl_ros.model.grouping import gather_points, group_torch


def _max_pool(x: torch.Tensor, dim: int, training: bool) -> torch.Tensor:
    """Max over ``dim`` of a channel-last tensor, the pooling of every set abstraction.

    Inference uses ``amax`` (the fastest forward). Training pools ``(B, S, k, C)`` groups with
    ``max_pool2d`` on the ``(B, C, S, k)`` channels-last view of the same memory, whose
    vectorised forward + backward is 3-4x faster on CPU than ``max(dim)`` / ``amax`` (those
    backwards compare or scatter over the whole input); smaller tensors use ``max(dim)``.
    """
    if not training:
        return torch.amax(x, dim=dim)
    if x.dim() == 4 and dim == 2:
        pooled = F.max_pool2d(x.permute(0, 3, 1, 2), kernel_size=(1, x.shape[2]))
        return pooled.permute(0, 2, 3, 1).squeeze(2)
    return torch.max(x, dim=dim)[0]


def _relu(x: torch.Tensor, training: bool) -> torch.Tensor:
    """ReLU after a (channel) BatchNorm: in place at inference (no allocation); out of place
    in training, where the BatchNorm output is a reshaped view and an in-place op on a view
    makes autograd copy every gradient into a zero-filled base (``CopySlices``): 25 % of a
    training step on CPU (the same numbers, bit for bit; ``mesh-mcl bench --only train``)."""
    if training:
        return torch.relu(x)
    return torch.relu_(x)


class ChannelBatchNorm(nn.Module):
    """BatchNorm1d over the last axis of an ``(..., C)`` tensor."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.bn = nn.BatchNorm1d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return self.bn(x.reshape(-1, shape[-1])).reshape(shape)


class SharedMLP(nn.Module):
    """``Linear -> BatchNorm -> ReLU`` layers on the last axis of ``(..., C_in)`` tensors."""

    def __init__(self, in_channels: int, widths: List[int]) -> None:
        super().__init__()
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        c = in_channels
        for w in widths:
            self.linears.append(nn.Linear(c, w, bias=False))
            self.norms.append(ChannelBatchNorm(w))
            c = w
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for linear, norm in zip(self.linears, self.norms):
            x = _relu(norm(linear(x)), self.training)
        return x


class SetAbstraction(nn.Module):
    """One PointNet++ set abstraction level: sample, group, shared MLP, max-pool.

    ``forward(xyz (B,N,3) m, features (B,N,C) or None, fps_idx (B,S), ball_idx (B,S,k))``
    -> ``(centroids (B,S,3) m, features (B,S,C_out))``.
    """

    def __init__(self, in_features: int, widths: List[int], radius: float) -> None:
        super().__init__()
        self.radius = float(radius)
        self.xyz_proj = nn.Linear(3, widths[0], bias=False)
        self.feat_proj: Optional[nn.Linear] = (
            nn.Linear(in_features, widths[0], bias=False) if in_features > 0 else None)
        self.norm0 = ChannelBatchNorm(widths[0])
        self.mlp = SharedMLP(widths[0], widths[1:])
        self.out_channels = widths[-1]

    def forward(self, xyz: torch.Tensor, features: Optional[torch.Tensor], fps_idx: torch.Tensor,
                ball_idx: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        centroids = gather_points(xyz, fps_idx)
        rel = (gather_points(xyz, ball_idx) - centroids.unsqueeze(2)) / self.radius
        h = self.xyz_proj(rel)
        feat_proj = self.feat_proj
        if feat_proj is not None and features is not None:
            h = h + gather_points(feat_proj(features), ball_idx)
        h = _relu(self.norm0(h), self.training)
        return centroids, _max_pool(self.mlp(h), 2, self.training)


class PointNet2Encoder(nn.Module):
    """Point cloud ``(B, N, 3)`` (sensor frame, metres) -> global feature ``(B, out_dim)``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        n = len(cfg.sa_npoints)
        if not (len(cfg.sa_radii) == len(cfg.sa_nsamples) == len(cfg.sa_mlps) == n):
            from mesh_mcl_ros.errors import ConfigError
            raise ConfigError('model.sa_npoints, sa_radii, sa_nsamples and sa_mlps must have '
                              'one entry per set abstraction level')
        self.npoints: List[int] = [int(v) for v in cfg.sa_npoints]
        self.radii: List[float] = [float(v) for v in cfg.sa_radii]
        self.nsamples: List[int] = [int(v) for v in cfg.sa_nsamples]
        self.global_xyz_scale = float(cfg.global_xyz_scale_m)
        self.sa = nn.ModuleList()
        c = 0
        for widths, r in zip(cfg.sa_mlps, cfg.sa_radii):
            layer = SetAbstraction(c, list(widths), r)
            self.sa.append(layer)
            c = layer.out_channels
        self.global_mlp = SharedMLP(3 + c, list(cfg.global_mlp))
        self.out_dim = self.global_mlp.out_channels

    def forward_grouped(self, points: torch.Tensor, fps_idx: List[torch.Tensor],
                        ball_idx: List[torch.Tensor]) -> torch.Tensor:
        """Encode with precomputed grouping indices (lists per level, see ``grouping``)."""
        xyz = points
        features: Optional[torch.Tensor] = None
        for i, sa in enumerate(self.sa):
            xyz, features = sa(xyz, features, fps_idx[i], ball_idx[i])
        assert features is not None
        h = torch.cat([xyz / self.global_xyz_scale, features], dim=-1)
        return _max_pool(self.global_mlp(h), 1, self.training)

    def group(self, points: torch.Tensor) -> Tuple[List[torch.Tensor], List[torch.Tensor]]:
        """Pure-torch grouping indices of a ``(B, N, 3)`` batch."""
        return group_torch(points, self.npoints, self.radii, self.nsamples)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        fps_idx, ball_idx = self.group(points)
        return self.forward_grouped(points, fps_idx, ball_idx)
