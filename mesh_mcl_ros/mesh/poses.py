"""Sensor poses a robot could take (paper Sec. III-A: "For each valid floor point, we translate
it upward by a random value based on the LiDAR sensor height during deployment, and we apply a
random orientation")."""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import PoseConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.geometry import make_pose, quat_from_yaw


class PoseSampler:
    """Random sensor poses above floor points.

    Height above the floor ~ N(height_mean_m, height_sigma_m) clipped to
    [height_min_m, height_max_m] and, when the clearance of each floor point is known, to
    ``clearance - ceiling_margin_m`` (the sensor stays below the ceiling); yaw ~ U(-pi, pi);
    roll, pitch ~ N(0, roll_pitch_sigma_deg) (paper: "random orientation"; legged and handheld
    rigs stay near level, so a full random rotation would waste training samples).

    Args:
        floor_points: ``(M, 3)`` float64 metres, map frame.
        cfg: the ``poses`` config section.
        clearance: optional ``(M,)`` free height above each floor point, metres.
    """

    def __init__(self, floor_points: np.ndarray, cfg: PoseConfig,
                 clearance: np.ndarray | None = None) -> None:
        pts = np.asarray(floor_points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InputError(f'PoseSampler needs floor points (M, 3), M > 0; got {pts.shape}')
        if not 0 <= cfg.height_min_m <= cfg.height_max_m or cfg.height_sigma_m < 0:
            raise ConfigError('poses needs 0 <= height_min_m <= height_max_m, height_sigma_m >= 0')
        self.floor_points = pts
        self.cfg = cfg
        top = np.full(len(pts), cfg.height_max_m)
        if clearance is not None:
            clearance = np.asarray(clearance, dtype=np.float64)
            if clearance.shape != (len(pts),):
                raise InputError(f'clearance must be ({len(pts)},); got {clearance.shape}')
            top = np.minimum(top, clearance - cfg.ceiling_margin_m)
        self.max_height = top

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 7)`` float64 sensor poses ``[x, y, z, qx, qy, qz, qw]``, map frame."""
        cfg = self.cfg
        idx = rng.integers(len(self.floor_points), size=n)
        height = rng.normal(cfg.height_mean_m, cfg.height_sigma_m, size=n)
        height = np.minimum(np.clip(height, cfg.height_min_m, cfg.height_max_m),
                            self.max_height[idx])
        position = self.floor_points[idx] + np.column_stack([np.zeros((n, 2)), height])
        sigma = np.deg2rad(cfg.roll_pitch_sigma_deg)
        quat = quat_from_yaw(rng.uniform(-np.pi, np.pi, size=n),
                             rng.normal(0.0, sigma, size=n), rng.normal(0.0, sigma, size=n))
        return make_pose(position, quat)
