"""The observation networks: PointNet++ encoder + MoG decoder, or + diffusion head.

Both map a batch of sensor-frame point clouds ``(B, N, 3)`` (metres) to the parameters of a
MoG over the sensor position in the **map frame, metres**:
``(means (B,K,3), sigmas (B,K,2) [sigma_xy, sigma_z], weights (B,K), beta (B,))``.

Coordinate normalisation (paper: silent): the heads work in normalised coordinates
``u = (r - center) / scale`` with ``center`` the middle of the building's bounding box and
``scale`` half its largest side, one scale for all axes, so that the building fits in
``[-1, 1]^3`` and an isotropic ``sigma_xy`` stays isotropic in metres. ``center`` and
``scale`` are buffers (saved in checkpoints and in the TorchScript export) set by the trainer
with :meth:`set_normalization`. Sigmas in metres: ``scale * softplus(.) + model.sigma_min_m``.

Entry points (both TorchScript-compiled by the export):

* ``forward(points)`` computes the grouping indices in pure torch (the file works alone);
* ``forward_grouped(points, fps_idx, ball_idx)`` takes indices from
  :mod:`mesh_mcl_ros.model.grouping` (data workers, :class:`ObservationModel`); it is
  ``head_outputs(embed_grouped(points, fps_idx, ball_idx))``, and the two halves are exported
  too, so that a caller can run the encoder under bf16 autocast and the small decoder /
  sampler in float32 (TorchScript ignores a nested "autocast off" region).

``loss_grouped`` (eager only) is the per-sample training loss.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import nn

from mesh_mcl_ros.config import ModelConfig
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.model.decoder import MoGDecoder
from mesh_mcl_ros.model.diffusion import DiffusionHead, uniform_mog_params
from mesh_mcl_ros.model.losses import (best_component_nll, confidence_nll, mog_nll,
                                       wrong_heading_nll)
from mesh_mcl_ros.model.pointnet2 import PointNet2Encoder

#: Map coordinates farther than this from the origin (metres) lose precision in the
#: network's float32 positions: the float32 spacing at 2.6e6 m (Swiss LV95) is 0.25 m, at
#: 1e5 m 0.008 m (training and loading a model warn beyond it).
FAR_FROM_ORIGIN_M = 1e5

Outputs = Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]

#: Values of ``model.head``.
HEADS = ('decoder', 'diffusion')


class _Normalized(nn.Module):
    """Holds the encoder, the map-frame normalisation buffers and the two entry points;
    each subclass defines ``head_outputs(embedding (B, E)) -> Outputs``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.encoder = PointNet2Encoder(cfg)
        self.register_buffer('center', torch.zeros(3))
        self.register_buffer('scale', torch.ones(1))

    @torch.jit.ignore
    def set_normalization(self, center: torch.Tensor, scale: float) -> None:
        """Set the map-frame box: ``center (3,)`` metres, ``scale`` metres (> 0)."""
        if not scale > 0:
            raise ConfigError(f'normalisation scale must be positive, got {scale}')
        with torch.no_grad():
            self.center.copy_(torch.as_tensor(center, dtype=torch.float32).reshape(3))
            self.scale.fill_(float(scale))

    @torch.jit.export
    def embed_grouped(self, points: torch.Tensor, fps_idx: List[torch.Tensor],
                      ball_idx: List[torch.Tensor]) -> torch.Tensor:
        """PointNet++ embedding ``(B, E)`` with precomputed grouping indices."""
        return self.encoder.forward_grouped(points, fps_idx, ball_idx)

    @torch.jit.export
    def forward_grouped(self, points: torch.Tensor, fps_idx: List[torch.Tensor],
                        ball_idx: List[torch.Tensor]) -> Outputs:
        """MoG ``(means (B,K,3) m, sigmas (B,K,2) m, weights (B,K), beta (B,))`` from points
        ``(B, N, 3)`` and precomputed grouping indices (the fast path)."""
        return self.head_outputs(self.embed_grouped(points, fps_idx, ball_idx))

    def forward(self, points: torch.Tensor) -> Outputs:
        """The same from points ``(B, N, 3)`` alone (pure-torch grouping inside the file)."""
        fps_idx, ball_idx = self.encoder.group(points)
        return self.forward_grouped(points, fps_idx, ball_idx)

    def to_normalized(self, r: torch.Tensor) -> torch.Tensor:
        """Map-frame positions ``(..., 3)`` metres -> normalised coordinates."""
        return (r - self.center) / self.scale

    def to_metres(self, u: torch.Tensor) -> torch.Tensor:
        """Normalised coordinates ``(..., 3)`` -> map-frame metres."""
        return u * self.scale + self.center


class DecoderNetwork(_Normalized):
    """PointNet++ + transformer MoG decoder (optionally with the confidence head)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.decoder = MoGDecoder(cfg, self.encoder.out_dim)
        self.sigma_min = float(cfg.sigma_min_m)
        self.confidence = bool(cfg.confidence)

    def _params(self, embedding: torch.Tensor) -> Outputs:
        """``(means m, sigmas m, log_w, beta_logit)`` from the embedding."""
        mu, sigma, log_w, beta_logit = self.decoder(embedding)
        means = self.to_metres(mu)
        sigmas = sigma * self.scale + self.sigma_min
        return means, sigmas, log_w, beta_logit

    @torch.jit.export
    def head_outputs(self, embedding: torch.Tensor) -> Outputs:
        """MoG in metres from the encoder's embedding ``(B, E)``."""
        means, sigmas, log_w, beta_logit = self._params(embedding)
        return means, sigmas, torch.exp(log_w), torch.sigmoid(beta_logit)

    @torch.jit.ignore
    def loss_grouped(self, points: torch.Tensor, fps_idx: List[torch.Tensor],
                     ball_idx: List[torch.Tensor], gt: torch.Tensor,
                     volume_m3: float, use_confidence: bool = True,
                     negative: Optional[torch.Tensor] = None,
                     detach_gate: bool = False, wta_weight: float = 0.0) -> torch.Tensor:
        """Per-sample loss ``(B,)``; ``gt (B, 3)`` metres.

        Eq. 3 (confidence NLL) for a model with the confidence head, Eq. 2 (MoG NLL) without
        it or with ``use_confidence=False`` (the trainer's warm-up; the confidence head then
        gets a zero gradient, so DDP still sees every parameter used).

        ``detach_gate`` (``train.gate_loss = detached``): the MoG is trained by Eq. 2 and the
        gate by Eq. 3 evaluated on the detached MoG density, ``Eq2 + Eq3(sg(p))``, instead of
        Eq. 3 alone. Eq. 3 scales the MoG's gradient by the gate's responsibility
        ``beta p / (beta p + (1 - beta) / V)``, so a gate pushed down (by wrong-heading
        negatives, or early in training) starves the MoG and closes for good -- measured on
        the apartment: the loss froze at 0.75 log V (all positives at log V, negatives at 0)
        and validation errors grew to 21 m.

        Samples flagged in ``negative (B,)`` (scans rotated to a wrong heading) get
        ``-log(1 - beta)`` instead (confidence models with ``use_confidence`` only).

        ``wta_weight`` (``train.wta_weight``) > 0 adds that multiple of the winner-takes-all
        term :func:`~mesh_mcl_ros.model.losses.best_component_nll` to every positive sample
        (off by default; see ``train.wta_weight``).
        """
        means, sigmas, log_w, beta_logit = self._params(
            self.encoder.forward_grouped(points, fps_idx, ball_idx))
        nll = mog_nll(gt, means, sigmas, log_w)
        wta = wta_weight * best_component_nll(gt, means, sigmas) if wta_weight > 0 \
            else torch.zeros_like(nll)
        if not self.confidence:
            return nll + wta
        if use_confidence:
            if detach_gate:
                loss = nll + confidence_nll(-nll.detach(), beta_logit, volume_m3)
            else:
                loss = confidence_nll(-nll, beta_logit, volume_m3)
            loss = loss + wta
            if negative is not None:
                loss = torch.where(negative, wrong_heading_nll(beta_logit), loss)
            return loss
        return nll + wta + 0.0 * beta_logit


class DiffusionNetwork(_Normalized):
    """PointNet++ + DDPM position head (the diffusion baseline)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.head = DiffusionHead(cfg, self.encoder.out_dim)
        self.sigma_m = float(cfg.diffusion_sigma_m)

    @torch.jit.export
    def head_outputs(self, embedding: torch.Tensor) -> Outputs:
        """Uniform MoG around the DDPM samples (metres) from the embedding ``(B, E)``."""
        means = self.to_metres(self.head.sample(embedding))
        sigmas, weights, beta = uniform_mog_params(means, self.sigma_m)
        return means, sigmas, weights, beta

    @torch.jit.ignore
    def loss_grouped(self, points: torch.Tensor, fps_idx: List[torch.Tensor],
                     ball_idx: List[torch.Tensor], gt: torch.Tensor,
                     volume_m3: float, use_confidence: bool = True,
                     negative: Optional[torch.Tensor] = None,
                     detach_gate: bool = False, wta_weight: float = 0.0) -> torch.Tensor:
        """Per-sample epsilon-MSE ``(B,)``; ``gt (B, 3)`` metres (``volume_m3``,
        ``use_confidence``, ``negative``, ``detach_gate`` and ``wta_weight`` unused: the
        same signature as :meth:`DecoderNetwork.loss_grouped`, which the trainer calls)."""
        emb = self.encoder.forward_grouped(points, fps_idx, ball_idx)
        return self.head.loss(emb, self.to_normalized(gt))


def build_model(cfg: ModelConfig) -> nn.Module:
    """The network selected by ``cfg.head`` (``decoder`` or ``diffusion``), in train mode."""
    if cfg.head == 'decoder':
        return DecoderNetwork(cfg)
    if cfg.head == 'diffusion':
        return DiffusionNetwork(cfg)
    raise ConfigError(f'model.head must be one of {HEADS}, got "{cfg.head}"')


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
