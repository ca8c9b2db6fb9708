"""A sequential test of the tracked storey (beyond the paper; ``filter.map_storey_test_*``).

Map mode weighs every particle by the scan's likelihood in the mesh, and on self-similar
floors that is how the storey gets decided: where two storeys differ (a door cut elsewhere, a
niche, the stair's turn) the right one gains a little per scan. In the stairwell the gain is
small -- 64 random beams lead the true storey by a median 0.03 nat (``docs/studies``) -- and
the particle filter loses what it gains: the hypotheses on the other storeys are fresh
injections around the model's means, metres off in x, y, while the cloud on the wrong storey
has converged and been registered, so the fresh ones score worse even on the right storey,
and resampling drops them before they can add up a lead. The filter then sat up to 60 steps
on a wrong storey (``docs/results/stairwell/walk_errors.png``).

This test keeps the evidence instead of the particles. Every converged step it takes
``map_storey_test_poses`` particles of the tracked cluster (horizontally within
``map_storey_test_radius_m`` of the estimate, on its storey), copies them onto every other
storey of the estimate's vertical line (the same x, y, heading and height above the floor,
:class:`~mesh_mcl_ros.filter.storeys.StoreyHedge`), and scores ``map_storey_test_beams``
beams of the scan at all of them with the filter's beam model. Per storey the score is the
log of the summed likelihood over the copies (the same count on every storey, so the log of
the mean up to a constant that cancels); the log-likelihood ratio of each other storey
against the tracked one feeds a one-sided CUSUM (Page 1954: ``S <- max(0, S + llr)``), which
forgets evidence for the tracked storey and adds up evidence against it. When a storey's sum
passes ``map_storey_test_threshold`` the cloud moves there (:meth:`~mesh_mcl_ros.filter
.particle_filter.ParticleFilter.test_storey`) and the sums restart.

The sums belong to storeys, not to shifts: each is keyed by its storey's floor height on the
estimate's line, carried from step to step to the floor within half
``floors.min_clearance_m`` of it (the line moves with the robot, and on a stair the floors
under it change height), and all of them restart when the tracked storey itself changes
without the test (the filter's own resampling moved the cloud). A storey that is not on the
line this step (the estimate moved to where the building has other floors) drops its sum.

The copies share the cloud's x, y error, so the ratio compares storeys at equal footing, and
because it is evaluated on a few dozen poses it can afford many more beams than the 1000
particles. Off (``map_storey_test_beams`` 0) the filter draws no random number for it.

Measured (``docs/studies/storey_test``, evaluation seed 2, map-mode Continuous Recall@1 m):
in the stairwell with a MoG that knows x, y and heading but not the storey, 0.73 -> 0.96
(5 filter seeds); the shipped apartment model under the light as-built 0.90 -> 0.90. A
threshold of 3 nat made the apartment's walks hop storeys (0.88). The test trusts the map:
in the site's stand-in it costs 0.97 -> 0.93, because the light as-built removed partitions
on a storey and the open ground floor then fits the scan better (no as-built edits: 0.92 ->
0.97). Where the storeys differ only in what the site changes, no test can tell them apart.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from mesh_mcl_ros.config import FilterConfig
from mesh_mcl_ros.errors import ConfigError


class StoreyTest:
    """One CUSUM per other storey of the tracked cloud (module docstring).

    Args:
        hedge: a :class:`~mesh_mcl_ros.filter.storeys.StoreyHedge` (where the other storeys
            are).
        likelihood: the filter's :class:`~mesh_mcl_ros.filter.map_likelihood.BeamLikelihood`
            (its beam model scores the copies).
        cfg: the ``filter`` section (``map_storey_test_*``).
        rng: draws the copies' particles and the test's beams.
    """

    def __init__(self, hedge, likelihood, cfg: FilterConfig, rng: np.random.Generator) -> None:
        if cfg.map_storey_test_beams < 0 or cfg.map_storey_test_poses < 1 \
                or cfg.map_storey_test_radius_m <= 0 or cfg.map_storey_test_threshold <= 0:
            raise ConfigError('filter.map_storey_test_beams must be >= 0, '
                              'map_storey_test_poses >= 1, map_storey_test_radius_m > 0 and '
                              'map_storey_test_threshold > 0')
        self.hedge = hedge
        self.likelihood = likelihood
        self.cfg = cfg
        self.rng = rng
        #: storeys closer than this (m, half ``floors.min_clearance_m``) are the same storey
        self.tolerance_m = 0.5 * float(hedge.floors.min_clearance_m)
        #: CUSUM sums, keyed by the other storey's floor height (m) on the estimate's line
        self.sums: dict[float, float] = {}
        #: the last step's log-likelihood ratios, keyed as ``sums`` (for plots and tests)
        self.last_llr: dict[float, float] = {}
        #: the tracked storey's floor height (m) at the last step (None: none yet)
        self.own: float | None = None
        #: how many times the cloud has moved to another storey
        self.moves = 0

    def reset(self) -> None:
        """Forget all evidence (the filter lost track or was re-initialised)."""
        self.sums = {}
        self.last_llr = {}
        self.own = None

    def observe(self, particles: np.ndarray, position: np.ndarray,
                points: np.ndarray) -> float | None:
        """Add the scan ``points`` ``(P, 3)`` (sensor frame) to the sums for the cloud
        ``particles`` ``(N, 7)`` tracked at ``position`` ``(3,)``; returns the shift (m) to
        move the cloud by when a sum passed the threshold (the sums restart), else None."""
        c = self.cfg
        position = np.asarray(position, float)
        own, others = self.hedge.levels(position[None, :])[0]
        if self.own is not None and not abs(own - self.own) < self.tolerance_m:
            self.sums = {}                 # the tracked storey changed: its evidence is moot
        self.own = own
        self.sums = {float(z): self._carried(z) for z in others}
        self.last_llr = {}
        if len(others) == 0:
            return None
        near = np.flatnonzero(
            (np.linalg.norm(particles[:, :2] - position[:2], axis=1) <= c.map_storey_test_radius_m)
            & storey_band(particles, float(position[2]), self.tolerance_m))
        if len(near) == 0:
            return None
        pick = near if len(near) <= c.map_storey_test_poses \
            else self.rng.choice(near, c.map_storey_test_poses, replace=False)
        base = particles[pick]
        offsets = np.concatenate([[0.0], others - own])
        copies = np.repeat(base[None], len(offsets), axis=0)            # (S + 1, m, 7)
        copies[:, :, 2] += offsets[:, None]
        dirs, ranges = self._beams(points)
        log_l = self.likelihood.score(copies.reshape(-1, 7), dirs, ranges)[0]
        score = logsumexp(log_l.reshape(len(offsets), len(base)), axis=1)
        for z, s in zip(others, score[1:]):
            llr = float(s - score[0])
            self.last_llr[float(z)] = llr
            self.sums[float(z)] = max(0.0, self.sums[float(z)] + llr)
        best = max(self.sums, key=self.sums.get)
        if self.sums[best] < c.map_storey_test_threshold:
            return None
        self.sums = {}
        self.moves += 1
        return best - own

    def _carried(self, z: float) -> float:
        """The sum of the last step's storey within ``tolerance_m`` of height ``z`` (0 if
        none)."""
        for key, value in self.sums.items():
            if abs(key - z) < self.tolerance_m:
                return value
        return 0.0

    def _beams(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``map_storey_test_beams`` random beams of the scan within the beam model's range:
        unit directions ``(M, 3)`` (sensor frame) and ranges ``(M,)``."""
        pts, r, keep = self.likelihood.usable(points)
        n = self.cfg.map_storey_test_beams
        if len(keep) > n:
            keep = self.rng.choice(keep, n, replace=False)
        return pts[keep] / r[keep, None], r[keep]


def storey_band(particles: np.ndarray, z: float, half_height_m: float) -> np.ndarray:
    """Boolean mask ``(N,)`` of the particles within ``half_height_m`` of height ``z``: the
    tracked storey's share of the cloud, what a move shifts."""
    return np.abs(np.asarray(particles)[:, 2] - z) <= half_height_m
