"""Training losses (paper Sec. III-C, III-D), in log space.

Positions, means and sigmas are in metres, so ``log p`` is in log m^-3 and matches the uniform
fallback ``1 / V`` of the navigable volume ``V`` (m^3, ``Building.volume_m3``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_LOG_2PI = math.log(2.0 * math.pi)


def mog_log_prob(r: torch.Tensor, means: torch.Tensor, sigmas: torch.Tensor,
                 log_w: torch.Tensor) -> torch.Tensor:
    """``log p_mog(r)`` of diagonal Gaussians with ``sigma_x = sigma_y = sigma_xy``.

    Args:
        r: ``(B, 3)`` positions, metres.
        means: ``(B, K, 3)`` metres.
        sigmas: ``(B, K, 2)`` ``[sigma_xy, sigma_z]``, metres, > 0.
        log_w: ``(B, K)`` log mixture weights (log-softmax).
    Returns:
        ``(B,)`` log densities (log-sum-exp over the components).
    """
    return torch.logsumexp(log_w + component_log_probs(r, means, sigmas), dim=-1)


def component_log_probs(r: torch.Tensor, means: torch.Tensor, sigmas: torch.Tensor
                        ) -> torch.Tensor:
    """``log N_k(r)`` of every component, without the mixture weights -> ``(B, K)``
    (shapes as :func:`mog_log_prob`)."""
    d = r.unsqueeze(1) - means
    sxy = sigmas[..., 0]
    sz = sigmas[..., 1]
    maha = (d[..., 0] ** 2 + d[..., 1] ** 2) / sxy ** 2 + d[..., 2] ** 2 / sz ** 2
    return -1.5 * _LOG_2PI - 2.0 * torch.log(sxy) - torch.log(sz) - 0.5 * maha


def best_component_nll(r: torch.Tensor, means: torch.Tensor, sigmas: torch.Tensor
                       ) -> torch.Tensor:
    """Winner-takes-all term ``-max_k log N_k(r)`` -> ``(B,)`` (``train.wta_weight``).

    Only the component that explains the ground truth best gets its gradient, whatever the
    mixture weights say. The MoG NLL alone gives identical components identical gradients, so
    once the K hypotheses coincide they stay together; this term moves only the winner
    (Rupprecht et al., ICCV 2017, "Learning in an uncertain world"; Makansi et al., CVPR
    2019, "Overcoming limitations of mixture density networks"). Not in the paper. With a
    shared output head it did not part the components of the stairwell model: the queries'
    features coincide, so the winner's gradient reaches the others through the shared
    weights (issue 13 note; ``model.hypothesis_heads``).
    """
    return -component_log_probs(r, means, sigmas).max(dim=-1).values


def mog_nll(r: torch.Tensor, means: torch.Tensor, sigmas: torch.Tensor,
            log_w: torch.Tensor) -> torch.Tensor:
    """Eq. 2, ``-log p_mog(r_gt)`` -> ``(B,)``."""
    return -mog_log_prob(r, means, sigmas, log_w)


def confidence_nll(log_p: torch.Tensor, beta_logit: torch.Tensor,
                   volume_m3: float) -> torch.Tensor:
    """Eq. 3, ``-log(beta p_mog + (1 - beta) / V)`` -> ``(B,)``.

    Computed as ``-logaddexp(log beta + log p, log(1 - beta) - log V)`` with
    ``log beta = logsigmoid(z)``, ``log(1 - beta) = logsigmoid(-z)`` from the logit ``z``, so it
    stays finite for any ``p`` and any ``beta``.

    Args:
        log_p: ``(B,)`` ``log p_mog(r_gt)``, log m^-3.
        beta_logit: ``(B,)`` pre-sigmoid confidence.
        volume_m3: navigable volume ``V`` > 0.
    """
    log_v = math.log(volume_m3)
    return -torch.logaddexp(F.logsigmoid(beta_logit) + log_p,
                            F.logsigmoid(-beta_logit) - log_v)


def wrong_heading_nll(beta_logit: torch.Tensor) -> torch.Tensor:
    """Loss of a scan rotated to a wrong heading (issue 9): ``-log(1 - beta)`` -> ``(B,)``.

    Eq. 3 with the MoG's density at the ground truth treated as 0 -- nothing predicted for a
    wrong heading should be trusted -- minus the constant ``log V``; the MoG gets no gradient.
    """
    return -F.logsigmoid(-beta_logit)


def epsilon_mse(eps_pred: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """Diffusion loss: mean squared noise-prediction error per sample ``(B, D)`` -> ``(B,)``."""
    return ((eps_pred - eps) ** 2).mean(dim=-1)
