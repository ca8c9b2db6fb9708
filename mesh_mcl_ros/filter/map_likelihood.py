"""Scan-to-map beam likelihood for the particle weights (beyond the paper; ``filter.map_*``).

The paper weighs particles by the learned MoG alone (Eq. 4). The map is an exact mesh, so the
scan can also be checked against it at every particle, as classic MCL does with its beam model
(Thrun, Burgard and Fox, *Probabilistic Robotics*, Sec. 6.3): a subset of
``filter.map_beams`` of the scan's beams is cast from every particle's pose in the mesh
(Open3D ``RaycastingScene``, one call for all particles), and each measured range ``r``
scores against the mesh's range ``r_map`` along the same beam as

    p(r | pose) = z_hit N(r - r_map; 0, sigma(r)^2) + z_rand / r_max
                  [+ z_short lam exp(-lam r) / (1 - exp(-lam r_map))  for r < r_map]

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
step (``ParticleFilter.update``). With ``filter.map_focus_beams`` the random beams are
followed by beams chosen where the cloud's modes disagree (``filter.beam_focus``), scored the
same way.

Measured (apartment, light as-built, the v3 model of issue 9, MCL Continuous Recall@1 m):
paper filter 0.41; map mode 0.75 on evaluation seed 1 and 0.96 on seed 2 (random + map:
0.34 / 0.20).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros.config import FilterConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.filter.beam_focus import distinct_modes, separating_beams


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
        if cfg.map_focus_beams < 0 or cfg.map_focus_candidates < 1 or cfg.map_focus_modes < 2 \
                or cfg.map_focus_sep_m < 0 or cfg.map_focus_min_sigmas <= 0:
            raise ConfigError('filter.map_focus_beams must be >= 0, map_focus_candidates >= 1, '
                              'map_focus_modes >= 2, map_focus_sep_m >= 0 and '
                              'map_focus_min_sigmas > 0')
        if not 0.0 < cfg.map_hit_weight <= 1.0:
            raise ConfigError(f'filter.map_hit_weight must lie in (0, 1], got '
                              f'{cfg.map_hit_weight}')
        if cfg.map_short_weight < 0 or cfg.map_hit_weight + cfg.map_short_weight > 1.0 \
                or (cfg.map_short_weight > 0 and cfg.map_short_rate_per_m <= 0):
            raise ConfigError('filter.map_short_weight must be >= 0 with map_hit_weight + '
                              'map_short_weight <= 1, and map_short_rate_per_m > 0, got '
                              f'{cfg.map_short_weight} / {cfg.map_hit_weight} / '
                              f'{cfg.map_short_rate_per_m}')
        if cfg.map_sigma_m <= 0 or cfg.map_sigma_per_m < 0 or cfg.map_max_range_m <= 0 \
                or cfg.map_weight < 0:
            raise ConfigError('filter.map_sigma_m and map_max_range_m must be > 0, '
                              'map_sigma_per_m and map_weight >= 0')
        self.mesh_map = mesh_map
        self.cfg = cfg
        self.rng = rng

    def usable(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scan's points ``(P, 3)``, their ranges ``(P,)`` and the indices of those within
        ``filter.map_max_range_m``."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        r = np.linalg.norm(pts, axis=1)
        keep = np.flatnonzero((r > 1e-3) & (r <= self.cfg.map_max_range_m))
        if len(keep) == 0:
            raise InputError('the scan has no point within filter.map_max_range_m')
        return pts, r, keep

    def _draw(self, keep: np.ndarray) -> np.ndarray:
        """A random subset of ``filter.map_beams`` of the indices ``keep`` (all of them when
        there are fewer)."""
        if len(keep) > self.cfg.map_beams:
            keep = self.rng.choice(keep, self.cfg.map_beams, replace=False)
        return keep

    def beams(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions ``(M, 3)`` (sensor frame) and ranges ``(M,)`` of a random subset of
        the scan's points within ``filter.map_max_range_m``."""
        pts, r, keep = self.usable(points)
        keep = self._draw(keep)
        return pts[keep] / r[keep, None], r[keep]

    def sigma(self, ranges: np.ndarray) -> np.ndarray:
        """Range sigma ``map_sigma_m + map_sigma_per_m * r`` of beams of range ``ranges``."""
        return self.cfg.map_sigma_m + self.cfg.map_sigma_per_m * np.asarray(ranges)

    def log_likelihood(self, particles: np.ndarray, points: np.ndarray,
                       log_prior: np.ndarray | None = None) -> np.ndarray:
        """``(N,)`` tempered log-likelihood of the scan ``points`` ``(P, 3)`` (sensor frame) at
        every particle pose ``(N, 7)`` (map frame). With ``filter.map_focus_beams`` and the
        particles' log weights before this scan ``log_prior`` ``(N,)``, the beams that
        separate the cloud's modes are read too (``filter.beam_focus``)."""
        c = self.cfg
        particles = np.asarray(particles, dtype=np.float64)
        pts, r, in_range = self.usable(points)
        main = self._draw(in_range)
        log_l, inliers = self.score(particles, pts[main] / r[main, None], r[main])
        #: per particle, the share of the random beams the hit term explains better than
        #: the uniform term
        self.last_inliers = inliers
        #: how many focus beams the last call read (``filter.map_focus_beams``)
        self.last_focus = 0
        if c.map_focus_beams > 0 and log_prior is not None:
            pick = self._focus(particles, np.asarray(log_prior) + log_l, pts, r,
                               np.setdiff1d(in_range, main))
            if len(pick):
                self.last_focus = len(pick)
                log_l = log_l + self.score(particles, pts[pick] / r[pick, None], r[pick])[0]
        return log_l

    def _focus(self, particles: np.ndarray, log_w: np.ndarray, pts: np.ndarray,
               r: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Indices of the scan's points read as focus beams (``filter.beam_focus``): among
        ``filter.map_focus_candidates`` of ``rest``, those that separate the modes of
        ``log_w``; empty when the cloud has a single mode."""
        c = self.cfg
        modes = distinct_modes(particles[:, :3], log_w, c.map_focus_modes, c.map_focus_sep_m)
        if len(modes) < 2 or len(rest) == 0:
            return np.empty(0, np.int64)
        cand = rest if len(rest) <= c.map_focus_candidates \
            else self.rng.choice(rest, c.map_focus_candidates, replace=False)
        best = separating_beams(self.mesh_map, particles[modes], pts[cand] / r[cand, None],
                                self.sigma(r[cand]), c.map_max_range_m,
                                c.map_focus_min_sigmas, c.map_focus_beams, self.rng,
                                log_w[modes])
        return cand[best]

    def _log_short(self, ranges: np.ndarray, expected: np.ndarray) -> np.ndarray:
        """``(N, M)`` log of the short-reading term ``z_short * lam * exp(-lam r) / (1 -
        exp(-lam r_map))`` for ``r < r_map``, ``-inf`` beyond (Probabilistic Robotics, Eq.
        6.7): something in front of the mapped surface -- clutter, people, a panel the map
        does not have -- is likelier near the sensor and never behind the wall."""
        c = self.cfg
        lam = c.map_short_rate_per_m
        r = ranges[None, :]
        norm = -np.expm1(-lam * np.maximum(expected, 1e-3))
        out = np.log(c.map_short_weight * lam) - lam * r - np.log(norm)
        return np.where(r < expected, out, -np.inf)

    def score(self, particles: np.ndarray, dirs: np.ndarray, ranges: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """``((N,) map_weight * sum of log p over the beams, (N,) inlier share)`` of the beams
        (unit ``dirs`` ``(M, 3)`` sensor frame, measured ``ranges`` ``(M,)``) at every
        particle."""
        c = self.cfg
        rot = Rotation.from_quat(particles[:, 3:]).as_matrix()          # (N, 3, 3)
        world_dirs = dirs @ rot.transpose(0, 2, 1)  # (N, M, 3); einsum: 10x slower
        expected = self.mesh_map.cast_fans(particles[:, :3], world_dirs)  # (N, M), inf: miss
        expected = np.minimum(expected, c.map_max_range_m)
        sigma = self.sigma(ranges)                                        # (M,)
        z = (ranges[None, :] - expected) / sigma[None, :]
        log_hit = np.log(c.map_hit_weight) - 0.5 * z * z \
            - np.log(np.sqrt(2.0 * np.pi) * sigma)[None, :]
        if c.map_hit_weight < 1.0:
            z_rand = 1.0 - c.map_hit_weight - c.map_short_weight
            log_other = np.log(z_rand) - np.log(c.map_max_range_m) if z_rand > 0 else -np.inf
            if c.map_short_weight > 0:
                log_other = np.logaddexp(log_other, self._log_short(ranges, expected))
            log_p = np.logaddexp(log_hit, log_other)
            inliers = (log_hit > log_other).mean(axis=1)
        else:
            log_p = log_hit
            inliers = np.ones(len(particles))
        return c.map_weight * log_p.sum(axis=1), inliers
