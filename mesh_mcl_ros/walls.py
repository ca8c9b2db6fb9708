"""Wall directions of a building mesh: the histogram the heading search correlates scans with.

A wall is a near-vertical face; its direction is the angle of its horizontal normal,
``atan2(n_y, n_x)``, taken modulo 180 degrees (a wall seen from either side, and a face whose
winding is inverted, give the same line). The histogram is weighted by face area and
circularly smoothed, so that a Manhattan building has two peaks 90 degrees apart and a building
with a wing at 30 degrees has more. :func:`mesh_mcl_ros.model.heading.heading_candidates`
finds the sensor's heading as the shifts that best align a scan's histogram with this one
(issue 9: the network sees map-aligned scans; the heading is searched, not learned).
"""

from __future__ import annotations

import numpy as np

#: Histogram bins over [0, 180) degrees (1 degree each).
NUM_BINS = 180
#: A face is a wall when its unit normal has |n_z| below this (about 17 degrees from vertical).
MAX_WALL_NZ = 0.3
#: Std-dev of the circular Gaussian smoothing of every histogram, degrees.
SMOOTH_DEG = 2.0


def smooth_circular(hist: np.ndarray, sigma_deg: float = SMOOTH_DEG) -> np.ndarray:
    """Circular Gaussian smoothing of a ``(..., NUM_BINS)`` histogram (FFT), normalised to
    sum 1 along the last axis (all-zero rows stay zero)."""
    h = np.asarray(hist, dtype=np.float64)
    n = h.shape[-1]
    k = np.fft.rfftfreq(n) * n                      # cycles per 180 degrees
    bin_deg = 180.0 / n
    gain = np.exp(-0.5 * (2 * np.pi * k * sigma_deg / (n * bin_deg)) ** 2)
    out = np.fft.irfft(np.fft.rfft(h, axis=-1) * gain, n=n, axis=-1)
    out = np.clip(out, 0.0, None)
    total = out.sum(axis=-1, keepdims=True)
    return np.divide(out, total, out=np.zeros_like(out), where=total > 0)


def direction_histogram(normals: np.ndarray, weights: np.ndarray | None = None,
                        max_nz: float = MAX_WALL_NZ) -> np.ndarray:
    """Smoothed histogram ``(NUM_BINS,)`` of the wall directions of unit ``normals (N, 3)``
    (weights: area or 1 per point); zeros when nothing is a wall."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    w = np.ones(len(n)) if weights is None else np.asarray(weights, dtype=np.float64)
    wall = np.abs(n[:, 2]) < max_nz
    ang = np.degrees(np.arctan2(n[wall, 1], n[wall, 0])) % 180.0
    hist = np.bincount((ang * NUM_BINS / 180.0).astype(np.int64) % NUM_BINS,
                       weights=w[wall], minlength=NUM_BINS)
    return smooth_circular(hist)


def mesh_wall_histogram(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted wall-direction histogram ``(NUM_BINS,)`` of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.linalg.norm(cross, axis=1)
    ok = area2 > 1e-12
    normals = cross[ok] / area2[ok, None]
    return direction_histogram(normals, area2[ok] / 2.0)
