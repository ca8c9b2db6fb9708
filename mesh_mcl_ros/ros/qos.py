"""QoS profiles of every topic, following nav2_amcl where it has the topic.

=================  ======================================  =================================
topic              profile                                 nav2_amcl
=================  ======================================  =================================
points (sub)       sensor data: best effort, volatile *    scan: SensorDataQoS
odom (sub)         best effort, volatile, depth odom_qos   (tf)
initialpose (sub)  reliable, volatile                      SystemDefaultsQoS
pose (pub)         reliable, transient local, depth 1      amcl_pose: same
particle_cloud     best effort, volatile (sensor data)     particle_cloud: SensorDataQoS
hypotheses         reliable, volatile, depth 1             (none)
diagnostics        reliable, volatile, depth 10            (diagnostic_updater)
replay topics      reliable, volatile, depth REPLAY_DEPTH  (ros2 bag play default)
/tf_static replay  reliable, transient local               tf2 static listeners: same
/clock (replay)    reliable, volatile, depth 1             (compatible with any subscriber)
/tf (pub)          reliable, volatile, depth 100           tf2 TransformBroadcaster: same
=================  ======================================  =================================

(*) reliable with ``node.points_qos_reliable``. A reliable publisher matches best-effort
subscribers, so the replay's reliable profile feeds the node's sensor-data subscription as
well as reliable tools; a reliable subscription does not match a best-effort driver.
"""

from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

#: History depth of the replay's publishers.
REPLAY_DEPTH = 10
DIAGNOSTICS_DEPTH = 10
#: Depth of /tf (tf2_ros.TransformBroadcaster's).
TF_DEPTH = 100
#: nav2's SensorDataQoS depth.
SENSOR_DATA_DEPTH = 5


def _profile(depth: int, reliable: bool, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def points(depth: int, reliable: bool = False) -> QoSProfile:
    """``points`` subscription: sensor data (best effort) so a slow node never stalls a driver;
    ``reliable`` (``node.points_qos_reliable``) for reliable publishers such as a replay."""
    return _profile(depth, reliable=reliable)


def odom(depth: int) -> QoSProfile:
    """Best effort: matches reliable and best-effort odometry publishers (and a bag
    replayed with the QoS it was recorded with)."""
    return _profile(depth, reliable=False)


def initialpose(depth: int) -> QoSProfile:
    return _profile(depth, reliable=True)


def pose() -> QoSProfile:
    """``pose``: the latest estimate stays available to late joiners (nav2's amcl_pose)."""
    return _profile(1, reliable=True, latched=True)


def particle_cloud() -> QoSProfile:
    return _profile(SENSOR_DATA_DEPTH, reliable=False)


def hypotheses() -> QoSProfile:
    return _profile(1, reliable=True)


def map_mesh() -> QoSProfile:
    """``map_mesh``: latched, so RViz started later still gets the map (like nav2's map)."""
    return _profile(1, reliable=True, latched=True)


def diagnostics() -> QoSProfile:
    return _profile(DIAGNOSTICS_DEPTH, reliable=True)


def tf() -> QoSProfile:
    """``/tf``: what tf2's TransformBroadcaster uses (reliable, volatile, depth 100)."""
    return _profile(TF_DEPTH, reliable=True)


def replay(latched: bool = False) -> QoSProfile:
    """A replayed topic; ``latched`` (``/tf_static``) transient local, which tf2's static
    listeners ask for and a volatile publisher would never serve."""
    return _profile(REPLAY_DEPTH, reliable=True, latched=latched)


def clock() -> QoSProfile:
    return _profile(1, reliable=True)
