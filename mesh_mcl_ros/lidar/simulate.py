"""Simulated LiDAR scans: the scan pattern ray-cast through the mesh with sensor noise (paper
Sec. III-A: "ray tracing the sensor's known scan pattern through the mesh ... we add noise to
both the ray directions and the measured distances").

Noise model (magnitudes in ``NoiseConfig``; paper: silent):

* direction: every ray is tilted by a small random rotation, ``d' = d + s (u1 e1 + u2 e2)``
  with ``e1, e2`` the unit tangents of ``d`` (azimuth, elevation), ``u1, u2 ~ N(0, 1)`` and
  ``s = direction_sigma_deg`` in radians, so the tilt has std-dev ``s`` about both axes. The
  ray is cast along ``d'``, but the point is reported along the nominal beam direction ``d``,
  as a real sensor reports its calibrated beam angles, not its pointing error;
* range: additive Gaussian, std-dev ``range_sigma_m``; a noisy range <= 0 returns nothing;
* dropout: every ray independently returns nothing with probability ``dropout_prob``;
* misses (no surface along the ray) return nothing.
"""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros.config import NoiseConfig, PreprocessConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.geometry import rotation
from mesh_mcl_ros.lidar.patterns import ScanPattern
from mesh_mcl_ros.lidar.preprocess import sample_indices
from mesh_mcl_ros.mesh.scene import MeshMap


class LidarSimulator:
    """Ray-cast scans of one scan pattern in one map.

    Args:
        mesh_map: the map.
        pattern: ray directions in the sensor frame.
        noise: the ``noise`` config section.
    """

    def __init__(self, mesh_map: MeshMap, pattern: ScanPattern, noise: NoiseConfig) -> None:
        if noise.direction_sigma_deg < 0 or noise.range_sigma_m < 0 \
                or not 0 <= noise.dropout_prob < 1:
            raise ConfigError('noise needs sigmas >= 0 and 0 <= dropout_prob < 1')
        self.mesh_map = mesh_map
        self.pattern = pattern
        self.noise = noise
        self._tangents = _tangents(pattern.directions)

    def ranges(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy range of every ray of every pose, all cast in one ``RaycastingScene`` call.

        Args:
            poses: ``(B, 7)`` sensor poses, map frame.
            rng: random generator.

        Returns:
            ``(B, R)`` float32 metres along ``pattern.directions``; ``inf`` where the ray returns
            nothing (miss, dropout, range <= 0).
        """
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7 or not np.isfinite(poses).all():
            raise InputError(f'poses must be a finite (B, 7) array; got shape {poses.shape}')
        b, d = len(poses), self.pattern.directions
        shape = (b, len(d))
        sigma = np.float32(np.deg2rad(self.noise.direction_sigma_deg))
        if sigma > 0:
            u1 = rng.standard_normal(shape, dtype=np.float32) * sigma
            u2 = rng.standard_normal(shape, dtype=np.float32) * sigma
            e1, e2 = self._tangents
            sensor = d + u1[..., None] * e1 + u2[..., None] * e2
            length = np.sqrt(1.0 + u1 * u1 + u2 * u2)  # |d'|: e1, e2, d orthonormal
        else:
            sensor = np.broadcast_to(d, shape + (3,))
            length = np.float32(1.0)
        rot = rotation(poses).as_matrix().astype(np.float32)
        world = np.matmul(sensor, rot.transpose(0, 2, 1))
        r = self.mesh_map.cast_fans(poses[:, :3], world) * length
        if self.noise.range_sigma_m > 0:
            r += rng.normal(0.0, self.noise.range_sigma_m, size=shape).astype(np.float32)
        drop = ~(r > 0)  # also NaN
        if self.noise.dropout_prob > 0:
            drop |= rng.random(shape, dtype=np.float32) < self.noise.dropout_prob
        r[drop] = np.inf
        return r

    def sweep_ranges(self, column_poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy range of every ray of one revolution whose columns are captured from their
        own poses (a moving sensor: motion distortion).

        Args:
            column_poses: ``(C, 7)`` sensor pose of each azimuth column (map frame), ``C =
                pattern.columns``; each column's points are in its own pose's frame, as a
                driver that does not compensate motion reports them.
            rng: random generator.

        Returns:
            ``(R,)`` float32 metres along ``pattern.directions`` (``inf``: no return).
        """
        column_poses = np.asarray(column_poses, dtype=np.float64)
        ch = self.pattern.channels
        if column_poses.shape != (self.pattern.columns, 7):
            raise InputError(f'sweep_ranges needs one pose per column '
                             f'({self.pattern.columns}, 7); got {column_poses.shape}')
        # every column is a "pose" of a batch of ``ch`` rays: cast the batch once
        d = self.pattern.directions.reshape(self.pattern.columns, ch, 3)
        sigma = np.float32(np.deg2rad(self.noise.direction_sigma_deg))
        shape = d.shape[:2]
        if sigma > 0:
            e1, e2 = (t.reshape(d.shape) for t in self._tangents)
            u1 = rng.standard_normal(shape, dtype=np.float32) * sigma
            u2 = rng.standard_normal(shape, dtype=np.float32) * sigma
            sensor = d + u1[..., None] * e1 + u2[..., None] * e2
            length = np.sqrt(1.0 + u1 * u1 + u2 * u2)
        else:
            sensor, length = d, np.float32(1.0)
        rot = rotation(column_poses).as_matrix().astype(np.float32)
        world = np.matmul(sensor, rot.transpose(0, 2, 1))
        r = self.mesh_map.cast_fans(column_poses[:, :3], world) * length
        if self.noise.range_sigma_m > 0:
            r += rng.normal(0.0, self.noise.range_sigma_m, size=shape).astype(np.float32)
        drop = ~(r > 0)
        if self.noise.dropout_prob > 0:
            drop |= rng.random(shape, dtype=np.float32) < self.noise.dropout_prob
        r[drop] = np.inf
        return r.reshape(-1)

    def raw(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``(R', 3)`` float32 noisy hits of one pose ``(7,)``, sensor frame, no range cut."""
        r = self.ranges(np.asarray(pose, dtype=np.float64).reshape(1, 7), rng)[0]
        hit = np.isfinite(r)
        return (r[hit, None] * self.pattern.directions[hit]).astype(np.float32)

    def scan(self, pose: np.ndarray, rng: np.random.Generator,
             pre: PreprocessConfig) -> np.ndarray:
        """:meth:`raw` + preprocessing: ``(num_points, 3)`` float32, sensor frame."""
        return self.scan_batch(np.asarray(pose, dtype=np.float64).reshape(1, 7), rng, pre)[0]

    def scan_batch(self, poses: np.ndarray, rng: np.random.Generator,
                   pre: PreprocessConfig) -> np.ndarray:
        """Preprocessed scans of many poses ``(B, 7)`` with one ray-casting call (the fast
        path; the same range cut and downsampling as :func:`preprocess`).

        Returns:
            ``(B, num_points, 3)`` float32, each in its own sensor frame.

        Raises:
            InputError: when a pose sees nothing within the range limits (names the pose).
        """
        return self.scans_from_ranges(self.ranges(poses, rng), rng, pre, poses)

    def scans_from_ranges(self, ranges: np.ndarray, rng: np.random.Generator,
                          pre: PreprocessConfig, poses: np.ndarray | None = None) -> np.ndarray:
        """Preprocess ``(B, R)`` ranges from :meth:`ranges` into ``(B, num_points, 3)`` float32
        sensor-frame scans (``poses`` only names a failing pose in the error)."""
        valid = (ranges >= pre.min_range_m) & (ranges <= pre.max_range_m)
        out = np.empty((len(ranges), pre.num_points, 3), dtype=np.float32)
        for i in range(len(ranges)):
            try:
                idx = sample_indices(np.flatnonzero(valid[i]), pre, rng)
            except InputError as exc:
                where = '' if poses is None else f' at {np.round(poses[i][:3], 2).tolist()}'
                raise InputError(f'pose {i}{where}: {exc}') from None
            out[i] = ranges[i, idx, None] * self.pattern.directions[idx]
        return out


def _tangents(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents ``(R, 3)`` float32 of unit directions ``d (R, 3)``: ``e1`` horizontal
    (azimuth), ``e2 = d x e1`` (elevation); x is used as the reference for vertical rays."""
    d = d.astype(np.float64)
    e1 = np.cross(np.array([0.0, 0.0, 1.0]), d)
    vertical = np.linalg.norm(e1, axis=1) < 1e-6
    e1[vertical] = np.cross(np.array([1.0, 0.0, 0.0]), d[vertical])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(d, e1)
    return e1.astype(np.float32), e2.astype(np.float32)
