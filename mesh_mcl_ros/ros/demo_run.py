"""The demo's ROS half: a bag replayed into the real localizer node, in one process.

:func:`localize_through_node` starts, on a private DDS domain (its own rclpy ``Context``):

* a :class:`~mesh_mcl_ros.ros.localizer_node.LocalizerNode` whose core is the given
  observation source and Building (``CoreFactory``), every differing Config field passed as a
  ROS parameter, initialised globally (no ``initialpose``);
* a :class:`DemoListener` node subscribed to ``pose``, ``particle_cloud``, ``hypotheses`` and
  ``/diagnostics``, which pairs the k-th ``pose`` with the ``/diagnostics`` message whose
  ``updates`` counter is k (the node publishes both after every update) and reports each
  update through a callback;
* a player node publishing the bag's ``/points`` and ``/odom`` with
  :func:`mesh_mcl_ros.ros.replay.play` at ``replay_rate`` times real time.

Before the replay the listener calls the node's ``reinitialize_global_localization`` service
(as a user starting global localization would) and keeps the particle cloud the node
publishes in reply: the global initialisation, the first frame of the demo's animation.

The localizer and the listener each have a ``SingleThreadedExecutor`` spinning in its own
background thread (with rclpy's ``MultiThreadedExecutor`` the 50 Hz odometry reached the node
up to 2.5 s late on 2 loaded cores, and 12 of 51 clouds were dropped for lack of odometry;
with one executor per node the lag stayed under 0.2 s and none was), the replay runs in the
calling thread, the node's worker thread runs the filter. Every wait is bounded; the context
is shut down on every exit path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import threading
import time
from typing import Any, Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Empty
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.localizer import CoreFactory
from mesh_mcl_ros.ros import conversions, qos
from mesh_mcl_ros.ros.bag_io import Topics
from mesh_mcl_ros.ros.localizer_node import LocalizerNode
from mesh_mcl_ros.ros.replay import play, ReplayOptions

log = logging.getLogger(__name__)

LISTENER_NAME = 'mesh_mcl_demo_listener'
PLAYER_NAME = 'mesh_mcl_demo_replay'
#: Wait this long for publishers and subscribers to match before playing, seconds.
MATCH_WAIT_S = 10.0
#: After the bag is played: the run ends once every received cloud was taken by the worker,
#: no new update has come for SETTLE_S (longer than one update takes) and the listener has
#: every update, or after DRAIN_WAIT_S at most, seconds.
SETTLE_S = 3.0
DRAIN_WAIT_S = 30.0
POLL_S = 0.02
#: Listener ``pose`` subscription depth (reliable: a slow listener loses nothing).
LISTENER_DEPTH = 50


@dataclass
class NodeUpdate:
    """What the listener saw for one filter update of the node.

    Attributes:
        index: 1-based update number (the ``updates`` counter on ``/diagnostics``).
        stamp_ns: the ``pose`` header stamp (= the cloud's stamp), ns.
        pose: ``(7,)`` base pose in the map.
        covariance: ``(6, 6)`` of ``pose``.
        values: the ``/diagnostics`` key/values published with the update.
        particles: ``(N, 3)`` particle positions of ``particle_cloud`` at this stamp (None
            when that message was not received).
        means: ``(K, 3)`` MoG means of ``hypotheses`` at this stamp (or None).
    """

    index: int
    stamp_ns: int
    pose: np.ndarray
    covariance: np.ndarray
    values: dict[str, str]
    particles: Optional[np.ndarray] = None
    means: Optional[np.ndarray] = None


@dataclass
class NodeRun:
    """What :func:`localize_through_node` collected.

    Attributes:
        updates: one :class:`NodeUpdate` per filter update, in order.
        node_diagnostics: the node's final diagnostics figures (counters, latencies).
        published: messages published per bag topic.
        missed: updates the node made whose ``pose`` or ``/diagnostics`` the listener lacks.
        initial_particles: ``(N, 3)`` particle positions of the global initialisation (None
            when the node did not answer the re-initialisation request in time).
    """

    updates: list[NodeUpdate]
    node_diagnostics: dict[str, Any]
    published: dict[str, int] = field(default_factory=dict)
    missed: int = 0
    initial_particles: Optional[np.ndarray] = None


def parameter_overrides(cfg: Config) -> list[Parameter]:
    """ROS parameters for every field of ``cfg`` that differs from ``Config()`` (nested lists
    as YAML strings, as ``ros.parameters.declare_config`` reads them)."""
    defaults = Config().flat()
    out = []
    for name, value in cfg.flat().items():
        if value == defaults[name]:
            continue
        if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
            value = yaml.safe_dump(value, default_flow_style=True).strip()
        out.append(Parameter(name, value=value))
    return out


def _sphere_means(msg: MarkerArray) -> np.ndarray:
    """``(K, 3)`` centres of the MoG spheres of a ``hypotheses`` message."""
    pts = [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msg.markers
           if m.action == Marker.ADD and m.ns == conversions.MARKER_NS_SPHERES]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


class DemoListener:
    """Subscriber of everything the localizer node publishes (what a user would watch).

    ``on_update(NodeUpdate)`` is called once per update, as soon as its ``pose`` and its
    ``/diagnostics`` have both arrived (the particles and hypotheses are attached at the end,
    by stamp, in :meth:`updates`).
    """

    def __init__(self, context: Context,
                 on_update: Optional[Callable[[NodeUpdate], None]] = None) -> None:
        self.node = rclpy.create_node(LISTENER_NAME, context=context)
        self.on_update = on_update
        self._lock = threading.Lock()
        self.poses: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.diagnostics: dict[int, dict[str, str]] = {}
        self.particles: dict[int, np.ndarray] = {}
        self.means: dict[int, np.ndarray] = {}
        self.reported = 0
        n = self.node
        pose_qos = qos.pose()
        pose_qos.depth = LISTENER_DEPTH
        n.create_subscription(PoseWithCovarianceStamped, 'pose', self._on_pose, pose_qos)
        n.create_subscription(PoseArray, 'particle_cloud', self._on_particles,
                              qos.particle_cloud())
        n.create_subscription(MarkerArray, 'hypotheses', self._on_hypotheses, qos.hypotheses())
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                              qos.diagnostics())
        self.reinitialize = n.create_client(Empty, 'reinitialize_global_localization')
        self.initial_particles: Optional[np.ndarray] = None
        self._awaiting_initial = False

    # ------------------------------------------------------------------ callbacks
    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        item = (conversions.stamp_ns(msg.header.stamp), conversions.pose_from_msg(msg.pose.pose),
                conversions.covariance_from_msg(msg.pose.covariance))
        with self._lock:
            self.poses.append(item)
        self._report()

    def _on_particles(self, msg: PoseArray) -> None:
        xyz = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses],
                       dtype=np.float64).reshape(-1, 3)
        with self._lock:
            if self._awaiting_initial and not self.poses:
                self.initial_particles = xyz
                self._awaiting_initial = False
            else:
                self.particles[conversions.stamp_ns(msg.header.stamp)] = xyz

    def _on_hypotheses(self, msg: MarkerArray) -> None:
        stamps = [m.header.stamp for m in msg.markers if m.action == Marker.ADD]
        if stamps:
            with self._lock:
                self.means[conversions.stamp_ns(stamps[0])] = _sphere_means(msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        values = conversions.diagnostics_values(msg)
        try:
            k = int(values.get('updates', '0'))
        except ValueError:
            return
        if k > 0:
            with self._lock:
                # the last message with this count wins (a timer message may repeat it)
                self.diagnostics[k] = values
            self._report()

    def _report(self) -> None:
        while True:
            with self._lock:
                k = self.reported + 1
                if k > len(self.poses) or k not in self.diagnostics:
                    return
                self.reported = k
                update = self._update(k)
            if self.on_update is not None:
                try:
                    self.on_update(update)
                except Exception:  # a failing report must not stop the executor thread
                    log.exception('on_update failed for update %d', k)

    def _update(self, k: int) -> NodeUpdate:
        stamp, pose, cov = self.poses[k - 1]
        return NodeUpdate(k, stamp, pose, cov, dict(self.diagnostics[k]),
                          self.particles.get(stamp), self.means.get(stamp))

    def request_global_initialisation(self, timeout_s: float) -> Optional[np.ndarray]:
        """Call ``reinitialize_global_localization`` and wait (bounded) for the particle
        cloud the node publishes in reply; returns its positions ``(N, 3)`` or None."""
        if not self.reinitialize.wait_for_service(timeout_sec=timeout_s):
            log.warning('no reinitialize_global_localization service within %.0f s', timeout_s)
            return None
        with self._lock:
            self._awaiting_initial = True
        future = self.reinitialize.call_async(Empty.Request())
        _wait(lambda: future.done() and self.initial_particles is not None, timeout_s)
        with self._lock:
            self._awaiting_initial = False
            return self.initial_particles

    # ------------------------------------------------------------------ results
    @property
    def complete(self) -> int:
        """Updates with both their pose and their diagnostics received."""
        with self._lock:
            return min(len(self.poses), len(self.diagnostics))

    def updates(self) -> list[NodeUpdate]:
        """Every update received so far, particles and hypotheses attached by stamp."""
        with self._lock:
            n = min(len(self.poses), max(self.diagnostics, default=0))
            return [self._update(k) for k in range(1, n + 1) if k in self.diagnostics]

    def destroy(self) -> None:
        self.node.destroy_node()


def _wait(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(POLL_S)
    return cond()


def localize_through_node(bag_path: str, cfg: Config, source: Any, building: Any,
                          rng: np.random.Generator, *, replay_rate: float = 1.0,
                          domain_id: int = 0,
                          on_update: Optional[Callable[[NodeUpdate], None]] = None,
                          topics: Topics = Topics()) -> NodeRun:
    """Replay ``bag_path`` into a LocalizerNode and collect its output (module docstring).

    Args:
        bag_path: the bag (its ``/points`` and ``/odom`` are played).
        cfg: the configuration, passed to the node as ROS parameters.
        source: the observation source (an ``ObservationModel`` or an oracle); a ``bind``
            method, when it has one, is called with the node's Localizer.
        building: the map's Building (initial particles from its pose sampler).
        rng: the localizer's random generator.
        replay_rate: playback speed, times real time.
        domain_id: the DDS domain of this run.
        on_update: called (from an executor thread) once per update.
    """
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(domain_id))
    node = listener = player = None
    spinners: list[tuple[SingleThreadedExecutor, threading.Thread]] = []
    try:
        node = LocalizerNode(CoreFactory(source=source, building=building, rng=rng),
                             context=ctx, parameter_overrides=parameter_overrides(cfg))
        bind = getattr(source, 'bind', None)
        if callable(bind):
            bind(node.localizer)
        listener = DemoListener(ctx, on_update)
        player = rclpy.create_node(PLAYER_NAME, context=ctx)
        for name, n in (('localizer', node), ('listener', listener.node)):
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(n)
            thread = threading.Thread(target=executor.spin, name=f'demo-{name}', daemon=True)
            thread.start()
            spinners.append((executor, thread))
        if not _wait(lambda: listener.node.count_publishers('pose') > 0
                     and listener.node.count_publishers('particle_cloud') > 0, MATCH_WAIT_S):
            log.warning('the listener did not discover the node within %.0f s', MATCH_WAIT_S)
        initial = listener.request_global_initialisation(MATCH_WAIT_S)
        stats = play(player, str(bag_path), ReplayOptions(
            rate=replay_rate, topics=[topics.points, topics.odom],
            wait_for_subscribers_s=MATCH_WAIT_S))
        _drain(node, listener)
        updates = listener.updates()
        made = node.localizer.counters.updates
        missed = max(0, made - len(updates))
        if missed:
            log.warning('the listener lacks %d of the %d updates the node made', missed, made)
        return NodeRun(updates, node.diagnostics(), dict(stats.published), missed, initial)
    finally:
        for executor, thread in spinners:
            executor.shutdown(timeout_sec=2.0)
            thread.join(timeout=DRAIN_WAIT_S)
        for n in (player, node):
            if n is not None:
                n.destroy_node()
        if listener is not None:
            listener.destroy()
        rclpy.try_shutdown(context=ctx)


def _drain(node: LocalizerNode, listener: DemoListener) -> None:
    """Wait (bounded) until the node has processed what it received and the listener holds
    every update: no new update for SETTLE_S and ``listener.complete`` == updates made."""
    deadline = time.monotonic() + DRAIN_WAIT_S
    last, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        made = node.localizer.counters.updates
        c = node.counters
        taken = node.localizer.counters.clouds + c.dropped_queue + c.superseded_gated \
            + c.clouds_rejected
        if made != last or taken < c.clouds_received:
            last, since = made, time.monotonic()
        elif time.monotonic() - since >= SETTLE_S and listener.complete >= made:
            return
        time.sleep(POLL_S)
    log.warning('the node was still busy %.0f s after the bag ended', DRAIN_WAIT_S)
