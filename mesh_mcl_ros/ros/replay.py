"""The ``replay`` executable: play a bag through rclpy publishers (``ros2 bag play`` stand-in).

``ros2 run mesh_mcl_ros replay BAG [--remap /old:=/new ...] [--rate R] [--start S]
[--duration D] [--clock] [--topics T ...]``

Messages are published as the CDR bytes stored in a ROS 2 bag (re-serialized from a ROS 1
bag), so header stamps are untouched. Messages are paced by their log time divided by
``--rate``; ``--clock`` also publishes ``rosgraph_msgs/Clock`` (bag time) before every message
and at :data:`CLOCK_HZ` while waiting, for nodes with ``use_sim_time``. Every wait is bounded
and Ctrl-C stops cleanly.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import importlib
import sys
import time
from typing import Any, Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from mesh_mcl_ros.errors import BagError, MeshMclError
from mesh_mcl_ros.ros import qos
from mesh_mcl_ros.ros.bag_io import BagReader, NS_PER_S
from mesh_mcl_ros.ros.conversions import stamp_msg

NODE_NAME = 'mesh_mcl_replay'
#: /clock publication rate while waiting between messages, Hz (ros2 bag play's default: 40).
CLOCK_HZ = 40.0
#: Longest single sleep, seconds (keeps Ctrl-C and stop requests responsive).
MAX_SLEEP_S = 0.05
#: Topics replayed transient local (latched), as their listeners ask for.
LATCHED_TOPICS = frozenset({'/tf_static'})


@dataclass
class ReplayOptions:
    """What to play: remaps ``{bag topic: published topic}``, rate factor, window (s)."""

    remap: dict[str, str] = field(default_factory=dict)
    rate: float = 1.0
    start_offset_s: float = 0.0
    duration_s: Optional[float] = None
    clock: bool = False
    topics: Optional[list[str]] = None
    #: Wait up to this long for every publisher to have a subscriber before playing (s).
    wait_for_subscribers_s: float = 0.0


@dataclass
class ReplayStats:
    published: dict[str, int] = field(default_factory=dict)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    clock_msgs: int = 0
    interrupted: bool = False


def parse_remap(items: list[str]) -> dict[str, str]:
    """``['/a:=/b']`` -> ``{'/a': '/b'}``; raises BagError on a malformed item."""
    out = {}
    for item in items:
        old, sep, new = item.partition(':=')
        if not sep or not old or not new:
            raise BagError(f'--remap "{item}" must look like /old:=/new')
        out[old] = new
    return out


def message_class(msgtype: str) -> Any:
    """The rclpy class of ``pkg/msg/Name``; raises BagError when the package is absent."""
    pkg, kind, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {msgtype} is not installed; its topic is skipped') \
            from None


def play(node: Node, bag_path: str | list[str], options: ReplayOptions,
         should_stop: Callable[[], bool] = lambda: False) -> ReplayStats:
    """Publish the bag's messages from ``node`` in log-time order, paced by ``options.rate``.

    Returns when the window is played, ``should_stop()`` is true or rclpy shuts down.
    """
    if options.rate <= 0:
        raise BagError(f'--rate must be > 0, got {options.rate}')
    stats = ReplayStats()
    with BagReader(bag_path) as bag:
        pubs: dict[str, Any] = {}
        for topic, msgtype in bag.topics.items():
            if options.topics is not None and topic not in options.topics:
                continue
            try:
                cls = message_class(msgtype)
            except BagError as exc:
                stats.skipped_topics[topic] = str(exc)
                node.get_logger().warning(str(exc))
                continue
            pubs[topic] = node.create_publisher(
                cls, options.remap.get(topic, topic),
                qos.replay(latched=topic in LATCHED_TOPICS))
            stats.published[topic] = 0
        clock_pub = node.create_publisher(Clock, '/clock', qos.clock()) if options.clock \
            else None
        _wait_for_subscribers(list(pubs.values()), options.wait_for_subscribers_s, should_stop)
        start = bag.start_ns + int(options.start_offset_s * NS_PER_S)
        stop = None if options.duration_s is None else \
            start + int(options.duration_s * NS_PER_S)
        wall0: Optional[float] = None
        next_clock = 0.0
        for m in bag.messages(list(pubs), start_ns=start, stop_ns=stop):
            if wall0 is None:
                wall0 = time.monotonic()
            due = wall0 + (m.log_time_ns - start) / NS_PER_S / options.rate
            while True:
                if should_stop() or not rclpy.ok(context=node.context):
                    stats.interrupted = True
                    return stats
                now = time.monotonic()
                if clock_pub is not None and now >= next_clock:
                    bag_now = start + int((now - wall0) * options.rate * NS_PER_S)
                    clock_pub.publish(Clock(clock=stamp_msg(min(bag_now, m.log_time_ns))))
                    stats.clock_msgs += 1
                    next_clock = now + 1.0 / CLOCK_HZ
                if now >= due:
                    break
                wake = due if clock_pub is None else min(due, next_clock)
                time.sleep(max(0.0, min(MAX_SLEEP_S, wake - now)))
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=stamp_msg(m.log_time_ns)))
                stats.clock_msgs += 1
            if m.topic not in pubs:
                continue                  # dropped: its messages cannot be re-encoded
            try:
                data = m.cdr()
            except Exception as exc:      # a ROS 1 type whose fields differ in ROS 2
                why = (f'{m.topic}: cannot convert to its ROS 2 type '
                       f'({exc.__class__.__name__}: {exc}); not replayed')
                node.get_logger().warning(why)
                stats.skipped_topics[m.topic] = why
                del pubs[m.topic]
                continue
            pubs[m.topic].publish(data)
            stats.published[m.topic] += 1
    return stats


def _wait_for_subscribers(pubs: list[Any], timeout_s: float,
                          should_stop: Callable[[], bool]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not should_stop():
        if all(p.get_subscription_count() > 0 for p in pubs):
            return
        time.sleep(MAX_SLEEP_S)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n')[0])
    p.add_argument('bag', nargs='+', help='ROS 1 .bag file(s) or ROS 2 bag directory(ies) '
                   '(.mcap / .db3); several: merged in time (one bag per sensor)')
    p.add_argument('--remap', nargs='*', default=[], metavar='/OLD:=/NEW',
                   help='publish a bag topic under another name')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    p.add_argument('--start', type=float, default=0.0, help='start offset into the bag, s')
    p.add_argument('--duration', type=float, default=None, help='play this many bag seconds')
    p.add_argument('--clock', action='store_true', help='publish /clock (for use_sim_time)')
    p.add_argument('--topics', nargs='*', default=None, help='play only these bag topics')
    p.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                   help='wait up to S seconds for subscribers before playing')
    return p


def main(args: Optional[list[str]] = None) -> int:
    argv = sys.argv if args is None else args
    cli = build_parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        options = ReplayOptions(
            remap=parse_remap(cli.remap), rate=cli.rate, start_offset_s=cli.start,
            duration_s=cli.duration, clock=cli.clock, topics=cli.topics,
            wait_for_subscribers_s=cli.wait_for_subscribers)
        node = rclpy.create_node(NODE_NAME)
        stats = play(node, cli.bag, options)
        node.get_logger().info(f'published {stats.published}')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MeshMclError as exc:
        rclpy.logging.get_logger(NODE_NAME).fatal(str(exc))
        code = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
