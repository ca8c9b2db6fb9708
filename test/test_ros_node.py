"""The localizer node with real rclpy in process: a simulated walk, services, parameters.

The observation source is the exact synthetic one of test_localizer (a MoG on the ground
truth plus decoys), injected through the node's core factory; no model, no mesh. Every wait is
bounded. The helpers here are shared with test_ros_adversarial.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Empty
from test_localizer import cloud, EXTRINSIC, OracleSource, odom_of, uniform_sampler, walk
from visualization_msgs.msg import MarkerArray

from mesh_mcl_ros import geometry
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.localizer import CoreFactory
from mesh_mcl_ros.ros import conversions, pointcloud2 as pc2, qos
from mesh_mcl_ros.ros.localizer_node import LocalizerNode, main

from conftest import REPO

#: One DDS domain per test session (no cross-talk with other sessions on this machine).
DOMAIN_ID = 1 + os.getpid() % 200
NS = conversions.NS_PER_S


@contextlib.contextmanager
def ros_context():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def small_overrides(**extra) -> list[Parameter]:
    values = {'filter.num_particles': 400, 'filter.dbscan_min_samples': 40,
              'preprocess.num_points': 128,
              'node.lidar_extrinsic': [float(v) for v in EXTRINSIC]}
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


def odom_msg(stamp_s: float, pose: np.ndarray) -> Odometry:
    msg = Odometry()
    msg.header.stamp = conversions.stamp_msg(round(stamp_s * NS))
    msg.header.frame_id = 'odom'
    msg.child_frame_id = 'base_link'
    msg.pose.pose = conversions.pose_to_msg(pose)
    return msg


def cloud_msg(stamp_s: float, points: np.ndarray) -> PointCloud2:
    n = len(points)
    return pc2.to_msg(pc2.pack_xt32(points, np.full(n, stamp_s), np.arange(n) % 32),
                      round(stamp_s * NS), 'lidar')


class Driver:
    """The test side: publishers, subscribers, service clients, and a bounded spin."""

    def __init__(self, ctx: Context, node: LocalizerNode, wait: bool = True) -> None:
        self.loc_node = node
        self.node = rclpy.create_node('test_driver', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(node)
        self.executor.add_node(self.node)
        n = self.node
        self.points_pub = n.create_publisher(PointCloud2, 'points', qos.replay())
        self.odom_pub = n.create_publisher(Odometry, 'odom', qos.replay())
        self.initialpose_pub = n.create_publisher(PoseWithCovarianceStamped, 'initialpose',
                                                  qos.replay())
        self.poses: list[PoseWithCovarianceStamped] = []
        self.particles: list[PoseArray] = []
        self.markers: list[MarkerArray] = []
        self.diagnostics: list[DiagnosticArray] = []
        n.create_subscription(PoseWithCovarianceStamped, 'pose', self.poses.append, qos.pose())
        n.create_subscription(PoseArray, 'particle_cloud', self.particles.append,
                              qos.particle_cloud())
        n.create_subscription(MarkerArray, 'hypotheses', self.markers.append, qos.hypotheses())
        n.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                              qos.diagnostics())
        self.reinit = n.create_client(Empty, 'reinitialize_global_localization')
        self.nomotion = n.create_client(Empty, 'request_nomotion_update')
        assert not wait or self.spin_until(
            lambda: self.points_pub.get_subscription_count() > 0
            and self.odom_pub.get_subscription_count() > 0
            and self.node.count_publishers('pose') > 0, 10.0)

    def spin_until(self, cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.005)
        return cond()

    def call(self, client, timeout_s: float = 5.0, request=None):
        assert client.wait_for_service(timeout_sec=timeout_s)
        future = client.call_async(Empty.Request() if request is None else request)
        assert self.spin_until(future.done, timeout_s), 'service call timed out'
        return future.result()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.loc_node.destroy_node()


def make_node(ctx: Context, stamps, base, overrides=None) -> tuple[LocalizerNode, OracleSource]:
    src = OracleSource(stamps, geometry.compose(base, EXTRINSIC)[:, :3])
    node = LocalizerNode(CoreFactory(source=src, init_sampler=uniform_sampler,
                                     rng=np.random.default_rng(3)),
                         context=ctx, parameter_overrides=overrides or small_overrides())
    src.clock = lambda: node.localizer.current_stamp
    return node, src


def drive(drv: Driver, stamps, base, rng, start: int, stop: int, cloud_every: int = 5) -> None:
    """Odometry at every stamp (50 Hz) and a cloud every ``cloud_every`` (10 Hz); each cloud
    waits (bounded) for the worker to take it, so none is dropped by the test's own speed."""
    odom = odom_of(base)
    loc = drv.loc_node.localizer
    for i in range(start, stop):
        drv.odom_pub.publish(odom_msg(stamps[i], odom[i]))
        if i % cloud_every:
            continue
        assert drv.spin_until(lambda: (loc.odometry.newest_stamp or 0.0) >= stamps[i] - 1e-6)
        seen = loc.counters.clouds
        drv.points_pub.publish(cloud_msg(stamps[i] + 0.004, cloud(rng)))
        assert drv.spin_until(lambda: loc.counters.clouds > seen)


def spread_xy(msg: PoseArray) -> float:
    xy = np.array([[p.position.x, p.position.y] for p in msg.poses])
    return float(np.sqrt(xy.var(axis=0).sum()))


def share_near(msg: PoseArray, xy: np.ndarray, radius_m: float = 1.0) -> float:
    """Share of the particles within ``radius_m`` of ``xy`` (decoy injections sit far away)."""
    got = np.array([[p.position.x, p.position.y] for p in msg.poses])
    return float(np.mean(np.linalg.norm(got - xy, axis=1) < radius_m))


def pose_error(drv: Driver, stamps, base) -> float:
    msg = drv.poses[-1]
    i = int(np.argmin(np.abs(stamps + 0.004 - conversions.stamp_s(msg.header.stamp))))
    return float(np.linalg.norm(conversions.pose_from_msg(msg.pose.pose)[:3] - base[i, :3]))


# ---------------------------------------------------------------------------------- tests
@pytest.fixture(scope='module')
def walked():
    """A node that has localized along the first 15 s of a walk (at most 5 Hz updates)."""
    rng = np.random.default_rng(7)
    stamps, base = walk(30.0)
    with ros_context() as ctx:
        node, src = make_node(ctx, stamps, base,
                              small_overrides(**{'node.max_update_rate_hz': 5.0}))
        drv = Driver(ctx, node)
        try:
            drive(drv, stamps, base, rng, 0, 750)
            # at 0.5 m/s, update_min_d = 0.2 m gates updates to every 0.4 s
            assert drv.spin_until(lambda: len(drv.poses) == node.localizer.counters.updates)
            yield drv, node, stamps, base, rng
        finally:
            drv.close()


def test_walk_pose_converges_and_topics_are_complete(walked):
    drv, node, stamps, base, _ = walked
    assert pose_error(drv, stamps, base) < 1.0
    msg = drv.poses[-1]
    assert msg.header.frame_id == 'map'
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and np.allclose(cov, cov.T) and cov[0, 0] > 0
    # the stamp is exactly the cloud's stamp
    assert any(conversions.stamp_ns(msg.header.stamp) == round((t + 0.004) * NS) for t in stamps)
    assert drv.spin_until(lambda: bool(drv.particles) and bool(drv.markers))
    cloud_msg_ = drv.particles[-1]
    assert cloud_msg_.header.frame_id == 'map' and len(cloud_msg_.poses) == 400
    assert share_near(cloud_msg_, base[749, :2]) > 0.8
    markers = drv.markers[-1].markers
    assert len(markers) == 1 + 2 * 3 and markers[1].scale.x == pytest.approx(0.6)
    assert drv.spin_until(lambda: bool(drv.diagnostics))
    values = conversions.diagnostics_values(drv.diagnostics[-1])
    assert values['converged'] == 'true' and int(values['clusters']) >= 1
    assert float(values['beta']) == pytest.approx(0.9) and float(values['n_eff']) > 0
    assert values['dropped_scans'] == '0' and int(values['rate_limited']) > 0
    assert values['odom_frame'] == 'odom' and values['base_frame'] == 'base_link'
    assert values['storey_moves'] == '0'          # no mesh here: no storey test
    # the map -> odom transform (broadcast on /tf where tf2_msgs exists) composes back
    from mesh_mcl_ros import geometry
    up = node.last_update
    tf = node.map_to_odom(up, 5_000_000_000)
    assert (tf.header.frame_id, tf.child_frame_id) == ('map', 'odom')
    assert tf.header.stamp.sec == 6                # + node.transform_tolerance_s
    tr, rot = tf.transform.translation, tf.transform.rotation
    back = geometry.compose(np.array([tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w]), up.odom)
    np.testing.assert_allclose(back[:3], up.pose[:3], atol=1e-6)
    assert node.localizer.counters.updates >= 35


def test_reinitialize_spreads_then_reconverges(walked):
    drv, node, stamps, base, rng = walked
    before = len(drv.particles)
    drv.call(drv.reinit)
    # the node publishes the re-initialised set at once (a late converged set may precede it)
    assert drv.spin_until(lambda: any(spread_xy(m) > 5.0 for m in drv.particles[before:]))
    drive(drv, stamps, base, rng, 750, 1500)
    assert drv.spin_until(lambda: conversions.stamp_s(drv.poses[-1].header.stamp)
                          > stamps[1400])
    assert pose_error(drv, stamps, base) < 1.0
    assert share_near(drv.particles[-1], base[1499, :2]) > 0.8


def test_initialpose_and_nomotion_service():
    rng = np.random.default_rng(5)
    stamps, base = walk(4.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(
            **{'node.nomotion_update_rate_hz': 0.0}))
        drv = Driver(ctx, node)
        try:
            target = geometry.make_pose([12.0, 4.0, 0.3], geometry.quat_from_yaw(2.0))
            msg = PoseWithCovarianceStamped()
            msg.header.frame_id = 'map'
            msg.pose.pose = conversions.pose_to_msg(target)
            msg.pose.covariance = np.diag([0.01, 0.01, 1e-4, 1e-4, 1e-4, 0.01]).reshape(36)
            drv.initialpose_pub.publish(msg)
            assert drv.spin_until(lambda: bool(drv.particles))
            got = np.array([[p.position.x, p.position.y] for p in drv.particles[-1].poses])
            np.testing.assert_allclose(got.mean(0), target[:2], atol=0.05)
            drive(drv, stamps, base, rng, 0, 60)
            n = node.localizer.counters.updates
            assert n == 1 and node.localizer.counters.no_motion > 0   # standing still
            drv.call(drv.nomotion)
            drive(drv, stamps, base, rng, 60, 66)
            assert node.localizer.counters.updates == n + 1
        finally:
            drv.close()


@pytest.mark.parametrize('name,value', [('node.update_min_d', -1.0),
                                        ('filter.num_particles', 'many'),
                                        ('node.lidar_extrinsic', [1.0, 2.0])])
def test_invalid_parameters_are_refused_at_startup(name, value):
    stamps, base = walk(1.0)
    with ros_context() as ctx:
        with pytest.raises(ConfigError, match=name.replace('.', r'\.')):
            make_node(ctx, stamps, base, small_overrides(**{name: value}))


def test_main_exits_nonzero_on_invalid_parameter(monkeypatch, capfd):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))
    code = main(['localizer', '--ros-args', '-p', 'node.max_update_rate_hz:=-3.0',
                 '--log-level', 'fatal'])
    assert code == 1
    assert 'node.max_update_rate_hz' in capfd.readouterr().err


def test_parameter_file_sets_the_config(tmp_path):
    """config/localizer.yaml is a valid ROS parameter file for the node and for Config.load."""
    shipped = Config.load(REPO / 'config' / 'localizer.yaml')
    assert shipped.node.max_update_rate_hz == 1.0 and shipped.filter.num_particles == 1000
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    filter:\n      num_particles: 123\n'
                      '      kappa_s2r: 1\n    node:\n      global_frame_id: world\n'
                      '      points_qos_reliable: true\n'
                      '    model:\n      sa_mlps: "[[8, 8], [16, 16], [32, 32]]"\n')
    stamps, base = walk(1.0)
    with ros_context() as ctx:
        src = OracleSource(stamps, base[:, :3])
        node = LocalizerNode(CoreFactory(source=src, init_sampler=uniform_sampler),
                             context=ctx,
                             cli_args=['--ros-args', '--params-file', str(params)])
        try:
            assert node.config.filter.num_particles == 123
            assert node.config.filter.kappa_s2r == 1.0
            assert node.config.node.global_frame_id == 'world'
            assert node.config.model.sa_mlps == [[8, 8], [16, 16], [32, 32]]
            assert node.localizer.filter.particles.shape == (123, 7)
            points = next(sub for sub in node.subscriptions if sub.topic_name == '/points')
            assert points.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            # every Config field is a declared parameter
            assert all(node.has_parameter(k) for k in Config().flat())
        finally:
            node.destroy_node()


def test_map_mesh_is_latched_and_decimated_to_the_budget():
    """The building's mesh goes out once on the latched map_mesh topic: a subscriber that
    joins later still gets it, decimated to node.map_mesh_max_triangles."""
    from meshes import l_room
    from visualization_msgs.msg import Marker

    from mesh_mcl_ros.mesh.scene import MeshMap

    mesh = l_room().subdivide().subdivide()          # 36 * 16 = 576 triangles
    mesh_map = MeshMap.from_trimesh(mesh)

    class Building:
        sampler = type('S', (), {'sample': staticmethod(uniform_sampler)})()

    Building.mesh_map = mesh_map
    stamps = np.arange(0.0, 2.0, 0.02)
    with ros_context() as ctx:
        src = OracleSource(stamps, np.zeros((len(stamps), 3)))
        node = LocalizerNode(CoreFactory(source=src, building=Building(),
                                         rng=np.random.default_rng(3)), context=ctx,
                             parameter_overrides=small_overrides(
                                 **{'node.map_mesh_max_triangles': 200}))
        drv = Driver(ctx, node)
        got: list[Marker] = []
        drv.node.create_subscription(Marker, 'map_mesh', got.append, qos.map_mesh())
        try:
            assert drv.spin_until(lambda: len(got) == 1)
        finally:
            drv.close()
    m = got[0]
    assert m.type == Marker.TRIANGLE_LIST and m.header.frame_id == 'map'
    tri = len(m.points) // 3
    assert len(m.points) % 3 == 0 and 50 <= tri <= 200 < len(mesh.faces)
    pts = np.array([[p.x, p.y, p.z] for p in m.points])
    # decimation keeps the room: every corner on the original surface, the bounds unchanged
    assert float(np.max(mesh_map.distance(pts))) < 0.05
    np.testing.assert_allclose(pts.min(axis=0), mesh.bounds[0], atol=0.05)
    np.testing.assert_allclose(pts.max(axis=0), mesh.bounds[1], atol=0.05)


def test_rviz_config_shows_the_node_topics():
    import pathlib

    import yaml

    cfg = yaml.safe_load((pathlib.Path(__file__).parents[1] / 'config' / 'mesh_mcl.rviz')
                         .read_text())
    manager = cfg['Visualization Manager']
    topics = {d['Topic']['Value'] for d in manager['Displays'] if 'Topic' in d}
    assert topics == {'map_mesh', 'particle_cloud', 'hypotheses', 'pose', 'points'}
    assert manager['Global Options']['Fixed Frame'] == 'map'
    assert any(d['Class'] == 'rviz_default_plugins/TF' for d in manager['Displays'])


def test_lifecycle_driven_through_lifecycle_msgs_services(capfd):
    """nav2's lifecycle manager path: unconfigured -> configure -> activate -> deactivate ->
    activate -> deactivate -> cleanup -> shutdown through ~/change_state, publishing poses only
    while active, the particles kept over a deactivation."""
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    rng = np.random.default_rng(5)
    stamps, base = walk(8.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(**{'node.autostart': False}))
        drv = Driver(ctx, node, wait=False)
        change = drv.node.create_client(ChangeState, '/mesh_mcl_localizer/change_state')
        get = drv.node.create_client(GetState, '/mesh_mcl_localizer/get_state')

        def go(transition: int) -> bool:
            req = ChangeState.Request()
            req.transition.id = transition
            return drv.call(change, request=req).success

        def state() -> int:
            return drv.call(get, request=GetState.Request()).current_state.id

        sent: set[int] = set()

        def feed(start: int, stop: int) -> None:
            for i in range(start, stop):
                drv.odom_pub.publish(odom_msg(stamps[i], base[i]))
                if i % 10 == 0:
                    sent.add(round((stamps[i] + 0.004) * NS))
                    drv.points_pub.publish(cloud_msg(stamps[i] + 0.004, cloud(rng)))
                drv.spin_until(lambda: False, 0.01)

        def mine() -> int:      # poses of this test's clouds (not another test's latched one)
            return sum(conversions.stamp_ns(m.header.stamp) in sent for m in drv.poses)

        try:
            assert state() == State.PRIMARY_STATE_UNCONFIGURED and node.localizer is None
            assert go(Transition.TRANSITION_CONFIGURE)
            assert state() == State.PRIMARY_STATE_INACTIVE and node.localizer is not None
            feed(0, 40)                           # not subscribed yet: nothing happens
            assert mine() == 0 and node.localizer.counters.clouds == 0
            assert go(Transition.TRANSITION_ACTIVATE)
            assert state() == State.PRIMARY_STATE_ACTIVE
            assert drv.spin_until(lambda: drv.points_pub.get_subscription_count() > 0)
            feed(40, 200)
            assert drv.spin_until(lambda: mine() > 0)
            assert go(Transition.TRANSITION_DEACTIVATE)
            assert state() == State.PRIMARY_STATE_INACTIVE
            particles = node.localizer.filter.particles.copy()
            n_poses, updates = mine(), node.localizer.counters.updates
            feed(200, 300)
            assert mine() == n_poses and node.localizer.counters.updates == updates
            np.testing.assert_array_equal(node.localizer.filter.particles, particles)
            assert go(Transition.TRANSITION_ACTIVATE)
            feed(300, 400)
            assert drv.spin_until(lambda: mine() > n_poses)
            assert go(Transition.TRANSITION_DEACTIVATE)
            assert go(Transition.TRANSITION_CLEANUP)
            assert state() == State.PRIMARY_STATE_UNCONFIGURED and node.localizer is None
            assert go(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            assert state() == State.PRIMARY_STATE_FINALIZED
        finally:
            drv.close()


def test_a_bad_model_path_leaves_the_node_unconfigured(capfd):
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    with ros_context() as ctx:
        node = LocalizerNode(context=ctx, parameter_overrides=small_overrides(**{
            'node.autostart': False, 'node.mesh_file': 'hall',
            'node.model_file': '/nonexistent/model.pt'}))
        drv = Driver(ctx, node, wait=False)
        change = drv.node.create_client(ChangeState, '/mesh_mcl_localizer/change_state')
        get = drv.node.create_client(GetState, '/mesh_mcl_localizer/get_state')
        try:
            req = ChangeState.Request()
            req.transition.id = Transition.TRANSITION_CONFIGURE
            assert not drv.call(change, 30.0, req).success
            assert drv.call(get, request=GetState.Request()).current_state.id == \
                State.PRIMARY_STATE_UNCONFIGURED
            assert node.localizer is None and node.configure_error is not None
        finally:
            drv.close()
    err = capfd.readouterr().err
    assert 'configure failed, staying unconfigured' in err and '/nonexistent/model.pt' in err


def test_initial_pose_parameters_place_the_particles():
    """nav2_amcl's set_initial_pose / initial_pose.*: here initial_pose.set / .x .y .z .yaw."""
    stamps, base = walk(2.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(**{
            'initial_pose.set': True, 'initial_pose.x': 3.0, 'initial_pose.y': -2.0,
            'initial_pose.yaw': 1.0}))
        drv = Driver(ctx, node)
        try:
            want = geometry.compose(geometry.make_pose([3.0, -2.0, 0.0],
                                                       geometry.quat_from_yaw(1.0)), EXTRINSIC)

            def near() -> bool:
                p = node.localizer.filter.particles
                return float(np.median(np.linalg.norm(p[:, :2] - want[:2], axis=1))) < 1.0
            assert drv.spin_until(near)
            yaw = geometry.yaw_of(node.localizer.filter.particles[:, 3:])
            assert abs(float(np.median(yaw)) - geometry.yaw_of(want[None, 3:])[0]) < 0.2
            # nav2's lifecycle reset builds a new Localizer: the parameter pose applies again
            first = node.localizer
            node.trigger_deactivate()
            node.trigger_cleanup()
            node.trigger_configure()
            node.trigger_activate()
            assert node.localizer is not first and drv.spin_until(near)
        finally:
            drv.close()


def test_an_initial_pose_queued_at_deactivation_applies_at_the_next_activation():
    """A pose sent (RViz) just before a deactivation, not yet taken by the worker, is kept
    and applied when the node is activated again -- not dropped with the queued clouds."""
    stamps, base = walk(2.0, still=True)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides())
        drv = Driver(ctx, node)
        try:
            pose = geometry.make_pose([4.0, 1.0, 0.0], geometry.quat_from_yaw(-0.5))
            want = geometry.compose(pose, EXTRINSIC)

            def near() -> bool:
                p = node.localizer.filter.particles
                return float(np.median(np.linalg.norm(p[:, :2] - want[:2], axis=1))) < 1.0
            assert not near()
            with node._cond:         # the worker cannot take it before the deactivation
                node._request(('initialpose', pose, None))
                node._request(('nomotion',))
                node.trigger_deactivate()
            time.sleep(0.5)
            assert not near()
            node.trigger_activate()
            assert drv.spin_until(near)
            assert node._held == []
        finally:
            drv.close()


def test_parameters_set_while_unconfigured_apply_at_configure_and_are_refused_after():
    """Config parameters are read at configure: set while unconfigured they take effect
    there; set while configured they are refused (not silently ignored)."""
    stamps, base = walk(2.0)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(**{'node.autostart': False}))
        try:
            assert node.set_parameters([Parameter('filter.num_particles', value=250)])[0] \
                .successful
            node.trigger_configure()
            assert node.localizer.filter.particles.shape == (250, 7)
            result = node.set_parameters([Parameter('filter.num_particles', value=300)])[0]
            assert not result.successful and 'read at configure' in result.reason
            assert node.get_parameter('filter.num_particles').value == 250
            assert node.set_parameters([Parameter('use_sim_time', value=False)])[0].successful
        finally:
            node.destroy_node()


def test_each_update_broadcasts_map_to_odom_where_tf2_msgs_exists(monkeypatch):
    """The /tf wiring, with stand-ins for tf2_msgs (not installable from PyPI): every
    update sends one map -> odom transform, stamped transform_tolerance_s after its cloud,
    that composes with the odometry back to the published pose; a cloud that does not update
    (the rate limit) sends the last one again, stamped after itself (nav2_amcl's keep-alive),
    so the stamps keep rising with the clouds."""
    from mesh_mcl_ros.ros import localizer_node

    sent = []

    class FakeTFMessage:
        def __init__(self, transforms):
            self.transforms = transforms

    class FakePublisher:
        def publish(self, msg):
            sent.append(msg)

    monkeypatch.setattr(localizer_node, 'TFMessage', FakeTFMessage)
    rng = np.random.default_rng(2)
    stamps, base = walk(6.0)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(**{'node.autostart': False}))
        monkeypatch.setattr(node, 'create_lifecycle_publisher',
                            lambda cls, topic, qos_: FakePublisher() if topic == '/tf'
                            else type(node).create_lifecycle_publisher(node, cls, topic, qos_))
        node.trigger_configure()
        node.trigger_activate()
        drv = Driver(ctx, node)
        try:
            drive(drv, stamps, base, rng, 0, 250)
            # (not drv.poses: a latched pose of another test's node may arrive there too)
            assert drv.spin_until(lambda: node.localizer.counters.updates >= 3
                                  and node.last_update is not None)
            drv.spin_until(lambda: False, 0.5)       # the worker finishes its last update
            counters = node.localizer.counters
            skipped = counters.rate_limited + counters.no_motion
        finally:
            drv.close()
    stamps_sent = [conversions.stamp_ns(m.transforms[0].header.stamp) for m in sent]
    # one per update, one per skipped cloud after the first update
    assert counters.updates <= len(sent) <= counters.updates + skipped
    assert skipped > 0 and len(sent) > counters.updates
    assert stamps_sent == sorted(set(stamps_sent))
    up = node.last_update
    [tf] = [m.transforms[0] for m in sent
            if abs(conversions.stamp_ns(m.transforms[0].header.stamp)
                   - (round(up.stamp * NS) + NS)) <= 1]
    assert (tf.header.frame_id, tf.child_frame_id) == ('map', 'odom')
    from mesh_mcl_ros import geometry
    tr, rot = tf.transform.translation, tf.transform.rotation
    back = geometry.compose(np.array([tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w]), up.odom)
    np.testing.assert_allclose(back[:3], up.pose[:3], atol=1e-6)


def test_a_worker_stopped_during_a_long_update_publishes_nothing_and_stays_stopped():
    """Cleanup waits WORKER_JOIN_S for the worker, a single-scan search can take longer:
    that worker, still in its update, must neither publish its result (to the next
    configure's publishers) nor be restarted by the next configure's worker."""
    stamps, base = walk(2.0)
    with ros_context() as ctx:
        node, _ = make_node(ctx, stamps, base, small_overrides(**{'node.autostart': False}))
        try:
            node.trigger_configure()
            old_stop, old_worker = node._stop, node._worker
            sent = []
            node.pose_pub = type('Recorder', (), {'publish': lambda self, m: sent.append(m)})()

            class SlowLocalizer:      # the update finishes after the stop
                counters = node.localizer.counters

                def process(self, *args):
                    old_stop.set()
                    return object()
            node.localizer = SlowLocalizer()
            node._process(0, np.zeros((4, 3), np.float32), 0.0, None, stop=old_stop)
            assert sent == []
            node.trigger_cleanup()
            node.trigger_configure()
            assert node._stop is not old_stop and old_stop.is_set()
            assert not node._stop.is_set() and node._worker is not old_worker
            old_worker.join(timeout=2.0)
            assert not old_worker.is_alive() and node._worker.is_alive()
        finally:
            node.destroy_node()
