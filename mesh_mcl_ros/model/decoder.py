"""Transformer MoG decoder (paper Sec. III-C, III-D).

``K`` learned hypothesis queries (the decoder's ``tgt``) attend to the encoder's global
embedding (``memory``, ``(B, 1, d)``) through ``num_layers`` ``nn.TransformerDecoderLayer``
blocks (d 256, 4 heads, dropout 0.1, post-norm as in Vaswani et al.). Linear heads on every
final query give the component mean ``mu`` (3, normalised coordinates), the two standard
deviations ``sigma_xy, sigma_z`` (softplus, normalised) and a mixture logit (softmax over K):
one head shared by all queries, or one per hypothesis (``model.hypothesis_heads``).

Confidence (paper Sec. III-D): a dedicated extra query token (``K + 1``-th ``tgt`` row) that
takes part in the self-attention with the hypotheses; ``beta = sigmoid(linear(token))``. The
plain decoder has no such token and reports ``beta_logit = +inf`` (``beta = 1``).

The output heads run in float32 even under bf16 autocast (:class:`Float32Linear`), so that the
means keep centimetre resolution over large buildings.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import nn
import torch.nn.functional as F

from mesh_mcl_ros.config import ModelConfig
from mesh_mcl_ros.errors import ConfigError

#: Std-dev of the initial hypothesis queries (as nn.Embedding / DETR object queries).
QUERY_INIT_STD = 1.0
#: Initial bias of the confidence logit: beta starts near sigmoid(2) = 0.88. An untrained,
#: broad MoG explains the ground truth worse than the uniform 1/V, so a gate starting at 0.5
#: learns to close (beta -> 0) before the MoG improves, and a closed gate starves the MoG of
#: gradient (its share of Eq. 3 is beta p / (beta p + (1 - beta) / V)).
BETA_INIT_LOGIT = 2.0


class Float32Linear(nn.Linear):
    """``nn.Linear`` computed in float32 with elementwise ops, which autocast leaves alone
    (a context manager that disables autocast is not honoured inside TorchScript)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = self.weight.float().t()
        y = (x.float().unsqueeze(-1) * w).sum(dim=-2)
        b = self.bias
        if b is not None:
            y = y + b.float()
        return y


class PerHypothesisLinear(nn.Module):
    """``K`` independent linear maps ``(B, K, d) -> (B, K, out)`` (hypothesis k through its
    own weights), in float32 with elementwise ops like :class:`Float32Linear`; each map is
    initialised as ``nn.Linear`` would be."""

    def __init__(self, num: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num, out_features, in_features))
        self.bias = nn.Parameter(torch.empty(num, out_features))
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)   # nn.Linear's default, per map
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x.float().unsqueeze(-2) * self.weight.float()).sum(dim=-1) + self.bias.float()


#: ``model.hypothesis_heads`` choices.
HYPOTHESIS_HEADS = ('shared', 'separate')


class MoGDecoder(nn.Module):
    """Embedding ``(B, E)`` -> ``(mu (B,K,3), sigma (B,K,2), log_w (B,K), beta_logit (B,))``,
    all in normalised coordinates (``sigma`` without the floor)."""

    def __init__(self, cfg: ModelConfig, embed_dim: int) -> None:
        super().__init__()
        d = int(cfg.d_model)
        self.num_hypotheses = int(cfg.num_hypotheses)
        self.confidence = bool(cfg.confidence)
        n_tokens = self.num_hypotheses + (1 if self.confidence else 0)
        self.queries = nn.Parameter(torch.randn(n_tokens, d) * QUERY_INIT_STD)
        self.memory_proj: Optional[nn.Linear] = (
            nn.Linear(embed_dim, d) if embed_dim != d else None)
        layer = nn.TransformerDecoderLayer(
            d, int(cfg.num_heads), int(cfg.dim_feedforward), float(cfg.dropout),
            batch_first=True)
        self.layers = nn.TransformerDecoder(layer, int(cfg.num_layers))
        if cfg.hypothesis_heads not in HYPOTHESIS_HEADS:
            raise ConfigError(f'model.hypothesis_heads must be one of {HYPOTHESIS_HEADS}, got '
                              f'"{cfg.hypothesis_heads}"')
        k = self.num_hypotheses
        separate = cfg.hypothesis_heads == 'separate'
        self.mu_head = PerHypothesisLinear(k, d, 3) if separate else Float32Linear(d, 3)
        self.sigma_head = PerHypothesisLinear(k, d, 2) if separate else Float32Linear(d, 2)
        self.logit_head = PerHypothesisLinear(k, d, 1) if separate else Float32Linear(d, 1)
        self.beta_head: Optional[Float32Linear] = Float32Linear(d, 1) if self.confidence else None
        if self.beta_head is not None:
            nn.init.constant_(self.beta_head.bias, BETA_INIT_LOGIT)

    def forward(self, embedding: torch.Tensor
                ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        memory = embedding.unsqueeze(1)
        proj = self.memory_proj
        if proj is not None:
            memory = proj(memory)
        tgt = self.queries.unsqueeze(0).expand(embedding.shape[0], -1, -1)
        tgt = tgt.to(memory.dtype)
        h = self.layers(tgt, memory)
        hyp = h[:, :self.num_hypotheses]
        mu = self.mu_head(hyp)
        sigma = F.softplus(self.sigma_head(hyp))
        log_w = torch.log_softmax(self.logit_head(hyp).squeeze(-1), dim=-1)
        beta_head = self.beta_head
        if beta_head is not None:
            beta_logit = beta_head(h[:, self.num_hypotheses]).squeeze(-1)
        else:
            beta_logit = torch.full((embedding.shape[0],), float('inf'),
                                    dtype=mu.dtype, device=mu.device)
        return mu, sigma, log_w, beta_logit
