"""Scan-to-map beam likelihood for the particle weights (beyond the paper; ``filter.map_*``).

The paper weighs particles by the learned MoG alone (Eq. 4). The map is an exact mesh, so the
scan can also be checked against it at every particle, as classic MCL does with its beam model
(Thrun, Burgard and Fox, *Probabilistic Robotics*, Sec. 6.3): a subset of
``filter.map_beams`` of the scan's beams is cast from every particle's pose in the mesh
(Open3D ``RaycastingScene``, one call for all particles), and each measured range ``r``
scores against the mesh's range ``r_map`` along the same beam as

    p(r | pose) = z_hit N(r - r_map; 0, sigma(r)^2) + (1 - z_hit) / r_max

with ``sigma(r) = map_sigma_m + map_sigma_per_m * r`` (the particle's roll / pitch errors move
far points more than near ones) and the uniform term standing for clutter, people and changed
walls of the as-built building (a classic beam model's "short" and "random" readings in one).
The beams of one scan are not independent (neighbouring beams see the same wall), so the
particle's log-likelihood is ``map_weight * sum(log p)`` -- a tempered product, the usual
remedy (nav2_amcl cubes its likelihood-field terms for the same reason).

The learned model still does what only it can: propose where to look. Its MoG injects
hypotheses anywhere in the building (Sec. III-E; in map mode ``filter.map_inject_k`` poses
scattered around its means), and the map likelihood keeps the ones the mesh agrees with;
with the ``random`` source this is plain global MCL with random injection. When no particle
explains ``filter.map_min_inliers`` of the beams, the filter leaves the map term out of that
step (``ParticleFilter.update``).

Measured (apartment, light as-built, the v3 model of issue 9, MCL Continuous Recall@1 m):
paper filter 0.41; map mode 0.75 on evaluation seed 1 and 0.96 on seed 2 (random + map:
0.34 / 0.20).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros.config import FilterConfig
from mesh_mcl_ros.errors import ConfigError, InputError


class BeamLikelihood:
    """``log_likelihood(particles, points) -> (N,)`` against ``mesh_map`` (module docstring).

    Args:
        mesh_map: a ``mesh.MeshMap`` of the map (``cast_fans``).
        cfg: the ``filter`` section (``map_*`` fields).
        rng: draws the beam subset of every scan.
    """

    def __init__(self, mesh_map, cfg: FilterConfig, rng: np.random.Generator) -> None:
        if cfg.map_beams < 1:
            raise ConfigError(f'filter.map_beams must be >= 1, got {cfg.map_beams}')
        if not 0.0 < cfg.map_hit_weight <= 1.0:
            raise ConfigError(f'filter.map_hit_weight must lie in (0, 1], got '
                              f'{cfg.map_hit_weight}')
        if cfg.map_sigma_m <= 0 or cfg.map_sigma_per_m < 0 or cfg.map_max_range_m <= 0 \
                or cfg.map_weight < 0:
            raise ConfigError('filter.map_sigma_m and map_max_range_m must be > 0, '
                              'map_sigma_per_m and map_weight >= 0')
        self.mesh_map = mesh_map
        self.cfg = cfg
        self.rng = rng

    def beams(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions ``(M, 3)`` (sensor frame) and ranges ``(M,)`` of a random subset of
        the scan's points within ``filter.map_max_range_m``."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        r = np.linalg.norm(pts, axis=1)
        keep = np.flatnonzero((r > 1e-3) & (r <= self.cfg.map_max_range_m))
        if len(keep) == 0:
            raise InputError('the scan has no point within filter.map_max_range_m')
        if len(keep) > self.cfg.map_beams:
            keep = self.rng.choice(keep, self.cfg.map_beams, replace=False)
        return pts[keep] / r[keep, None], r[keep]

    def log_likelihood(self, particles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``(N,)`` tempered log-likelihood of the scan ``points`` ``(P, 3)`` (sensor frame) at
        every particle pose ``(N, 7)`` (map frame)."""
        c = self.cfg
        particles = np.asarray(particles, dtype=np.float64)
        dirs, ranges = self.beams(points)
        rot = Rotation.from_quat(particles[:, 3:]).as_matrix()          # (N, 3, 3)
        world_dirs = np.einsum('nij,mj->nmi', rot, dirs)                 # (N, M, 3)
        expected = self.mesh_map.cast_fans(particles[:, :3], world_dirs)  # (N, M), inf: miss
        expected = np.minimum(expected, c.map_max_range_m)
        sigma = c.map_sigma_m + c.map_sigma_per_m * ranges                # (M,)
        z = (ranges[None, :] - expected) / sigma[None, :]
        log_hit = np.log(c.map_hit_weight) - 0.5 * z * z \
            - np.log(np.sqrt(2.0 * np.pi) * sigma)[None, :]
        if c.map_hit_weight < 1.0:
            log_rand = np.log1p(-c.map_hit_weight) - np.log(c.map_max_range_m)
            log_p = np.logaddexp(log_hit, log_rand)
            inliers = (log_hit > log_rand).mean(axis=1)
        else:
            log_p = log_hit
            inliers = np.ones(len(particles))
        #: per particle, the share of beams the hit term explains better than the uniform
        self.last_inliers = inliers
        return c.map_weight * log_p.sum(axis=1)
