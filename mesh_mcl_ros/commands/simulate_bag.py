"""``mesh-mcl simulate-bag (--world NAME | --mesh FILE) --out BAG [--format mcap|sqlite3|ros1]
[--duration S] [--as-built LEVEL] [--seed S]``: a simulated walk as a bag, the fixture of the
node tests and the demo.

The walk is planned on the map (``trajectories.generate_walk`` on the Building of the mesh);
the scans are ray-cast in the as-built variant (``worlds.as_built``), so the map and the
world differ as on a real site. Topics (``bag_io.Topics``):

* ``/points``: XT32-like PointCloud2 (the sensor's full 64k-ray pattern,
  ``lidar.get_pattern(full=True)``; PandarXT driver layout with per-point ``timestamp`` and
  ``ring``) at ``--cloud-rate`` Hz, frame ``lidar``;
* ``/odom``: nav_msgs/Odometry ``odom -> base_link`` at ``--odom-rate`` Hz from
  ``trajectories.odometry_with_drift``, starting at the identity (body-frame twist from finite
  differences);
* ``/ground_truth``: PoseStamped of ``base_link`` in ``map`` at the odometry rate;
* ``/tf`` (``--tf``): ``odom -> base_link`` and ``base_link -> lidar`` at the odometry rate.

Base and LiDAR are related by ``node.lidar_extrinsic`` (the walk is of LiDAR poses). The
sensor moves during each revolution: the header stamp is the sweep's start, every azimuth
column is cast from the walk's pose at its own ``timestamp`` and reported in that pose's frame
(motion distortion, as the PandarXT driver reports it; the node de-skews with
``node.deskew``); ``--no-motion-distortion`` casts the whole revolution from the stamp's pose.
Clouds
use integer multiples of the odometry period (``--odom-rate`` / ``--cloud-rate`` rounded).
A 64k-point cloud is about 3 MB: 20 s at 10 Hz make a bag of roughly 0.5 GB.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path
import sys

import numpy as np
from tqdm import tqdm

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import InputError

log = logging.getLogger(__name__)

#: First stamp of a simulated bag (a fixed epoch keeps bags reproducible), nanoseconds.
SIM_START_NS = 1_700_000_000 * 1_000_000_000
LIDAR_FRAME = 'lidar'
BASE_FRAME = 'base_link'
ODOM_FRAME = 'odom'
MAP_FRAME = 'map'


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('simulate-bag', help='simulate a walk with LiDAR and odometry as a bag')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--world', help='a benchmark world name (mesh-mcl world list)')
    src.add_argument('--mesh', help='a mesh / IFC file (the map)')
    p.add_argument('--out', required=True,
                   help='bag to write: a directory for mcap / sqlite3, a .bag file for ros1')
    p.add_argument('--format', default='mcap', choices=['mcap', 'sqlite3', 'ros1'])
    p.add_argument('--duration', type=float, default=20.0, help='walk duration, s')
    p.add_argument('--as-built', default='none', help='as-built deviation: none, light, heavy')
    p.add_argument('--seed', type=int, default=0, help='random seed (walk, noise, as-built)')
    p.add_argument('--cloud-rate', type=float, default=10.0, help='PointCloud2 rate, Hz')
    p.add_argument('--odom-rate', type=float, default=50.0, help='odometry rate, Hz')
    p.add_argument('--tf', action='store_true', help='also write /tf')
    p.add_argument('--no-motion-distortion', action='store_true',
                   help='cast each cloud from one pose (default: the sensor moves during the '
                        'sweep, every column from its own pose, as a real driver reports it)')
    p.add_argument('--config', help='YAML config file on top of the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.set_defaults(func=run)


def body_twist(stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Body-frame twist ``(T, 6)`` [vx vy vz wx wy wz] (m/s, rad/s) of poses ``(T, 7)`` at
    ``stamps`` ``(T,)`` s, from forward differences (the last repeats the previous)."""
    out = np.zeros((len(stamps), 6))
    if len(stamps) < 2:
        return out
    delta = geometry.relative(poses[:-1], poses[1:])
    dt = np.diff(stamps)[:, None]
    out[:-1, :3] = delta[:, :3] / dt
    out[:-1, 3:] = geometry.rotation(delta).as_rotvec() / dt
    out[-1] = out[-2]
    return out


def write_walk(bag: object, sim: object, walk: object, drifted: object, extrinsic: np.ndarray,
               cloud_every: int, rng: np.random.Generator, tf: bool = False,
               desc: str = 'simulate-bag', motion: bool = True) -> tuple[int, int]:
    """Write one simulated walk into an open ``BagWriter``; shared by this command and the demo.

    Args:
        bag: an open :class:`mesh_mcl_ros.ros.bag_io.BagWriter`.
        sim: the LiDAR simulator of the world the robot walks through.
        walk: ground-truth LiDAR poses (``trajectories.Trajectory``, map frame).
        drifted: the same walk as a drifting odometry source reports it.
        extrinsic: ``(7,)`` base -> lidar.
        cloud_every: one cloud every this many odometry stamps.
        rng: noise of the simulated scans.
        tf: also write ``/tf`` (odom -> base, base -> lidar).
        motion: the sensor moves during each sweep (motion distortion,
            :func:`mesh_mcl_ros.ros.sim_clouds.xt32_cloud`).

    Returns:
        ``(number of clouds, first stamp in ns)``. Odometry starts at the identity; stamps
        start at :data:`SIM_START_NS`.
    """
    from mesh_mcl_ros.ros.bag_io import Topics
    from mesh_mcl_ros.ros.sim_clouds import xt32_cloud

    to_base = geometry.inverse(extrinsic)
    gt_base = geometry.compose(walk.poses, to_base)
    odom_base = geometry.compose(drifted.poses, to_base)
    odom_base = geometry.compose(geometry.inverse(odom_base[0]), odom_base)
    twist = body_twist(drifted.stamps, odom_base)
    stamps_ns = SIM_START_NS + np.round((walk.stamps - walk.stamps[0]) * 1e9).astype(np.int64)
    topics = Topics()
    # the walk on the bag's clock (seconds), for the poses during each sweep
    clock = dataclasses.replace(walk, stamps=stamps_ns / 1e9) if motion else None
    n_clouds = 0
    # a driver publishes a sweep when it is complete: header stamp = sweep start, log time =
    # its end (so the odometry covering the sweep is in the bag before the cloud)
    sweep_ns = int(round(1e9 / sim.pattern.rate_hz)) if motion else 0
    pending: list[tuple[int, int, object]] = []
    for k in tqdm(range(len(stamps_ns)), desc=desc, unit='odom', file=sys.stderr):
        t = int(stamps_ns[k])
        bag.write_odometry(topics.odom, t, ODOM_FRAME, BASE_FRAME, odom_base[k], twist[k])
        bag.write_pose(topics.ground_truth, t, MAP_FRAME, gt_base[k])
        if tf:
            bag.write_tf(topics.tf, t, [(ODOM_FRAME, BASE_FRAME, odom_base[k]),
                                        (BASE_FRAME, LIDAR_FRAME, extrinsic)])
        if k % cloud_every == 0:
            pending.append((t + sweep_ns, t, xt32_cloud(sim, walk.poses[k], t / 1e9, rng, clock)))
            n_clouds += 1
        while pending and pending[0][0] <= t:
            due, stamp, cloud = pending.pop(0)
            bag.write_cloud(topics.points, stamp, LIDAR_FRAME, cloud, log_time_ns=due)
    for due, stamp, cloud in pending:    # sweeps still open at the end of the walk
        bag.write_cloud(topics.points, stamp, LIDAR_FRAME, cloud, log_time_ns=max(due, t))
    return n_clouds, int(stamps_ns[0])


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building, load_mesh, MeshMap
    from mesh_mcl_ros.ros.bag_io import BagWriter
    from mesh_mcl_ros.trajectories import generate_walk, odometry_with_drift
    from mesh_mcl_ros.worlds import as_built, load_building_mesh

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    if args.duration <= 0 or args.cloud_rate <= 0 or args.odom_rate < args.cloud_rate:
        raise InputError('need --duration > 0 and --odom-rate >= --cloud-rate > 0')
    rng = np.random.default_rng(args.seed)
    map_mesh = load_building_mesh(args.world) if args.world else \
        load_mesh(Path(args.mesh), cfg.mesh)
    building = Building.from_mesh(map_mesh, cfg)
    world_map = building.mesh_map if args.as_built == 'none' else \
        MeshMap.from_trimesh(as_built(map_mesh, args.as_built, args.seed, cfg.floors))
    sim = LidarSimulator(world_map, get_pattern(cfg.sensor, full=True), cfg.noise)
    walk = generate_walk(building, args.duration, args.odom_rate, rng)
    drifted = odometry_with_drift(walk, rng)
    extrinsic = np.asarray(cfg.node.lidar_extrinsic, float)
    step = max(1, int(round(args.odom_rate / args.cloud_rate)))
    with BagWriter(args.out, args.format) as bag:
        n_clouds, _ = write_walk(bag, sim, walk, drifted, extrinsic, step, rng, tf=args.tf,
                                 motion=not args.no_motion_distortion)
    log.info('wrote %s (%s): %d clouds, %d odometry and ground-truth messages, %.1f s',
             args.out, args.format, n_clouds, len(walk.stamps), walk.stamps[-1] - walk.stamps[0])
    return 0
