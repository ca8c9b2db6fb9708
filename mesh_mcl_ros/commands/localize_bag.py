"""``mesh-mcl localize-bag BAG --mesh FILE_OR_WORLD [--model FILE] [--gt TUM] [--out DIR]
[--json]``: the node's pipeline offline, without middleware (without ``--model``: no trained
model, ``locate.seed_filter``).

Reads the bag's odometry and clouds in log-time order into a
:class:`~mesh_mcl_ros.localizer.Localizer` (the same gating, interpolation and extrinsic as
the node), seeded (``node.seed`` or ``--seed``), so a run is reproducible. Writes the
estimates (base poses in the map, one per filter update) as a TUM trajectory
``DIR/estimate.tum``; with ground truth (``--gt`` TUM file, else the bag's ground-truth topic
when present) also the metrics of :mod:`mesh_mcl_ros.metrics` (Recall@4/2/1/0.5 m and mean
error, ground truth interpolated at the estimate stamps) in ``DIR/metrics.json``, and with
``--json`` on stdout.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field
import json
import logging
from pathlib import Path
import sys
from typing import Optional

import numpy as np
from tqdm import tqdm

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import BagError, InputError
from mesh_mcl_ros.localizer import build_localizer, Counters, Localizer

log = logging.getLogger(__name__)


@dataclass
class BagRun:
    """The estimates of one run: stamps ``(U,)`` s, base poses ``(U, 7)`` in the map."""

    stamps: np.ndarray
    poses: np.ndarray
    converged: np.ndarray
    model_latency_ms: np.ndarray
    counters: Counters
    clouds_rejected: int = 0
    frames: dict = field(default_factory=dict)
    #: [first, last] header stamps (s) of the clouds and of the odometry read (None: none)
    cloud_range: Optional[tuple[float, float]] = None
    odom_range: Optional[tuple[float, float]] = None

    def explain(self) -> str:
        """Why clouds did not update the filter ('' when every cloud did or was gated)."""
        c = self.counters
        parts = []
        if c.dropped_no_odom:
            parts.append(f'{c.dropped_no_odom} without odometry at their stamp')
        if c.dropped_odom_gap:
            parts.append(f'{c.dropped_odom_gap} inside a gap of the odometry longer than '
                         'node.odom_max_gap_s')
        if self.clouds_rejected:
            parts.append(f'{self.clouds_rejected} with a rejected PointCloud2 layout')
        if c.dropped_stale:
            parts.append(f'{c.dropped_stale} not newer than the previous cloud')
        if c.dropped_invalid:
            parts.append(f'{c.dropped_invalid} with no valid point after preprocessing')
        if not parts:
            return ''

        def span(r):
            return 'none' if r is None else f'{r[0]:.3f} .. {r[1]:.3f} s'
        return (f'clouds dropped: {", ".join(parts)}; cloud stamps {span(self.cloud_range)}, '
                f'odometry stamps {span(self.odom_range)}')


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('localize-bag', help='run the localizer on a bag offline')
    p.add_argument('bag', nargs='+', help='ROS 1 .bag file(s) or ROS 2 bag directory(ies) '
                   '(.mcap / .db3); several: merged in time (one bag per sensor)')
    p.add_argument('--model', default='',
                   help='exported model file (mesh-mcl export); without one the filter is '
                        'seeded by the single-scan search of the mesh and weighed by the map '
                        'alone (locate.seed_filter)')
    p.add_argument('--mesh', required=True, help='the map: mesh / IFC file or a world name')
    p.add_argument('--gt', help='ground truth TUM file (default: the ground-truth topic)')
    p.add_argument('--out', default='results/localize_bag', help='output folder')
    p.add_argument('--points-topic', default='/points')
    p.add_argument('--odom-topic', default='/odom')
    p.add_argument('--gt-topic', default='/ground_truth')
    p.add_argument('--seed', type=int, default=None, help='random seed (default node.seed)')
    p.add_argument('--config', help='YAML config (or ROS parameter file) on the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.set_defaults(func=run)


#: ``localize-bag`` holds at most this many clouds waiting for the odometry past their end.
MAX_PENDING_CLOUDS = 10


def localize(bag_path: str | Path | list, localizer: Localizer, points_topic: str = '/points',
             odom_topic: str = '/odom') -> BagRun:
    """Feed a bag's odometry and clouds (log-time order) through ``localizer``.

    Malformed clouds are counted and skipped, as in the node.

    Raises:
        BagError: the bag lacks the points or the odometry topic, or ``odom_topic`` is not
            nav_msgs/Odometry.
    """
    from mesh_mcl_ros.ros.bag_io import BagReader, ODOMETRY
    from mesh_mcl_ros.ros.pointcloud2 import PointCloudError, read_xyz_time
    from mesh_mcl_ros.ros.readers import odometry_from_msg, stamp_s

    stamps, poses, converged, latency = [], [], [], []
    rejected = 0
    cloud_t: list[float] = []
    odom_t: list[float] = []
    frames: dict[str, str] = {}
    with BagReader(bag_path) as bag:
        for topic in (points_topic, odom_topic):
            if topic not in bag.topics:
                raise BagError(f'bag {bag_path} has no topic {topic} (it has '
                               f'{sorted(bag.topics)}); use --points-topic / --odom-topic')
        if bag.topics[odom_topic] != ODOMETRY:
            raise BagError(f'{odom_topic} holds {bag.topics[odom_topic]}, not {ODOMETRY}: '
                           '--odom-topic must name an odometry topic (odom -> base with its '
                           'frames); the topics of that type: '
                           f'{sorted(t for t, k in bag.topics.items() if k == ODOMETRY)}')
        total = bag.count(points_topic) + bag.count(odom_topic)
        # a cloud waits until odometry past its last point has been read (LiDAR / IMU
        # odometry is logged after the scan it used), at most MAX_PENDING_CLOUDS of them
        pending: list[tuple[float, float, np.ndarray, Optional[np.ndarray]]] = []

        def run(cloud) -> None:
            update = localizer.process(cloud[0], cloud[2], cloud[3])
            if update is not None:
                stamps.append(update.stamp)
                poses.append(update.pose)
                converged.append(update.converged)
                latency.append(update.model_latency_ms)

        for m in tqdm(bag.messages([points_topic, odom_topic]), total=total,
                      desc='localize-bag', unit='msg', file=sys.stderr):
            msg = m.msg
            if m.topic == odom_topic:
                try:
                    t, pose, frames['odom'], frames['base'] = odometry_from_msg(msg)
                except InputError:
                    continue
                localizer.add_odometry(t, pose)
                odom_t = [odom_t[0] if odom_t else t, t]
                while pending and pending[0][1] <= t:
                    run(pending.pop(0))
                continue
            try:
                points, times = read_xyz_time(msg)
            except PointCloudError as exc:
                rejected += 1
                log.warning('skipping a cloud at %.3f s: %s', m.log_time_ns / 1e9, exc)
                continue
            frames['lidar'] = str(msg.header.frame_id)
            t_cloud = stamp_s(msg.header.stamp)
            cloud_t = [cloud_t[0] if cloud_t else t_cloud, t_cloud]
            end = t_cloud if times is None or not len(times) else max(t_cloud, float(times.max()))
            pending.append((t_cloud, end, points, times))
            while pending and (len(pending) > MAX_PENDING_CLOUDS
                               or (odom_t and pending[0][1] <= odom_t[1])):
                run(pending.pop(0))
        for cloud in pending:             # the bag ended: what odometry there is
            run(cloud)
    return BagRun(np.asarray(stamps, float), np.asarray(poses, float).reshape(-1, 7),
                  np.asarray(converged, bool), np.asarray(latency, float),
                  localizer.counters, rejected, frames,
                  (min(cloud_t), max(cloud_t)) if cloud_t else None,
                  (min(odom_t), max(odom_t)) if odom_t else None)


def score(result: BagRun, gt_stamps: np.ndarray, gt_poses: np.ndarray,
          radii_m: list[float], max_gap_s: float = 0.0) -> dict:
    """Metrics of the estimates against ground truth interpolated at their stamps: only
    estimates inside the ground truth's time span count, and with ``max_gap_s`` > 0 only
    those whose two neighbouring ground-truth samples are at most that far apart
    (``eval.gt_max_gap_s``; the others are counted in ``unscored_gap``)."""
    from mesh_mcl_ros.metrics import (position_errors, summarize_errors, summarize_yaw,
                                      yaw_errors_deg)

    gt_stamps = np.asarray(gt_stamps, float)
    order = np.argsort(gt_stamps, kind='stable')     # a file need not be sorted
    gt_stamps, gt_poses = gt_stamps[order], np.asarray(gt_poses, float)[order]
    inside = (result.stamps >= gt_stamps.min()) & (result.stamps <= gt_stamps.max())
    if not inside.any():
        raise InputError('no estimate lies within the ground truth time span; check that '
                         'the ground truth and the bag use the same clock')
    gap = np.zeros(len(result.stamps), bool)
    if max_gap_s > 0 and len(gt_stamps) > 1:
        after = np.clip(np.searchsorted(gt_stamps, result.stamps), 1, len(gt_stamps) - 1)
        on_sample = (gt_stamps[after] == result.stamps) | (gt_stamps[after - 1] == result.stamps)
        gap = inside & ~on_sample & (gt_stamps[after] - gt_stamps[after - 1] > max_gap_s)
        inside &= ~gap
        if not inside.any():
            raise InputError(f'every estimate falls in a ground-truth gap longer than '
                             f'eval.gt_max_gap_s = {max_gap_s} s; raise it for sparse '
                             'ground truth, or 0 for no limit')
    t = result.stamps[inside]
    truth = np.stack([np.interp(t, gt_stamps, gt_poses[:, i]) for i in range(3)], axis=1)
    errors = position_errors(result.poses[inside, :3], truth)
    out = summarize_errors(errors, radii_m)
    true_yaw = np.interp(t, gt_stamps, np.unwrap(geometry.yaw_of(gt_poses[:, 3:])))
    out.update(summarize_yaw(yaw_errors_deg(geometry.yaw_of(result.poses[inside, 3:]),
                                            true_yaw)))
    out['scored'] = int(inside.sum())
    out['unscored_gap'] = int(gap.sum())
    out['final_error_m'] = float(errors[-1])
    return out


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.trajectories import Trajectory, write_tum

    cfg = Config.load(args.config) if args.config else Config()
    cfg.override(args.set)
    cfg.node.model_file, cfg.node.mesh_file = args.model, args.mesh
    seed = cfg.node.seed if args.seed is None else args.seed
    localizer = build_localizer(cfg, np.random.default_rng(seed), log=log)
    gt = _ground_truth(args)     # read first: a bad --gt must not cost the whole bag
    result = localize(args.bag, localizer, args.points_topic, args.odom_topic)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / 'estimate.tum', Trajectory(result.stamps, result.poses))
    summary: dict = {
        'bag': str(args.bag[0]) if len(args.bag) == 1 else [str(b) for b in args.bag],
        'updates': int(len(result.stamps)),
        'counters': asdict(result.counters), 'clouds_rejected': result.clouds_rejected,
        'frames': result.frames,
        'converged_fraction': float(result.converged.mean()) if len(result.converged) else 0.0,
        'model_latency_ms_p50': float(np.median(result.model_latency_ms))
        if len(result.model_latency_ms) else None,
        'seeds': int(result.counters.seeds),
        'trajectory': str(out / 'estimate.tum'), 'metrics': None,
    }
    if gt is not None and len(result.stamps):
        summary['metrics'] = score(result, gt[0], gt[1], cfg.eval.recall_radii_m,
                                   cfg.eval.gt_max_gap_s)
    why = result.explain()
    summary['dropped'] = why
    cfg.dump(out / 'config.yaml')
    (out / 'metrics.json').write_text(json.dumps(summary, indent=2) + '\n')
    if why:
        log.warning('localize-bag: %s', why)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write('\n')
    if not len(result.stamps):
        log.error('localize-bag: no cloud updated the filter (%s)',
                  why or 'every cloud was gated by the update rate / motion thresholds')
        return 1
    log.info('localize-bag: %d updates, metrics %s', len(result.stamps), summary['metrics'])
    return 0


def _ground_truth(args: argparse.Namespace) -> Optional[tuple[np.ndarray, np.ndarray]]:
    from mesh_mcl_ros.ros.bag_io import BagReader, read_poses
    from mesh_mcl_ros.trajectories import read_tum

    if args.gt:
        traj = read_tum(args.gt)
        return traj.stamps, traj.poses
    with BagReader(args.bag) as bag:
        if args.gt_topic not in bag.topics:
            log.info('no ground truth (no --gt, no %s in the bag): metrics skipped',
                     args.gt_topic)
            return None
    return read_poses(args.bag, args.gt_topic)
