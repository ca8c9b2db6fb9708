"""Query sequences: walks through the as-built building, scanned in it.

The paper evaluates on real recordings, scored at about 1 Hz, with odometry approximated by
"the ground-truth translation and rotation between two evaluation steps" plus zero-mean
Gaussian noise (Sec. III-E). Here the recordings are simulated, so the sim-to-real gap has to be
made on purpose: the scans come from the *as-built* variant of the mesh (``worlds.as_built``)
with a sensor model that differs from training (``eval.query_*``: larger range and direction
noise, more dropout, a raised mounting height, another azimuth resolution).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import logging

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config, NoiseConfig, SensorConfig
from mesh_mcl_ros.errors import ConfigError

log = logging.getLogger(__name__)

#: Odometry models accepted by ``eval.odometry``.
ODOMETRY_MODES = ('noisy_gt', 'drift')


@dataclass
class QuerySequence:
    """One evaluation trajectory with its scans and odometry.

    ``truth`` (T, 7): sensor poses in the map frame (ground truth); ``stamps`` (T,) seconds;
    ``scans`` (T, P, 3) float32, sensor frame, preprocessed; ``deltas`` (T, 7): odometry
    increment from step t-1 to t in the frame of step t-1 (``deltas[0]`` is the identity);
    ``dt`` (T,) seconds since the previous step (``dt[0] = 0``).
    """

    truth: np.ndarray
    stamps: np.ndarray
    scans: np.ndarray
    deltas: np.ndarray
    dt: np.ndarray

    def __len__(self) -> int:
        return len(self.truth)


def query_sensor(cfg: Config) -> tuple[SensorConfig, NoiseConfig]:
    """Sensor and noise configs of the query scans (the deliberate sim-to-real gap)."""
    ev = cfg.eval
    sensor = dataclasses.replace(cfg.sensor, sim_azimuth_steps=ev.query_azimuth_steps)
    noise = dataclasses.replace(
        cfg.noise,
        range_sigma_m=cfg.noise.range_sigma_m * ev.query_range_sigma_factor,
        direction_sigma_deg=cfg.noise.direction_sigma_deg * ev.query_direction_sigma_factor,
        dropout_prob=ev.query_dropout_prob)
    return sensor, noise


def noisy_odometry(truth: np.ndarray, stamps: np.ndarray, cfg: Config,
                   rng: np.random.Generator) -> np.ndarray:
    """Ground-truth increments plus zero-mean Gaussian noise (paper Sec. III-E).

    truth (T, 7) map-frame poses, stamps (T,) s -> deltas (T, 7) with ``deltas[0]`` identity.
    The noise sigma follows the filter's motion law (``motion.*``: it grows with the size of
    the increment and with the elapsed time) scaled by ``eval.odom_noise_scale``.
    """
    m, scale = cfg.motion, cfg.eval.odom_noise_scale
    deltas = np.tile(geometry.IDENTITY, (len(truth), 1))
    for t in range(1, len(truth)):
        d = geometry.relative(truth[t - 1], truth[t])
        dt = float(stamps[t] - stamps[t - 1])
        trans = float(np.linalg.norm(d[:3]))
        rot = float(geometry.rotation(d).magnitude())
        sig_t = scale * (m.trans_per_m * trans + m.trans_per_s * dt)
        sig_r = scale * (m.rot_per_rad * rot + m.rot_per_s * dt)
        noise_t = rng.normal(0.0, sig_t, 3) * np.array([1.0, 1.0, m.z_factor])
        noise_yaw = Rotation.from_rotvec([0.0, 0.0, rng.normal(0.0, sig_r)])
        quat = (noise_yaw * geometry.rotation(d)).as_quat()
        deltas[t] = geometry.make_pose(d[:3] + noise_t, quat)
    return deltas


def drift_odometry(traj, rng: np.random.Generator) -> np.ndarray:
    """Increments of ``trajectories.odometry_with_drift(traj)``: (T, 7), ``[0]`` identity."""
    from mesh_mcl_ros.trajectories import odometry_with_drift

    odom = odometry_with_drift(traj, rng).poses
    deltas = np.tile(geometry.IDENTITY, (len(odom), 1))
    deltas[1:] = geometry.relative(odom[:-1], odom[1:])
    return deltas


def make_query_sequences(query_building, cfg: Config, rng: np.random.Generator,
                         num: int | None = None, steps: int | None = None,
                         scan_map=None, progress: bool = True) -> list[QuerySequence]:
    """``num`` walks through ``query_building`` (the as-built variant), scanned in it.

    query_building: ``mesh.Building`` of the as-built mesh; walks are planned on its
    navigation graph, so they go round the clutter and the closed doors a robot on site meets
    (a walk planned on the map would run through them). Ground truth is in the map frame
    (``worlds.as_built`` keeps the frame). scan_map: ``mesh.MeshMap`` to ray-cast in instead
    (default: ``query_building.mesh_map``). ``num`` / ``steps`` default to
    ``eval.num_trajectories`` / ``eval.steps_per_trajectory``; steps are ``1 / eval.rate_hz``
    seconds apart; the sensor rides ``poses.height_mean_m + eval.query_height_offset_m``
    above the floor. Returns one :class:`QuerySequence` per walk.
    """
    from mesh_mcl_ros.lidar import LidarSimulator, get_pattern
    from mesh_mcl_ros.trajectories import generate_walk, NavGraph, Trajectory

    ev = cfg.eval
    num = ev.num_trajectories if num is None else num
    steps = ev.steps_per_trajectory if steps is None else steps
    if num < 1 or steps < 1:
        raise ConfigError(f'need at least one trajectory and one step (got {num} x {steps}); '
                          'raise eval.num_trajectories / eval.steps_per_trajectory')
    if ev.odometry not in ODOMETRY_MODES:
        raise ConfigError(f'eval.odometry={ev.odometry!r}; use one of {ODOMETRY_MODES}')
    sensor, noise = query_sensor(cfg)
    scan_map = query_building.mesh_map if scan_map is None else scan_map
    sim = LidarSimulator(scan_map, get_pattern(sensor, full=False), noise)
    graph = NavGraph.from_building(query_building)
    height = cfg.poses.height_mean_m + ev.query_height_offset_m
    sequences = []
    bar = tqdm(total=num * steps, desc='query scans', unit='scan', disable=not progress)
    for _ in range(num):
        walk = generate_walk(query_building, duration_s=(steps - 1) / ev.rate_hz,
                             rate_hz=ev.rate_hz, rng=rng, height_m=height, graph=graph)
        if len(walk) < steps:
            raise ConfigError(f'the walk generator returned {len(walk)} poses for {steps} '
                              'steps; lower eval.steps_per_trajectory')
        poses, stamps = walk.poses[:steps], walk.stamps[:steps]
        scans = np.empty((steps, cfg.preprocess.num_points, 3), np.float32)
        for t in range(steps):
            scans[t] = sim.scan(poses[t], rng, cfg.preprocess)
            bar.update()
        if ev.odometry == 'noisy_gt':
            deltas = noisy_odometry(poses, stamps, cfg, rng)
        else:
            deltas = drift_odometry(Trajectory(stamps=stamps, poses=poses), rng)
        dt = np.concatenate([[0.0], np.diff(stamps)])
        sequences.append(QuerySequence(poses, stamps, scans, deltas, dt))
    bar.close()
    log.info('%d query sequences x %d steps simulated in the as-built mesh (query noise: %s)',
             num, steps, noise)
    return sequences


def storey_of(positions: np.ndarray, floor_heights: np.ndarray, height_m: float) -> np.ndarray:
    """(M,) index into ``floor_heights`` (storey floor z, m) of sensor positions (M, 3): the
    storey whose floor z is nearest to the sensor z minus its mounting height ``height_m``."""
    heights = np.asarray(floor_heights, float).reshape(-1)
    ground = np.asarray(positions, float).reshape(-1, 3)[:, 2] - height_m
    return np.argmin(np.abs(ground[:, None] - heights[None, :]), axis=1)


def storeys(building) -> np.ndarray:
    """(S,) storey floor heights of a ``mesh.Building``, metres (its lowest floor point when
    no storey stands out)."""
    heights = np.asarray(building.floor_heights(), float).reshape(-1)
    return heights if len(heights) else np.array([float(building.floor_points[:, 2].min())])
