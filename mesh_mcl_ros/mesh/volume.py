"""Navigable volume V of a building, for the uniform fallback likelihood 1/V (paper Sec. III-C:
"we voxelize the mesh at 1 m resolution and count the occupied voxels").

What is counted (paper: silent on what "occupied" means): the free space of the building, i.e.
above every floor point the vertical column from the floor up to the next surface (the
ceiling), on a grid of ``voxel_m`` voxels aligned with the map origin. A voxel counts when its
centre lies in that free space: the floor column whose grid cell holds the voxel centre's
(x, y) has its floor at or below the centre's z and its ceiling above it. Centre sampling has
no bias from where the building sits on the voxel grid: a 20 m x 20 m hall with 3 m ceilings
gives 1,200 m^3 at any offset. V = count x voxel_m^3.

Why the column up to the ceiling rather than only the heights a sensor can take: the paper's
datasets (1,184-9,719 m^3 for one to three floors of construction sites) match room volumes,
and 1/V is a density over positions a scan could come from whose spread is not known exactly.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mesh_mcl_ros.config import VolumeConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.mesh.floors import COINCIDENT_M
from mesh_mcl_ros.mesh.scene import MeshMap

#: Slack when matching a voxel centre to the floor cell around it, metres (a centre on a cell
#: border matches both neighbours; the voxel is counted once).
CELL_MATCH_TOL_M = 1e-6


def clearance_above(mesh_map: MeshMap, floor_points: np.ndarray) -> np.ndarray:
    """``(M,)`` float64 distance from each floor point ``(M, 3)`` up to the next surface,
    metres (``inf`` when there is none)."""
    pts = _check_points(floor_points)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), pts.shape)
    start = pts + np.array([0.0, 0.0, COINCIDENT_M])
    return mesh_map.cast(start, up).astype(np.float64) + COINCIDENT_M


def grid_spacing_of(floor_points: np.ndarray) -> float:
    """Spacing of the (x, y) grid the floor points lie on: the median nearest-neighbour
    distance in the plane between distinct columns, metres."""
    xy = np.unique(np.round(_check_points(floor_points)[:, :2], 6), axis=0)
    if len(xy) < 2:
        raise InputError('cannot infer the floor grid spacing from fewer than 2 columns; '
                         'pass grid_spacing_m')
    dist, _ = cKDTree(xy).query(xy, k=2)
    return float(np.median(dist[:, 1]))


def navigable_volume(mesh_map: MeshMap, floor_points: np.ndarray, cfg: VolumeConfig,
                     clearance: np.ndarray | None = None,
                     grid_spacing_m: float | None = None) -> float:
    """Navigable volume V in m^3 (see module docstring).

    Args:
        mesh_map: the map (used to find the clearance above each point when not given).
        floor_points: ``(M, 3)`` floor points on a regular (x, y) grid, metres.
        cfg: voxel size.
        clearance: optional ``(M,)`` free height above each point (``find_floors`` gives it);
            ``inf`` (nothing above) counts as no free space.
        grid_spacing_m: spacing of the floor grid; inferred from the points when ``None``.

    Returns:
        V in cubic metres (a multiple of ``voxel_m ** 3``).
    """
    if cfg.voxel_m <= 0:
        raise ConfigError('volume.voxel_m must be > 0 (paper: 1.0)')
    pts = _check_points(floor_points)
    spacing = grid_spacing_of(pts) if grid_spacing_m is None else float(grid_spacing_m)
    v = cfg.voxel_m
    ixy = np.floor(pts[:, :2] / v).astype(np.int64)
    # Floor columns whose cell holds the centre of their voxel column.
    at_centre = np.all(np.abs(pts[:, :2] - (ixy + 0.5) * v) <= spacing / 2 + CELL_MATCH_TOL_M,
                       axis=1)
    pts, ixy = pts[at_centre], ixy[at_centre]
    if clearance is None:
        clearance = clearance_above(mesh_map, pts)
    else:
        clearance = np.asarray(clearance, dtype=np.float64)[at_centre]
    clearance = np.where(np.isfinite(clearance), clearance, 0.0)
    if len(pts) == 0:
        return 0.0
    # Both ends lowered by COINCIDENT_M: a floor exactly at a voxel centre (float noise either
    # side) keeps its layer, and the column length is unchanged.
    bottom = pts[:, 2] - COINCIDENT_M
    top = bottom + clearance
    # Voxel layers with bottom <= (iz + 0.5) v < top.
    first = np.ceil(bottom / v - 0.5).astype(np.int64)
    count = np.maximum(np.ceil(top / v - 0.5).astype(np.int64) - first, 0)
    layers = int(count.max(initial=0))
    if layers == 0:
        return 0.0
    iz = first[:, None] + np.arange(layers)[None, :]
    valid = np.arange(layers)[None, :] < count[:, None]
    keys = np.column_stack([np.repeat(ixy, layers, axis=0), iz.ravel()])[valid.ravel()]
    return float(len(np.unique(keys, axis=0)) * v ** 3)


def _check_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f'floor points must be a non-empty (M, 3) array; got {pts.shape}')
    return pts
