"""Motion model: odometry delta plus zero-mean Gaussian noise (paper Sec. III-E).

The paper: "we approximate motion by taking the ... translation and rotation between two
evaluation steps and add zero-mean Gaussian noise. The standard deviation of this noise is
derived from the change in pose ... together with the elapsed time". The law is silent; the
one used here (``MotionConfig``), for a delta of translation ``|dt|`` (m) and rotation angle
``|dr|`` (rad) over ``dt_s`` seconds:

* ``sigma_t = trans_per_m * |dt| + trans_per_s * dt_s`` on x and y (body frame of the delta),
  ``z_factor * sigma_t`` on z;
* ``sigma_r = rot_per_rad * |dr| + rot_per_s * dt_s`` on yaw, ``rp_factor * sigma_r`` on roll
  and pitch (a small rotation vector composed on the right of the delta).

Each particle gets its own noisy copy of the delta: ``particle <- particle * (delta * noise)``.
The axes of "x, y", "z" and "yaw" above are the robot's: particles are LiDAR poses, and for
a LiDAR mounted tilted on its base (``node.lidar_extrinsic``) the noise is drawn about the
base's axes, about the base's origin, and turned into the LiDAR's (``noise_frame``, the
LiDAR's pose on the base): a 30-degree pitched mount's yaw noise stays yaw of the robot
instead of leaking half of it into roll and its x-y noise into height, and a rotation of
the robot swings a LiDAR mounted 0.5 m ahead of the base on its lever arm, as the real one
does, instead of turning it on the spot. The simulation's identity extrinsic skips it.
The quaternion algebra is written out in numpy (``quat_multiply``, ``quat_rotate``): for
N = 1000 it is ~20x faster than building scipy ``Rotation`` objects, and the filter step has a
2 ms budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import MotionConfig
from mesh_mcl_ros.errors import InputError


@dataclass(frozen=True)
class NoiseFrame:
    """The particles' (LiDAR) frame on the robot's base, ready for :func:`apply_motion`:
    ``lever`` (3,) its origin and ``rotation`` (3, 3) its axes in the base frame."""

    lever: np.ndarray
    rotation: np.ndarray

    @classmethod
    def from_pose(cls, pose: np.ndarray) -> 'NoiseFrame':
        """From the LiDAR's pose on the base ``(7,)`` ``[x y z qx qy qz qw]`` (the extrinsic).

        Raises:
            InputError: not a finite (7,) pose.
        """
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose.shape != (7,) or not np.all(np.isfinite(pose)):
            raise InputError(f'a noise frame must be a finite (7,) pose [x y z qx qy qz qw], '
                             f'got shape {pose.shape}')
        return cls(pose[:3].copy(), geometry.rotation(pose).as_matrix())


def motion_sigmas(delta: np.ndarray, dt_s: float, cfg: MotionConfig) -> np.ndarray:
    """Noise std-devs ``(6,)`` ``[x, y, z (m), roll, pitch, yaw (rad)]`` for one delta
    ``(7,)`` (body-frame relative pose) taken over ``dt_s`` seconds."""
    delta = np.asarray(delta, float)
    trans = float(np.linalg.norm(delta[:3]))
    q = delta[3:7] / np.linalg.norm(delta[3:7])
    rot = float(2.0 * np.arctan2(np.linalg.norm(q[:3]), abs(q[3])))    # rotation angle
    dt_s = max(float(dt_s), 0.0)
    sigma_t = cfg.trans_per_m * trans + cfg.trans_per_s * dt_s
    sigma_r = cfg.rot_per_rad * rot + cfg.rot_per_s * dt_s
    return np.array([sigma_t, sigma_t, cfg.z_factor * sigma_t,
                     cfg.rp_factor * sigma_r, cfg.rp_factor * sigma_r, sigma_r])


def apply_motion(particles: np.ndarray, delta: np.ndarray, dt_s: float, cfg: MotionConfig,
                 rng: np.random.Generator,
                 noise_frame: NoiseFrame | None = None) -> np.ndarray:
    """Move particles ``(N, 7)`` (map-frame poses) by the odometry ``delta`` ``(7,)`` with
    per-particle noise (module docstring) -> new ``(N, 7)`` poses.

    ``noise_frame``: None, or the :class:`NoiseFrame` ``(t, R)`` of the particles' frame in
    the frame the noise is drawn in (the LiDAR's pose on the base: the extrinsic). A noise
    motion ``N = (n_t, exp(n_r))`` of the base acts on the LiDAR as ``T^-1 N T``: rotation
    vector ``R^T n_r`` and translation ``R^T (n_t + exp(n_r) t - t)``, the last term the
    swing of the lever arm ``t``."""
    delta = np.asarray(delta, float).reshape(-1)
    if delta.shape != (7,) or not np.all(np.isfinite(delta)):
        raise InputError(f'odometry delta must be a finite (7,) pose [x y z qx qy qz qw], '
                         f'got shape {delta.shape}')
    if not np.isfinite(dt_s) or dt_s < 0:
        raise InputError(f'elapsed time dt_s must be finite and >= 0, got {dt_s}')
    particles = np.asarray(particles, float)
    n = len(particles)
    sigma = motion_sigmas(delta, dt_s, cfg)
    noise = rng.standard_normal((n, 6))
    noise *= sigma
    if noise_frame is not None:
        if np.any(noise_frame.lever):
            lever = noise_frame.lever
            noise[:, :3] += quat_rotate(quat_from_rotvec(noise[:, 3:]), lever) - lever
        # rows: (R^T n)^T = n^T R, for the translation and the rotation vector alike
        noise = (noise.reshape(2 * n, 3) @ noise_frame.rotation).reshape(n, 6)
    # rotation vector (roll, pitch, yaw) ~ body x, y, z axes for the small angles involved
    q_noisy = quat_from_rotvec(noise[:, 3:]) @ left_product_matrix(delta[3:7]).T
    t_noisy = delta[:3] + noise[:, :3]
    q = particles[:, 3:7]
    out = np.empty_like(particles)
    out[:, :3] = particles[:, :3] + quat_rotate(q, t_noisy)
    q_new = quat_multiply(q, q_noisy)
    out[:, 3:7] = q_new / np.linalg.norm(q_new, axis=1, keepdims=True)
    return out


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of xyzw quaternions ``(..., 4)`` (broadcasting)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def left_product_matrix(a: np.ndarray) -> np.ndarray:
    """``(4, 4)`` matrix ``L`` with ``a * b = L @ b`` for xyzw quaternions (one fixed ``a``)."""
    x, y, z, w = np.asarray(a, float)
    return np.array([[w, -z, y, x],
                     [z, w, -x, y],
                     [-y, x, w, z],
                     [-x, -y, -z, w]])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
                     u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
                     u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` ``(..., 3)`` by unit xyzw quaternions ``q`` ``(..., 4)``."""
    q = np.asarray(q, float)
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def quat_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Unit xyzw quaternions ``(N, 4)`` from rotation vectors ``(N, 3)`` (radians):
    ``[sin(a/2) rv / a, cos(a/2)]`` with ``a = |rv|`` (``np.sinc`` handles ``a = 0``)."""
    half = 0.5 * np.asarray(rv, float)
    h = np.sqrt(np.einsum('ij,ij->i', half, half))
    q = np.empty((len(half), 4))
    q[:, :3] = half * np.sinc(h / np.pi)[:, None]
    q[:, 3] = np.cos(h)
    return q
