"""``localize-bag``'s pipeline on a bag: accurate with an exact source, and deterministic."""

from __future__ import annotations

import numpy as np
import pytest
from test_localizer import cloud, EXTRINSIC, odom_of, OracleSource, small_config, \
    uniform_sampler, walk

from mesh_mcl_ros import geometry
from mesh_mcl_ros.commands.localize_bag import localize, score
from mesh_mcl_ros.errors import BagError
from mesh_mcl_ros.localizer import build_localizer
from mesh_mcl_ros.ros import bag_io, pointcloud2 as pc2

NS = 1_000_000_000


def write_walk_bag(path, fmt, rng, duration_s=20.0):
    stamps, base = walk(duration_s)
    odom = odom_of(base)
    with bag_io.BagWriter(path, fmt) as bag:
        for i, t in enumerate(stamps):
            t_ns = round(t * NS)
            bag.write_odometry('/odom', t_ns, 'odom', 'base_link', odom[i])
            bag.write_pose('/ground_truth', t_ns, 'map', base[i])
            if i % 5 == 0:
                pts = cloud(rng, 300)
                packed = pc2.pack_xt32(pts, np.full(len(pts), t), np.zeros(len(pts)))
                bag.write_cloud('/points', t_ns + 4_000_000, 'lidar', packed)
        # a malformed cloud is skipped, not fatal
        bad = pc2.pack_xt32(pts, np.full(len(pts), t), np.zeros(len(pts)))
        bad.data = bad.data[:10]
        bag.write_cloud('/points', round(stamps[-1] * NS) + 1, 'lidar', bad)
    return stamps, base


def _run(path, stamps, base, seed=0):
    src = OracleSource(stamps, geometry.compose(base, EXTRINSIC)[:, :3])
    loc = build_localizer(small_config(), np.random.default_rng(seed), source=src,
                          init_sampler=uniform_sampler)
    src.clock = lambda: loc.current_stamp
    return localize(path, loc)


@pytest.mark.parametrize('fmt', ['mcap', 'ros1'])
def test_localize_bag_tracks_the_ground_truth(fmt, tmp_path, rng):
    path = tmp_path / ('walk.bag' if fmt == 'ros1' else 'walk')
    stamps, base = write_walk_bag(path, fmt, rng)
    result = _run(path, stamps, base)
    assert result.clouds_rejected == 1 and result.counters.clouds == 200
    assert 15 <= len(result.stamps) <= 21            # ~1 Hz (max_update_rate_hz)
    assert result.frames == {'odom': 'odom', 'base': 'base_link', 'lidar': 'lidar'}
    gt_t, gt_p = bag_io.read_poses(path, '/ground_truth')
    metrics = score(result, gt_t, gt_p, [4.0, 2.0, 1.0, 0.5])
    assert metrics['recall@1'] >= 0.7 and metrics['final_error_m'] < 0.5
    assert 0.0 <= metrics['median_yaw_error_deg'] <= metrics['p90_yaw_error_deg'] <= 180.0
    assert metrics['scored'] == len(result.stamps) and result.converged[-1]


def test_localize_bag_is_deterministic(tmp_path, rng):
    path = tmp_path / 'walk'
    stamps, base = write_walk_bag(path, 'mcap', rng, duration_s=6.0)
    a, b = _run(path, stamps, base), _run(path, stamps, base)
    np.testing.assert_array_equal(a.poses, b.poses)
    c = _run(path, stamps, base, seed=1)
    assert not np.array_equal(a.poses, c.poses)


def test_localize_bag_needs_its_topics(tmp_path, rng):
    path = tmp_path / 'walk'
    stamps, base = write_walk_bag(path, 'mcap', rng, duration_s=1.0)
    src = OracleSource(stamps, base[:, :3], clock=lambda: 0.0)
    loc = build_localizer(small_config(), np.random.default_rng(0), source=src,
                          init_sampler=uniform_sampler)
    with pytest.raises(BagError, match='--points-topic'):
        localize(path, loc, points_topic='/hesai/pandar')
    # a topic of another type named as the odometry: said, with the topics that would do
    with pytest.raises(BagError, match=r"must name an odometry topic .*\['/odom'\]"):
        localize(path, loc, odom_topic='/points')
    # a ROS 2 bag folder without its metadata.yaml: a BagError, not rosbags' own
    loose = tmp_path / 'loose'
    loose.mkdir()
    (loose / 'part.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='cannot open bag'):
        with bag_io.BagReader(loose):
            pass


def test_a_cloud_waits_for_the_odometry_logged_after_it(tmp_path, rng):
    """LiDAR / IMU odometry is logged after the scan it used (here 0.15 s late, within
    node.odom_tolerance_s): each cloud is processed once odometry reaching its stamp has
    been read, not with the odometry of 0.15 s before."""
    stamps, base = walk(6.0)
    odom = odom_of(base)
    path = tmp_path / 'late'
    with bag_io.BagWriter(path, 'mcap') as bag:
        for i, t in enumerate(stamps):
            t_ns = round(t * NS)
            bag.write_odometry('/odom', t_ns, 'odom', 'base_link', odom[i],
                               log_time_ns=t_ns + 150_000_000)
            if i % 5 == 0:
                pts = cloud(rng, 300)
                bag.write_cloud('/points', t_ns, 'lidar',
                                pc2.pack_xt32(pts, np.full(len(pts), t), np.zeros(len(pts))))
    src = OracleSource(stamps, geometry.compose(base, EXTRINSIC)[:, :3])
    loc = build_localizer(small_config(), np.random.default_rng(0), source=src,
                          init_sampler=uniform_sampler)
    src.clock = lambda: loc.current_stamp
    covered = []
    process = loc.process

    def spy(t, points, times=None):
        covered.append(loc.odometry.newest_stamp >= t)
        return process(t, points, times)

    loc.process = spy
    result = localize(path, loc)
    assert len(covered) >= 10 and all(covered[:-1])     # the last: the bag ended first
    assert result.counters.dropped_no_odom == 0


def test_estimates_in_a_ground_truth_gap_are_not_scored():
    """Sparse ground truth (here 0-4 s, then nothing until 9 s, given out of order): the
    estimates between are not scored against a straight line the robot did not walk; the
    estimates themselves follow the true, bent path, so scoring them would show errors."""
    from mesh_mcl_ros.commands.localize_bag import BagRun
    from mesh_mcl_ros.errors import InputError
    from mesh_mcl_ros.localizer import Counters

    def path(t):        # out along x for 5 s, then along y
        return np.stack([np.minimum(t, 5.0), np.maximum(t - 5.0, 0.0), np.zeros_like(t)], 1)

    gt_t = np.concatenate([np.arange(0.0, 4.01, 0.5), np.arange(9.0, 10.01, 0.5)])[::-1]
    gt_p = geometry.make_pose(path(gt_t), geometry.quat_from_yaw(np.zeros(len(gt_t))))
    t = np.arange(0.0, 10.01, 1.0)
    run = BagRun(t, geometry.make_pose(path(t), geometry.quat_from_yaw(np.zeros(len(t)))),
                 np.ones(len(t), bool), np.zeros(len(t)), Counters())
    kept = score(run, gt_t, gt_p, [1.0], max_gap_s=1.0)
    assert (kept['scored'], kept['unscored_gap']) == (7, 4)       # 0-4 s and 9-10 s
    assert kept['recall@1'] == 1.0
    every = score(run, gt_t, gt_p, [1.0])                          # no limit: the chord
    assert every['scored'] == 11 and every['recall@1'] < 1.0
    with pytest.raises(InputError, match='gt_max_gap_s'):
        score(BagRun(t[5:8], run.poses[5:8], run.converged[5:8], run.model_latency_ms[5:8],
                     Counters()), gt_t, gt_p, [1.0], max_gap_s=1.0)
