"""Scan preprocessing shared by simulated and real scans (paper Sec. III-A: "discarding points
with ranges outside 0.5-20 m. Finally, the cloud is randomly downsampled to 4096 points")."""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import PreprocessConfig
from mesh_mcl_ros.errors import ConfigError, InputError


def valid_mask(points: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    """``(N,)`` bool: finite rows with ``min_range_m <= |p| <= max_range_m``.

    Raises:
        InputError: when ``points`` is not ``(N, 3)``.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f'a scan must be an (N, 3) array of x, y, z; got shape {pts.shape}')
    finite = np.isfinite(pts).all(axis=1)
    r = np.linalg.norm(np.where(finite[:, None], pts, 0.0), axis=1)
    return finite & (r >= cfg.min_range_m) & (r <= cfg.max_range_m)


def sample_indices(keep: np.ndarray, cfg: PreprocessConfig,
                   rng: np.random.Generator) -> np.ndarray:
    """Exactly ``cfg.num_points`` indices drawn from the valid indices ``keep (K,)``.

    ``K >= num_points``: a random subset without replacement. ``K < num_points``: every index
    once plus random duplicates (sampling with replacement; paper: silent), in random order.

    Raises:
        InputError: when ``keep`` is empty.
    """
    _check_cfg(cfg)
    n = cfg.num_points
    if len(keep) == 0:
        raise InputError(
            f'no finite point of the scan lies within {cfg.min_range_m}-{cfg.max_range_m} m; '
            'check the cloud is in metres in the sensor frame (or widen '
            'preprocess.min_range_m / max_range_m)')
    if len(keep) >= n:
        return rng.choice(keep, size=n, replace=False)
    extra = rng.choice(keep, size=n - len(keep), replace=True)
    return rng.permutation(np.concatenate([keep, extra]))


def preprocess(points: np.ndarray, cfg: PreprocessConfig,
               rng: np.random.Generator) -> np.ndarray:
    """Range cut and random downsample to exactly ``cfg.num_points`` (see
    :func:`sample_indices`); rows with NaN/Inf are dropped first.

    Args:
        points: ``(N, 3)`` sensor frame, metres.
        cfg: the ``preprocess`` config section.
        rng: random generator.

    Returns:
        ``(num_points, 3)`` float32, sensor frame.

    Raises:
        InputError: wrong shape, or no finite point within the range limits.
    """
    _check_cfg(cfg)
    keep = np.flatnonzero(valid_mask(points, cfg))
    return np.asarray(points)[sample_indices(keep, cfg, rng)].astype(np.float32)


def _check_cfg(cfg: PreprocessConfig) -> None:
    if cfg.num_points < 1 or not 0 <= cfg.min_range_m < cfg.max_range_m:
        raise ConfigError('preprocess needs num_points >= 1 and 0 <= min_range_m < max_range_m')
