"""``mesh-mcl bench --only sim``: LiDAR simulation throughput in the ``site`` world.

Figures:

* ``sim_scans_per_s``: Hesai XT32 pattern subsampled to ``sensor.sim_azimuth_steps`` (the
  training default), full pipeline (ray cast + noise + 0.5-20 m + 4096 downsample), batches
  of :data:`BATCH` poses through ``LidarSimulator.scan_batch``;
* ``sim_scans_per_s_full``: the same at the sensor's full resolution (64,000 rays per scan);
* ``cast_rays_per_s``: Open3D ray casting alone (the batch's rays);
* ``o3d_vs_trimesh_speedup``: the same :data:`TRIMESH_RAYS` rays cast by trimesh's default
  engine (``mesh.ray.intersects_location``, numpy ray-triangle) and by Open3D, ratio of the
  median times measured side by side. trimesh's engine needs ``rtree`` for its broad phase;
  where rtree is not installed, a numpy AABB test stands in for it (``trimesh_engine`` says
  which ran).
"""

from __future__ import annotations

import logging

import numpy as np

from mesh_mcl_ros.bench.timing import median_ms

log = logging.getLogger(__name__)

#: Poses per ``scan_batch`` call.
BATCH = 64
#: Poses per call at full resolution (64k rays each).
BATCH_FULL = 16
#: Rays in the trimesh comparison (trimesh's numpy engine is slow).
TRIMESH_RAYS = 2048


class _NumpyBoxTree:
    """The part of ``rtree.index.Index`` trimesh's ray_triangle engine uses: ``bounds`` and
    ``intersection(box)`` over the triangles' axis-aligned boxes (interleaved min/max)."""

    def __init__(self, triangles: np.ndarray) -> None:
        self._lo, self._hi = triangles.min(axis=1), triangles.max(axis=1)
        self.bounds = np.concatenate([self._lo.min(axis=0), self._hi.max(axis=0)])

    def intersection(self, box: np.ndarray) -> np.ndarray:
        box = np.asarray(box)
        return np.flatnonzero(np.all(self._lo <= box[3:], axis=1)
                              & np.all(self._hi >= box[:3], axis=1))


def _trimesh_cast(mesh, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, str]:
    """First-hit distances ``(N,)`` with trimesh's default (numpy ray_triangle) engine."""
    from trimesh.ray import ray_triangle
    try:
        import rtree  # noqa: F401
        _, index_ray, locations = mesh.ray.intersects_id(
            origins, directions, multiple_hits=False, return_locations=True)
        engine = 'trimesh ray_triangle (rtree)'
    except ImportError:
        _, index_ray, locations = ray_triangle.ray_triangle_id(
            mesh.triangles, origins, directions, triangles_normal=mesh.face_normals,
            tree=_NumpyBoxTree(mesh.triangles), multiple_hits=False)
        engine = 'trimesh ray_triangle (numpy AABB broad phase, rtree not installed)'
    dist = np.full(len(origins), np.inf)
    dist[index_ray] = np.linalg.norm(locations - origins[index_ray], axis=1)
    return dist, engine


def run(quick: bool) -> dict:
    from mesh_mcl_ros.config import Config
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import build_world

    repeats = 3 if quick else 10
    cfg = Config()
    mesh = build_world('site')
    building = Building.from_mesh(mesh, cfg)
    rng = np.random.default_rng(0)
    out: dict = {'sim_world': 'site', 'sim_batch': BATCH,
                 'sim_azimuth_steps': cfg.sensor.sim_azimuth_steps}

    pattern = get_pattern(cfg.sensor)
    sim = LidarSimulator(building.mesh_map, pattern, cfg.noise)
    poses = building.sampler.sample(BATCH, rng)
    ms = median_ms(lambda: sim.scan_batch(poses, rng, cfg.preprocess), repeats=repeats)
    out['sim_scans_per_s'] = round(BATCH / ms * 1e3, 1)
    out['sim_rays_per_scan'] = int(len(pattern.directions))

    full = get_pattern(cfg.sensor, full=True)
    sim_full = LidarSimulator(building.mesh_map, full, cfg.noise)
    poses_full = poses[:BATCH_FULL]
    ms_full = median_ms(lambda: sim_full.scan_batch(poses_full, rng, cfg.preprocess),
                        repeats=max(2, repeats // 2), warmup=1)
    out['sim_scans_per_s_full'] = round(BATCH_FULL / ms_full * 1e3, 1)
    out['sim_rays_per_scan_full'] = int(len(full.directions))

    d = np.broadcast_to(pattern.directions, (BATCH,) + pattern.directions.shape)
    world = np.einsum('bij,brj->bri',
                      np.stack([np.eye(3, dtype=np.float32)] * BATCH), d).astype(np.float32)
    ms_cast = median_ms(lambda: building.mesh_map.cast_fans(poses[:, :3], world),
                        repeats=repeats)
    out['cast_rays_per_s'] = round(d.shape[0] * d.shape[1] / ms_cast * 1e3)

    # Same rays through trimesh and Open3D: one pose, an even spread of the pattern.
    pick = np.linspace(0, len(pattern.directions) - 1, TRIMESH_RAYS).astype(int)
    dirs = pattern.directions[pick].astype(np.float64)
    origins = np.repeat(poses[:1, :3], len(dirs), axis=0)
    tm_dist, engine = _trimesh_cast(mesh, origins, dirs)
    o3d_dist = building.mesh_map.cast(origins, dirs)
    both = np.isfinite(tm_dist) & np.isfinite(o3d_dist)
    tm_ms = median_ms(lambda: _trimesh_cast(mesh, origins, dirs), repeats=max(2, repeats // 3),
                      warmup=0)
    o3d_ms = median_ms(lambda: building.mesh_map.cast(origins, dirs), repeats=repeats * 5)
    out['o3d_vs_trimesh_speedup'] = round(tm_ms / o3d_ms, 1)
    out['trimesh_ms'] = round(tm_ms, 2)
    out['o3d_ms'] = round(o3d_ms, 3)
    out['o3d_vs_trimesh_rays'] = int(len(dirs))
    out['o3d_vs_trimesh_agree_fraction'] = round(float(np.mean(
        np.abs(tm_dist[both] - o3d_dist[both]) < 1e-3)), 4) if both.any() else 0.0
    out['trimesh_engine'] = engine
    log.info('sim: %s', out)
    return out
