"""Hypothesis injection after resampling (paper Sec. III-E).

"After resampling, we replace the positions of K = 5 randomly chosen particles with the
Gaussian means mu_i predicted by the place recognition model." Only the positions change: each
chosen particle keeps its orientation (the MoG says nothing about heading; the motion model
and later observations sort out which of them fit). K distinct particles are drawn; when the
MoG has fewer than K components its means are used in turn (chosen particle j gets mean
j mod K'); with more, the first K (the filter passes them by decreasing weight).
"""

from __future__ import annotations

import numpy as np


def inject_means(particles: np.ndarray, means: np.ndarray, k: int,
                 rng: np.random.Generator) -> np.ndarray:
    """Overwrite, in place, the positions of ``k`` random distinct particles of ``particles``
    ``(N, 7)`` with ``means`` ``(K', 3)`` (metres, map frame). Returns the chosen indices
    ``(min(k, N),)``."""
    n = len(particles)
    k = min(int(k), n)
    means = np.asarray(means, float).reshape(-1, 3)
    if k <= 0 or len(means) == 0:
        return np.empty(0, np.int64)
    chosen = rng.choice(n, size=k, replace=False)
    particles[chosen, :3] = means[np.arange(k) % len(means)]
    return chosen
