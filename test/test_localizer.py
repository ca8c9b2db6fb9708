"""The ROS-free online pipeline: interpolation, gating, time jumps, stale clouds, extrinsic.

The observation source is an exact synthetic one defined here (no trained model): a MoG
centred on the ground truth at the nearest trajectory stamp, plus decoys. The node tests
import these helpers.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.localizer import (build_localizer, interpolate_pose, Localizer, OdometryBuffer,
                                    shift_covariance, validate_config)
from mesh_mcl_ros.model.mog import MoG

#: base -> lidar: 0.2 m forward, 0.4 m up, yawed 90 deg (exercises the extrinsic).
EXTRINSIC = geometry.make_pose([0.2, 0.0, 0.4], geometry.quat_from_yaw(np.pi / 2))
#: odom -> map offset: odometry starts elsewhere and rotated (only deltas may be used).
T_ODOM_MAP = geometry.make_pose([3.0, -2.0, 0.0], geometry.quat_from_yaw(0.7))
AREA = 20.0         # particles start uniform in [0, AREA]^2
DECOYS = np.array([[16.0, 16.0, 0.7], [3.0, 17.0, 0.7]])


class OracleSource:
    """MoG with a component at the ground-truth LiDAR position of the nearest stamp
    (weight 0.6, sigma 0.3 m) and two decoys; ``clock()`` gives the stamp being processed."""

    def __init__(self, stamps: np.ndarray, sensor_positions: np.ndarray, clock=None,
                 beta: float = 0.9) -> None:
        self.stamps = np.asarray(stamps, float)
        self.positions = np.asarray(sensor_positions, float)
        self.clock = clock
        self.beta = beta
        self.calls = 0

    def predict(self, points: np.ndarray) -> MoG:
        assert points.ndim == 2 and points.shape[1] == 3 and points.dtype == np.float32
        self.calls += 1
        i = int(np.argmin(np.abs(self.stamps - self.clock())))
        means = np.vstack([self.positions[i], DECOYS])
        return MoG(means, np.full((3, 2), 0.3), [0.6, 0.2, 0.2], self.beta)


def walk(duration_s: float, rate_hz: float = 50.0, still: bool = False):
    """Stamps ``(T,)`` and base poses ``(T, 7)`` in the map: a gentle S-curve at ~0.5 m/s."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    if still:
        x, y = np.full_like(t, 6.0), np.full_like(t, 9.0)
    else:
        x, y = 4.0 + 0.5 * t, 10.0 + 2.0 * np.sin(0.15 * t)
    yaw = np.arctan2(np.gradient(y), np.gradient(x)) if not still else np.full_like(t, 0.3)
    poses = geometry.make_pose(np.stack([x, y, np.full_like(t, 0.3)], 1),
                               geometry.quat_from_yaw(yaw))
    return t + 100.0, poses


def odom_of(base_map: np.ndarray) -> np.ndarray:
    """Odometry ``odom -> base`` for base poses in the map."""
    return geometry.compose(T_ODOM_MAP, base_map)


def uniform_sampler(n: int, rng: np.random.Generator) -> np.ndarray:
    pos = np.column_stack([rng.uniform(0, AREA, n), rng.uniform(0, AREA, n), np.full(n, 0.7)])
    return geometry.make_pose(pos, geometry.quat_from_yaw(rng.uniform(-np.pi, np.pi, n)))


def small_config(**node) -> Config:
    cfg = Config()
    cfg.filter.num_particles = 400
    cfg.filter.dbscan_min_samples = 40
    cfg.preprocess.num_points = 128
    cfg.node.lidar_extrinsic = [float(v) for v in EXTRINSIC]
    for k, v in node.items():
        cfg.set(f'node.{k}', v)
    return cfg


def cloud(rng: np.random.Generator, n: int = 500) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2, 10, (n, 1))).astype(
        np.float32)


def make(cfg: Config, stamps, base_map, seed: int = 0):
    sensor = geometry.compose(base_map, EXTRINSIC)[:, :3]
    src = OracleSource(stamps, sensor)
    loc = build_localizer(cfg, np.random.default_rng(seed), source=src,
                          init_sampler=uniform_sampler)
    src.clock = lambda: loc.current_stamp
    return loc, src


def feed(loc: Localizer, stamps, base_map, rng, cloud_every: int = 5, start: int = 0,
         stop: int | None = None):
    """Odometry at every stamp, a cloud every ``cloud_every`` (10 Hz at 50 Hz odometry)."""
    updates = []
    odom = odom_of(base_map)
    for i in range(start, len(stamps) if stop is None else stop):
        loc.add_odometry(stamps[i], odom[i])
        if i % cloud_every == 0:
            up = loc.process(stamps[i] + 0.004, cloud(rng))  # between two odometry samples
            if up is not None:
                updates.append((i, up))
    return updates


# ---------------------------------------------------------------------------------- tests
def test_odometry_buffer_interpolates_and_bounds():
    buf = OdometryBuffer(max_age_s=10.0)
    p0 = geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(0.0))
    p1 = geometry.make_pose([2, 0, 1], geometry.quat_from_yaw(np.pi / 2))
    assert buf.add(1.0, p0) and buf.add(2.0, p1)
    assert not buf.add(1.5, p0)            # not newer: ignored
    mid = buf.at(1.25, tolerance_s=0.1)
    np.testing.assert_allclose(mid[:3], [0.5, 0.0, 0.25])
    assert np.isclose(geometry.yaw_of(mid[3:]), np.pi / 8)
    assert buf.at(0.9, 0.1) is None                      # before the buffer
    np.testing.assert_allclose(buf.at(2.05, 0.1), p1)    # within tolerance: newest
    assert buf.at(2.2, 0.1) is None                      # beyond it
    np.testing.assert_allclose(interpolate_pose(p0, p1, 1.0), p1, atol=1e-12)
    for k in range(30):                                  # old samples are trimmed
        buf.add(3.0 + k, p0)
    assert len(buf) <= 12 and buf.at(2.5, 0.1) is None


def test_no_pose_is_made_up_across_a_gap_in_the_odometry(rng):
    """``node.odom_max_gap_s``: a stamp strictly inside a longer gap between two odometry
    samples has no pose (the buffer) and its cloud is dropped as ``dropped_odom_gap``, not as
    having no odometry; a stamp on a sample is covered; the first cloud after the gap updates
    with the odometry's own motion across it, and 0 switches the limit off."""
    buf = OdometryBuffer(max_age_s=10.0)
    p0 = geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(0.0))
    p1 = geometry.make_pose([3, 0, 0], geometry.quat_from_yaw(np.pi / 2))
    buf.add(1.0, p0)
    buf.add(4.0, p1)
    assert buf.at(2.0, 0.1, max_gap_s=1.0) is None
    np.testing.assert_allclose(buf.at(1.0, 0.1, max_gap_s=1.0), p0)
    np.testing.assert_allclose(buf.at(4.0, 0.1, max_gap_s=1.0), p1)
    np.testing.assert_allclose(buf.at(2.0, 0.1)[:3], [1.0, 0.0, 0.0])    # no limit

    stamps, base = walk(8.0)
    odom = odom_of(base)
    t = stamps - stamps[0]
    lost = (t > 2.9) & (t < 4.1)                            # 1.2 s of odometry lost
    clouds = stamps[::5] + 0.004                                  # 10 Hz, between samples
    kept = stamps[~lost]
    before, after = kept[kept < stamps[0] + 3.0][-1], kept[kept > stamps[0] + 4.0][0]
    inside = int(np.sum((clouds > before) & (clouds < after)))
    assert after - before > 1.0 and inside >= 11
    for limit, gap_drops in ((1.0, inside), (0.0, 0)):
        loc, _ = make(small_config(max_update_rate_hz=10.0, odom_max_gap_s=limit), stamps,
                      base)
        for i in np.flatnonzero(~lost):       # as a bag replay has it: odometry first
            loc.add_odometry(stamps[i], odom[i])
        updates = [loc.process(c, cloud(rng)) for c in clouds]
        c = loc.counters
        assert c.dropped_odom_gap == gap_drops and c.dropped == gap_drops
        if limit > 0:       # the first cloud after the gap updates, moved by the odometry
            k = int(np.argmax(clouds > after))
            assert updates[k] is not None
            np.testing.assert_allclose(updates[k].pose[:2], base[5 * k, :2], atol=0.3)
    with pytest.raises(ConfigError, match='odom_max_gap_s'):
        make(small_config(odom_max_gap_s=-1.0), stamps, base)


def test_converges_and_applies_extrinsic(rng):
    stamps, base = walk(30.0)
    loc, src = make(small_config(max_update_rate_hz=2.0), stamps, base)
    updates = feed(loc, stamps, base, rng)
    assert 50 <= len(updates) <= 61 and src.calls == len(updates)
    late = [(i, u) for i, u in updates if stamps[i] > stamps[0] + 15.0]
    errors = [np.linalg.norm(u.pose[:3] - base[i, :3]) for i, u in late]
    assert np.median(errors) < 0.3 and max(errors) < 1.0
    yaw_err = [abs(np.angle(np.exp(1j * (geometry.yaw_of(u.pose[3:]) -
                                         geometry.yaw_of(base[i, 3:]))))) for i, u in late]
    assert np.median(yaw_err) < 0.25
    last = updates[-1][1]
    assert last.converged and last.n_clusters >= 1 and np.isclose(last.beta, 0.9)
    assert 0 < last.n_eff <= 400 and last.model_latency_ms >= 0
    assert last.covariance.shape == (6, 6) and np.all(np.linalg.eigvalsh(last.covariance) > -1e-9)
    # the LiDAR estimate is the base estimate moved by the extrinsic
    np.testing.assert_allclose(geometry.compose(last.pose, EXTRINSIC)[:3],
                               last.estimate.position, atol=1e-9)
    # particles are reported as base poses
    assert np.linalg.norm(np.median(loc.particle_poses()[:, :3], 0) - base[-1, :3]) < 1.0


def test_rate_limit_and_motion_gating(rng):
    stamps, base = walk(4.0)
    loc, _ = make(small_config(max_update_rate_hz=1.0), stamps, base)
    updates = feed(loc, stamps, base, rng)
    assert [round(stamps[i] - stamps[0], 2) for i, _ in updates] == [0.0, 1.0, 2.0, 3.0]
    c = loc.counters
    assert c.updates == 4 and c.clouds == 40 and c.rate_limited == 36 and c.dropped == 0
    # standing still: only the nomotion rate triggers updates
    stamps, base = walk(6.0, still=True)
    loc, _ = make(small_config(max_update_rate_hz=1.0, nomotion_update_rate_hz=0.5),
                  stamps, base)
    assert [round(stamps[i] - stamps[0], 2) for i, _ in feed(loc, stamps, base, rng)] == \
        [0.0, 2.0, 4.0]
    # nav2_amcl behaviour: no updates without motion, except on request
    loc, _ = make(small_config(nomotion_update_rate_hz=0.0), stamps, base)
    assert len(feed(loc, stamps, base, rng, stop=150)) == 1
    assert loc.counters.no_motion > 0
    loc.request_nomotion_update()
    got = feed(loc, stamps, base, rng, start=150, stop=160)
    assert len(got) == 1 and got[0][0] == 150


def test_motion_threshold_triggers_update(rng):
    stamps, base = walk(10.0, still=True)
    base = base.copy()
    base[:, 0] += 0.05 * (stamps - stamps[0])            # creeping at 5 cm/s
    loc, _ = make(small_config(max_update_rate_hz=10.0, nomotion_update_rate_hz=0.0,
                               update_min_d=0.2, update_min_a=10.0), stamps, base)
    gaps = np.diff([stamps[i] for i, _ in feed(loc, stamps, base, rng)])
    np.testing.assert_allclose(gaps, 4.0, atol=0.11)     # every 0.2 m


def test_time_jump_backwards_resets(rng, caplog):
    stamps, base = walk(20.0)
    loc, src = make(small_config(max_update_rate_hz=2.0), stamps, base)
    feed(loc, stamps, base, rng, stop=500)
    assert np.std(loc.particle_poses()[:, 0]) < 1.0      # converged
    with caplog.at_level(logging.WARNING):
        # the bag loops: odometry and clouds restart 10 s earlier
        jumped = stamps - 10.0
        src.stamps = jumped
        loc.add_odometry(jumped[0], odom_of(base)[0])
        assert loc.process(jumped[0] + 0.004, cloud(rng)) is not None
    assert loc.counters.resets == 1 and 'time jumped back' in caplog.text
    assert np.std(loc.particle_poses()[:, 0]) > 3.0      # re-initialised globally
    ups = feed(loc, jumped, base, rng, start=1, stop=400)
    assert loc.counters.resets == 1 and len(ups) > 5
    assert np.linalg.norm(ups[-1][1].pose[:3] - base[ups[-1][0], :3]) < 1.0


def test_cloud_stamped_in_the_past_alone_is_stale_not_a_reset(rng):
    stamps, base = walk(6.0)
    loc, _ = make(small_config(), stamps, base)
    feed(loc, stamps, base, rng)
    assert loc.process(stamps[0] - 5.0, cloud(rng)) is None   # e.g. one bogus stamp
    assert loc.counters.resets == 0 and loc.counters.dropped_stale == 1
    assert np.std(loc.particle_poses()[:, 0]) < 1.0           # the filter is untouched


def test_stale_and_uncovered_clouds_are_dropped(rng):
    stamps, base = walk(3.0)
    loc, _ = make(small_config(), stamps, base)
    assert loc.process(stamps[0], cloud(rng)) is None          # no odometry yet
    assert loc.counters.dropped_no_odom == 1
    odom = odom_of(base)
    for i in range(100):
        loc.add_odometry(stamps[i], odom[i])
    assert loc.process(stamps[50], cloud(rng)) is not None
    assert loc.process(stamps[49], cloud(rng)) is None         # older than the newest
    assert loc.process(stamps[50], cloud(rng)) is None         # not newer
    assert loc.counters.dropped_stale == 2
    assert loc.process(stamps[99] + 0.5, cloud(rng)) is None   # beyond odom_tolerance_s
    assert loc.counters.dropped_no_odom == 2
    loc.request_nomotion_update()
    far = np.full((50, 3), 100.0, np.float32)                  # nothing within 0.5-20 m
    assert loc.process(stamps[99], far) is None
    assert loc.counters.dropped_invalid == 1 and loc.counters.dropped == 5


def test_set_initial_pose_and_reinitialize(rng):
    stamps, base = walk(2.0)
    loc, _ = make(small_config(), stamps, base)
    target = geometry.make_pose([5.0, 6.0, 0.3], geometry.quat_from_yaw(1.0))
    cov = np.diag([0.04, 0.04, 0.0001, 0.0001, 0.0001, 0.01])
    loc.set_initial_pose(target, cov)
    poses = loc.particle_poses()
    np.testing.assert_allclose(poses[:, :3].mean(0), target[:3], atol=0.05)
    np.testing.assert_allclose(poses[:, :2].std(0), 0.2, atol=0.03)
    assert abs(np.median(geometry.yaw_of(poses[:, 3:])) - 1.0) < 0.03
    loc.reinitialize()
    assert np.ptp(loc.particle_poses()[:, 0]) > 15.0


def test_a_2d_pose_estimate_is_spread_over_the_storeys_of_its_line():
    """RViz's 2D Pose Estimate sends z 0 with zero z variance: with a mesh the particles go
    to both storeys of the two-storey test building at the training poses' sensor height,
    half on each; a pose with a z variance keeps its z."""
    from meshes import PITCH, two_storeys

    class NoSource:
        def predict(self, points):
            raise AssertionError('not called')

    cfg = Config()
    cfg.set('filter.num_particles', 400)
    loc = Localizer(cfg, NoSource(), lambda n, r: np.tile(geometry.IDENTITY, (n, 1)),
                    np.random.default_rng(0), mesh_map=two_storeys())
    clicked = geometry.make_pose([-3.0, 1.0, 0.0], geometry.quat_from_yaw(0.4))
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = 0.25
    cov[5, 5] = 0.07
    loc.set_initial_pose(clicked, cov)
    z = loc.particle_poses()[:, 2]
    h = cfg.poses.height_mean_m
    low, high = np.abs(z - h) < 0.4, np.abs(z - (PITCH + h)) < 0.4
    assert np.all(low | high) and 0.35 < low.mean() < 0.65
    assert 0.05 < z[low].std() < 0.2                         # filter.init_sigma_z_m
    cov[2, 2] = 0.01
    loc.set_initial_pose(clicked, cov)
    assert abs(float(np.median(loc.particle_poses()[:, 2]))) < 0.05


def test_shift_covariance_lever_arm():
    pose = geometry.make_pose([0, 0, 0], geometry.quat_from_yaw(0.0))
    cov = np.diag([0.0, 0.0, 0.0, 0.0, 0.0, 0.01])           # yaw only, 0.1 rad
    out = shift_covariance(pose, cov, np.array([2.0, 0.0, 0.0]))
    assert np.isclose(out[1, 1], 0.04)                         # 2 m lever x 0.1 rad
    assert np.isclose(out[0, 0], 0.0) and np.isclose(out[5, 5], 0.01)


@pytest.mark.parametrize('name,value', [
    ('node.update_min_d', -1.0), ('node.max_update_rate_hz', -2.0),
    ('node.lidar_extrinsic', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]),
    ('node.lidar_extrinsic', [0.0, 0.0, 0.0, 1.0]), ('filter.num_particles', 0),
    ('node.time_jump_threshold_s', 0.0), ('node.global_frame_id', ''),
    ('heading.verify_temperature', 0.0), ('heading.verify_tau_m', -0.1),
])
def test_invalid_config_names_the_parameter(name, value):
    cfg = small_config()
    cfg.set(name, value)
    with pytest.raises(ConfigError, match=name.replace('.', r'\.')):
        validate_config(cfg)


def test_rate_limited_tells_gated_from_due(rng):
    stamps, base = walk(3.0)
    loc, _ = make(small_config(max_update_rate_hz=1.0), stamps, base)
    feed(loc, stamps, base, rng, stop=10)               # one update at stamps[0] + 0.004
    assert loc.rate_limited(stamps[0] + 0.5) and not loc.rate_limited(stamps[0] + 1.1)
    loc.request_nomotion_update()
    assert not loc.rate_limited(stamps[0] + 0.5)


def test_long_gap_does_not_scatter_the_particles(rng):
    """Standing still for 10 minutes between updates (nav2 mode): the time-driven motion
    noise is capped (node.max_predict_dt_s), so the filter keeps its pose."""
    stamps, base = walk(20.0)
    loc, src = make(small_config(max_update_rate_hz=2.0, nomotion_update_rate_hz=0.0),
                    stamps, base)
    feed(loc, stamps, base, rng, stop=600)
    later = stamps + 600.0
    src.stamps = np.concatenate([stamps[:600], later[600:]])
    ups = feed(loc, later, base, rng, start=600, stop=610)
    assert len(ups) == 1
    assert np.std(loc.particle_poses()[:, 0]) < 2.0
    assert np.linalg.norm(ups[0][1].pose[:3] - base[ups[0][0], :3]) < 1.0


def test_an_initial_yaw_spread_turns_about_the_map_vertical_with_a_tilted_lidar():
    """``initialpose``'s covariance is about the map axes (ROS): with the LiDAR pitched 90 deg
    on the base, RViz's yaw-only spread must stay a spread of the heading, about the map's
    z, not become roll or pitch of the particles."""
    from scipy.spatial.transform import Rotation

    class NoSource:
        def predict(self, points):
            raise AssertionError('not called')

    cfg = Config()
    cfg.set('filter.num_particles', 2000)
    tilt = Rotation.from_euler('y', 90, degrees=True).as_quat()
    cfg.node.lidar_extrinsic = [0.1, 0.0, 0.5, *map(float, tilt)]
    loc = Localizer(cfg, NoSource(), lambda n, r: np.tile(geometry.IDENTITY, (n, 1)),
                    np.random.default_rng(0))
    base = geometry.make_pose([2.0, 3.0, 0.0], geometry.quat_from_yaw(0.5))
    loc.set_initial_pose(base, np.diag([1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 0.04]))
    poses = loc.particle_poses()                 # base poses in the map
    turn = (geometry.rotation(poses) * geometry.rotation(base).inv()).as_rotvec()
    np.testing.assert_allclose(turn[:, 2].std(), 0.2, atol=0.02)     # the yaw spread ...
    assert np.abs(turn[:, :2]).max() < 1e-3                          # ... and nothing else


def _stand_still_one_second(extrinsic, trans_per_s: float, rot_per_s: float) -> dict:
    """A 4000-particle localizer on a LiDAR mounted at ``extrinsic``, initialised exactly
    on a base pose and predicted for 1 s of standing still, with x-y noise ``trans_per_s``
    and yaw noise ``rot_per_s`` only: ``{'base' | 'lidar': (base poses, LiDAR poses)}``,
    the noise drawn about the base (the default) or about the LiDAR (frame left out)."""
    class NoSource:
        def predict(self, points):
            raise AssertionError('not called')

    cfg = Config()
    cfg.set('filter.num_particles', 4000)
    for key, value in (('trans_per_m', 0.0), ('trans_per_s', trans_per_s),
                       ('rot_per_rad', 0.0), ('rot_per_s', rot_per_s), ('z_factor', 0.0),
                       ('rp_factor', 0.0)):
        cfg.set(f'motion.{key}', value)
    cfg.node.lidar_extrinsic = [float(v) for v in extrinsic]
    out = {}
    for frame in ('base', 'lidar'):
        loc = Localizer(cfg, NoSource(), lambda n, r: np.tile(geometry.IDENTITY, (n, 1)),
                        np.random.default_rng(0))
        if frame == 'lidar':
            loc.filter.motion_frame = None
        loc.set_initial_pose(STILL_BASE, np.diag([1e-12] * 6))
        loc.filter.predict(geometry.IDENTITY, 1.0)
        out[frame] = (loc.particle_poses(), loc.filter.particles.copy())
    return out


STILL_BASE = geometry.make_pose([2.0, 3.0, 0.0], geometry.quat_from_yaw(0.5))


def test_a_tilted_mounts_motion_noise_is_about_the_robots_axes():
    """Particles are LiDAR poses; with a LiDAR pitched 30 degrees on its base the motion
    noise is drawn about the base's axes (``ParticleFilter.motion_frame``): yaw noise
    stays yaw of the robot and x-y noise stays horizontal. About the LiDAR's own axes
    (the frame left out) half of the yaw spread would become roll and pitch of the robot
    and its x-y noise height."""
    from scipy.spatial.transform import Rotation

    tilt = Rotation.from_euler('y', 30, degrees=True).as_quat()
    spreads = {}
    for frame, (poses, _) in _stand_still_one_second([0.1, 0.0, 0.5, *tilt], 0.1,
                                                     0.1).items():
        turn = (geometry.rotation(poses) * geometry.rotation(STILL_BASE).inv()).as_rotvec()
        spreads[frame] = (turn.std(axis=0), poses[:, :3].std(axis=0))
    (rot, pos) = spreads['base']
    np.testing.assert_allclose(rot[2], 0.1, rtol=0.05)                 # the yaw spread ...
    assert rot[:2].max() < 1e-5 and pos[2] < 1e-5                      # ... and no tilt, height
    np.testing.assert_allclose(pos[:2], 0.1, rtol=0.1)
    (rot, pos) = spreads['lidar']
    assert rot[:2].max() > 0.03 and pos[2] > 0.03                      # the leak it prevents


def test_a_turn_swings_a_lidar_mounted_ahead_of_the_base_on_its_lever_arm():
    """Motion noise is drawn about the base's origin: with yaw noise only and a LiDAR 0.5 m
    ahead of the base, the base stays where it stands (its heading spreads) and the LiDAR
    swings on the lever arm. About the LiDAR's origin (the frame left out) the LiDAR would
    turn on the spot and the base swing 0.5 m x 0.1 rad = 5 cm around it."""
    runs = _stand_still_one_second([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0], 0.0, 0.1)
    base, lidar = runs['base']
    np.testing.assert_allclose(geometry.yaw_of(base[:, 3:]).std(), 0.1, rtol=0.05)
    assert base[:, :3].std(axis=0).max() < 1e-5                       # the base stands still
    np.testing.assert_allclose(np.hypot(*lidar[:, :2].std(axis=0)), 0.05, rtol=0.1)  # swings
    base, lidar = runs['lidar']
    np.testing.assert_allclose(np.hypot(*base[:, :2].std(axis=0)), 0.05, rtol=0.1)
    assert lidar[:, :3].std(axis=0).max() < 1e-5


def test_settings_a_model_file_overrides_are_named():
    """``heading.*`` and ``model.inference_*`` come from the model file: a node setting
    changed from its default that the file overrides is reported, one left at its default
    or equal to the file's is not."""
    from mesh_mcl_ros.localizer import model_file_settings_ignored

    trained = Config()
    node = Config()
    assert model_file_settings_ignored(node, trained) == []
    node.heading.yaw_sigma_deg = 4.0
    node.model.inference_threads = trained.model.inference_threads + 1
    node.heading.verify = not node.heading.verify          # read from the node: not listed
    assert model_file_settings_ignored(node, trained) == [
        'heading.yaw_sigma_deg=4.0 (the file: 10.0)',
        f'model.inference_threads={trained.model.inference_threads + 1} (the file: '
        f'{trained.model.inference_threads!r})']
    trained.heading.yaw_sigma_deg = 4.0                     # the file has it already
    assert [k.split('=')[0] for k in model_file_settings_ignored(node, trained)] == [
        'model.inference_threads']
    assert model_file_settings_ignored(node, None) == []
