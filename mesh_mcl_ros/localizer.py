"""The online localization pipeline, ROS-free: odometry buffer + observation model + filter.

Used by the ROS node (:mod:`mesh_mcl_ros.ros.localizer_node`), ``mesh-mcl localize-bag`` and
the demo. It speaks numpy: odometry poses ``odom -> base`` with stamps in seconds, clouds
``(N, 3)`` float32 in the LiDAR frame. The particles are LiDAR (sensor) poses in the map frame,
like the training poses (paper Sec. III-E: "particles are placed at valid robot poses ... the
same procedure used for generating training poses"); the base -> lidar extrinsic
(``node.lidar_extrinsic``) maps odometry into sensor motion and the estimate back to the base.

One update (:meth:`Localizer.process`), gated like nav2_amcl:

1. drop the cloud if it is not newer than the newest one processed (stale); a time jump
   backwards in the odometry resets the localizer (global re-initialisation);
2. interpolate the odometry at the cloud stamp (no odometry there, or a gap of more than
   ``node.odom_max_gap_s`` around it: dropped);
3. skip it if the last update is less than ``1 / max_update_rate_hz`` ago (rate limit, not a
   drop), or if the base moved less than ``update_min_d`` / ``update_min_a`` and the last
   update is less than ``1 / nomotion_update_rate_hz`` ago;
4. preprocess (range cut, downsample), run the observation source -> MoG, then
   predict (odometry delta since the last update, elapsed time capped at
   ``node.max_predict_dt_s``) -> weigh -> resample -> inject -> estimate.

Threading: :meth:`add_odometry` may be called from another thread than the rest (the node's
odometry callback); everything else must be called from one thread.
"""

from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass
import logging
import math
import threading
import time
from typing import Any, Callable, Optional

import numpy as np
from scipy.spatial.transform import Rotation

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.filter import Estimate, InitSampler, ObservationSource, ParticleFilter
from mesh_mcl_ros.lidar import preprocess
from mesh_mcl_ros.model.mog import MoG

#: Quaternions whose norm is further than this from 1 are refused as extrinsics.
QUAT_NORM_TOL = 1e-3
#: ``locate.seed_filter`` values: ``map`` without a model and ``off`` with one, no search,
#: the whole floor of the mesh.
SEED_MODES = ('auto', 'off', 'map')
#: ``locator(points) -> (poses (H, 7), weights (H,))``: sensor-pose hypotheses, map frame.
Locator = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class Counters:
    """What happened to the inputs so far (diagnostics; ``dropped_*`` are losses)."""

    clouds: int = 0             #: clouds given to :meth:`Localizer.process`
    updates: int = 0            #: filter updates done
    rate_limited: int = 0       #: skipped by max_update_rate_hz (by design, not a drop)
    no_motion: int = 0          #: skipped: moved less than update_min_d / update_min_a
    dropped_stale: int = 0      #: not newer than the newest cloud processed
    dropped_no_odom: int = 0    #: no odometry at the cloud stamp
    dropped_odom_gap: int = 0   #: the cloud stamp falls in a gap of the odometry (max_gap_s)
    dropped_invalid: int = 0    #: nothing usable left after preprocessing
    odom_out_of_order: int = 0  #: odometry samples not newer than the newest one (ignored)
    resets: int = 0             #: time jumps backwards -> global re-initialisation
    refined: int = 0            #: updates whose pose the registration refined
    deskewed: int = 0           #: clouds de-skewed with the odometry (node.deskew)
    deskew_skipped: int = 0     #: clouds with point times the odometry did not cover
    refine_rejected: int = 0    #: registrations rejected by the acceptance checks
    storey_moves: int = 0       #: the storey test moved the cloud (filter.storey_test)
    seeds: int = 0              #: filter seeded by the single-scan search (locate.seed_filter)
    seed_failures: int = 0      #: searches that gave nothing (the filter kept its particles)

    @property
    def dropped(self) -> int:
        return self.dropped_stale + self.dropped_no_odom + self.dropped_odom_gap \
            + self.dropped_invalid


@dataclass(frozen=True)
class Update:
    """The result of one filter update.

    Attributes:
        stamp: cloud stamp, seconds.
        estimate: the filter's estimate of the LiDAR pose in the map frame.
        pose: ``(7,)`` base pose in the map frame (extrinsic applied).
        covariance: ``(6, 6)`` of ``pose`` (x, y, z, rotation about fixed x, y, z), m / rad.
        mog: the observation model's output for this cloud (None without a model:
            ``locate.seed_filter`` ``map`` with no ``node.model_file``).
        beta: the MoG's confidence gate (NaN without a model).
        n_clusters: DBSCAN clusters of the particle set.
        converged: the filter's convergence flag.
        n_eff: effective sample size ``1 / sum(w^2)`` of the weights before resampling.
        model_latency_ms: wall time of the observation source call.
        process_latency_ms: wall time of the whole update.
        counters: a snapshot of :class:`Counters` after this update.
        refined: ``pose`` / ``covariance`` come from the scan-to-mesh registration
            (``refine``); refine_reason: why not ("" when refined; "off", "not converged
            filter", or the rejected check); refine_ms: its wall time (0 when not run).
    """

    stamp: float
    estimate: Estimate
    pose: np.ndarray
    covariance: np.ndarray
    mog: Optional[MoG]
    beta: float
    n_clusters: int
    converged: bool
    n_eff: float
    model_latency_ms: float
    process_latency_ms: float
    counters: Counters
    refined: bool = False
    refine_reason: str = 'off'
    refine_ms: float = 0.0
    #: ``(7,)`` odom -> base at the cloud stamp (interpolated): with ``pose`` it gives the
    #: map -> odom transform (:func:`mesh_mcl_ros.geometry.map_to_odom`).
    odom: Optional[np.ndarray] = None


class OdometryBuffer:
    """Thread-safe, time-ordered ``odom -> base`` poses with interpolation (seconds, metres).

    Positions are interpolated linearly, orientations by slerp.
    """

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = float(max_age_s)
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_stamp(self) -> Optional[float]:
        with self._lock:
            return self._stamps[-1] if self._stamps else None

    def span(self) -> Optional[tuple[float, float]]:
        """(oldest, newest) buffered stamp in seconds, None when empty."""
        with self._lock:
            return (self._stamps[0], self._stamps[-1]) if self._stamps else None

    def clear(self) -> None:
        with self._lock:
            self._stamps.clear()
            self._poses.clear()

    def add(self, stamp: float, pose: np.ndarray) -> bool:
        """Append a pose ``(7,)``; returns False (and ignores it) unless it is the newest."""
        pose = np.asarray(pose, dtype=np.float64).reshape(7)
        with self._lock:
            if self._stamps and stamp <= self._stamps[-1]:
                return False
            self._stamps.append(float(stamp))
            self._poses.append(pose)
            cut = bisect.bisect_left(self._stamps, stamp - self.max_age_s)
            if cut > 0 and len(self._stamps) - cut >= 2:
                del self._stamps[:cut]
                del self._poses[:cut]
            return True

    def at(self, stamp: float, tolerance_s: float,
           max_gap_s: float = math.inf) -> Optional[np.ndarray]:
        """The pose ``(7,)`` at ``stamp``, or None when the buffer does not cover it.

        Stamps up to ``tolerance_s`` past the newest sample get the newest pose; stamps
        before the oldest sample are not covered, nor are stamps strictly inside a gap of
        more than ``max_gap_s`` between two samples (where the robot may have done anything
        but move in a straight line).
        """
        with self._lock:
            if not self._stamps:
                return None
            if stamp >= self._stamps[-1]:
                return self._poses[-1].copy() if stamp - self._stamps[-1] <= tolerance_s \
                    else None
            i = bisect.bisect_right(self._stamps, stamp)
            if i == 0:
                return None
            t0, t1 = self._stamps[i - 1], self._stamps[i]
            p0, p1 = self._poses[i - 1], self._poses[i]
        if stamp == t0:
            return p0.copy()
        if t1 - t0 > max_gap_s:
            return None
        return interpolate_pose(p0, p1, (stamp - t0) / (t1 - t0))


def interpolate_pose(p0: np.ndarray, p1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose ``(7,)`` a fraction ``alpha`` in [0, 1] of the way from ``p0`` to ``p1``."""
    r0, r1 = geometry.rotation(p0), geometry.rotation(p1)
    rot = r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * alpha)
    pos = (1.0 - alpha) * p0[:3] + alpha * p1[:3]
    return geometry.make_pose(pos, rot.as_quat())


def validate_config(cfg: Config) -> None:
    """Refuse node / filter values the localizer cannot run with.

    Raises:
        ConfigError: naming the offending parameter (dotted name) and what to use instead.
    """
    node = cfg.node
    checks: list[tuple[str, bool, str]] = [
        ('node.update_min_d', node.update_min_d >= 0, 'must be >= 0 metres'),
        ('node.update_min_a', node.update_min_a >= 0, 'must be >= 0 radians'),
        ('node.max_update_rate_hz', node.max_update_rate_hz >= 0, 'must be >= 0 (0: no limit)'),
        ('node.nomotion_update_rate_hz', node.nomotion_update_rate_hz >= 0,
         'must be >= 0 (0: no updates without motion)'),
        ('node.odom_tolerance_s', node.odom_tolerance_s >= 0, 'must be >= 0 seconds'),
        ('node.odom_buffer_s', node.odom_buffer_s > 0, 'must be > 0 seconds'),
        ('node.odom_max_gap_s', node.odom_max_gap_s >= 0, 'must be >= 0 seconds (0: no limit)'),
        ('node.max_predict_dt_s', node.max_predict_dt_s > 0, 'must be > 0 seconds'),
        ('node.time_jump_threshold_s', node.time_jump_threshold_s > 0, 'must be > 0 seconds'),
        ('node.transform_tolerance_s', node.transform_tolerance_s >= 0,
         'must be >= 0 seconds'),
        ('node.diagnostics_period_s', node.diagnostics_period_s > 0, 'must be > 0 seconds'),
        ('node.points_qos_depth', node.points_qos_depth >= 1, 'must be >= 1'),
        ('node.odom_qos_depth', node.odom_qos_depth >= 1, 'must be >= 1'),
        ('node.initialpose_qos_depth', node.initialpose_qos_depth >= 1, 'must be >= 1'),
        ('node.global_frame_id', bool(node.global_frame_id.strip()), 'must not be empty'),
        ('filter.num_particles', cfg.filter.num_particles >= 1, 'must be >= 1'),
        ('filter.kappa_s2r', 0.0 <= cfg.filter.kappa_s2r <= 1.0, 'must lie in [0, 1]'),
        ('filter.map_storey_test_beams', cfg.filter.map_storey_test_beams >= 0,
         'must be >= 0 (0: no storey test)'),
        ('filter.map_storey_test_poses', cfg.filter.map_storey_test_poses >= 1, 'must be >= 1'),
        ('filter.map_storey_test_radius_m', cfg.filter.map_storey_test_radius_m > 0,
         'must be > 0 metres'),
        ('filter.map_storey_test_threshold', cfg.filter.map_storey_test_threshold > 0,
         'must be > 0 nat'),
        ('preprocess.num_points', cfg.preprocess.num_points >= 1, 'must be >= 1'),
        ('heading.verify_tau_m', cfg.heading.verify_tau_m > 0, 'must be > 0 metres'),
        ('heading.verify_temperature', cfg.heading.verify_temperature > 0, 'must be > 0'),
        ('locate.seed_filter', cfg.locate.seed_filter in SEED_MODES,
         f'must be one of {", ".join(SEED_MODES)}'),
        ('locate.seed_retry_updates', cfg.locate.seed_retry_updates >= 0,
         'must be >= 0 (0: search only at (re-)initialisation)'),
    ]
    for name, ok, what in checks:
        if not ok:
            raise ConfigError(f'parameter {name}={cfg.get(name)!r} {what}')
    extrinsic = np.asarray(node.lidar_extrinsic, dtype=np.float64)
    if extrinsic.shape != (7,) or not np.all(np.isfinite(extrinsic)) \
            or abs(np.linalg.norm(extrinsic[3:]) - 1.0) > QUAT_NORM_TOL:
        raise ConfigError(
            f'parameter node.lidar_extrinsic={node.lidar_extrinsic!r} must be 7 finite numbers '
            f'[x, y, z, qx, qy, qz, qw] with a unit quaternion (base -> lidar)')


def shift_covariance(pose: np.ndarray, cov: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Covariance ``(6, 6)`` of the frame at ``offset`` ``(3,)`` (metres, in the body frame of
    ``pose`` ``(7,)``) from the covariance ``cov`` of ``pose`` (first order).

    With ``p' = p + R o`` and a small rotation ``d`` (x, y, z, roll, pitch, yaw order, small
    angles about the map axes), ``dp' = dp - [R o]_x d``; the rotation block is unchanged.
    Used between the base and the LiDAR frames (``node.lidar_extrinsic``).
    """
    lever = geometry.rotation(pose).apply(np.asarray(offset, dtype=np.float64))
    skew = np.array([[0.0, -lever[2], lever[1]], [lever[2], 0.0, -lever[0]],
                     [-lever[1], lever[0], 0.0]])
    jac = np.eye(6)
    jac[:3, 3:] = -skew
    return jac @ np.asarray(cov, dtype=np.float64).reshape(6, 6) @ jac.T


def body_rotation_covariance(pose: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``cov`` ``(6, 6)`` with its rotation about the map axes (ROS: fixed axes x, y, z)
    turned into the body axes of ``pose`` ``(7,)``, which the filter draws about
    (:meth:`ParticleFilter.set_pose`): ``d_body = R^T d_map``. Without it a tilted LiDAR
    mount would turn RViz's yaw spread into roll and pitch of the particles."""
    r = geometry.rotation(pose).as_matrix()
    jac = np.eye(6)
    jac[3:, 3:] = r.T
    return jac @ np.asarray(cov, dtype=np.float64).reshape(6, 6) @ jac.T


class Localizer:
    """Odometry-gated MCL with a learned observation model (see module docstring).

    Args:
        config: the resolved configuration (``node``, ``filter``, ``motion``, ``preprocess``).
        source: observation model: ``predict(points (M, 3) float32, sensor frame) -> MoG``;
            None: no model (needs a ``locator`` and the map likelihood, ``mesh_map``).
        init_sampler: draws initial particles ``(n, rng) -> (n, 7)`` LiDAR poses, map frame.
        rng: the only random generator used (filter, preprocessing, initial poses).
        log: a logger with ``info`` / ``warning`` (a ``logging.Logger`` or an rclpy logger).
        locator: None, or ``locator(points (M, 3) float32, sensor frame) -> (poses (H, 7),
            weights (H,))`` LiDAR pose hypotheses in the map frame (the single-scan search,
            ``locate.seed_filter``): the first cloud after every (re-)initialisation, and
            after ``locate.seed_retry_updates`` updates in a row without a converged
            estimate (or with the map term left out: a converged cloud the scans no longer
            fit), seeds the filter from them (``ParticleFilter.seed``).
    """

    def __init__(self, config: Config, source: Optional[ObservationSource],
                 init_sampler: InitSampler, rng: np.random.Generator, log: Any = None,
                 mesh_map: Any = None, locator: Optional[Locator] = None) -> None:
        validate_config(config)
        if source is None and (locator is None or mesh_map is None
                               or not config.filter.map_likelihood):
            raise ConfigError('without an observation model (node.model_file) the localizer '
                              'needs the single-scan search (locate.seed_filter=map) and the '
                              'map likelihood (filter.map_likelihood=true, node.mesh_file)')
        self.config = config
        self.source = source
        self.locator = locator
        self._seed_pending = locator is not None
        self._unconverged = 0
        self.init_sampler = init_sampler
        self.rng = rng
        self.log = log if log is not None else logging.getLogger(__name__)
        self.extrinsic = np.asarray(config.node.lidar_extrinsic, dtype=np.float64)
        self.extrinsic[3:] /= np.linalg.norm(self.extrinsic[3:])
        self._identity_extrinsic = bool(np.allclose(self.extrinsic, geometry.IDENTITY))
        #: the map mesh (``mesh.MeshMap``) for the map likelihood and the registration
        self.mesh_map = mesh_map
        map_model = hedge = None
        if mesh_map is not None and config.filter.map_likelihood:
            from mesh_mcl_ros.filter.map_likelihood import BeamLikelihood
            from mesh_mcl_ros.filter.storeys import storey_hedge

            map_model = BeamLikelihood(mesh_map, config.filter, rng)
            hedge = storey_hedge(mesh_map, config)
        # a mount off the base's origin or axes: motion noise drawn about the base's
        self.filter = ParticleFilter(
            config.filter, config.motion, init_sampler, rng, map_model=map_model,
            storey_hedge=hedge,
            motion_frame=None if self._identity_extrinsic else self.extrinsic.copy())
        self.odometry = OdometryBuffer(config.node.odom_buffer_s)
        #: no pose is interpolated across a longer gap in the odometry (node.odom_max_gap_s)
        self._max_gap = config.node.odom_max_gap_s if config.node.odom_max_gap_s > 0 \
            else math.inf
        self.counters = Counters()
        self._reset_lock = threading.Lock()
        self._pending_reset: Optional[str] = None
        self._newest_cloud: Optional[float] = None
        self._last_stamp: Optional[float] = None
        self._last_odom: Optional[np.ndarray] = None
        self._force_update = False
        self._stamp: Optional[float] = None

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, stamp: float, pose_odom_base: np.ndarray) -> None:
        """Buffer one odometry pose ``(7,)`` (``odom -> base``) at ``stamp`` seconds.

        A stamp older than the newest by more than ``node.time_jump_threshold_s`` is a time
        jump: the buffer restarts and the filter is reset at the next :meth:`process`.
        """
        newest = self.odometry.newest_stamp
        if newest is not None and stamp < newest - self.config.node.time_jump_threshold_s:
            self.odometry.clear()
            with self._reset_lock:
                self._pending_reset = (f'odometry time jumped back {newest - stamp:.3f} s '
                                       f'({newest:.3f} -> {stamp:.3f})')
        if not self.odometry.add(stamp, pose_odom_base):
            self.counters.odom_out_of_order += 1

    def process(self, stamp: float, points_sensor: np.ndarray,
                times: Optional[np.ndarray] = None) -> Optional[Update]:
        """Offer one cloud ``(N, 3)`` float32 (LiDAR frame) taken at ``stamp`` seconds;
        ``times`` ``(N,)`` absolute seconds of every point (de-skewed with ``node.deskew``).

        Returns:
            the :class:`Update` when the filter was updated, None when the cloud was gated
            (rate limit, no motion) or dropped (stale, no odometry, nothing valid); the
            reason is counted in :attr:`counters`.
        """
        t_start = time.perf_counter()
        with self._reset_lock:
            reason, self._pending_reset = self._pending_reset, None
        if reason is not None:
            self._reset(reason)
        self.counters.clouds += 1
        node = self.config.node
        if self._newest_cloud is not None and stamp <= self._newest_cloud:
            # A time jump shows in the odometry too (add_odometry resets); a cloud alone
            # stamped in the past is stale, so one bogus stamp cannot wipe the filter.
            self.counters.dropped_stale += 1
            return None
        odom = self.odometry.at(stamp, node.odom_tolerance_s, self._max_gap)
        if odom is None:
            if self.odometry.at(stamp, node.odom_tolerance_s) is None:
                self.counters.dropped_no_odom += 1
            else:
                self.counters.dropped_odom_gap += 1
            return None
        self._newest_cloud = stamp
        if not self._due(stamp, odom):
            return None
        try:
            if times is not None and node.deskew:
                points = self._sample_and_deskew(stamp, points_sensor, times, odom)
            else:
                points = preprocess(np.asarray(points_sensor, dtype=np.float32),
                                    self.config.preprocess, self.rng)
        except InputError as exc:
            self.counters.dropped_invalid += 1
            self.log.warning(f'cloud at {stamp:.3f} s skipped: {exc}')
            return None
        self._stamp = stamp
        if self._seed_pending:
            self._seed(stamp, points)
        t_model = time.perf_counter()
        mog = None if self.source is None else self.source.predict(points)
        model_ms = (time.perf_counter() - t_model) * 1e3
        test = self.filter.storey_test
        moves = test.moves if test is not None else 0
        estimate, n_eff = self._filter_step(stamp, odom, mog, points)
        if test is not None and test.moves > moves:
            self.counters.storey_moves += 1
            self.log.info(f'storey test at {stamp:.3f} s: the cloud moved to the storey at '
                          f'z {estimate.position[2]:.2f} m (filter.map_storey_test_*)')
        self._last_stamp, self._last_odom, self._force_update = stamp, odom, False
        self.counters.updates += 1
        # lost: no converged estimate, or a converged cloud the scans no longer fit (the map
        # term left out, filter.map_min_inliers)
        self._unconverged = self._unconverged + 1 if self.filter.lost(estimate) else 0
        retry = self.config.locate.seed_retry_updates
        if self.locator is not None and retry > 0 and self._unconverged >= retry:
            self._seed_pending = True
        sensor_pose = geometry.make_pose(estimate.position, estimate.quat)
        covariance = estimate.covariance
        refined, reason, refine_ms = self._refine(points, sensor_pose, estimate)
        if refined is not None:
            sensor_pose, covariance = refined.pose, refined.covariance
        return Update(
            stamp=stamp, estimate=estimate,
            pose=geometry.compose(sensor_pose, geometry.inverse(self.extrinsic)),
            covariance=shift_covariance(sensor_pose, covariance,
                                        geometry.inverse(self.extrinsic)[:3]),
            mog=mog, beta=float('nan') if mog is None else float(mog.beta),
            n_clusters=int(estimate.n_clusters),
            converged=bool(estimate.converged), n_eff=n_eff, model_latency_ms=model_ms,
            process_latency_ms=(time.perf_counter() - t_start) * 1e3,
            counters=dataclasses.replace(self.counters), refined=refined is not None,
            refine_reason=reason, refine_ms=refine_ms, odom=np.array(odom, dtype=np.float64))

    def _seed(self, stamp: float, points: np.ndarray) -> None:
        """Seed the filter from the single-scan search of ``points`` (``locator``); this
        update then weighs the seeded particles with the same scan, without a motion step
        (they stand for this scan's time). A search that fails leaves the particles."""
        self._seed_pending, self._unconverged = False, 0
        t0 = time.perf_counter()
        try:
            poses, weights = self.locator(points)
            self.filter.seed(poses, weights)
        except InputError as exc:
            self.counters.seed_failures += 1
            self.log.warning(f'single-scan search at {stamp:.3f} s failed: {exc}')
            return
        # no motion step into the seeded particles: they stand for this scan's time
        self._last_odom = None
        self.counters.seeds += 1
        best = poses[int(np.argmax(weights))]
        self.log.info(f'filter seeded at {stamp:.3f} s from {len(poses)} hypotheses of the '
                      f'single-scan search ({time.perf_counter() - t0:.1f} s; best at '
                      f'x {best[0]:.2f} y {best[1]:.2f} z {best[2]:.2f}, weight '
                      f'{float(np.max(weights)):.2f})')

    def _refine(self, points: np.ndarray, sensor_pose: np.ndarray, estimate: Estimate):
        """Scan-to-mesh registration of a converged estimate (``refine``): (the accepted
        :class:`~mesh_mcl_ros.refine.Registration` or None, the reason when None, ms)."""
        rc = self.config.refine
        if not rc.enabled or self.mesh_map is None:
            return None, 'off', 0.0
        if not estimate.converged:
            return None, 'not converged filter', 0.0
        from mesh_mcl_ros.refine import register

        t0 = time.perf_counter()
        reg = register(points, sensor_pose, self.mesh_map, rc)
        ms = (time.perf_counter() - t0) * 1e3
        if not reg.accepted:
            self.counters.refine_rejected += 1
            return None, reg.reason, ms
        self.counters.refined += 1
        if rc.recenter:
            from mesh_mcl_ros.refine import recenter

            recenter(self.filter.particles, sensor_pose, reg.pose, self.config.filter.dbscan_eps_m)
        return reg, '', ms

    def _sample_and_deskew(self, stamp: float, points_sensor: np.ndarray, times: np.ndarray,
                           odom: np.ndarray) -> np.ndarray:
        """:func:`~mesh_mcl_ros.lidar.preprocess` with de-skewing: the same range cut and
        random draw of ``preprocess.num_points`` points, then only those are de-skewed (a
        point's range does not depend on the frame it is expressed in, so the order does not
        change the result; it saves de-skewing the other ~60,000 points of a sweep)."""
        from mesh_mcl_ros.lidar.preprocess import sample_indices, valid_mask

        pts = np.asarray(points_sensor, dtype=np.float32)
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(times) != len(pts):
            raise InputError(f'{len(times)} point times for {len(pts)} points')
        pre = self.config.preprocess
        idx = sample_indices(np.flatnonzero(valid_mask(pts, pre)), pre, self.rng)
        return np.asarray(self.deskew(stamp, pts[idx], times[idx], odom), dtype=np.float32)

    def deskew(self, stamp: float, points: np.ndarray, times: np.ndarray,
               odom_at_stamp: np.ndarray) -> np.ndarray:
        """Points ``(N, 3)`` captured at ``times`` ``(N,)`` s, each in the LiDAR frame of its
        own capture time, moved into the LiDAR frame at ``stamp``:
        ``p' = S(stamp)^-1 S(t_i) p_i`` with ``S(t) = odom(t) * extrinsic`` from the buffered
        odometry, one pose per ``node.deskew_bins`` time bin. Returns the points unchanged
        (and counts ``deskew_skipped``) when the odometry does not cover the sweep."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(times) != len(points):
            raise InputError(f'{len(times)} point times for {len(points)} points')
        lo, hi = float(times.min()), float(times.max())
        if hi - lo < 1e-6 and abs(lo - stamp) < 1e-6:
            return points
        bins = max(1, int(self.config.node.deskew_bins))
        edges = np.linspace(lo, hi, bins + 1)
        centres = 0.5 * (edges[:-1] + edges[1:])
        poses = [self.odometry.at(float(t), self.config.node.odom_tolerance_s, self._max_gap)
                 for t in centres]
        if any(p is None for p in poses):
            self.counters.deskew_skipped += 1
            return points
        ref = geometry.compose(odom_at_stamp, self.extrinsic)
        rel = geometry.relative(ref, geometry.compose(np.array(poses), self.extrinsic))
        idx = np.clip(np.searchsorted(edges, times, side='right') - 1, 0, bins - 1)
        rot = geometry.rotation(rel).as_matrix()                        # (bins, 3, 3)
        pts = np.asarray(points, dtype=np.float64)
        out = np.einsum('nij,nj->ni', rot[idx], pts) + rel[idx, :3]
        self.counters.deskewed += 1
        return out.astype(np.float32)

    # ------------------------------------------------------------------ requests
    def reinitialize(self) -> None:
        """Global re-initialisation (nav2_amcl ``reinitialize_global_localization``); with a
        ``locator`` the next cloud seeds the filter."""
        self.filter.initialize()
        self._seed_pending = self.locator is not None
        self._last_stamp = self._last_odom = self._stamp = None
        self._force_update = True

    def set_initial_pose(self, pose_map_base: np.ndarray,
                         covariance: Optional[np.ndarray]) -> None:
        """Draw the particles around a base pose ``(7,)`` in the map frame with covariance
        ``(6, 6)`` (x, y, z m; roll, pitch, yaw rad; the ``initialpose`` topic; None: the
        ``filter.init_sigma_*`` std-devs).

        A pose from a 2-D tool (RViz's "2D Pose Estimate": z 0 with zero z variance) does not
        know its storey: with a mesh, the particles are then spread over every standable
        floor on the pose's vertical line, at the sensor height of the training poses
        (``poses.height_mean_m``) above it, with ``filter.init_sigma_z_m``; the scans pick
        the storey. The pose replaces a pending single-scan search (``locator``): the search
        runs again only if the filter stays lost for ``locate.seed_retry_updates``."""
        pose = np.asarray(pose_map_base, dtype=np.float64).reshape(7)
        # the user's pose replaces a pending (or retried) single-scan search
        self._seed_pending, self._unconverged = False, 0
        floors = self._floors_for_2d_pose(pose, covariance)
        if floors is not None:
            covariance = np.array(covariance, dtype=np.float64).reshape(6, 6)
            covariance[2, :] = covariance[:, 2] = 0.0
            covariance[2, 2] = self.config.filter.init_sigma_z_m ** 2
            pose = pose.copy()
            pose[2] = floors[0] + self.config.poses.height_mean_m - self.extrinsic[2]
        sensor = geometry.compose(pose, self.extrinsic)
        self.filter.set_pose(sensor, None if covariance is None else body_rotation_covariance(
            sensor, shift_covariance(pose, covariance, self.extrinsic[:3])))
        if floors is not None and len(floors) > 1:
            pick = self.filter.rng.integers(len(floors), size=len(self.filter.particles))
            self.filter.particles[:, 2] += floors[pick] - floors[0]
        self._last_stamp = self._last_odom = self._stamp = None
        self._force_update = True

    def _floors_for_2d_pose(self, pose: np.ndarray, covariance: Optional[np.ndarray]
                            ) -> Optional[np.ndarray]:
        """The floor heights (ascending) on the vertical line of a pose whose z is unknown
        (zero z variance, z 0), or None (z given, no mesh, or no floor there)."""
        if covariance is None or self.mesh_map is None or pose[2] != 0.0:
            return None
        if np.asarray(covariance, dtype=np.float64).reshape(6, 6)[2, 2] != 0.0:
            return None
        from mesh_mcl_ros.mesh.floors import floors_on_lines

        _, z = floors_on_lines(self.mesh_map, pose[None, :2], self.config.floors)
        return np.asarray(z, dtype=np.float64) if len(z) else None

    def request_nomotion_update(self) -> None:
        """Update at the next cloud regardless of motion and rate (nav2_amcl's service)."""
        self._force_update = True

    # ------------------------------------------------------------------ outputs
    def particle_poses(self) -> np.ndarray:
        """The particles as base poses in the map frame, ``(N, 7)``."""
        particles = np.array(self.filter.particles, dtype=np.float64)
        if self._identity_extrinsic:
            return particles
        return geometry.compose(particles, geometry.inverse(self.extrinsic))

    def rate_limited(self, stamp: float) -> bool:
        """True when a cloud at ``stamp`` (s) would be skipped by ``max_update_rate_hz`` now,
        counting an update in progress (read-only; the node asks it from its callback
        thread)."""
        rate = self.config.node.max_update_rate_hz
        known = [t for t in (self._last_stamp, self._stamp) if t is not None]
        return not self._force_update and bool(known) and rate > 0 \
            and stamp - max(known) < 1.0 / rate

    @property
    def current_stamp(self) -> Optional[float]:
        """Stamp (seconds) of the cloud being (or last) given to the observation source."""
        return self._stamp

    # ------------------------------------------------------------------ internals
    def _due(self, stamp: float, odom: np.ndarray) -> bool:
        """Gate: True when this cloud should update the filter (counts the skips)."""
        if self._force_update or self._last_stamp is None or self._last_odom is None:
            # (no odometry to compare with: after a seed whose update then failed)
            return True
        node = self.config.node
        elapsed = stamp - self._last_stamp
        if node.max_update_rate_hz > 0 and elapsed < 1.0 / node.max_update_rate_hz:
            self.counters.rate_limited += 1
            return False
        delta = geometry.relative(self._last_odom, odom)
        moved = np.linalg.norm(delta[:3]) >= node.update_min_d \
            or geometry.angle_between(geometry.IDENTITY[3:], delta[3:]) >= node.update_min_a
        still_due = node.nomotion_update_rate_hz > 0 \
            and elapsed >= 1.0 / node.nomotion_update_rate_hz
        if not (moved or still_due):
            self.counters.no_motion += 1
            return False
        return True

    def _filter_step(self, stamp: float, odom: np.ndarray, mog: MoG,
                     points: np.ndarray) -> tuple[Estimate, float]:
        """predict -> weigh (MoG, and the scan in the mesh in map mode) -> resample -> inject
        -> estimate (paper Sec. III-E) -> in map mode the storey test
        (``ParticleFilter.observe``)."""
        f = self.filter
        if self._last_odom is not None:
            # LiDAR motion: T_ls^-1 * (T_ob0^-1 T_ob1) * T_ls with T_ls the extrinsic.
            s0 = geometry.compose(self._last_odom, self.extrinsic)
            s1 = geometry.compose(odom, self.extrinsic)
            dt = min(stamp - self._last_stamp, self.config.node.max_predict_dt_s)
            f.predict(geometry.relative(s0, s1), dt)
        # the particles now stand for this cloud's time, whether or not the observation
        # below succeeds (an observation that raises must not have this motion applied again)
        self._last_stamp, self._last_odom = stamp, odom
        estimate = f.observe(mog, points)
        return estimate, float(f.n_eff)

    def _reset(self, reason: str) -> None:
        self.log.warning(f'{reason}: resetting the localizer (global re-initialisation)')
        self.counters.resets += 1
        self._newest_cloud = None
        self.reinitialize()


def model_file_settings_ignored(config: Config, trained: Config | None) -> list[str]:
    """``'key=value (the file: value)'`` for each ``heading.*`` / ``model.inference_*``
    setting changed from its default in ``config`` that a model file's config (``trained``)
    overrides: :class:`~mesh_mcl_ros.model.ObservationModel` reads them from the file, so
    such a change has no effect (``heading.verify`` is read from ``config``)."""
    if trained is None:
        return []
    default = Config()
    out = []
    pairs = [(f'heading.{k}', config.heading, trained.heading, default.heading)
             for k in dataclasses.asdict(config.heading) if k != 'verify']
    pairs += [(f'model.{k}', config.model, trained.model, default.model)
              for k in ('inference_precision', 'inference_threads')]
    for key, mine, theirs, base in pairs:
        name = key.split('.', 1)[1]
        value = getattr(mine, name)
        if value != getattr(base, name) and value != getattr(theirs, name):
            out.append(f'{key}={value!r} (the file: {getattr(theirs, name)!r})')
    return out


def load_building(config: Config) -> Any:
    """The :class:`~mesh_mcl_ros.mesh.Building` of ``node.mesh_file`` (a mesh / IFC file or a
    world name such as ``hall``)."""
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import load_building_mesh

    if not config.node.mesh_file:
        raise ConfigError('parameter node.mesh_file is empty; set it to the map mesh (PLY, OBJ, '
                          'IFC, ...) or a world name (hall, apartment, stairwell, site)')
    return Building.from_mesh(load_building_mesh(config.node.mesh_file, config.mesh), config)


def build_localizer(config: Config, rng: np.random.Generator | None = None, *,
                    source: ObservationSource | None = None,
                    init_sampler: InitSampler | None = None, building: Any = None,
                    log: Any = None) -> Localizer:
    """The core-object factory of the node and ``localize-bag``; injected objects win.

    Without injections it loads ``node.mesh_file`` into a Building (initial particles from its
    pose sampler, as the training poses; its mesh for the map likelihood of
    ``filter.map_likelihood``) and ``node.model_file`` as the observation model,
    checked against the mesh fingerprint; ``config.preprocess`` then becomes the model's own
    (the one it was trained with). ``rng`` defaults to ``default_rng(node.seed)``. With
    ``locate.seed_filter=map`` the building's mesh also gives the
    single-scan search that seeds the filter (:func:`make_locator`); an empty
    ``node.model_file`` (with ``auto`` or ``map``) runs without a model.
    """
    validate_config(config)
    rng = rng if rng is not None else np.random.default_rng(config.node.seed)
    seeding = config.locate.seed_filter
    model_free = source is None and not config.node.model_file \
        and seeding in ('auto', 'map')
    if seeding == 'auto':
        seeding = 'map' if model_free else 'off'
    if source is None or init_sampler is None or seeding != 'off':
        building = building if building is not None else load_building(config)
    if init_sampler is None:
        init_sampler = building.sampler.sample
    if source is None and not model_free:
        from mesh_mcl_ros.model import ObservationModel

        if not config.node.model_file:
            raise ConfigError('parameter node.model_file is empty; set it to an exported '
                              'model file (mesh-mcl export), or run without a model with '
                              'locate.seed_filter=auto or map')
        source = ObservationModel.load(config.node.model_file,
                                       mesh_fingerprint=building.mesh_map.fingerprints,
                                       mesh_map=(building.mesh_map if config.heading.verify
                                                 else None))
        # the model file carries the preprocessing it was trained with; use it
        trained = getattr(source, 'config', None)
        ignored = model_file_settings_ignored(config, trained)
        if ignored:
            (log or logging.getLogger(__name__)).warning(
                f'{", ".join(ignored)}: set here, but {config.node.model_file} carries its '
                'own value, which is used (the heading search and inference settings are part '
                'of the model file; heading.verify is the only one read here)')
        if trained is not None and trained.preprocess != config.preprocess:
            (log or logging.getLogger(__name__)).info(
                f'using the preprocessing of {config.node.model_file}: {trained.preprocess}')
            config.preprocess = dataclasses.replace(trained.preprocess)
    mesh_map = building.mesh_map if building is not None \
        and (config.filter.map_likelihood or config.refine.enabled) else None
    locator = None if seeding == 'off' else make_locator(config, building.mesh_map, rng)
    if model_free:
        (log or logging.getLogger(__name__)).info(
            'no node.model_file: localizing without a model (locate.seed_filter=map: the '
            'single-scan search seeds the filter, the map likelihood weighs it)')
    return Localizer(config, source, init_sampler, rng, log=log, mesh_map=mesh_map,
                     locator=locator)


def make_locator(config: Config, mesh_map: Any,
                 rng: np.random.Generator | None = None) -> Locator:
    """The ``locator`` of :class:`Localizer`: :func:`mesh_mcl_ros.locate.locate` of a scan in
    ``mesh_map`` (the whole floor, no model), its hypotheses as the filter's seed
    (:func:`mesh_mcl_ros.locate.seed_poses`). Each search draws its seed from ``rng``."""
    from mesh_mcl_ros.locate import locate, seed_poses

    rng = rng if rng is not None else np.random.default_rng(config.node.seed)

    def locator(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        result = locate(points, mesh_map, config, seed=int(rng.integers(2 ** 31)))
        return seed_poses(result, config)

    return locator


@dataclass
class CoreFactory:
    """Turns a Config into the node's :class:`Localizer` (see :func:`build_localizer`).

    Injected objects replace what would be loaded from ``node.mesh_file`` /
    ``node.model_file``, so the node runs without a trained model or a big mesh (tests, bench).
    """

    source: Optional[ObservationSource] = None
    init_sampler: Optional[InitSampler] = None
    building: Any = None
    rng: Optional[np.random.Generator] = None

    def __call__(self, config: Config, log: Any = None) -> Localizer:
        return build_localizer(config, self.rng, source=self.source,
                               init_sampler=self.init_sampler, building=self.building, log=log)
