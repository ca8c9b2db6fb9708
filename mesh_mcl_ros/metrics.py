"""Localization metrics of the paper's tables (Sec. IV): Recall@r and mean error.

Errors are 3-D Euclidean distances between estimated and ground-truth sensor positions (the
paper's models predict 3-D positions and its tables give one error in metres; on multi-storey
maps a wrong storey must count as wrong, which a 2-D error would hide). Recall@r is the share
of estimates within r metres (``<= r``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from mesh_mcl_ros.errors import InputError

#: The paper's radii, metres (Tables I and II).
DEFAULT_RADII_M = (4.0, 2.0, 1.0, 0.5)

#: Result key of the share of estimates on the true position's storey (buildings with more
#: than one storey; ``evaluate.EvaluationResult``).
RIGHT_STOREY_KEY = 'right_storey'


def recall_key(radius_m: float) -> str:
    """``'recall@4'``, ``'recall@0.5'``: the results key of one radius (DESIGN.md)."""
    return f'recall@{float(radius_m):g}'


def position_errors(estimates: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``(T,)`` 3-D Euclidean errors (m) of estimated positions ``(T, 3)`` (or poses
    ``(T, 7)``) against ground truth of the same shape."""
    est = np.asarray(estimates, float)
    gt = np.asarray(truth, float)
    if est.ndim != 2 or gt.ndim != 2 or len(est) != len(gt) or est.shape[1] < 3 \
            or gt.shape[1] < 3:
        raise InputError(f'estimates {est.shape} and truth {gt.shape} must both be (T, 3) '
                         'positions (or (T, 7) poses) of the same length')
    return np.linalg.norm(est[:, :3] - gt[:, :3], axis=1)


def summarize_errors(errors: np.ndarray,
                     radii_m: Sequence[float] = DEFAULT_RADII_M) -> dict[str, float]:
    """``{'recall@4', 'recall@2', 'recall@1', 'recall@0.5', 'mean_error_m'}`` of errors
    ``(T,)`` (metres; one key per radius, in the given order)."""
    e = np.asarray(errors, float).reshape(-1)
    if len(e) == 0:
        raise InputError('no errors to summarise: the evaluation produced no scored steps')
    if not np.all(np.isfinite(e)):
        raise InputError('errors contain NaN or inf: an estimate was not finite')
    out = {recall_key(r): float(np.mean(e <= r)) for r in radii_m}
    out['mean_error_m'] = float(e.mean())
    return out


def recall_and_error(estimates: np.ndarray, truth: np.ndarray,
                     radii_m: Sequence[float] = DEFAULT_RADII_M) -> dict[str, float]:
    """:func:`summarize_errors` of :func:`position_errors` (the results dict of one method)."""
    return summarize_errors(position_errors(estimates, truth), radii_m)


def steps_to_recover(errors: np.ndarray, radius_m: float = 1.0) -> int | None:
    """Steps until the error gets within ``radius_m`` and stays there: the 1-based step
    ``k`` from which on ``errors[k-1:]`` are all ``<= radius_m`` (1 if every step is, None
    when the last one is not). errors: ``(T,)`` metres, one per filter step."""
    e = np.asarray(errors, float).reshape(-1)
    if len(e) == 0 or not e[-1] <= radius_m:
        return None
    outside = np.flatnonzero(~(e <= radius_m))
    return int(outside[-1]) + 2 if len(outside) else 1


def yaw_errors_deg(yaw: np.ndarray, true_yaw: np.ndarray) -> np.ndarray:
    """``|yaw - true_yaw|`` wrapped to [0, 180] degrees, elementwise (radians in)."""
    d = np.asarray(yaw, float) - np.asarray(true_yaw, float)
    return np.degrees(np.abs(np.angle(np.exp(1j * d))))


def summarize_yaw(errors_deg: np.ndarray) -> dict[str, float | None]:
    """``{'median_yaw_error_deg', 'p90_yaw_error_deg'}`` of heading errors (None when empty)."""
    e = np.asarray(errors_deg, float).reshape(-1)
    if len(e) == 0:
        return {'median_yaw_error_deg': None, 'p90_yaw_error_deg': None}
    return {'median_yaw_error_deg': float(np.median(e)),
            'p90_yaw_error_deg': float(np.percentile(e, 90))}
