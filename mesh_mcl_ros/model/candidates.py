"""One MoG over position and heading from a heading-canonical network (issue 9).

For every scan, each candidate yaw ``psi_m`` (``mesh_mcl_ros.model.heading``) gives a rotated
copy of the scan; all copies of all scans run through the network in one batch, sharing the
scan's grouping indices (rotation about z leaves them unchanged). Candidate ``m`` yields a MoG
``(mu_mk, sigma_mk, w_mk)`` and a confidence ``beta_m`` -- trained to be ~0 for a wrong
heading. They are combined into one MoG whose components carry the heading of their
candidate:

``p(r, psi) = sum_m pi_m sum_k w_mk N(r | mu_mk, sigma_mk) k(psi - psi_m)``, with
``pi_m = beta_m / sum_m beta_m`` (uniform for a model without confidence head) and
``beta = max_m beta_m`` as the gate of paper Eq. 4; ``k`` is the heading kernel of
:class:`~mesh_mcl_ros.model.mog.MoG`. Candidates with ``beta_m < keep_beta_ratio x max beta``
are dropped (:func:`prune`, after the map verification when there is one, on the candidate
weights it re-scored): the network is never trained to make their MoG mean anything, and a
narrow component of a wrong heading would win the MAP estimate (and the particles near it)
even with a tiny weight.
"""

from __future__ import annotations

from typing import Callable, List, Sequence

import numpy as np
import torch

from mesh_mcl_ros.model.heading import canonicalize
from mesh_mcl_ros.model.mog import MoG

#: Floor of the candidate weights pi_m (a model whose gate is closed for every candidate
#: still returns a valid MoG, weighted almost uniformly).
MIN_CANDIDATE_WEIGHT = 1e-6

Outputs = tuple  # (means, sigmas, weights, beta) tensors


def combine(means: np.ndarray, sigmas: np.ndarray, weights: np.ndarray, betas: np.ndarray,
            yaws: np.ndarray, yaw_sigma_rad: float, confidence: bool) -> MoG:
    """The MoG of one scan from its ``M`` candidates' outputs ``(M, K, 3)``, ``(M, K, 2)``,
    ``(M, K)``, ``(M,)`` and yaws ``(M,)`` radians (module docstring), every candidate kept."""
    betas = np.clip(np.asarray(betas, float), 0.0, 1.0)
    yaws = np.asarray(yaws, float)
    m, k = weights.shape
    if confidence:
        pi = np.maximum(betas, MIN_CANDIDATE_WEIGHT)
    else:
        pi = np.ones(m)
    pi = pi / pi.sum()
    beta = float(betas.max()) if confidence else 1.0
    return MoG(np.asarray(means).reshape(m * k, 3), np.asarray(sigmas).reshape(m * k, 2),
               (pi[:, None] * np.asarray(weights)).reshape(m * k), beta,
               yaws=np.repeat(yaws, k), yaw_sigma=float(yaw_sigma_rad),
               groups=np.repeat(np.arange(m), k))


def prune(mog: MoG, keep_ratio: float) -> MoG:
    """Drop the candidate groups whose total weight is below ``keep_ratio`` times the
    heaviest group's (module docstring); ungrouped MoGs and ``keep_ratio <= 0`` pass."""
    if mog.groups is None or keep_ratio <= 0:
        return mog
    totals = np.bincount(mog.groups, weights=mog.weights)
    keep = totals[mog.groups] >= keep_ratio * totals.max()
    if keep.all():
        return mog
    return MoG(mog.means[keep], mog.sigmas[keep], mog.weights[keep], mog.beta,
               yaws=mog.yaws[keep] if mog.yaws is not None else None,
               yaw_sigma=mog.yaw_sigma, groups=mog.groups[keep])


def run_candidates(embed: Callable[[torch.Tensor, List[torch.Tensor], List[torch.Tensor]],
                                   torch.Tensor],
                   head: Callable[[torch.Tensor], Outputs],
                   scans: Sequence[np.ndarray], groups: Sequence[tuple[list, list]],
                   yaws: Sequence[np.ndarray], yaw_sigma_rad: float, confidence: bool,
                   device: torch.device = torch.device('cpu'), chunk: int = 64
                   ) -> list[MoG]:
    """MoGs of prepared scans ``(N, 3)`` with their grouping ``(fps, ball)`` (lists of
    ``(S_l,)`` / ``(S_l, k_l)`` arrays) and candidate yaws, in batches of ``chunk`` rotated
    copies.

    ``embed(points, fps, ball) -> (B, E)`` and ``head(embedding) -> (means, sigmas, weights,
    beta)`` are the network's ``embed_grouped`` / ``head_outputs`` (callers wrap them in their
    precision context).
    """
    rows_pts, rows_fps, rows_ball, owner = [], [], [], []
    for i, (scan, (fps, ball), y) in enumerate(zip(scans, groups, yaws)):
        rot = canonicalize(scan, y)
        for r in rot:
            rows_pts.append(r)
            rows_fps.append(fps)
            rows_ball.append(ball)
            owner.append(i)
    outs = []
    levels = len(rows_fps[0]) if rows_fps else 0
    for s in range(0, len(rows_pts), chunk):
        pts = torch.from_numpy(np.stack(rows_pts[s:s + chunk])).to(device)
        fps = [torch.from_numpy(np.stack([f[lv] for f in rows_fps[s:s + chunk]])
                                .astype(np.int64)).to(device) for lv in range(levels)]
        ball = [torch.from_numpy(np.stack([b[lv] for b in rows_ball[s:s + chunk]])
                                 .astype(np.int64)).to(device) for lv in range(levels)]
        out = head(embed(pts, fps, ball))
        outs.append([t.float().cpu().numpy() for t in out])
    if not outs:
        return []
    means, sigmas, weights, beta = (np.concatenate([o[j] for o in outs]) for j in range(4))
    owner = np.asarray(owner)
    result = []
    for i in range(len(scans)):
        sel = owner == i
        result.append(combine(means[sel], sigmas[sel], weights[sel], beta[sel],
                              np.asarray(yaws[i], float), yaw_sigma_rad, confidence))
    return result
