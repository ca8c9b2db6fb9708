"""The ``localizer`` node: thin glue around :class:`mesh_mcl_ros.localizer.Localizer`.

Parameters -> Config -> core objects -> convert at the boundary (KISS-ICP OdometryServer
style); no filtering or ray casting here.

Topics (names relative, remap as usual; nav2_amcl's equivalents in brackets):

* subscribes ``points`` (PointCloud2, sensor-data QoS) [scan], ``odom`` (nav_msgs/Odometry)
  [tf odom -> base], ``initialpose`` (PoseWithCovarianceStamped, optional) [initialpose];
* publishes ``pose`` (PoseWithCovarianceStamped of the base in ``node.global_frame_id``,
  reliable + transient local, depth 1) [amcl_pose: remap ``pose:=amcl_pose`` for nav2 tools],
  ``particle_cloud`` (PoseArray) [particle_cloud], ``hypotheses`` (MarkerArray of the MoG),
  ``map_mesh`` (Marker TRIANGLE_LIST of the map, latched; ``node.map_mesh_max_triangles``),
  ``/diagnostics`` (DiagnosticArray);
* services ``reinitialize_global_localization`` and ``request_nomotion_update``
  (std_srvs/Empty) [same names].

Inference never blocks the subscriptions: the cloud callback converts the message and stores
it in a one-slot queue (a cloud still waiting there when the next arrives is counted as
dropped); a worker thread runs :meth:`Localizer.process` and publishes. Malformed input is
logged (throttled) and skipped: the node never dies on input. After every update the
``node.global_frame_id`` -> odom transform goes out on ``/tf`` (``node.tf_broadcast``, stamped
``node.transform_tolerance_s`` after the cloud, as nav2_amcl does; a cloud that does not
update re-sends the last one stamped after itself) when ``tf2_msgs`` can be
imported -- a sourced ROS 2 install; the PyPI wheels of this venv lack it, and then the node
says so once and consumers use ``pose``.
"""

from __future__ import annotations

from dataclasses import dataclass
import sys
import threading
import time
import traceback
from typing import Any, Callable, Optional, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Empty
from visualization_msgs.msg import Marker, MarkerArray

try:                                  # a sourced ROS 2 install has it; the PyPI wheels not
    from tf2_msgs.msg import TFMessage
except ImportError:                   # pragma: no cover - depends on the install
    TFMessage = None

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import MeshMclError
from mesh_mcl_ros.ros import conversions, qos
from mesh_mcl_ros.ros.parameters import declare_config
from mesh_mcl_ros.ros.pointcloud2 import read_xyz_time

if TYPE_CHECKING:  # imported in LocalizerNode.__init__ (see there)
    from mesh_mcl_ros.localizer import Localizer, Update

NODE_NAME = 'mesh_mcl_localizer'
#: Throttle period of repeated warnings about bad input, seconds.
WARN_THROTTLE_S = 5.0
#: The worker re-checks its stop flag at least this often, seconds.
WORKER_WAIT_S = 0.2
#: destroy_node waits this long for the worker to finish an update, seconds.
WORKER_JOIN_S = 10.0
#: Requests a deactivation keeps for the next activation (they set the particles).
HELD_REQUESTS = ('initialpose', 'reinitialize')
DIAGNOSTIC_NAME = 'mesh_mcl_localizer: localization'

#: A core factory: ``(config, logger) -> Localizer`` (:class:`CoreFactory` by default).
Core = Callable[[Config, Any], 'Localizer']


@dataclass
class NodeCounters:
    """Input bookkeeping of the node itself (the Localizer counts the rest)."""

    clouds_received: int = 0
    clouds_rejected: int = 0    #: malformed PointCloud2 (logged, skipped)
    dropped_queue: int = 0      #: replaced in the one-slot queue before the worker took it
    #: replaced too, but the rate limit would have skipped it anyway (gated, not a drop)
    superseded_gated: int = 0
    odom_rejected: int = 0      #: non-finite / malformed odometry
    initialpose_rejected: int = 0


class LocalizerNode(LifecycleNode):
    """The localizer, an rclpy lifecycle node (nav2's lifecycle manager drives it through the
    standard ``lifecycle_msgs`` services). ``core`` builds the Localizer (inject sources for
    tests); other keyword arguments go to ``rclpy.node.Node`` (``context``,
    ``parameter_overrides``).

    States: *configure* builds the Localizer (mesh and model loaded; a clear error leaves the
    node unconfigured with the reason in the log) and the publishers; *activate* starts the
    subscriptions, services and diagnostics timer and publishes the map mesh; *deactivate*
    stops them (publishers off) but keeps the particles; *cleanup* frees the Localizer.
    ``node.autostart`` (default true) configures and activates at construction, so
    ``ros2 run mesh_mcl_ros localizer`` works as a plain node (and a configuration error
    raises, as before).
    """

    def __init__(self, core: Optional[Core] = None, *, node_name: str = NODE_NAME,
                 **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self)
        self._core = core
        self.localizer: Optional[Localizer] = None
        self.counters = NodeCounters()
        self.frames = self._frames()
        self.last_update: Optional[Update] = None
        #: receive -> pose published of the last update, ms (the bench reads it).
        self.last_latency_ms = float('nan')
        self._cond = threading.Condition()
        #: (stamp ns, points, receive time, per-point times s or None)
        self._slot: Optional[tuple[int, np.ndarray, float, Optional[np.ndarray]]] = None
        self._requests: list[tuple[Any, ...]] = []
        #: initial pose / re-initialisation requests accepted while active but not yet
        #: applied when the node deactivated: applied at the next activation, not lost
        self._held: list[tuple[Any, ...]] = []
        #: the running worker's stop flag (each worker its own: one still finishing a long
        #: search after a cleanup must not be restarted by the next configure's worker)
        self._stop = threading.Event()
        self._last_stamp_ns = 0
        self._tf_stamp_ns = -1                # the stamp of the last map -> odom sent
        self._worker: Optional[threading.Thread] = None
        self._inputs: list[Any] = []          # subscriptions, services, timer (while active)
        #: why the last configure failed (None: it did not)
        self.configure_error: Optional[Exception] = None
        self._initial_pose_applied = False
        self._config_names = frozenset(Config().flat())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.config.node.autostart:
            self.trigger_configure()
            if self.configure_error is not None:
                raise self.configure_error
            self.trigger_activate()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        # The core pulls in open3d and trimesh; importing it here, after rclpy.init, keeps
        # Ctrl-C during start-up working (trimesh's optional imports swallow
        # KeyboardInterrupt; rclpy's own handler then still shuts the context down).
        from mesh_mcl_ros.localizer import CoreFactory, validate_config

        self.configure_error = None
        try:
            self.config = declare_config(self)   # what was set while unconfigured counts
            self.frames = self._frames()
            validate_config(self.config)
            self.localizer = (self._core or CoreFactory())(self.config, self.get_logger())
        except MeshMclError as exc:
            self.configure_error = exc
            self.get_logger().error(f'configure failed, staying unconfigured: {exc}')
            return TransitionCallbackReturn.FAILURE
        except Exception as exc:   # rclpy would turn it into ERROR without a word
            self.configure_error = exc
            self.get_logger().error('configure failed, staying unconfigured:\n'
                                    + traceback.format_exc())
            return TransitionCallbackReturn.FAILURE
        self.pose_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped, 'pose',
                                                        qos.pose())
        self.particles_pub = self.create_lifecycle_publisher(PoseArray, 'particle_cloud',
                                                             qos.particle_cloud())
        self.hypotheses_pub = self.create_lifecycle_publisher(MarkerArray, 'hypotheses',
                                                              qos.hypotheses())
        self.diagnostics_pub = self.create_lifecycle_publisher(DiagnosticArray, '/diagnostics',
                                                               qos.diagnostics())
        self.map_mesh_pub = self.create_lifecycle_publisher(Marker, 'map_mesh', qos.map_mesh())
        self.tf_pub = None
        if self.config.node.tf_broadcast:
            if TFMessage is None:
                self.get_logger().warning(
                    'node.tf_broadcast: tf2_msgs cannot be imported (source a ROS 2 install '
                    'to get it), so no map -> odom transform is broadcast; use the pose topic')
            else:
                self.tf_pub = self.create_lifecycle_publisher(TFMessage, '/tf', qos.tf())
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, args=(self._stop,),
                                        name='localizer-worker', daemon=True)
        self._worker.start()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        node = self.config.node
        self._inputs = [
            self.create_subscription(PointCloud2, 'points', self._on_points,
                                     qos.points(node.points_qos_depth,
                                                node.points_qos_reliable)),
            self.create_subscription(Odometry, 'odom', self._on_odom,
                                     qos.odom(node.odom_qos_depth)),
            self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                     self._on_initialpose,
                                     qos.initialpose(node.initialpose_qos_depth)),
            self.create_service(Empty, 'reinitialize_global_localization',
                                self._on_reinitialize),
            self.create_service(Empty, 'request_nomotion_update', self._on_nomotion),
            self.create_timer(node.diagnostics_period_s, self.publish_diagnostics),
        ]
        result = super().on_activate(state)     # the publishers are active from here
        with self._cond:    # in front: a pose sent since the inputs exist is newer and wins
            held, self._held = self._held, []
        self._request(*held, front=True)
        try:
            self.publish_map_mesh()
        except Exception:          # a picture for RViz: never worth failing the activation
            self.get_logger().error('map_mesh not published:\n' + traceback.format_exc())
        if held:
            self.get_logger().info(f'applying {len(held)} request(s) received before the '
                                   'last deactivation: ' + ', '.join(r[0] for r in held))
        ip = self.config.initial_pose
        if ip.set and not self._initial_pose_applied:
            from mesh_mcl_ros import geometry

            pose = geometry.make_pose([ip.x, ip.y, ip.z], geometry.quat_from_yaw(ip.yaw))
            # in front too: an RViz pose sent meanwhile is newer
            self._request(('initialpose', pose, None), front=True)
            self._initial_pose_applied = True
            self.get_logger().info(f'initial pose from parameters: x {ip.x}, y {ip.y}, '
                                   f'z {ip.z}, yaw {ip.yaw}')
        self.get_logger().info(
            f'localizing in "{node.global_frame_id}" with {self.config.filter.num_particles} '
            f'particles, updates <= {node.max_update_rate_hz} Hz')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._drop_inputs()
        self.get_logger().info('deactivated: not listening or publishing; particles kept')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_worker()
        for name in ('pose_pub', 'particles_pub', 'hypotheses_pub', 'diagnostics_pub',
                     'map_mesh_pub', 'tf_pub'):
            pub = getattr(self, name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
                setattr(self, name, None)
        self.localizer = None
        self.last_update = None
        self._held = []            # they were meant for the localizer just dropped
        # a configure after this builds a new Localizer: the parameter pose applies again
        self._initial_pose_applied = False
        self._tf_stamp_ns = -1
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._drop_inputs()
        self._stop_worker()
        return TransitionCallbackReturn.SUCCESS

    def _drop_inputs(self) -> None:
        for entity in self._inputs:
            if hasattr(entity, 'cancel'):          # the timer
                entity.cancel()
                self.destroy_timer(entity)
            elif hasattr(entity, 'srv_type'):
                self.destroy_service(entity)
            else:
                self.destroy_subscription(entity)
        self._inputs = []
        with self._cond:
            self._slot = None
            # nothing left for the worker to publish while inactive; the pose requests the
            # user sent are kept for the next activation (a no-motion update is not)
            self._held += [r for r in self._requests if r[0] in HELD_REQUESTS]
            self._requests = []

    def _stop_worker(self) -> None:
        with self._cond:
            self._stop.set()
            self._cond.notify_all()
        w = self._worker
        if w is not None and w.is_alive() and threading.current_thread() is not w:
            w.join(timeout=WORKER_JOIN_S)
        self._worker = None

    # ------------------------------------------------------------------ callbacks (fast)
    def _on_points(self, msg: PointCloud2) -> None:
        t_received = time.perf_counter()
        self.counters.clouds_received += 1
        try:
            points, times = read_xyz_time(msg)
            stamp = conversions.stamp_ns(msg.header.stamp)
        except MeshMclError as exc:
            self.counters.clouds_rejected += 1
            self.get_logger().warning(f'skipping a PointCloud2: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        except Exception as exc:  # the node never dies on input
            self.counters.clouds_rejected += 1
            self.get_logger().error(f'skipping an unreadable PointCloud2: {exc!r}',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self.counters.clouds_received == 1:
            self.get_logger().info(
                f'first cloud: frame "{msg.header.frame_id}", {len(points)} points, '
                f'{"with" if times is not None else "without"} usable point times; '
                'node.lidar_extrinsic (base -> this frame) is '
                f'{list(self.config.node.lidar_extrinsic)}')
        with self._cond:
            if self._slot is not None:  # replaced before the worker took it
                if self.localizer.rate_limited(self._slot[0] / conversions.NS_PER_S):
                    self.counters.superseded_gated += 1
                else:
                    self.counters.dropped_queue += 1
            self._slot = (stamp, points, t_received, times)
            self._cond.notify()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp, pose, frame, child = conversions.odometry_from_msg(msg)
        except (MeshMclError, AttributeError, TypeError, ValueError) as exc:
            self.counters.odom_rejected += 1
            self.get_logger().warning(f'skipping an Odometry message: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        for key, got in (('odom', frame), ('base', child)):
            want = getattr(self.config.node, f'{key}_frame_id')
            if want and got and got != want:
                self.get_logger().warning(
                    f'odometry {key} frame is "{got}", parameter node.{key}_frame_id says '
                    f'"{want}"', throttle_duration_sec=WARN_THROTTLE_S)
            elif not want:
                self.frames[key] = got
        self.localizer.add_odometry(stamp, pose)
        with self._cond:
            self._cond.notify_all()         # a cloud may be waiting for this odometry

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        frame = self.config.node.global_frame_id
        try:
            if msg.header.frame_id not in ('', frame):
                raise MeshMclError(f'initialpose is in frame "{msg.header.frame_id}", expected '
                                   f'"{frame}" (no tf here to transform it)')
            pose = conversions.pose_from_msg(msg.pose.pose)
            cov = conversions.covariance_from_msg(msg.pose.covariance)
        except MeshMclError as exc:
            self.counters.initialpose_rejected += 1
            self.get_logger().warning(f'ignoring initialpose: {exc}')
            return
        self._request(('initialpose', pose, cov))

    def _on_reinitialize(self, request: Empty.Request, response: Empty.Response) -> Any:
        self.get_logger().info('global re-initialisation requested')
        self._request(('reinitialize',))
        return response

    def _on_nomotion(self, request: Empty.Request, response: Empty.Response) -> Any:
        self._request(('nomotion',))
        return response

    def _request(self, *reqs: tuple[Any, ...], front: bool = False) -> None:
        """Queue requests for the worker, after those waiting or (``front``) before them."""
        with self._cond:
            if front:
                self._requests[:0] = reqs
            else:
                self._requests.extend(reqs)
            self._cond.notify()

    # ------------------------------------------------------------------ worker
    def _run(self, stop: threading.Event) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: stop.is_set() or self._slot is not None
                                    or bool(self._requests), timeout=WORKER_WAIT_S)
                if stop.is_set():
                    return
                slot, self._slot = self._slot, None
                requests, self._requests = self._requests, []
            try:
                for req in requests:
                    self._apply(req)
                if slot is not None:
                    self._wait_for_odometry(slot[0], slot[3], stop)
                    self._process(*slot, stop=stop)
            except Exception:  # never let the worker die; log and go on
                if stop.is_set():   # cleaned up under it (the localizer is gone): just end
                    return
                self.get_logger().error('localizer update failed:\n' + traceback.format_exc(),
                                        throttle_duration_sec=WARN_THROTTLE_S)

    def _wait_for_odometry(self, stamp_ns: int, times: Optional[np.ndarray],
                           stop: Optional[threading.Event] = None) -> None:
        """Hold a cloud until odometry reaches its last point (LiDAR / IMU odometry comes
        after the scan it used), at most ``node.odom_tolerance_s`` of wall time: then it is
        processed with the odometry there is (held at the newest sample within that
        tolerance), as before."""
        end = stamp_ns / conversions.NS_PER_S
        if times is not None and len(times):
            end = max(end, float(np.max(times)))
        odometry = self.localizer.odometry

        def covered() -> bool:
            newest = odometry.newest_stamp
            return (stop is not None and stop.is_set()) or (newest is not None
                                                            and newest >= end)

        with self._cond:
            self._cond.wait_for(covered, timeout=self.config.node.odom_tolerance_s)

    def _apply(self, req: tuple[Any, ...]) -> None:
        if req[0] == 'reinitialize':
            self.localizer.reinitialize()
            self.publish_particles(self._now_or_last())
        elif req[0] == 'initialpose':
            self.localizer.set_initial_pose(req[1], req[2])
            self.publish_particles(self._now_or_last())
        elif req[0] == 'nomotion':
            self.localizer.request_nomotion_update()

    def _process(self, stamp_ns: int, points: np.ndarray, t_received: float,
                 times: Optional[np.ndarray] = None,
                 stop: Optional[threading.Event] = None) -> None:
        self._last_stamp_ns = stamp_ns
        no_odom = self.localizer.counters.dropped_no_odom
        gaps = self.localizer.counters.dropped_odom_gap
        try:
            update = self.localizer.process(stamp_ns / conversions.NS_PER_S, points, times)
        except MeshMclError as exc:
            self.get_logger().warning(f'cloud skipped: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        if stop is not None and stop.is_set():
            return      # stopped (cleaned up) during a long update: publish nothing
        if update is None:
            # a skipped cloud (rate limit, no motion, no odometry) keeps the last map -> odom
            # alive, re-stamped after it, as nav2_amcl does: lookups between updates would
            # otherwise extrapolate past the last transform's stamp
            self._broadcast_map_to_odom(self.last_update, stamp_ns, resend=True)
            if self.localizer.counters.dropped_no_odom > no_odom:
                span = self.localizer.odometry.span()
                have = 'no odometry received yet' if span is None else \
                    f'odometry covers {span[0]:.3f} .. {span[1]:.3f} s'
                self.get_logger().warning(
                    f'{self.localizer.counters.dropped_no_odom} cloud(s) dropped for want of '
                    f'odometry: this one is stamped {stamp_ns / conversions.NS_PER_S:.3f} s, '
                    f'{have} (node.odom_tolerance_s {self.config.node.odom_tolerance_s}); '
                    'do the clouds and the odometry share a clock (use_sim_time)?',
                    throttle_duration_sec=WARN_THROTTLE_S)
            if self.localizer.counters.dropped_odom_gap > gaps:
                self.get_logger().warning(
                    f'{self.localizer.counters.dropped_odom_gap} cloud(s) dropped inside a gap '
                    f'of the odometry longer than node.odom_max_gap_s '
                    f'{self.config.node.odom_max_gap_s} s (this one stamped '
                    f'{stamp_ns / conversions.NS_PER_S:.3f} s); the next cloud after it gets '
                    "the odometry's motion across the gap",
                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        frame = self.config.node.global_frame_id
        self.pose_pub.publish(conversions.estimate_to_msg(update.pose, update.covariance,
                                                          stamp_ns, frame))
        self._broadcast_map_to_odom(update, stamp_ns)
        self.last_latency_ms = (time.perf_counter() - t_received) * 1e3
        self.last_update = update
        self.publish_particles(stamp_ns)
        if update.mog is not None:    # None: no model (locate.seed_filter)
            self.hypotheses_pub.publish(conversions.mog_to_markers(update.mog, stamp_ns,
                                                                   frame))
        self.publish_diagnostics()

    def _frames(self) -> dict[str, str]:
        return {'odom': self.config.node.odom_frame_id, 'base': self.config.node.base_frame_id}

    def _on_set_parameters(self, params: list) -> Any:
        """Config parameters are read at configure: while configured, a change would be
        silently ignored, so it is refused with the way to apply it."""
        from rcl_interfaces.msg import SetParametersResult

        changed = sorted(p.name for p in params if p.name in self._config_names)
        if changed and self.localizer is not None:
            return SetParametersResult(
                successful=False,
                reason=f'{", ".join(changed)}: read at configure; deactivate, clean up, set '
                       'it and configure again')
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ TF
    def map_to_odom(self, update: Update, stamp_ns: int):
        """The ``global_frame_id -> odom`` TransformStamped of ``update`` (stamped
        ``node.transform_tolerance_s`` after the cloud), or None before the odometry has
        named its frame."""
        if update.odom is None or not self.frames['odom']:
            return None
        node = self.config.node
        return conversions.map_to_odom_msg(
            update.pose, update.odom,
            stamp_ns + int(round(node.transform_tolerance_s * conversions.NS_PER_S)),
            node.global_frame_id, self.frames['odom'])

    def _broadcast_map_to_odom(self, update: Optional[Update], stamp_ns: int,
                               resend: bool = False) -> None:
        """Send ``update``'s map -> odom on /tf stamped after the cloud at ``stamp_ns``; a
        ``resend`` of an earlier update's only when it is newer than the last one sent (a
        bag replayed again from its start still gets the transforms of its updates)."""
        if self.tf_pub is None or update is None:
            return
        transform = self.map_to_odom(update, stamp_ns)
        if transform is None:
            return
        stamp = conversions.stamp_ns(transform.header.stamp)
        if resend and stamp <= self._tf_stamp_ns:
            return
        self._tf_stamp_ns = stamp
        self.tf_pub.publish(TFMessage(transforms=[transform]))

    # ------------------------------------------------------------------ outputs
    def publish_map_mesh(self) -> bool:
        """The map on the latched ``map_mesh`` topic (once; False when there is no mesh or
        ``node.map_mesh_max_triangles`` is 0)."""
        mesh_map = getattr(self.localizer, 'mesh_map', None)
        budget = self.config.node.map_mesh_max_triangles
        if mesh_map is None or budget <= 0:
            return False
        t0 = time.perf_counter()
        marker = conversions.mesh_to_marker(mesh_map.vertices, mesh_map.faces,
                                            self.get_clock().now().nanoseconds,
                                            self.config.node.global_frame_id, budget)
        self.map_mesh_pub.publish(marker)
        self.get_logger().info(f'map mesh published on map_mesh: {len(marker.points) // 3} '
                               f'triangles ({(time.perf_counter() - t0) * 1e3:.0f} ms)')
        return True

    def publish_particles(self, stamp_ns: int) -> None:
        self.particles_pub.publish(conversions.particles_to_cdr(
            self.localizer.particle_poses(), stamp_ns, self.config.node.global_frame_id))

    def diagnostics(self) -> dict[str, Any]:
        """The figures published on ``/diagnostics`` (also handy for tests and the bench)."""
        loc = self.localizer.counters
        up = self.last_update
        nan = float('nan')
        return {
            'converged': bool(up.converged) if up else False,
            'beta': up.beta if up else nan,
            'clusters': up.n_clusters if up else 0,
            'n_eff': up.n_eff if up else nan,
            'model_latency_ms': up.model_latency_ms if up else nan,
            'process_latency_ms': up.process_latency_ms if up else nan,
            'receive_to_pose_ms': self.last_latency_ms,
            'updates': loc.updates,
            'clouds_received': self.counters.clouds_received,
            'clouds_rejected': self.counters.clouds_rejected,
            'dropped_scans': self.counters.dropped_queue + loc.dropped,
            'dropped_queue': self.counters.dropped_queue,
            'superseded_gated': self.counters.superseded_gated,
            'dropped_stale': loc.dropped_stale,
            'dropped_no_odom': loc.dropped_no_odom,
            'dropped_odom_gap': loc.dropped_odom_gap,
            'dropped_invalid': loc.dropped_invalid,
            'rate_limited': loc.rate_limited,
            'no_motion': loc.no_motion,
            'resets': loc.resets,
            'storey_moves': loc.storey_moves,
            'seeds': loc.seeds,
            'seed_failures': loc.seed_failures,
            'odom_rejected': self.counters.odom_rejected,
            'odom_out_of_order': loc.odom_out_of_order,
            'odom_frame': self.frames['odom'],
            'base_frame': self.frames['base'],
        }

    def publish_diagnostics(self) -> None:
        values = self.diagnostics()
        if self.last_update is None:
            message = 'waiting for clouds and odometry'
        else:
            message = 'converged' if values['converged'] else 'not converged'
        self.diagnostics_pub.publish(conversions.diagnostics_to_msg(
            DIAGNOSTIC_NAME, self.get_name(), bool(values['converged']), message, values,
            self._now_or_last()))

    def _now_or_last(self) -> int:
        now = self.get_clock().now().nanoseconds
        return now if now > 0 else self._last_stamp_ns

    def destroy_node(self) -> None:
        self._stop_worker()
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> int:
    """``ros2 run mesh_mcl_ros localizer --ros-args --params-file config/localizer.yaml``."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = LocalizerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MeshMclError as exc:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {exc}')
        code = 1
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C during start-up: rclpy has shut the context down under the constructor
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
