"""Random baseline (paper Sec. IV-B: "the random baseline samples poses uniformly from the
simulated training set").

A pool of ``eval.random_pool_size`` poses is drawn once from the pose sampler (the training
poses' distribution); every prediction ignores the scan and returns a MoG of ``top_k`` distinct
random pool positions with ``sigma_m`` and uniform weights, like the retrieval baselines.
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import EvalConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.model.mog import MoG


class RandomBaseline:
    """Uniform guesses over simulated poses.

    Args:
        pool: ``(P, 3)`` sensor positions (map frame, metres) to draw from.
        rng: random generator used by every prediction.
        top_k: components per MoG; sigma_m: their std-dev (xy and z), metres.
    """

    def __init__(self, pool: np.ndarray, rng: np.random.Generator, top_k: int = 5,
                 sigma_m: float = 0.5) -> None:
        pool = np.asarray(pool, float)
        if pool.ndim != 2 or pool.shape[1] < 3 or len(pool) == 0:
            raise InputError(f'RandomBaseline needs a (P, 3) pool, P > 0; got {pool.shape}')
        if top_k < 1 or sigma_m <= 0:
            raise ConfigError('eval.baseline_top_k must be >= 1 and eval.baseline_sigma_m > 0')
        self.pool = pool[:, :3]
        self.rng = rng
        self.top_k = int(top_k)
        self.sigma_m = float(sigma_m)

    @classmethod
    def from_sampler(cls, sampler, cfg: EvalConfig, rng: np.random.Generator) -> RandomBaseline:
        """Pool of ``eval.random_pool_size`` poses from ``sampler`` (``mesh.PoseSampler``)."""
        if cfg.random_pool_size < 1:
            raise ConfigError(f'eval.random_pool_size must be >= 1, got {cfg.random_pool_size}')
        return cls(sampler.sample(cfg.random_pool_size, rng), rng, cfg.baseline_top_k,
                   cfg.baseline_sigma_m)

    def predict(self, points: np.ndarray) -> MoG:
        """MoG of ``top_k`` distinct random pool positions (``points`` is ignored)."""
        k = min(self.top_k, len(self.pool))
        idx = self.rng.choice(len(self.pool), size=k, replace=False)
        return MoG.from_hypotheses(self.pool[idx], self.sigma_m)
