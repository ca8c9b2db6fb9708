"""Pose estimate from the particle set (paper Sec. III-E).

"We apply the DBSCAN clustering algorithm ... with a neighborhood radius of 1 m and a minimum
cluster size of 100 particles ... we choose the cluster with the largest number of particles
and take its centroid as the predicted position. If no valid clusters are found, we instead
fall back to the mean position of all particles."

The chosen set is that largest cluster (core and border points), else all particles. Over it
(particles count equally: the filter estimates right after resampling, when weights are
uniform):

* position: the mean; yaw: the circular mean; roll and pitch: circular means too (Euler
  angles of ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as ``geometry.quat_from_yaw``), giving
  ``quat``;
* covariance ``(6, 6)`` over ``(x, y, z, roll, pitch, yaw)``: the population covariance of the
  residuals, angles as wrapped differences to their circular means;
* converged: the largest cluster holds more than ``converged_min_fraction`` of the particles
  and its horizontal std-dev (sqrt of the largest eigenvalue of its x-y covariance) is below
  ``converged_max_xy_std_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import FilterConfig
from mesh_mcl_ros.filter.dbscan import dbscan, NOISE


@dataclass
class Estimate:
    """One pose estimate of the filter (map frame).

    position: ``(3,)`` metres; yaw: radians in (-pi, pi]; quat: ``(4,)`` xyzw;
    covariance: ``(6, 6)`` over (x, y, z, roll, pitch, yaw), m^2 / rad^2;
    n_clusters: DBSCAN clusters found (0: the mean of all particles was used);
    converged: see the module docstring; n_eff: effective sample size of the weights of the
    last observation update (N when there was none); cluster_fraction: share of the
    particles in the chosen set.
    """

    position: np.ndarray
    yaw: float
    quat: np.ndarray
    covariance: np.ndarray
    n_clusters: int
    converged: bool
    n_eff: float = float('nan')
    cluster_fraction: float = 1.0

    @property
    def pose(self) -> np.ndarray:
        """``(7,)`` ``[x, y, z, qx, qy, qz, qw]``."""
        return geometry.make_pose(self.position, self.quat)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def yaw_pitch_roll(quat: np.ndarray) -> np.ndarray:
    """``(N, 3)`` (yaw, pitch, roll), radians, of xyzw quaternions ``(N, 4)`` with
    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (scipy ``as_euler('ZYX')``, in numpy for speed)."""
    x, y, z, w = np.moveaxis(np.asarray(quat, float), -1, 0)
    return np.stack([np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
                     np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0)),
                     np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))], axis=-1)


def quat_from_ypr(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """xyzw quaternion ``(4,)`` of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (as
    ``geometry.quat_from_yaw``, without building a scipy ``Rotation``)."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def largest_cluster(positions: np.ndarray, cfg: FilterConfig) -> tuple[np.ndarray, int]:
    """Boolean mask ``(N,)`` of the largest DBSCAN cluster of ``positions`` ``(N, 3)`` (ties:
    the lower cluster number) and the number of clusters; all True with 0 clusters when DBSCAN
    finds none."""
    labels = dbscan(positions, cfg.dbscan_eps_m, cfg.dbscan_min_samples)
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    if n_clusters == 0:
        return np.ones(len(positions), bool), 0
    sizes = np.bincount(labels[labels != NOISE], minlength=n_clusters)
    return labels == int(np.argmax(sizes)), n_clusters


def estimate_pose(particles: np.ndarray, cfg: FilterConfig,
                  n_eff: float = float('nan')) -> Estimate:
    """Estimate from particles ``(N, 7)`` (module docstring)."""
    mask, n_clusters = largest_cluster(particles[:, :3], cfg)
    chosen = particles[mask]
    position = chosen[:, :3].mean(axis=0)
    ypr = yaw_pitch_roll(chosen[:, 3:7])
    mean_ypr = np.arctan2(np.sin(ypr).mean(axis=0), np.cos(ypr).mean(axis=0))
    yaw, pitch, roll = (float(a) for a in mean_ypr)
    residuals = np.concatenate(
        [chosen[:, :3] - position, _wrap(ypr[:, ::-1] - mean_ypr[::-1])], axis=1)
    covariance = residuals.T @ residuals / len(chosen)
    fraction = len(chosen) / len(particles)
    xy_std = float(np.sqrt(max(np.linalg.eigvalsh(covariance[:2, :2]).max(), 0.0)))
    converged = bool(n_clusters > 0 and fraction > cfg.converged_min_fraction
                     and xy_std < cfg.converged_max_xy_std_m)
    return Estimate(position=position, yaw=yaw,
                    quat=quat_from_ypr(yaw, pitch, roll),
                    covariance=covariance, n_clusters=n_clusters, converged=converged,
                    n_eff=float(n_eff), cluster_fraction=fraction)
