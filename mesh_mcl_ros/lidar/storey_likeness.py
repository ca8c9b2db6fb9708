"""How alike two storeys look to the LiDAR: scans at the same (x, y, yaw) on each, compared.

A localizer can only tell storeys apart where its scans differ. For every pair of storeys this
casts noise-free scans (the configured scan pattern, the sensor ``poses.height_mean_m`` above
the floor) at poses standable on both at the same (x, y) and yaw, and reports the share of
rays whose returns differ by more than :data:`RANGE_APART_M` (or that return on one storey
only). Identical storeys give 0 for every pose; the stairwell world with the same doors on
every floor gave 0 for the median pose and 0.07-0.09 of the poses with more than 5 % of their
rays apart, the apartment's two different floors 0.50 and 0.97 (issue 13). A median near 0
means: from most places no scan, however good the model, says which storey it is on.

Run by ``mesh-mcl inspect``, before training a model for a building.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.geometry import make_pose, quat_from_yaw
from mesh_mcl_ros.lidar.patterns import get_pattern
from mesh_mcl_ros.lidar.simulate import LidarSimulator

#: Two returns further apart than this (m) count as different rays (above the range noise
#: of a real LiDAR, 2-3 cm, with margin for a mesh that is a few centimetres off).
RANGE_APART_M = 0.2
#: A floor point of the other storey within this horizontal distance (m) makes the (x, y)
#: standable on both (about the floor grid spacing, 0.1 m, with margin).
SAME_XY_M = 0.08
#: Floor points within this height (m) of their storey's z are on the level (stairs and
#: ramps, further off, are not compared).
ON_LEVEL_M = 0.05
#: Poses drawn per pair of storeys.
NUM_POSES = 300
#: A pose whose rays differ in more than this share counts as "apart" in ``poses_apart``.
POSE_APART_SHARE = 0.05
#: Pairs whose common floor has fewer points than this are reported without figures.
MIN_COMMON_POINTS = 20


def storey_likeness(mesh_map, floor_points: np.ndarray, heights: np.ndarray, cfg: Config,
                    rng: np.random.Generator, num_poses: int = NUM_POSES) -> list[dict]:
    """One dict per pair of storeys ``i < j``.

    Args:
        mesh_map: the map (:class:`mesh_mcl_ros.mesh.MeshMap`).
        floor_points: ``(M, 3)`` standable floor points (``Building.floor_points``).
        heights: ``(S,)`` storey heights (``Building.floor_heights()``).
        cfg: config (``sensor`` for the pattern, ``poses.height_mean_m``).
        rng: random generator (poses and yaws).
        num_poses: poses per pair.

    Returns:
        ``{'storeys': [i, j], 'poses': n, 'median_rays_apart': share or None,
        'poses_apart': share of poses with more than POSE_APART_SHARE of their rays apart
        or None}``; ``poses`` is 0 (and the figures None) where the two storeys share fewer
        than :data:`MIN_COMMON_POINTS` standable (x, y).
    """
    pts = np.asarray(floor_points, dtype=np.float64)
    heights = np.asarray(heights, dtype=np.float64)
    if len(heights) < 2:
        return []
    storey = np.argmin(np.abs(pts[:, 2:3] - heights[None]), axis=1)
    on_level = np.abs(pts[:, 2] - heights[storey]) < ON_LEVEL_M   # not on stairs or ramps
    trees = [cKDTree(pts[on_level & (storey == k), :2]) for k in range(len(heights))]
    noise = dataclasses.replace(cfg.noise, range_sigma_m=0.0, direction_sigma_deg=0.0,
                                dropout_prob=0.0)
    sim = LidarSimulator(mesh_map, get_pattern(cfg.sensor), noise)
    out = []
    for i in range(len(heights)):
        for j in range(i + 1, len(heights)):
            xy = pts[on_level & (storey == i), :2]
            if len(xy) and trees[j].n:
                near, _ = trees[j].query(xy, distance_upper_bound=SAME_XY_M)
                xy = xy[np.isfinite(near)]
            else:
                xy = xy[:0]
            row = {'storeys': [i, j], 'poses': 0, 'median_rays_apart': None,
                   'poses_apart': None}
            if len(xy) >= MIN_COMMON_POINTS:
                pick = xy[rng.choice(len(xy), size=min(num_poses, len(xy)), replace=False)]
                quat = quat_from_yaw(rng.uniform(-np.pi, np.pi, size=len(pick)))
                scans = []
                for k in (i, j):
                    z = np.full(len(pick), heights[k] + cfg.poses.height_mean_m)
                    scans.append(sim.ranges(make_pose(np.column_stack([pick, z]), quat), rng))
                share = rays_apart(*scans)
                row.update(poses=int(len(pick)),
                           median_rays_apart=round(float(np.median(share)), 4),
                           poses_apart=round(float(np.mean(share > POSE_APART_SHARE)), 4))
            out.append(row)
    return out


def rays_apart(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Share of rays that differ between two ``(B, R)`` range arrays (``inf`` = no return):
    returned on one only, or both returned more than :data:`RANGE_APART_M` apart -> ``(B,)``."""
    fa, fb = np.isfinite(a), np.isfinite(b)
    both = fa & fb
    diff = np.abs(np.where(both, a, 0.0) - np.where(both, b, 0.0)) > RANGE_APART_M
    return ((fa != fb) | diff).mean(axis=1)
