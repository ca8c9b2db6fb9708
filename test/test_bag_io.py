"""Bags in all three formats read back with the messages and stamps that were written."""

from __future__ import annotations

import numpy as np
import pytest

from mesh_mcl_ros import geometry
from mesh_mcl_ros.errors import BagError
from mesh_mcl_ros.ros import bag_io, pointcloud2 as pc2
from mesh_mcl_ros.ros.readers import odometry_from_msg, pose_stamped_from_msg, stamp_ns

T0 = 1_650_000_000_000_000_000  # ns, a Hilti-2022-like epoch
TOPICS = bag_io.Topics()


def _bag_path(tmp_path, fmt):
    return tmp_path / ('walk.bag' if fmt == 'ros1' else f'walk_{fmt}')


def write_sample_bag(path, fmt, rng, n_clouds=3, n_odom=12):
    """A tiny bag; returns what was written, for comparison."""
    written = {'clouds': [], 'odom': [], 'gt': []}
    with bag_io.BagWriter(path, fmt) as bag:
        for i in range(n_odom):
            t = T0 + i * 20_000_001
            pose = geometry.make_pose(rng.normal(size=3), geometry.quat_from_yaw(0.1 * i))
            bag.write_odometry(TOPICS.odom, t, 'odom', 'base_link', pose,
                               twist=np.arange(6.0))
            written['odom'].append((t, pose))
            bag.write_pose(TOPICS.ground_truth, t, 'map', pose + [1, 0, 0, 0, 0, 0, 0])
            written['gt'].append((t, pose + [1, 0, 0, 0, 0, 0, 0]))
            if i % 4 == 0:
                pts = rng.normal(size=(200 + i, 3)).astype(np.float32)
                times = t / 1e9 + np.linspace(0, 0.1, len(pts))
                cloud = pc2.pack_xt32(pts, times, np.arange(len(pts)) % 32)
                bag.write_cloud(TOPICS.points, t + 7, 'hesai_lidar', cloud)
                written['clouds'].append((t + 7, pts, times))
        bag.write_tf(TOPICS.tf, T0, [('base_link', 'hesai_lidar', geometry.IDENTITY)])
    return written


@pytest.mark.parametrize('fmt', bag_io.FORMATS)
def test_bag_round_trip(fmt, tmp_path, rng):
    path = _bag_path(tmp_path, fmt)
    written = write_sample_bag(path, fmt, rng)
    assert bag_io.format_of(path) == fmt
    with bag_io.BagReader(path) as bag:
        assert bag.topics == {TOPICS.points: bag_io.POINTCLOUD2, TOPICS.odom: bag_io.ODOMETRY,
                              TOPICS.ground_truth: bag_io.POSE_STAMPED,
                              TOPICS.tf: bag_io.TF_MESSAGE}
        assert bag.count(TOPICS.points) == 3 and bag.count(TOPICS.odom) == 12
        clouds = list(bag.messages([TOPICS.points]))
        assert [m.log_time_ns for m in clouds] == [c[0] for c in written['clouds']]
        for m, (t, pts, times) in zip(clouds, written['clouds']):
            msg = m.msg
            assert stamp_ns(msg.header.stamp) == t and msg.header.frame_id == 'hesai_lidar'
            np.testing.assert_array_equal(pc2.read_xyz(msg), pts)
            np.testing.assert_array_equal(pc2.read_points(msg)['timestamp'], times)
        odom = [odometry_from_msg(m.msg) for m in bag.messages([TOPICS.odom])]
        for (t_s, pose, frame, child), (t, want) in zip(odom, written['odom']):
            assert abs(t_s - t / 1e9) < 1e-6 and frame == 'odom' and child == 'base_link'
            np.testing.assert_allclose(pose, want, atol=1e-12)
        stamps = [stamp_ns(m.msg.header.stamp) for m in bag.messages([TOPICS.odom])]
        assert stamps == [t for t, _ in written['odom']]
        tf = next(bag.messages([TOPICS.tf])).msg
        assert tf.transforms[0].child_frame_id == 'hesai_lidar'
        assert np.isclose(tf.transforms[0].transform.rotation.w, 1.0)
        # log-time order across topics
        times = [m.log_time_ns for m in bag.messages()]
        assert times == sorted(times) and len(times) == 3 + 12 + 12 + 1
    stamps, poses = bag_io.read_poses(path, TOPICS.ground_truth)
    np.testing.assert_allclose(stamps * 1e9, [t for t, _ in written['gt']], atol=1e3)
    np.testing.assert_allclose(poses, [p for _, p in written['gt']], atol=1e-12)


@pytest.mark.parametrize('fmt', bag_io.FORMATS)
def test_cdr_bytes_are_rclpy_messages(fmt, tmp_path, rng):
    """What replay publishes: rclpy deserializes the bytes into identical messages."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    path = _bag_path(tmp_path, fmt)
    written = write_sample_bag(path, fmt, rng, n_clouds=1, n_odom=2)
    with bag_io.BagReader(path) as bag:
        cloud = next(bag.messages([TOPICS.points]))
        msg = deserialize_message(cloud.cdr(), PointCloud2)
        np.testing.assert_array_equal(pc2.read_xyz(msg), written['clouds'][0][1])
        assert stamp_ns(msg.header.stamp) == written['clouds'][0][0]
        odom = deserialize_message(next(bag.messages([TOPICS.odom])).cdr(), Odometry)
        assert list(odom.twist.twist.linear.__slots__)  # a real rclpy message
        assert odom.twist.twist.angular.z == 5.0
        np.testing.assert_allclose(pose_stamped_from_msg(odom)[1], written['odom'][0][1])


def test_writer_refuses_existing_path_and_unknown_format(tmp_path):
    (tmp_path / 'exists.bag').write_bytes(b'')
    with pytest.raises(BagError, match='exists'):
        with bag_io.BagWriter(tmp_path / 'exists.bag', 'ros1'):
            pass
    with pytest.raises(BagError, match='format'):
        bag_io.BagWriter(tmp_path / 'x', 'zip')
    with pytest.raises(BagError, match='does not exist'):
        bag_io.BagReader(tmp_path / 'missing.bag')


def test_read_poses_refuses_wrong_topic(tmp_path, rng):
    path = _bag_path(tmp_path, 'mcap')
    write_sample_bag(path, 'mcap', rng, n_odom=1)
    with pytest.raises(BagError, match='no topic'):
        bag_io.read_poses(path, '/nope')
    with pytest.raises(BagError, match='expected one of'):
        bag_io.read_poses(path, TOPICS.points)


@pytest.mark.parametrize('fmt', ['mcap', 'ros1'])
def test_bags_of_one_sensor_each_are_read_as_one(fmt, tmp_path, rng):
    """GrandTour ships each sensor in its own bag: the clouds in one, the odometry in
    another; read together, their messages interleave in log-time order as from one bag."""
    suffix = '.bag' if fmt == 'ros1' else ''
    one, clouds, odom = (tmp_path / f'{n}{suffix}' for n in ('one', 'clouds', 'odom'))
    written = write_sample_bag(one, fmt, rng)
    with bag_io.BagWriter(clouds, fmt) as bag:
        for t, pts, times in written['clouds']:
            bag.write_cloud(TOPICS.points, t, 'hesai_lidar',
                            pc2.pack_xt32(pts, times, np.arange(len(pts)) % 32))
    with bag_io.BagWriter(odom, fmt) as bag:
        for t, pose in written['odom']:
            bag.write_odometry(TOPICS.odom, t, 'odom', 'base_link', pose, twist=np.arange(6.0))
    with bag_io.BagReader([clouds, odom]) as bag:
        assert set(bag.topics) == {TOPICS.points, TOPICS.odom}
        order = [(m.topic, m.log_time_ns) for m in bag.messages()]
    with bag_io.BagReader(one) as bag:
        want = [(m.topic, m.log_time_ns) for m in bag.messages([TOPICS.points, TOPICS.odom])]
    assert order == want and len(order) == 3 + 12
    other_fmt = 'mcap' if fmt == 'ros1' else 'ros1'
    other = tmp_path / ('other.bag' if other_fmt == 'ros1' else 'other')
    write_sample_bag(other, other_fmt, rng, n_clouds=1, n_odom=1)
    with pytest.raises(BagError, match='mix ROS 1 and ROS 2'):
        bag_io.BagReader([one, other])
