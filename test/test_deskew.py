"""Motion distortion: sweeps simulated from a moving sensor, de-skewed by the localizer with
its buffered odometry (node.deskew)."""

from __future__ import annotations

from meshes import l_room
import numpy as np
import pytest

from mesh_mcl_ros import geometry
from mesh_mcl_ros.ros.sim_clouds import xt32_cloud
from mesh_mcl_ros.config import Config, NoiseConfig
from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
from mesh_mcl_ros.localizer import Localizer
from mesh_mcl_ros.mesh.scene import MeshMap
from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.refine import register
from mesh_mcl_ros.ros import pointcloud2 as pc2
from mesh_mcl_ros.trajectories import Trajectory

SPEED, TURN = 1.5, np.radians(30.0)     # m/s along x, rad/s
START = np.array([-3.5, 0.5, 0.7])


def walk(t0: float) -> Trajectory:
    """A straight 1.5 m/s walk turning at 30 deg/s, LiDAR poses at 200 Hz from ``t0``."""
    t = np.arange(0.0, 0.5, 0.005)
    pos = START + np.outer(t, [SPEED, 0.0, 0.0])
    return Trajectory(t0 + t, geometry.make_pose(pos, geometry.quat_from_yaw(TURN * t)))


class Still:
    def predict(self, points):
        return MoG(START[None], [[0.5, 0.5]], [1.0], 0.5)


@pytest.fixture(scope='module')
def sweep():
    room = MeshMap.from_trimesh(l_room())
    cfg = Config()
    noise = NoiseConfig(direction_sigma_deg=0.0, range_sigma_m=0.0, dropout_prob=0.0)
    sim = LidarSimulator(room, get_pattern(cfg.sensor, full=True), noise)
    t0 = 1000.0
    w = walk(t0)
    msg = pc2.to_msg(xt32_cloud(sim, w.poses[0], t0, np.random.default_rng(0), w),
                     int(t0 * 1e9), 'lidar')
    return room, cfg, w, msg


def test_the_sweep_is_distorted_and_deskewing_removes_it(sweep):
    room, cfg, w, msg = sweep
    points, times = pc2.read_xyz_time(msg)
    assert times.min() == pytest.approx(w.stamps[0]) and times.max() - times.min() > 0.09
    # the localizer's odometry: base = LiDAR (identity extrinsic), odom frame = map frame
    start = geometry.make_pose(START, [0, 0, 0, 1])
    loc = Localizer(cfg, Still(), lambda n, rng: np.tile(start, (n, 1)),
                    np.random.default_rng(0))
    for t, p in zip(w.stamps, w.poses):
        loc.add_odometry(float(t), p)
    fixed = loc.deskew(float(w.stamps[0]), points, times, w.poses[0])
    truth = w.poses[0]

    def misfit(pts):     # distance of the cloud placed at the sweep-start pose to the mesh
        return float(np.median(room.distance(geometry.transform_points(truth, pts))))

    assert misfit(points) > 0.02                 # 15 cm of travel, 3 deg of turn per sweep
    assert misfit(fixed) < 0.002
    assert loc.counters.deskewed == 1
    # registration from the truth stays at the truth only after de-skewing
    rc = cfg.refine
    good = register(fixed, truth, room, rc)
    bad = register(points, truth, room, rc)
    assert np.linalg.norm(good.pose[:3] - truth[:3]) < 0.01
    assert np.linalg.norm(good.pose[:3] - truth[:3]) < np.linalg.norm(bad.pose[:3] - truth[:3])


def test_without_odometry_for_the_sweep_the_points_are_kept(sweep):
    room, cfg, w, msg = sweep
    points, times = pc2.read_xyz_time(msg)
    loc = Localizer(cfg, Still(), lambda n, rng: np.zeros((n, 7)) + [0, 0, 0, 0, 0, 0, 1],
                    np.random.default_rng(0))
    loc.add_odometry(float(w.stamps[0]), w.poses[0])      # nothing after the sweep start
    cfg.node.odom_tolerance_s = 0.01
    out = loc.deskew(float(w.stamps[0]), points, times, w.poses[0])
    assert out is points and loc.counters.deskew_skipped == 1
