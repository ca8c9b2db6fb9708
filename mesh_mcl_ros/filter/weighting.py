"""Observation weights (paper Sec. III-E, Eq. 4).

``w(r) = (1 - kappa) / N + kappa * p_mog(r | f)``, with ``kappa = kappa_s2r`` (plain decoder,
baselines) or ``kappa_s2r * beta`` (confidence decoder).

Units: ``p_mog`` is a density in m^-3 while ``1/N`` is a pure number; the formula mixes them as
the paper does, so the uniform term acts like a density floor of ``(1 - kappa) / N`` m^-3
(``5e-4`` m^-3 for N = 1000, kappa = 0.5: a particle ~3.9 sigma from every mode of a
sigma = 0.5 m MoG weighs about the same as the floor). A unit-consistent floor would be the
uniform density 1/V of the confidence loss; for the paper's buildings (V = 1184-2470 m^3 but
9719 m^3 for Aesch) and N = 1000 the two are within a factor of 2.5 (10 for Aesch), so
the paper's choice behaves like "uniform over the building". The sum is taken in log space
(``logaddexp``) and normalised by subtracting the maximum, so that a particle far from every
mode never underflows to a zero weight and the weights can never all vanish.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mesh_mcl_ros.config import FilterConfig

if TYPE_CHECKING:
    from mesh_mcl_ros.model.mog import MoG


def kappa_for(mog: MoG, cfg: FilterConfig, map_mode: bool = False) -> float:
    """``kappa_s2r * beta`` when ``cfg.use_confidence``, else ``kappa_s2r`` (in [0, 1]);
    ``map_kappa_s2r`` instead of ``kappa_s2r`` in map mode (``filter.map_likelihood``)."""
    beta = float(getattr(mog, 'beta', 1.0)) if cfg.use_confidence else 1.0
    base = cfg.map_kappa_s2r if map_mode else cfg.kappa_s2r
    return float(np.clip(base * beta, 0.0, 1.0))


def log_observation_weights(log_p_mog: np.ndarray, kappa: float, n: int) -> np.ndarray:
    """``log w(r)`` ``(N,)`` from ``log p_mog(r)`` ``(N,)`` (log m^-3), Eq. 4."""
    log_p = np.asarray(log_p_mog, float)
    if kappa <= 0.0:
        return np.full(log_p.shape, -np.log(n))
    if kappa >= 1.0:
        return log_p
    return np.logaddexp(np.log1p(-kappa) - np.log(n), np.log(kappa) + log_p)


def normalize_log_weights(log_w: np.ndarray) -> np.ndarray:
    """Weights ``(N,)`` summing to 1 from unnormalised log-weights; uniform if none is
    finite."""
    log_w = np.asarray(log_w, float)
    top = np.max(log_w)
    if not np.isfinite(top):
        return np.full(log_w.shape, 1.0 / len(log_w))
    w = np.exp(log_w - top)
    return w / w.sum()


def effective_sample_size(weights: np.ndarray) -> float:
    """``1 / sum(w^2)`` of normalised weights: N for uniform weights, 1 for one survivor."""
    w = np.asarray(weights, float)
    return float(1.0 / np.sum(w * w))
