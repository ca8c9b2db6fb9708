"""Poses and quaternions (numpy; scipy ``Rotation`` underneath).

Conventions used everywhere in the package:

* a position is ``(3,)`` or ``(N, 3)`` float64, metres;
* a quaternion is ``(4,)`` or ``(N, 4)`` in ROS order ``(x, y, z, w)``;
* a pose is ``(7,)`` or ``(N, 7)``: ``[x, y, z, qx, qy, qz, qw]``;
* ``T_a_b`` maps points from frame ``b`` to frame ``a`` (``p_a = T_a_b * p_b``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

IDENTITY = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def make_pose(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Stack positions ``(..., 3)`` and quaternions ``(..., 4)`` into poses ``(..., 7)``."""
    return np.concatenate([np.asarray(position, float), np.asarray(quat, float)], axis=-1)


def rotation(pose: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(pose)[..., 3:7])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` for poses ``(7,)`` or ``(N, 7)`` (broadcasts one against many)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ra, rb = rotation(a), rotation(b)
    p = a[..., :3] + ra.apply(b[..., :3])
    q = (ra * rb).as_quat()
    return make_pose(p, q)


def inverse(a: np.ndarray) -> np.ndarray:
    """Inverse pose(s)."""
    a = np.asarray(a, float)
    r_inv = rotation(a).inv()
    return make_pose(-r_inv.apply(a[..., :3]), r_inv.as_quat())


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b``: pose ``b`` expressed in the frame of ``a`` (the odometry delta a -> b)."""
    return compose(inverse(a), b)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply one pose ``(7,)`` to points ``(N, 3)``."""
    return rotation(pose).apply(points) + np.asarray(pose, float)[:3]


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """Heading about +z (radians, (-pi, pi]) of quaternions ``(..., 4)``."""
    q = np.asarray(quat, float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_from_yaw(yaw: np.ndarray, roll: np.ndarray | float = 0.0,
                  pitch: np.ndarray | float = 0.0) -> np.ndarray:
    """Quaternions ``(..., 4)`` from yaw (and optional roll, pitch), radians, extrinsic z-y-x."""
    yaw = np.asarray(yaw, float)
    roll = np.broadcast_to(np.asarray(roll, float), yaw.shape)
    pitch = np.broadcast_to(np.asarray(pitch, float), yaw.shape)
    eul = np.stack([yaw, pitch, roll], axis=-1)
    return Rotation.from_euler('ZYX', eul.reshape(-1, 3)).as_quat().reshape(yaw.shape + (4,))


def angle_between(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) between quaternion(s)."""
    return (Rotation.from_quat(qa).inv() * Rotation.from_quat(qb)).magnitude()


def circular_mean(angles: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Weighted circular mean of angles (radians)."""
    w = np.ones_like(angles) if weights is None else weights
    return float(np.arctan2(np.sum(w * np.sin(angles)), np.sum(w * np.cos(angles))))


def map_to_odom(map_base: np.ndarray, odom_base: np.ndarray) -> np.ndarray:
    """The ``map -> odom`` pose ``(7,)`` that puts the base at ``map_base`` in the map when
    the odometry has it at ``odom_base`` (both ``(7,)`` at the same instant):
    ``map_base * odom_base^-1`` -- what a localizer broadcasts on TF (nav2_amcl's map ->
    odom), so that map -> odom -> base gives the estimate."""
    return compose(map_base, inverse(odom_base))
