"""Bag replay through rclpy: stamps intact, remapping, /clock, time window, bounded stop."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from test_bag_io import TOPICS, write_sample_bag
from test_ros_node import DOMAIN_ID, ros_context

from mesh_mcl_ros.errors import BagError
from mesh_mcl_ros.ros import pointcloud2 as pc2
from mesh_mcl_ros.ros.readers import stamp_ns
from mesh_mcl_ros.ros.replay import main, parse_remap, play, ReplayOptions


def _replay(path, options, n_expected, stop_after=None):
    """Play ``path`` in a thread; a listener spins until everything arrived (bounded)."""
    got = {'points': [], 'odom': [], 'gt': [], 'clock': []}
    with ros_context() as ctx:
        listener = rclpy.create_node('listener', context=ctx)
        depth = QoSProfile(depth=100)
        listener.create_subscription(PointCloud2, '/remapped_points', got['points'].append,
                                     depth)
        listener.create_subscription(Odometry, TOPICS.odom, got['odom'].append, depth)
        listener.create_subscription(PoseStamped, TOPICS.ground_truth, got['gt'].append, depth)
        listener.create_subscription(Clock, '/clock', got['clock'].append, depth)
        player = rclpy.create_node('player', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(listener)
        result = {'seen': 0}

        def stop():
            return stop_after is not None and result['seen'] >= stop_after

        def run():
            result['stats'] = play(player, str(path), options, should_stop=stop)

        thread = threading.Thread(target=run)
        thread.start()
        for _ in range(2000):  # <= 10 s
            executor.spin_once(timeout_sec=0.005)
            result['seen'] = len(got['points']) + len(got['odom']) + len(got['gt'])
            if not thread.is_alive() and result['seen'] >= n_expected:
                break
        thread.join(timeout=10.0)
        assert not thread.is_alive()
        for _ in range(50):  # late deliveries
            executor.spin_once(timeout_sec=0.005)
        executor.shutdown(timeout_sec=1.0)
        listener.destroy_node()
        player.destroy_node()
    return got, result['stats']


@pytest.mark.parametrize('fmt', ['mcap', 'ros1'])
def test_replay_keeps_stamps_remaps_and_publishes_clock(fmt, tmp_path, rng):
    path = tmp_path / ('b.bag' if fmt == 'ros1' else 'b')
    written = write_sample_bag(path, fmt, rng)
    options = ReplayOptions(remap={TOPICS.points: '/remapped_points'}, rate=5.0, clock=True,
                            wait_for_subscribers_s=5.0)
    got, stats = _replay(path, options, n_expected=3 + 12 + 12)
    assert stats.published == {TOPICS.points: 3, TOPICS.odom: 12, TOPICS.ground_truth: 12}
    assert TOPICS.tf in stats.skipped_topics      # tf2_msgs is not installed here
    assert [stamp_ns(m.header.stamp) for m in got['points']] == \
        [t for t, _, _ in written['clouds']]
    for m, (_, pts, _) in zip(got['points'], written['clouds']):
        np.testing.assert_array_equal(pc2.read_xyz(m), pts)
    assert [stamp_ns(m.header.stamp) for m in got['odom']] == [t for t, _ in written['odom']]
    assert [stamp_ns(m.header.stamp) for m in got['gt']] == [t for t, _ in written['gt']]
    clock = [stamp_ns(c.clock) for c in got['clock']]
    assert clock == sorted(clock) and clock[-1] == written['odom'][-1][0]
    assert stats.clock_msgs >= 27 and not stats.interrupted


def test_replay_window_and_stop(tmp_path, rng):
    path = tmp_path / 'w'
    written = write_sample_bag(path, 'mcap', rng)
    t0 = written['odom'][0][0]
    options = ReplayOptions(remap={TOPICS.points: '/remapped_points'}, rate=10.0,
                            start_offset_s=0.1, duration_s=0.05, wait_for_subscribers_s=5.0)
    want = [t for t, _ in written['odom'] if t0 + 0.1e9 <= t < t0 + 0.15e9]
    got, stats = _replay(path, options, n_expected=2 * len(want))
    assert [stamp_ns(m.header.stamp) for m in got['odom']] == want and len(want) == 3
    assert not got['clock']
    # a stop request ends the playback early
    slow = ReplayOptions(remap={TOPICS.points: '/remapped_points'}, rate=0.01,
                         wait_for_subscribers_s=5.0)
    _, stats = _replay(path, slow, n_expected=1, stop_after=1)
    assert stats.interrupted and sum(stats.published.values()) < 5


def test_replay_main_and_bad_arguments(tmp_path, rng, monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))
    path = tmp_path / 'm.bag'
    write_sample_bag(path, 'ros1', rng)
    assert main(['replay', str(path), '--rate', '50', '--remap', '/points:=/p']) == 0
    assert main(['replay', str(tmp_path / 'missing.bag')]) == 1
    with pytest.raises(BagError, match='/old:=/new'):
        parse_remap(['/points=/p'])


def test_replay_executable_stops_cleanly_on_ctrl_c(tmp_path, rng):
    path = tmp_path / 'c'
    write_sample_bag(path, 'mcap', rng)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID))
    proc = subprocess.Popen([sys.executable, '-m', 'mesh_mcl_ros.ros.replay', str(path),
                             '--rate', '0.001', '--clock'], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        time.sleep(3.0)
        assert proc.poll() is None                  # still playing (a 1000x slow-down)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10.0) == 0
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5.0)


def test_a_topic_that_cannot_be_converted_is_dropped_not_fatal(tmp_path, rng, monkeypatch):
    """A ROS 1 type whose fields differ in ROS 2 (CameraInfo's D/K/R/P) fails to re-encode:
    that topic is reported and dropped, everything else is replayed."""
    from mesh_mcl_ros.ros import bag_io

    path = tmp_path / 'b.bag'
    write_sample_bag(path, 'ros1', rng)
    real = bag_io.BagMessage.cdr

    def cdr(self):
        if self.topic == TOPICS.ground_truth:
            raise AttributeError("'PoseStamped' object has no attribute 'd'")
        return real(self)

    monkeypatch.setattr(bag_io.BagMessage, 'cdr', cdr)
    options = ReplayOptions(remap={TOPICS.points: '/remapped_points'}, rate=5.0,
                            wait_for_subscribers_s=5.0)
    got, stats = _replay(path, options, n_expected=3 + 12)
    assert stats.published[TOPICS.points] == 3 and stats.published[TOPICS.odom] == 12
    assert stats.published[TOPICS.ground_truth] == 0 and not got['gt']
    assert 'cannot convert' in stats.skipped_topics[TOPICS.ground_truth]
