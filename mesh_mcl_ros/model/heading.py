"""Heading search for the heading-canonical observation model (issue 9; beyond the paper).

The paper's network sees scans in the sensor frame and must learn that a scan taken at any yaw
comes from the same place -- what costs it its GPU-days. Here the network sees scans rotated
into the map's yaw (``canonicalize``), and the yaw is searched at run time:

1. the scan's wall directions: normals from a local PCA of each point's neighbours
   (``scipy.spatial.cKDTree``), kept where the neighbourhood is a plane (not a line along one
   LiDAR ring, not a corner) and the plane is near-vertical; their directions modulo 180
   degrees go into the same smoothed histogram as the mesh's (:mod:`mesh_mcl_ros.walls`);
2. the circular cross-correlation of the two histograms peaks at the shifts that align the
   scan's walls with the building's. The mesh histogram is first equalised
   (:func:`equalize`): every direction lobe is scaled to height 1, so that a wing whose walls
   hold a small share of the building's wall area is found as readily as the main
   directions (otherwise a scan in the wing correlates best with the main walls). A
   Manhattan building gives two peaks 90 degrees apart, a building with a wing at 30 degrees
   more. Every peak above ``peak_ratio`` times the
   highest (at most ``max_candidates / 2`` of them, refined to sub-degree by a parabola) gives
   two candidate yaws, ``delta`` and ``delta + 180`` degrees. ``max_candidates = 0`` sizes the
   set from the building itself: twice the number of peaks of the mesh histogram's
   autocorrelation (the shifts under which the building's walls look alike: 2 for a
   Manhattan building, hence 4 candidates; 3 for a hexagonal hall, hence 6; 6 for a
   Manhattan building with a wing at 30 degrees, hence 12), at most
   :data:`MAX_AUTO_CANDIDATES`;
3. a scan with too few wall normals (a sensor in the open, against one wall), or a mesh whose
   wall histogram is empty or flat (a round room), falls back to ``num_uniform`` evenly
   spaced yaws.

A wall seen by the sensor at direction ``theta`` lies at ``theta + yaw`` in the map, so the
scan's histogram is the mesh's shifted by ``-yaw`` and the correlation peaks at ``yaw``.
Which candidate is right is decided by the network's confidence head, trained with
wrong-heading negatives, and over time by the particle filter, which weighs every particle
with the candidate nearest to its own heading (``mesh_mcl_ros.model.mog``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mesh_mcl_ros.config import HeadingConfig
from mesh_mcl_ros.walls import direction_histogram, NUM_BINS

#: Equalisation of the mesh histogram (:func:`equalize`): half-width of the window of the
#: running maximum, degrees, and the share of the highest lobe below which a lobe is noise.
EQUALIZE_WINDOW_DEG = 10.0
EQUALIZE_FLOOR = 0.05
#: Percentile of the mesh histogram's bins taken as its background level and subtracted
#: before equalising (:func:`equalize`): a scanned mesh (Poisson surface of a real scan,
#: furniture) has vertical faces in every direction, 7-8 % of the highest lobe in the PCL
#: room scan's mesh, and without the subtraction every background bin was scaled to the
#: height of a wall lobe. The 25th percentile assumes only that a quarter of the directions
#: hold no wall lobe; in the procedural worlds and the two KIT IFC models it is below
#: 3e-4 of the highest bin (20 scans each: the same candidates in the four worlds, moved by
#: less than 0.001 degrees in the FZK-Haus).
EQUALIZE_BACKGROUND_PERCENTILE = 25.0
#: Autocorrelation peaks counted by :func:`auto_candidate_count`: above this share of the
#: highest (two wall directions of four, e.g. a wing at 30 degrees, give exactly 0.5).
AUTO_PEAK_RATIO = 0.35
#: Upper bound of the automatic candidate count (``heading.max_candidates = 0``).
MAX_AUTO_CANDIDATES = 12
#: Neighbours of the local PCA of every scan point.
NORMAL_KNN = 10
#: A neighbourhood is a plane when its smallest eigenvalue is below this share of the sum
#: (surface variation) and its middle one above ``MIN_SPREAD`` of the largest (not a line).
MAX_SURFACE_VARIATION = 0.05
MIN_SPREAD = 0.05
#: Neighbourhoods wider than this (sparse far points), metres, are skipped.
MAX_NEIGHBOURHOOD_M = 1.0


def scan_normals(points: np.ndarray, knn: int = NORMAL_KNN) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of the planar neighbourhoods of a scan ``(N, 3)`` -> ``(normals (M, 3),
    weights (M,))``; weights are the squared ranges (a far point stands for a larger wall
    area)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < knn + 1:
        return np.zeros((0, 3)), np.zeros(0)
    dist, idx = cKDTree(pts).query(pts, k=knn)
    ok = dist[:, -1] < MAX_NEIGHBOURHOOD_M
    nb = pts[idx[ok]]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum('nki,nkj->nij', nb, nb)
    vals, vecs = np.linalg.eigh(cov)               # ascending
    total = vals.sum(axis=1) + 1e-12
    planar = (vals[:, 0] / total < MAX_SURFACE_VARIATION) & \
        (vals[:, 1] > MIN_SPREAD * vals[:, 2])
    normals = vecs[planar, :, 0]
    r2 = np.einsum('ni,ni->n', pts[ok][planar], pts[ok][planar])
    return normals, r2


def scan_wall_histogram(points: np.ndarray) -> tuple[np.ndarray, int]:
    """``(histogram (NUM_BINS,), number of wall normals)`` of a sensor-frame scan."""
    normals, w = scan_normals(points)
    hist = direction_histogram(normals, w)
    count = int(np.sum(np.abs(normals[:, 2]) < 0.3)) if len(normals) else 0
    return hist, count


#: A wall histogram whose lobes stand less than this fraction of its maximum above its
#: background is flat (a round room): :func:`equalize` returns zeros, the search goes uniform.
FLAT_TOL = 1e-9


def equalize(mesh_hist: np.ndarray, window_deg: float = EQUALIZE_WINDOW_DEG,
             floor: float = EQUALIZE_FLOOR) -> np.ndarray:
    """Every lobe of a wall histogram scaled to height 1 (divided by the running maximum
    over +-``window_deg``); lobes lower than ``floor`` x the highest are dropped as noise.
    The background level (:data:`EQUALIZE_BACKGROUND_PERCENTILE`) is subtracted first."""
    from scipy.ndimage import maximum_filter1d

    h = np.asarray(mesh_hist, dtype=np.float64)
    if not np.any(h > 0):
        return h
    top = float(h.max())
    h = np.clip(h - np.percentile(h, EQUALIZE_BACKGROUND_PERCENTILE), 0.0, None)
    if not np.any(h > FLAT_TOL * top):   # flat (to rounding): no direction stands out
        return np.zeros_like(h)
    size = 2 * int(round(window_deg * NUM_BINS / 180.0)) + 1
    local = maximum_filter1d(h, size=size, mode='wrap')
    out = np.where(local >= floor * h.max(), h / np.maximum(local, 1e-300), 0.0)
    return out / out.sum()


def correlate(mesh_hist: np.ndarray, scan_hist: np.ndarray) -> np.ndarray:
    """``c[d] = sum_t mesh[t + d] scan[t]`` over the circular bins (FFT) -> ``(NUM_BINS,)``."""
    fm = np.fft.rfft(np.asarray(mesh_hist, float))
    fs = np.fft.rfft(np.asarray(scan_hist, float))
    return np.fft.irfft(fm * np.conj(fs), n=len(mesh_hist))


def _peaks(c: np.ndarray, ratio: float, max_peaks: int) -> list[float]:
    """Circular local maxima of ``c`` above ``ratio * max`` (highest first, at most
    ``max_peaks``), as sub-bin positions (parabolic refinement)."""
    left, right = np.roll(c, 1), np.roll(c, -1)
    is_peak = (c >= left) & (c > right) & (c >= ratio * c.max())
    order = np.flatnonzero(is_peak)[np.argsort(-c[is_peak], kind='stable')][:max_peaks]
    out = []
    for i in order:
        a, b, d = left[i], c[i], right[i]
        den = a - 2 * b + d
        out.append(float(i + (0.5 * (a - d) / den if den < 0 else 0.0)))
    return out


def heading_candidates(points: np.ndarray, mesh_hist: np.ndarray | None,
                       search: HeadingConfig) -> np.ndarray:
    """Candidate sensor yaws (radians, map frame, best first) of a sensor-frame scan.

    Args:
        points: ``(N, 3)`` scan, sensor frame, metres.
        mesh_hist: the map's :func:`~mesh_mcl_ros.walls.mesh_wall_histogram` (None:
            the uniform fallback).
        search: the ``heading`` config (``mode`` ``uniform`` always uses the fallback).

    Returns:
        ``(M,)`` yaws in ``[-pi, pi)``, ``M <= max(max_candidates, num_uniform)``.
    """
    if search.mode == 'uniform' or mesh_hist is None:
        return uniform_headings(search.num_uniform)
    mesh_hist = equalize(mesh_hist)
    pts = np.asarray(points)
    if 0 < search.normal_points < len(pts):     # prepared scans are in random order
        pts = pts[:search.normal_points]
    hist, count = scan_wall_histogram(pts)
    if count < search.min_wall_points or not np.any(mesh_hist > 0):
        return uniform_headings(search.num_uniform)
    c = correlate(mesh_hist, hist)
    limit = search.max_candidates if search.max_candidates > 0 else \
        auto_candidate_count(mesh_hist, AUTO_PEAK_RATIO)
    peaks = _peaks(c, search.peak_ratio, max(1, limit // 2))
    deg = np.array([p * 180.0 / NUM_BINS for p in peaks])
    yaws = np.radians(np.stack([deg, deg + 180.0], axis=1).reshape(-1))
    return wrap(yaws[:limit])


def auto_candidate_count(mesh_hist: np.ndarray, peak_ratio: float) -> int:
    """``2 x`` the number of autocorrelation peaks of the mesh histogram above
    ``peak_ratio`` of the highest (module docstring), in ``[2, MAX_AUTO_CANDIDATES]``."""
    h = equalize(mesh_hist)
    peaks = _peaks(correlate(h, h), peak_ratio, MAX_AUTO_CANDIDATES // 2)
    return int(np.clip(2 * len(peaks), 2, MAX_AUTO_CANDIDATES))


def uniform_headings(m: int) -> np.ndarray:
    """``m`` evenly spaced yaws in ``[-pi, pi)``."""
    return wrap(np.arange(int(m)) * (2 * np.pi / max(int(m), 1)))


def wrap(angle: np.ndarray) -> np.ndarray:
    """Angles to ``[-pi, pi)``."""
    return (np.asarray(angle, float) + np.pi) % (2 * np.pi) - np.pi


def rotation_z(yaw: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations about z by ``yaw`` radians."""
    yaw = np.asarray(yaw, float)
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def canonicalize(points: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """A sensor-frame scan ``(N, 3)`` rotated by each of ``yaws (M,)`` about z -> ``(M, N, 3)``
    float32: the scan in the map's yaw if the sensor's yaw is that candidate. Grouping indices
    (farthest points, balls) do not change under the rotation, so they are computed once."""
    rot = rotation_z(np.asarray(yaws, float).reshape(-1)).astype(np.float32)
    return np.einsum('mij,nj->mni', rot, np.asarray(points, np.float32))
