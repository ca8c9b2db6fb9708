"""Systematic resampling (paper Sec. III-E; Kuptametee et al. 2022).

"All particle weights are laid out in a cumulative stack. A random starting point
s in [0, 1/N] is chosen, and then N samples are taken at fixed intervals of 1/N." Each
particle i is therefore kept floor(N w_i) or ceil(N w_i) times.
"""

from __future__ import annotations

import numpy as np


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices ``(N,)`` (ascending) of the particles kept, for normalised ``weights`` ``(N,)``."""
    w = np.asarray(weights, float)
    n = len(w)
    cumulative = np.cumsum(w)
    cumulative /= cumulative[-1]
    positions = (rng.random() + np.arange(n)) / n
    idx = np.searchsorted(cumulative, positions, side='right')
    return np.minimum(idx, n - 1)
