"""Monte Carlo localization with a learned observation model (paper Sec. III-E).

One :meth:`ParticleFilter.step` per scan reads like the algorithm::

    predict(delta, dt)   # motion model: odometry delta + Gaussian noise
    update(mog, points)  # weigh: w(r) = (1 - kappa)/N + kappa p_mog(r)
                         #   [x beam likelihood of the scan in the mesh, filter.map_likelihood]
    resample()           # systematic resampling
    inject(mog)          # K particle positions <- MoG means
    estimate()           # DBSCAN: centroid of the largest cluster

With no observation (``mog=None``) only the motion model runs -- unless the filter has a
``map_model`` and the scan's points: then the scan's likelihood in the mesh alone weighs the
particles and nothing is injected (the model-free mode: no trained model, the particles
seeded by a global search, :meth:`ParticleFilter.seed`). With a ``map_model``
(:class:`~mesh_mcl_ros.filter.map_likelihood.BeamLikelihood`) and the scan's points, the
weights are also multiplied by the scan's likelihood in the mesh at every particle, and
with a ``storey_hedge`` (:mod:`~mesh_mcl_ros.filter.storeys`) injection (and, with
``filter.map_storey_weight``, the weighting) hedges the model's storey; with
``filter.map_storey_test_beams`` too, a sequential test (:mod:`~mesh_mcl_ros.filter
.storey_test`) moves a converged cloud to another storey when the scans have added up enough
evidence for it.
"""

from __future__ import annotations

from typing import Callable, TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import FilterConfig, MotionConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.filter.estimate import Estimate, estimate_pose
from mesh_mcl_ros.filter.injection import inject_means
from mesh_mcl_ros.filter.motion import apply_motion, NoiseFrame
from mesh_mcl_ros.filter.resampling import systematic_resample
from mesh_mcl_ros.filter.storey_test import StoreyTest, storey_band
from mesh_mcl_ros.filter.weighting import (effective_sample_size, kappa_for,
                                           log_observation_weights, normalize_log_weights)

if TYPE_CHECKING:
    from mesh_mcl_ros.model.mog import MoG

#: ``init_sampler(n, rng) -> (n, 7)`` valid sensor poses (``mesh.PoseSampler.sample``).
InitSampler = Callable[[int, np.random.Generator], np.ndarray]


class ParticleFilter:
    """N 6-DoF particles ``[x, y, z, qx, qy, qz, qw]`` (map frame) and their weights.

    Attributes:
        particles: ``(N, 7)`` poses; weights: ``(N,)`` summing to 1;
        n_eff: effective sample size of the last observation update (N before any).
    """

    def __init__(self, cfg: FilterConfig, motion: MotionConfig, init_sampler: InitSampler,
                 rng: np.random.Generator, map_model=None, storey_hedge=None,
                 motion_frame: np.ndarray | None = None) -> None:
        if cfg.num_particles < 1:
            raise ConfigError(f'filter.num_particles must be >= 1, got {cfg.num_particles}')
        if not 0.0 <= cfg.kappa_s2r <= 1.0:
            raise ConfigError(f'filter.kappa_s2r must lie in [0, 1], got {cfg.kappa_s2r}')
        self.cfg = cfg
        self.motion = motion
        #: None, or the particles' (LiDAR) frame on the robot's base (``motion_frame``: its
        #: ``(7,)`` pose, converted once), in whose axes and about whose origin the motion
        #: noise is drawn (``apply_motion``'s ``noise_frame``)
        self.motion_frame = None if motion_frame is None else NoiseFrame.from_pose(motion_frame)
        self.init_sampler = init_sampler
        self.rng = rng
        #: ``log_likelihood(particles, points) -> (N,)`` or None (the paper's MoG weights).
        self.map_model = map_model
        #: map mode: ``move(poses, rng)`` puts injected poses on other storeys
        #: (:class:`~mesh_mcl_ros.filter.storeys.StoreyHedge`, ``filter.map_inject_storeys``)
        self.storey_hedge = storey_hedge
        for key in ('map_inject_storeys', 'map_storey_weight'):
            if not 0.0 <= getattr(cfg, key) <= 1.0:
                raise ConfigError(f'filter.{key} must lie in [0, 1], got {getattr(cfg, key)}')
        #: whether the last update used the map likelihood (``filter.map_min_inliers``)
        self.map_used = False
        #: whether the last estimate had converged (``Estimate.converged``)
        self.tracking = False
        #: map mode with a hedge and ``filter.map_storey_test_beams``: the storey test
        self.storey_test = StoreyTest(storey_hedge, map_model, cfg, rng) \
            if map_model is not None and storey_hedge is not None \
            and cfg.map_storey_test_beams != 0 else None   # < 0: StoreyTest refuses it
        self.initialize()

    @property
    def num_particles(self) -> int:
        return self.cfg.num_particles

    # ------------------------------------------------------------------ (re-)initialisation
    def initialize(self) -> None:
        """Global (re-)initialisation: N poses from ``init_sampler``, uniform weights."""
        n = self.num_particles
        poses = np.asarray(self.init_sampler(n, self.rng), float)
        if poses.shape != (n, 7) or not np.all(np.isfinite(poses)):
            raise InputError(f'init_sampler must return ({n}, 7) finite poses, '
                             f'got shape {poses.shape}')
        self._reset(poses)

    def set_pose(self, pose: np.ndarray, covariance: np.ndarray | None = None) -> None:
        """Initialise around a pose given by the user (e.g. RViz "2D Pose Estimate").

        pose: ``(7,)`` map frame. covariance: ``(6, 6)`` over (x, y, z, roll, pitch, yaw) in
        m^2 / rad^2 (ROS PoseWithCovariance order); None: the ``filter.init_sigma_*`` std-devs.
        Positions get ``N(0, cov[:3, :3])``; orientations a body-frame rotation vector
        ``N(0, cov[3:, 3:])`` (roll, pitch, yaw: small-angle).
        """
        pose = np.asarray(pose, float).reshape(-1)
        if pose.shape != (7,) or not np.all(np.isfinite(pose)):
            raise InputError(f'set_pose needs a finite (7,) pose, got shape {pose.shape}')
        if covariance is None:
            covariance = self._init_covariance()
        covariance = np.asarray(covariance, float)
        if covariance.shape != (6, 6) or not np.all(np.isfinite(covariance)):
            raise InputError(f'set_pose covariance must be finite (6, 6), got shape '
                             f'{covariance.shape}')
        self._reset(self._draw_around(pose, covariance, self.num_particles))

    def _init_covariance(self) -> np.ndarray:
        """``(6, 6)`` diagonal of the ``filter.init_sigma_*`` std-devs (x, y, z, roll, pitch,
        yaw; m^2 / rad^2)."""
        c = self.cfg
        rp = np.deg2rad(c.init_sigma_roll_pitch_deg)
        return np.diag(np.square([c.init_sigma_xy_m, c.init_sigma_xy_m, c.init_sigma_z_m,
                                  rp, rp, np.deg2rad(c.init_sigma_yaw_deg)]))

    def _draw_around(self, pose: np.ndarray, covariance: np.ndarray, n: int) -> np.ndarray:
        """``(n, 7)`` poses: positions ``pose + N(0, cov[:3, :3])``, orientations ``pose``
        turned by a body-frame rotation vector ``N(0, cov[3:, 3:])``."""
        # symmetric PSD part only (a user's matrix may be slightly indefinite)
        sym = 0.5 * (covariance + covariance.T)
        vals, vecs = np.linalg.eigh(sym)
        draws = self.rng.standard_normal((n, 6)) * np.sqrt(np.clip(vals, 0.0, None)) @ vecs.T
        rot = geometry.rotation(pose) * Rotation.from_rotvec(draws[:, 3:])
        return geometry.make_pose(pose[:3] + draws[:, :3], rot.as_quat())

    def seed(self, poses: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Initialise from weighted pose hypotheses (a global search of one scan,
        :func:`mesh_mcl_ros.locate.seed_poses`): each particle picks hypothesis ``i`` with
        probability ``weights[i]`` (None: equal) and is drawn around it with the
        ``filter.init_sigma_*`` std-devs, as :meth:`set_pose`. poses: ``(H, 7)`` map frame."""
        poses = np.asarray(poses, float).reshape(-1, 7)
        if len(poses) == 0 or not np.all(np.isfinite(poses)):
            raise InputError(f'seed needs finite (H, 7) poses, got shape {poses.shape}')
        w = np.full(len(poses), 1.0) if weights is None else np.asarray(weights, float)
        if w.shape != (len(poses),) or not np.all(np.isfinite(w)) or np.any(w < 0) \
                or w.sum() <= 0:
            raise InputError('seed weights must be finite, >= 0, not all 0, one per pose')
        n = self.num_particles
        counts = self.rng.multinomial(n, w / w.sum())
        cov = self._init_covariance()
        drawn = [self._draw_around(p, cov, int(k)) for p, k in zip(poses, counts) if k > 0]
        self._reset(np.concatenate(drawn)[self.rng.permutation(n)])

    def _reset(self, poses: np.ndarray) -> None:
        self.tracking = False
        if self.storey_test is not None:
            self.storey_test.reset()
        self.particles = poses
        self.weights = np.full(len(poses), 1.0 / len(poses))
        self.n_eff = float(len(poses))

    # ------------------------------------------------------------------ the MCL step
    def step(self, delta: np.ndarray, dt_s: float, mog: MoG | None,
             points: np.ndarray | None = None) -> Estimate:
        """One filter step for odometry ``delta`` ``(7,)`` (body-frame relative pose since the
        last step) over ``dt_s`` seconds and the observation ``mog`` (None: motion only, or
        the map likelihood alone when the filter has a ``map_model`` and ``points`` are
        given); ``points`` ``(P, 3)`` the scan (sensor frame), used by the map likelihood."""
        self.predict(delta, dt_s)
        if mog is None and (points is None or self.map_model is None):
            return self.estimate()
        return self.observe(mog, points)

    def observe(self, mog: MoG | None, points: np.ndarray | None = None) -> Estimate:
        """The observation half of :meth:`step` (after :meth:`predict`): weigh by ``mog``
        (hedged, :meth:`hedged`) and the scan ``points`` in the mesh, resample, inject,
        estimate, and in map mode the storey test (:meth:`test_storey`). ``mog=None``
        (model-free, map mode only): the scan's map likelihood alone, nothing injected."""
        if mog is None and (points is None or self.map_model is None):
            raise InputError('an observation without a MoG needs the map likelihood '
                             '(filter.map_likelihood with the mesh) and the scan')
        self.update(None if mog is None else self.hedged(mog), points)
        self.resample()
        if mog is not None:
            self.inject(mog)
        est = self.estimate()
        if points is not None and self.storey_test is not None:
            est = self.test_storey(est, points)
        return est

    def test_storey(self, est: Estimate, points: np.ndarray) -> Estimate:
        """The storey test's step (``filter.storey_test``) for the estimate ``est`` and
        the scan ``points``: while ``est`` has converged and the map term was used, add the
        scan to the test; when it calls for another storey, move the tracked storey's
        particles there (:meth:`move_storey`) and return the new estimate. Not converged: the
        test forgets."""
        if not est.converged:
            self.storey_test.reset()
            return est
        if not self.map_used:
            return est
        dz = self.storey_test.observe(self.particles, est.position, points)
        if dz is None:
            return est
        self.move_storey(float(est.position[2]), dz)
        return self.estimate()

    def move_storey(self, z: float, dz: float) -> int:
        """Move the particles of the storey at height ``z`` (the band of half
        ``floors.min_clearance_m`` either side) to the storey ``dz`` metres away: each goes
        to the same height above that storey's floor on its own vertical line (its own shift
        closest to ``dz``, within the band's half height); a particle whose line has no
        such floor (a smaller upper floor, an atrium) stays. x, y, heading, tilt and weights
        are kept. Returns how many moved."""
        half = 0.5 * self.storey_hedge.floors.min_clearance_m
        band = np.flatnonzero(storey_band(self.particles, z, half))
        moved = 0
        for i, shifts in zip(band, self.storey_hedge.shifts(self.particles[band, :3])):
            if len(shifts):
                best = shifts[np.argmin(np.abs(shifts - dz))]
                if abs(best - dz) < half:
                    self.particles[i, 2] += best
                    moved += 1
        return moved

    def hedged(self, mog: MoG) -> MoG:
        """Map mode with a ``storey_hedge``: ``mog`` with ``filter.map_storey_weight`` of
        its weight on copies of its components on the other storeys (``filter.storeys``),
        what :meth:`step` weighs with; otherwise ``mog`` itself."""
        if self.storey_hedge is None or self.map_model is None:
            return mog
        return self.storey_hedge.widen(mog, self.cfg.map_storey_weight)

    def predict(self, delta: np.ndarray, dt_s: float) -> None:
        """Motion model (``filter.motion``)."""
        self.particles = apply_motion(self.particles, delta, dt_s, self.motion, self.rng,
                                      noise_frame=self.motion_frame)

    def update(self, mog: MoG | None, points: np.ndarray | None = None) -> None:
        """Multiply the weights by ``w(r)`` (paper Eq. 4; ``mog=None``: left out) -- and by
        the scan's map likelihood when the filter has a ``map_model`` and ``points`` are
        given -- and normalise, in log space."""
        n = len(self.particles)
        if len(self.weights) != n:      # particles replaced from outside without weights
            self.weights = np.full(n, 1.0 / n)
        with np.errstate(divide='ignore'):
            log_prior = np.log(self.weights)
        log_w = log_prior.copy()
        if mog is not None:
            yaws = geometry.yaw_of(self.particles[:, 3:]) \
                if getattr(mog, 'uses_heading', False) else None
            log_p = mog.log_likelihood(self.particles[:, :3], yaws) if yaws is not None \
                else mog.log_likelihood(self.particles[:, :3])
            # map mode's kappa only where injection can place full poses (MoGs with headings)
            kappa = kappa_for(mog, self.cfg, self.map_model is not None and yaws is not None)
            log_w = log_w + log_observation_weights(log_p, kappa, n)
        self.map_used = False
        if self.map_model is not None and points is not None:
            log_map = self.map_model.log_likelihood(self.particles, points, log_prior=log_prior)
            inliers = getattr(self.map_model, 'last_inliers', None)
            # tracking (the last estimate converged) through a scan that fits nowhere: leave
            # the map term out rather than scatter the cloud; searching: always use it
            if inliers is None or not self.tracking \
                    or float(np.max(inliers)) >= self.cfg.map_min_inliers:
                log_w = log_w + log_map
                self.map_used = True
        self.weights = normalize_log_weights(log_w)
        self.n_eff = effective_sample_size(self.weights)

    def resample(self) -> None:
        """Systematic resampling; weights become uniform."""
        idx = systematic_resample(self.weights, self.rng)
        self.particles = self.particles[idx]
        self.weights = np.full(len(idx), 1.0 / len(idx))

    def inject(self, mog: MoG) -> np.ndarray:
        """Replace the positions of ``filter.inject_k`` random particles by the MoG means
        (highest weight first) -- and their yaws by the components' headings when the MoG
        has them and ``filter.inject_heading`` is on; returns their indices. In map mode,
        ``filter.map_inject_k`` poses scattered around the means (``map_inject_sigma_*``),
        and ``filter.map_inject_storeys`` x as many more put on other storeys
        (``filter.storeys``)."""
        order = np.argsort(-np.asarray(mog.weights, float), kind='stable')
        yaws = getattr(mog, 'yaws', None)
        yaws = np.asarray(yaws)[order] if yaws is not None and self.cfg.inject_heading \
            else None
        c = self.cfg
        if self.map_model is None:
            return inject_means(self.particles, np.asarray(mog.means)[order], c.inject_k,
                                self.rng, yaws)
        k = c.map_inject_k if c.inject_k > 0 else 0   # inject_k = 0 switches injection off
        means = np.asarray(mog.means)[order]
        sigma_yaw = np.deg2rad(c.map_inject_sigma_yaw_deg)
        chosen = inject_means(self.particles, means, k, self.rng, yaws,
                              c.map_inject_sigma_xy_m, sigma_yaw)
        extra = int(round(c.map_inject_storeys * k)) if self.storey_hedge is not None else 0
        if extra > 0 and len(chosen):
            chosen = np.concatenate([chosen, self._inject_other_storeys(
                chosen, means, yaws, extra, c.map_inject_sigma_xy_m, sigma_yaw)])
        return chosen

    def _inject_other_storeys(self, taken: np.ndarray, means: np.ndarray,
                              yaws: np.ndarray | None, extra: int, sigma_xy: float,
                              sigma_yaw: float) -> np.ndarray:
        """``extra`` more poses around the means that have another storey on their line,
        on particles not in ``taken``, each moved to another storey (``filter.storeys``);
        returns the indices of the moved ones. No random draw at all when no mean has one
        (a single-storey building filters exactly as without the hedge)."""
        movable = np.flatnonzero([len(dz) > 0 for dz in self.storey_hedge.shifts(means)])
        rest = np.setdiff1d(np.arange(len(self.particles)), taken)
        if len(movable) == 0 or len(rest) == 0:
            return np.empty(0, np.int64)
        sub = self.particles[rest]
        idx = inject_means(sub, means[movable], extra, self.rng,
                           None if yaws is None else yaws[movable], sigma_xy, sigma_yaw)
        poses, moved = self.storey_hedge.move(sub[idx], self.rng)
        out = rest[idx[moved]]
        self.particles[out] = poses[moved]
        return out

    def lost(self, est: Estimate) -> bool:
        """Whether this filter's last estimate ``est`` counts as lost for a localizer seeded
        by a single-scan search (``locate.seed_retry_updates``): no converged cloud, or a
        converged one that the scan no longer fits (map mode left the map term out,
        ``filter.map_min_inliers``)."""
        return not (est.converged and (self.map_used or self.map_model is None))

    def estimate(self) -> Estimate:
        """DBSCAN estimate of the current particle set (``filter.estimate``)."""
        est = estimate_pose(self.particles, self.cfg, self.n_eff)
        self.tracking = bool(est.converged)
        return est
