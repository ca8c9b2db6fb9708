"""Hypothesis injection after resampling (paper Sec. III-E).

"After resampling, we replace the positions of K = 5 randomly chosen particles with the
Gaussian means mu_i predicted by the place recognition model." Only the positions change: each
chosen particle keeps its orientation (the MoG says nothing about heading; the motion model
and later observations sort out which of them fit) -- unless the MoG's components carry
headings (a heading-canonical model, issue 9): then each chosen particle also takes its
component's yaw, keeping its own roll and pitch, so injection places full poses. K distinct
particles are drawn; when the
MoG has fewer than K components its means are used in turn (chosen particle j gets mean
j mod K'); with more, the first K (the filter passes them by decreasing weight).

``sigma_xy_m`` / ``sigma_yaw_rad`` > 0 (map mode: ``filter.map_inject_sigma_*``; beyond the
paper) scatter the injected poses around the means, so that with many injected particles
some land close to the truth when a mean is a metre or two off -- useful with the map
likelihood, which then tells the close ones from the rest (a mixture proposal, as in
Mixture-MCL).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def inject_means(particles: np.ndarray, means: np.ndarray, k: int,
                 rng: np.random.Generator, yaws: np.ndarray | None = None,
                 sigma_xy_m: float = 0.0, sigma_yaw_rad: float = 0.0) -> np.ndarray:
    """Overwrite, in place, the positions of ``k`` random distinct particles of ``particles``
    ``(N, 7)`` with ``means`` ``(K', 3)`` (metres, map frame) -- and their yaws with ``yaws``
    ``(K',)`` radians when given. Returns the chosen indices ``(min(k, N),)``."""
    n = len(particles)
    k = min(int(k), n)
    means = np.asarray(means, float).reshape(-1, 3)
    if k <= 0 or len(means) == 0:
        return np.empty(0, np.int64)
    chosen = rng.choice(n, size=k, replace=False)
    pick = np.arange(k) % len(means)
    particles[chosen, :3] = means[pick]
    if sigma_xy_m > 0:
        particles[chosen, :2] += rng.normal(0.0, sigma_xy_m, (k, 2))
    if yaws is not None:
        eul = Rotation.from_quat(particles[chosen, 3:]).as_euler('ZYX')
        eul[:, 0] = np.asarray(yaws, float).reshape(-1)[pick]
        if sigma_yaw_rad > 0:
            eul[:, 0] += rng.normal(0.0, sigma_yaw_rad, k)
        particles[chosen, 3:] = Rotation.from_euler('ZYX', eul).as_quat()
    return chosen
