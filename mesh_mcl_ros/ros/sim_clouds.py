"""Simulated LiDAR sweeps as PointCloud2 bodies: what ``mesh-mcl simulate-bag``, the demo and
the node benchmark publish (a PandarXT driver's layout: per-point ``timestamp`` and ``ring``).
Numpy only; the message itself is built by :func:`mesh_mcl_ros.ros.pointcloud2.to_msg`."""

from __future__ import annotations

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.ros.pointcloud2 import pack_xt32


def xt32_cloud(sim: object, pose: np.ndarray, stamp_s: float, rng: np.random.Generator,
               walk: object = None):
    """Ray-cast one revolution starting at LiDAR pose ``(7,)``: a packed XT32 PointCloud2
    body with per-point time (column / columns of one revolution after ``stamp_s``) and ring.

    With ``walk`` (a ``trajectories.Trajectory`` of LiDAR poses whose clock is ``stamp_s``'s)
    the sensor moves during the sweep: every column is cast from the walk's pose at its own
    time, and its points are in that pose's frame (motion distortion, as a real driver
    reports it: at 1 m/s and 10 Hz the sweep smears by 10 cm)."""
    pattern = sim.pattern
    if walk is None:
        r = sim.ranges(np.asarray(pose, float).reshape(1, 7), rng)[0]
    else:
        col_t = stamp_s + np.arange(pattern.columns) / (pattern.columns * pattern.rate_hz)
        r = sim.sweep_ranges(pose_at(walk, col_t), rng)
    hit = np.flatnonzero(np.isfinite(r))
    points = r[hit, None] * pattern.directions[hit]
    column = hit // pattern.channels
    times = stamp_s + column / (pattern.columns * pattern.rate_hz)
    return pack_xt32(points, times, hit % pattern.channels)


def pose_at(walk: object, stamps_s: np.ndarray) -> np.ndarray:
    """Poses ``(N, 7)`` of a trajectory at ``stamps_s`` ``(N,)`` (linear positions, slerp;
    clamped at the ends)."""
    from scipy.spatial.transform import Rotation, Slerp

    t = np.clip(np.asarray(stamps_s, float), walk.stamps[0], walk.stamps[-1])
    pos = np.stack([np.interp(t, walk.stamps, walk.poses[:, i]) for i in range(3)], axis=1)
    rot = Slerp(walk.stamps, Rotation.from_quat(walk.poses[:, 3:]))(t)
    return geometry.make_pose(pos, rot.as_quat())
