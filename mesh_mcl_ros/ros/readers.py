"""Duck-typed readers of ROS messages -> numpy (no ROS import).

They accept rclpy messages and the message objects ``rosbags`` deserializes alike, validate
their input and raise :class:`~mesh_mcl_ros.errors.InputError`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mesh_mcl_ros.errors import InputError

NS_PER_S = 1_000_000_000


# ------------------------------------------------------------------------------ time
def stamp_ns(stamp: Any) -> int:
    """Integer nanoseconds of a ``Time`` (``sec`` + ``nanosec``; ROS 1 objects alike)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def stamp_s(stamp: Any) -> float:
    """Seconds (float) of a ``Time``."""
    return stamp_ns(stamp) / NS_PER_S


# ------------------------------------------------------------------------------ poses
def pose_from_msg(pose: Any) -> np.ndarray:
    """``geometry_msgs/Pose`` -> ``(7,)`` [x y z qx qy qz qw], quaternion normalised.

    Raises:
        InputError: non-finite values or a zero quaternion.
    """
    p, q = pose.position, pose.orientation
    arr = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=np.float64)
    norm = np.linalg.norm(arr[3:])
    if not np.all(np.isfinite(arr)) or norm < 1e-9:
        raise InputError(f'pose {arr.tolist()} is not finite or has a zero quaternion')
    arr[3:] /= norm
    return arr


def covariance_from_msg(covariance: Any) -> np.ndarray:
    """A 36-element row-major covariance -> ``(6, 6)``; raises InputError when not finite."""
    cov = np.asarray(list(covariance), dtype=np.float64)
    if cov.size != 36 or not np.all(np.isfinite(cov)):
        raise InputError('a pose covariance must be 36 finite numbers')
    return cov.reshape(6, 6)


def odometry_from_msg(msg: Any) -> tuple[float, np.ndarray, str, str]:
    """``nav_msgs/Odometry`` -> ``(stamp s, pose (7,) odom -> base, frame_id, child_frame_id)``."""
    return (stamp_s(msg.header.stamp), pose_from_msg(msg.pose.pose), str(msg.header.frame_id),
            str(msg.child_frame_id))


def pose_stamped_from_msg(msg: Any) -> tuple[float, np.ndarray]:
    """``PoseStamped``, ``PoseWithCovarianceStamped`` or ``Odometry`` -> (stamp s, (7,))."""
    pose = msg.pose
    if hasattr(pose, 'pose'):  # PoseWithCovariance
        pose = pose.pose
    return stamp_s(msg.header.stamp), pose_from_msg(pose)
