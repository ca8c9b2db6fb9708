"""``mesh-mcl bench --only floors``: floor extraction of the ``site`` world (~9,700 m^3,
three storeys; paper's Aesch stand-in).

Figures: ``floors_site_s`` (``extract_floors`` on a built ``MeshMap``, median), the number of
floor points and V, and the hit listing alone with Open3D ``list_intersections`` (the method
used) against repeated ``cast_rays`` restarted just below each hit (``floors_listing_speedup``).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from mesh_mcl_ros.bench.timing import median_ms

log = logging.getLogger(__name__)


def _recast_all_hits(mesh_map, origins: np.ndarray) -> int:
    """Every hit of downward lines by repeated first-hit casts (the alternative method)."""
    from mesh_mcl_ros.mesh.floors import COINCIDENT_M
    down = np.array([0.0, 0.0, -1.0])
    alive, z, total = np.arange(len(origins)), origins[:, 2].copy(), 0
    while len(alive):
        o = np.column_stack([origins[alive, :2], z[alive]])
        t = mesh_map.cast(o, np.broadcast_to(down, o.shape))
        hit = np.isfinite(t)
        total += int(hit.sum())
        alive = alive[hit]
        z[alive] -= t[hit] + COINCIDENT_M
    return total


def run(quick: bool) -> dict:
    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.mesh import extract_floors, MeshMap, navigable_volume
    from mesh_mcl_ros.mesh.floors import floor_grid, RAY_START_ABOVE_M
    from mesh_mcl_ros.worlds import build_world

    repeats = 2 if quick else 5
    cfg = Config()
    t0 = time.perf_counter()
    mesh_map = MeshMap.from_trimesh(build_world('site'))
    build_s = time.perf_counter() - t0
    ms = median_ms(lambda: extract_floors(mesh_map, cfg.floors), repeats=repeats, warmup=1)
    pts = extract_floors(mesh_map, cfg.floors)
    grid = floor_grid(mesh_map, cfg.floors.grid_spacing_m)
    origins = np.column_stack([grid, np.full(len(grid), mesh_map.bounds[1, 2]
                                             + RAY_START_ABOVE_M)])
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), origins.shape)
    list_ms = median_ms(lambda: mesh_map.list_intersections(origins, down), repeats=repeats)
    recast_ms = median_ms(lambda: _recast_all_hits(mesh_map, origins), repeats=repeats)
    out = {
        'floors_site_s': round(ms / 1e3, 3),
        'floors_site_points': int(len(pts)),
        'floors_site_lines': int(len(grid)),
        'floors_site_volume_m3': navigable_volume(mesh_map, pts, cfg.volume,
                                                  grid_spacing_m=cfg.floors.grid_spacing_m),
        'meshmap_build_s': round(build_s, 3),
        'floors_listing_s': round(list_ms / 1e3, 3),
        'floors_recast_s': round(recast_ms / 1e3, 3),
        'floors_listing_speedup': round(recast_ms / list_ms, 2),
    }
    log.info('floors: %s', out)
    return out
