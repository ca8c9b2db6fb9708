"""``node`` benchmark group: the localizer node in process with real rclpy (FastDDS).

* ``node_latency_ms_p50``: a 64k-ray XT32 PointCloud2 (simulated in the ``apartment`` world,
  PandarXT layout, ~3 MB) published -> the ``pose`` it causes received by a subscriber in the
  same process (two DDS hops, conversion, preprocessing, observation model, filter step with
  N = 1000 and DBSCAN, pose message). Every cloud triggers an update (rate limit and motion
  gate off), without the mesh (the paper's filter). ``node_internal_latency_ms_p50``: cloud
  callback entered -> pose published. ``node_latency_ms_p50_map_mode``: the same with the
  mesh loaded (map mode: the beam likelihood per particle; de-skew in both).
* ``node_dropped_fraction_at_10hz``: clouds published at 10 Hz of wall time (60 s, ``quick``:
  8 s) with odometry at 50 Hz and the shipped gating (updates <= 1 Hz: skipped clouds are
  gated, not dropped): the share of clouds whose information was lost: lost in transport,
  replaced in the one-slot queue while they would have updated the filter, or dropped by the
  localizer (stale, no odometry, nothing valid). Replaced clouds that the rate limit would
  have skipped anyway are reported apart (``node_clouds_superseded_but_gated``).
* ``node_rss_growth_mb_1k_to_10k`` (full mode only): resident memory after 10,000 clouds minus
  after 1,000.

The observation model is a real exported model when one is shipped
(``mesh_mcl_ros/assets/*.pt``), else a synthetic source (a fixed MoG, no network): the result
says which under ``node_observation_source``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
import statistics
import threading
import time
from typing import Any, Callable

import numpy as np

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import ASSETS_DIR, Config

log = logging.getLogger(__name__)

WORLD = 'apartment'     # the shipped model's world
#: Distinct simulated clouds cycled through.
N_CLOUDS = 4
LATENCY_REPEATS = 30
LATENCY_REPEATS_QUICK = 10
DROP_DURATION_S = 60.0
DROP_DURATION_QUICK_S = 8.0
CLOUD_HZ = 10.0
ODOM_PER_CLOUD = 5
MEMORY_CLOUDS = (1_000, 10_000)
#: Message stamp (s) where the 10 Hz run starts (after the latency run's stamps).
DROP_START_S = 10_000.0
#: Every wait of the benchmark is bounded by this, seconds.
WAIT_S = 10.0
#: Domain id of the benchmark's private DDS domain (per process: no cross-talk).
DOMAIN_ID = 1 + os.getpid() % 200


class _SyntheticSource:
    """A fixed MoG (three components) in place of the network."""

    def __init__(self) -> None:
        from mesh_mcl_ros.model.mog import MoG

        self.mog = MoG([[5.0, 5.0, 0.7], [15.0, 8.0, 0.7], [20.0, 3.0, 0.7]],
                       np.full((3, 2), 0.5), [0.5, 0.3, 0.2], 0.8)

    def predict(self, points: np.ndarray) -> Any:
        return self.mog


def _source() -> tuple[Any, str]:
    models = sorted(ASSETS_DIR.glob('*.pt')) if ASSETS_DIR.is_dir() else []
    if models:
        from mesh_mcl_ros.model import ObservationModel

        return ObservationModel.load(models[0]), str(models[0].name)
    return _SyntheticSource(), 'synthetic (no mesh_mcl_ros/assets/*.pt)'


def _clouds(cfg: Config, rng: np.random.Generator) -> tuple[list, Callable]:
    """Simulated full-pattern XT32 clouds and the building (its sampler, its mesh)."""
    from mesh_mcl_ros.ros.sim_clouds import xt32_cloud
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import build_world

    building = Building.from_mesh(build_world(WORLD), cfg)
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor, full=True), cfg.noise)
    poses = building.sampler.sample(N_CLOUDS, rng)
    return [xt32_cloud(sim, p, 0.0, rng) for p in poses], building


def _rss_mb() -> float:
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return float(line.split()[1]) / 1024.0
    return float('nan')


class _Rig:
    """The localizer node + a driver node, spun by one executor in a background thread."""

    def __init__(self, ctx: Any, source: Any, sampler: Callable, overrides: dict,
                 building: Any = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import PointCloud2

        from mesh_mcl_ros.localizer import CoreFactory
        from mesh_mcl_ros.ros import qos
        from mesh_mcl_ros.ros.localizer_node import LocalizerNode

        self.node = LocalizerNode(
            CoreFactory(source=source, init_sampler=sampler, building=building,
                        rng=np.random.default_rng(0)),
            context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in
                                              overrides.items()])
        self.driver = rclpy.create_node('bench_driver', context=ctx)
        self.points_pub = self.driver.create_publisher(PointCloud2, 'points', qos.replay())
        self.odom_pub = self.driver.create_publisher(Odometry, 'odom', qos.replay())
        self.received: dict[int, float] = {}
        self.driver.create_subscription(
            PoseWithCovarianceStamped, 'pose',
            lambda m: self.received.setdefault(
                m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                time.perf_counter()), qos.pose())
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.driver)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.wait(lambda: self.points_pub.get_subscription_count() > 0
                  and self.odom_pub.get_subscription_count() > 0)

    @staticmethod
    def wait(cond: Callable[[], bool], timeout_s: float = WAIT_S) -> bool:
        deadline = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < deadline:
            time.sleep(0.001)
        return cond()

    def odom(self, stamp_ns: int, x: float) -> None:
        from nav_msgs.msg import Odometry

        from mesh_mcl_ros.ros.conversions import pose_to_msg, stamp_msg

        msg = Odometry()
        msg.header.stamp = stamp_msg(stamp_ns)
        msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
        msg.pose.pose = pose_to_msg(geometry.make_pose([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]))
        self.odom_pub.publish(msg)

    def cloud(self, packed: Any, stamp_ns: int) -> float:
        from mesh_mcl_ros.ros.pointcloud2 import to_msg

        msg = to_msg(packed, stamp_ns, 'lidar')
        t = time.perf_counter()
        self.points_pub.publish(msg)
        return t

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=WAIT_S)
        self.driver.destroy_node()
        self.node.destroy_node()


def _latency(rig: _Rig, clouds: list, repeats: int) -> tuple[list[float], list[float]]:
    e2e, internal = [], []
    loc = rig.node.localizer
    for k in range(repeats + 2):  # two warm-up clouds
        t_ns = 1_000_000_000 * (k + 1)
        rig.odom(t_ns, 0.01 * k)
        rig.wait(lambda: (loc.odometry.newest_stamp or 0.0) >= t_ns / 1e9 - 1e-9)
        t_pub = rig.cloud(clouds[k % len(clouds)], t_ns)
        if not rig.wait(lambda: t_ns in rig.received):
            log.warning('no pose for cloud %d within %.0f s', k, WAIT_S)
            continue
        if k >= 2:
            e2e.append((rig.received[t_ns] - t_pub) * 1e3)
            internal.append(rig.node.last_latency_ms)
    return e2e, internal


def _dropped(rig: _Rig, clouds: list, duration_s: float) -> dict:
    loc, node = rig.node.localizer, rig.node
    lost0 = loc.counters.dropped
    received0 = node.counters.clouds_received
    queue0, gated0 = node.counters.dropped_queue, node.counters.superseded_gated
    updates0 = loc.counters.updates
    period = 1.0 / (CLOUD_HZ * ODOM_PER_CLOUD)
    n_odom = int(duration_s * CLOUD_HZ * ODOM_PER_CLOUD)
    start = time.monotonic()
    sent = 0
    base_ns = int(DROP_START_S * 1e9)
    for i in range(n_odom):
        due = start + i * period
        while time.monotonic() < due:
            time.sleep(max(0.0, min(0.002, due - time.monotonic())))
        t_ns = base_ns + int(i * period * 1e9)
        rig.odom(t_ns, 0.1 * i * period)   # 0.1 m/s
        if i % ODOM_PER_CLOUD == 0:
            rig.cloud(clouds[sent % len(clouds)], t_ns)
            sent += 1
    rig.wait(lambda: node._slot is None)
    time.sleep(0.5)  # late deliveries
    transport = sent - (node.counters.clouds_received - received0)
    queue = node.counters.dropped_queue - queue0
    pipeline = loc.counters.dropped - lost0
    return {
        'node_dropped_fraction_at_10hz': (transport + queue + pipeline) / sent,
        'node_clouds_sent_at_10hz': sent,
        'node_clouds_lost_in_transport': transport,
        'node_clouds_dropped_in_queue': queue,
        'node_clouds_dropped_stale_no_odom_invalid': pipeline,
        'node_clouds_superseded_but_gated': node.counters.superseded_gated - gated0,
        'node_updates_at_10hz': loc.counters.updates - updates0,
        'node_drop_duration_s': duration_s,
    }


def _memory(rig: _Rig, clouds: list, start_s: float) -> dict:
    loc = rig.node.localizer
    rss = {}
    base_ns = int(start_s * 1e9)
    for k in range(MEMORY_CLOUDS[-1]):
        t_ns = base_ns + k * 100_000_000
        rig.odom(t_ns, 0.01 * k)
        seen = loc.counters.clouds
        rig.cloud(clouds[k % len(clouds)], t_ns + 1)
        rig.wait(lambda: loc.counters.clouds > seen, 2.0)
        if k + 1 in MEMORY_CLOUDS:
            rss[k + 1] = _rss_mb()
    return {'node_rss_mb_after_1k': rss[MEMORY_CLOUDS[0]],
            'node_rss_mb_after_10k': rss[MEMORY_CLOUDS[1]],
            'node_rss_growth_mb_1k_to_10k': rss[MEMORY_CLOUDS[1]] - rss[MEMORY_CLOUDS[0]]}


def run(quick: bool) -> dict:
    import rclpy
    from rclpy.context import Context

    cfg = Config()
    rng = np.random.default_rng(0)
    source, source_name = _source()
    clouds, building = _clouds(cfg, rng)
    sampler = building.sampler.sample
    out: dict = {'node_observation_source': source_name,
                 'node_cloud_points': int(clouds[0].width),
                 'node_cloud_bytes': int(clouds[0].data.size),
                 'node_num_particles': cfg.filter.num_particles}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    try:
        rig = _Rig(ctx, source, sampler, {'node.max_update_rate_hz': 0.0,
                                          'node.update_min_d': 0.0})
        try:
            e2e, internal = _latency(rig, clouds,
                                     LATENCY_REPEATS_QUICK if quick else LATENCY_REPEATS)
        finally:
            rig.close()
        out['node_latency_ms_p50'] = statistics.median(e2e) if e2e else None
        out['node_internal_latency_ms_p50'] = statistics.median(internal) if internal else None
        out['node_latency_samples'] = len(e2e)
        # the product configuration: the mesh loaded, so map mode (beam likelihood of 64
        # beams x N particles) runs; registration only runs once converged (not here:
        # the clouds come from random poses; `refine_ms_p50` in the filter group)
        rig = _Rig(ctx, source, sampler, {'node.max_update_rate_hz': 0.0,
                                          'node.update_min_d': 0.0}, building)
        try:
            e2e, _ = _latency(rig, clouds, LATENCY_REPEATS_QUICK if quick else LATENCY_REPEATS)
        finally:
            rig.close()
        out['node_latency_ms_p50_map_mode'] = statistics.median(e2e) if e2e else None
        rig = _Rig(ctx, source, sampler, {})
        try:
            duration = DROP_DURATION_QUICK_S if quick else DROP_DURATION_S
            out.update(_dropped(rig, clouds, duration))
            if not quick:  # stamps go on where the 10 Hz run stopped
                out.update(_memory(rig, clouds, DROP_START_S + duration + 1.0))
        finally:
            rig.close()
    finally:
        rclpy.try_shutdown(context=ctx)
    return out
