"""Hundreds of malformed / adversarial messages: the node stays alive and keeps working.

Messages are generated hypothesis-style from a seeded RNG: wrong sizes, missing or renamed
fields, NaN / Inf, absurd dimensions, big-endian, float64, padding, bogus datatypes, counts and
offsets, random bytes, stamps at zero or far in the future; plus bad odometry and initialpose.
"""

from __future__ import annotations

import array

from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from test_localizer import walk
from test_ros_node import (cloud_msg, Driver, make_node, odom_msg, ros_context,
                           small_overrides)

from mesh_mcl_ros.ros import conversions, pointcloud2 as pc2

N_MESSAGES = 240
KINDS = (
    'valid', 'float64', 'padded', 'big_endian', 'organised', 'flag_flip', 'truncated',
    'extra_data', 'missing_field', 'renamed', 'all_nan', 'some_nan', 'huge_dims', 'zero_width',
    'zero_height', 'step_zero', 'step_huge', 'row_step', 'bad_datatype', 'int_xyz',
    'offset_overflow', 'count_zero', 'count_huge', 'duplicate_fields', 'no_fields',
    'random_bytes', 'far_points', 'one_point', 'zero_stamp', 'future_stamp',
)


def adversarial_cloud(kind: str, rng: np.random.Generator, stamp_s: float) -> PointCloud2:
    n = int(rng.integers(1, 300))
    xyz = rng.uniform(-15, 15, (n, 3))
    if kind in ('float64', 'big_endian', 'organised', 'padded'):
        f = '<f8' if kind == 'float64' or rng.random() < 0.5 else '<f4'
        rec = np.zeros(n * 2, dtype=[('x', f), ('y', f), ('z', f), ('w', '<u2')])
        for i, a in enumerate('xyz'):
            rec[a] = np.concatenate([xyz[:, i], xyz[:, i]])
        packed = pc2.pack_structured(
            rec, height=2 if kind == 'organised' else 1, bigendian=kind == 'big_endian',
            point_step=rec.dtype.itemsize + 13 if kind == 'padded' else None)
        return pc2.to_msg(packed, round(stamp_s * 1e9), 'lidar')
    msg = cloud_msg(stamp_s, xyz.astype(np.float32))
    data = bytes(msg.data)
    if kind == 'flag_flip':
        msg.is_bigendian = True
    elif kind == 'truncated':
        msg.data = array.array('B', data[:int(rng.integers(0, len(data)))])
    elif kind == 'extra_data':
        msg.data = array.array('B', data + bytes(int(rng.integers(1, 100))))
    elif kind == 'missing_field':
        drop = str(rng.choice(['x', 'y', 'z']))
        msg.fields = [f for f in msg.fields if f.name != drop]
    elif kind == 'renamed':
        msg.fields[int(rng.integers(0, 3))].name = 'X'
    elif kind in ('all_nan', 'some_nan'):
        pts = xyz.astype(np.float32)
        pts[rng.random(n) < (1.0 if kind == 'all_nan' else 0.3)] = np.nan
        pts[0, 2] = np.inf if kind == 'some_nan' else np.nan
        msg = cloud_msg(stamp_s, pts)
    elif kind == 'huge_dims':
        msg.width = int(rng.integers(2 ** 20, 2 ** 32))
        msg.height = int(rng.integers(1, 2 ** 16))
    elif kind == 'zero_width':
        msg.width = 0
    elif kind == 'zero_height':
        msg.height = 0
    elif kind == 'step_zero':
        msg.point_step = 0
    elif kind == 'step_huge':
        msg.point_step = int(rng.integers(2 ** 12, 2 ** 32))
    elif kind == 'row_step':
        msg.row_step = int(rng.integers(0, msg.row_step))
    elif kind == 'bad_datatype':
        msg.fields[int(rng.integers(0, 3))].datatype = int(rng.choice([0, 9, 200, 255]))
    elif kind == 'int_xyz':
        msg.fields[0].datatype = int(rng.choice([PointField.INT32, PointField.UINT8]))
    elif kind == 'offset_overflow':
        msg.fields[int(rng.integers(0, 3))].offset = int(rng.integers(45, 2 ** 32))
    elif kind == 'count_zero':
        msg.fields[int(rng.integers(0, 3))].count = 0
    elif kind == 'count_huge':
        msg.fields[int(rng.integers(0, 3))].count = int(rng.integers(2, 2 ** 32))
    elif kind == 'duplicate_fields':
        msg.fields = list(msg.fields) + [PointField(name='x', offset=40, datatype=7, count=1)]
    elif kind == 'no_fields':
        msg.fields = []
    elif kind == 'random_bytes':
        msg.point_step = int(rng.integers(1, 64))
        msg.width = int(rng.integers(1, 100))
        msg.row_step = msg.point_step * msg.width
        msg.data = array.array('B', rng.bytes(int(rng.integers(0, 3000))))
    elif kind == 'far_points':
        msg = cloud_msg(stamp_s, (xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
                                  * 500.0).astype(np.float32))
    elif kind == 'one_point':
        msg = cloud_msg(stamp_s, np.array([[3.0, 1.0, 0.5]], np.float32))
    elif kind == 'zero_stamp':
        msg.header.stamp = conversions.stamp_msg(0)
    elif kind == 'future_stamp':
        msg.header.stamp = conversions.stamp_msg(2 ** 62)
    return msg


def _expect_rejected(msg: PointCloud2) -> bool:
    try:
        pc2.read_xyz(msg)
    except pc2.PointCloudError:
        return True
    return False


def test_node_survives_adversarial_input():
    rng = np.random.default_rng(2024)
    stamps, base = walk(12.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(
            **{'node.max_update_rate_hz': 0.0, 'node.update_min_d': 0.0}))
        drv = Driver(ctx, node)
        try:
            kinds = rng.choice(KINDS, size=N_MESSAGES)
            assert len(set(kinds)) == len(KINDS)
            expected_rejected = 0
            for k, kind in enumerate(kinds):
                t = stamps[2 * k]
                drv.odom_pub.publish(odom_msg(t, base[2 * k]))
                msg = adversarial_cloud(str(kind), rng, t + 0.004)
                expected_rejected += _expect_rejected(msg)
                seen = node.counters.clouds_received
                drv.points_pub.publish(msg)
                assert drv.spin_until(lambda: node.counters.clouds_received > seen), kind
            # odometry and initial poses that must be refused
            bad = odom_msg(stamps[-1], base[-1])
            bad.pose.pose.orientation.w = float('nan')
            drv.odom_pub.publish(bad)
            ip = PoseWithCovarianceStamped()
            ip.header.frame_id = 'somewhere_else'
            drv.initialpose_pub.publish(ip)
            assert drv.spin_until(lambda: node.counters.odom_rejected == 1
                                  and node.counters.initialpose_rejected == 1)
            assert node.counters.clouds_received == N_MESSAGES
            assert node.counters.clouds_rejected == expected_rejected > 100
            assert node._worker.is_alive() and ctx.ok()
            assert node.localizer.counters.resets == 0      # bogus stamps wipe nothing
            # still answers a service call and still publishes
            drv.call(drv.nomotion)
            t = stamps[-1] + 200.0
            poses_before = len(drv.poses)
            for dt in (0.0, 0.02, 0.04):
                drv.odom_pub.publish(odom_msg(t + dt, base[0]))
            assert drv.spin_until(lambda: node.localizer.odometry.newest_stamp >= t + 0.03)
            drv.points_pub.publish(cloud_msg(t + 0.03, rng.uniform(-10, 10, (300, 3))
                                             .astype(np.float32)))
            want = round((t + 0.03) * 1e9)
            assert drv.spin_until(lambda: any(conversions.stamp_ns(m.header.stamp) == want
                                              for m in drv.poses[poses_before:]), 10.0)
            # the diagnostics published after that update report the rejections
            assert drv.spin_until(lambda: conversions.diagnostics_values(
                drv.diagnostics[-1]).get('clouds_rejected') == str(expected_rejected))
        finally:
            drv.close()


def test_node_says_why_clouds_without_odometry_are_dropped(capfd):
    rng = np.random.default_rng(5)
    stamps, base = walk(4.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides())
        drv = Driver(ctx, node)
        try:
            for k in range(3):
                drv.odom_pub.publish(odom_msg(stamps[k], base[k]))
            assert drv.spin_until(lambda: node.localizer.odometry.newest_stamp is not None
                                  and node.localizer.odometry.newest_stamp >= stamps[2])
            late = stamps[2] + 1000.0          # another clock: no odometry covers it
            drv.points_pub.publish(cloud_msg(late, rng.uniform(-10, 10, (300, 3))
                                             .astype(np.float32)))
            assert drv.spin_until(lambda: node.localizer.counters.dropped_no_odom == 1)
        finally:
            drv.close()
    err = capfd.readouterr().err
    assert 'dropped for want of odometry' in err and f'{late:.3f}' in err
    assert f'{stamps[0]:.3f} .. {stamps[2]:.3f}' in err
