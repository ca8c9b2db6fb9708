"""Core objects <-> ROS messages at the node's boundary."""

from __future__ import annotations

from geometry_msgs.msg import PoseArray
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker

from mesh_mcl_ros import geometry
from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.ros import conversions as conv


@pytest.mark.parametrize('n', [0, 1, 3, 1000])
@pytest.mark.parametrize('frame', ['', 'm', 'map', 'mapp', 'a_longer_frame_id'])
def test_particles_cdr_equals_the_rclpy_message(n, frame, rng):
    poses = rng.normal(size=(n, 7))
    stamp = 1_650_000_123_456_789_012
    raw = conv.particles_to_cdr(poses, stamp, frame)
    want = conv.particles_to_msg(poses, stamp, frame)
    assert len(raw) == len(serialize_message(want))
    got = deserialize_message(raw, PoseArray)
    assert got == want and len(got.poses) == n
    if n:
        assert got.poses[-1].orientation.w == poses[-1, 6]


def test_estimate_message_carries_pose_stamp_and_full_covariance(rng):
    pose = geometry.make_pose([1.0, -2.0, 0.5], geometry.quat_from_yaw(0.3))
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    msg = conv.estimate_to_msg(pose, cov, 1_000_000_007, 'map')
    assert msg.header.frame_id == 'map' and conv.stamp_ns(msg.header.stamp) == 1_000_000_007
    np.testing.assert_allclose(conv.pose_from_msg(msg.pose.pose), pose)
    np.testing.assert_allclose(conv.covariance_from_msg(msg.pose.covariance), cov)


def test_mog_markers_show_means_sigmas_and_weights():
    mog = MoG([[1, 2, 3], [4, 5, 6]], [[0.5, 0.2], [1.0, 0.4]], [0.75, 0.25], beta=0.6)
    markers = conv.mog_to_markers(mog, 5, 'map').markers
    assert markers[0].action == Marker.DELETEALL and len(markers) == 5
    spheres = [m for m in markers if m.ns == conv.MARKER_NS_SPHERES]
    labels = [m for m in markers if m.ns == conv.MARKER_NS_LABELS]
    assert [m.pose.position.y for m in spheres] == [2.0, 5.0]
    assert spheres[1].scale.x == 2.0 and spheres[1].scale.z == pytest.approx(0.8)
    assert spheres[0].color.a == 1.0 and spheres[1].color.a < 0.5
    assert labels[0].text == 'w=0.75 beta=0.60'


def test_readers_refuse_non_finite_input():
    msg = conv.particles_to_msg(np.array([[0, 0, 0, 0, 0, 0, 1.0]]), 0, 'map').poses[0]
    msg.orientation.w = 0.0
    with pytest.raises(InputError, match='zero quaternion'):
        conv.pose_from_msg(msg)
    with pytest.raises(InputError, match='36 finite'):
        conv.covariance_from_msg([float('nan')] * 36)
    values = conv.diagnostics_values(conv.diagnostics_to_msg(
        'n', 'h', False, 'not converged', {'converged': False, 'beta': 0.123456}, 0))
    assert values == {'converged': 'false', 'beta': '0.1235'}


def test_map_to_odom_composes_back_to_the_estimate():
    """map -> odom -> base must give the estimate: map_to_odom * odom_base == map_base, and
    the message carries it with the frames and the stamp asked for."""
    rng = np.random.default_rng(4)

    def random_pose():
        q = rng.normal(size=4)
        return np.concatenate([rng.uniform(-5, 5, 3), q / np.linalg.norm(q)])

    map_base, odom_base = random_pose(), random_pose()
    m_o = geometry.map_to_odom(map_base, odom_base)
    back = geometry.compose(m_o, odom_base)
    np.testing.assert_allclose(back[:3], map_base[:3], atol=1e-9)
    assert abs(abs(float(np.dot(back[3:], map_base[3:]))) - 1.0) < 1e-9
    msg = conv.map_to_odom_msg(map_base, odom_base, 1_500_000_000, 'map', 'odom')
    assert (msg.header.frame_id, msg.child_frame_id) == ('map', 'odom')
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_000)
    t = msg.transform.translation
    np.testing.assert_allclose([t.x, t.y, t.z], m_o[:3])
