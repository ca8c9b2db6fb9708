"""Bag files with ``rosbags`` (rosbag2 replacement): ROS 1 ``.bag`` (the Hilti 2022 format),
ROS 2 ``.mcap`` and ``.db3`` (sqlite3), the same topics in all three.

This module imports no rclpy, so the offline commands (``simulate-bag``, ``localize-bag``)
run without a middleware. Messages are the ``rosbags`` message objects of the ROS 2 Jazzy
type store (ROS 1 Noetic for ``.bag``); they have the attributes of the rclpy messages, so
:mod:`mesh_mcl_ros.ros.pointcloud2` and :mod:`mesh_mcl_ros.ros.conversions` readers accept
them. A ROS 2 bag is a directory (``metadata.yaml`` + one storage file); a ROS 1 bag is a file.

Topics written by :class:`BagWriter` helpers (defaults in :class:`Topics`): ``/points``
(sensor_msgs/PointCloud2), ``/odom`` (nav_msgs/Odometry), ``/ground_truth``
(geometry_msgs/PoseStamped; Odometry is read too), ``/tf`` (tf2_msgs/TFMessage, optional).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional, Sequence

import numpy as np

from mesh_mcl_ros.errors import BagError, InputError
from mesh_mcl_ros.ros.pointcloud2 import PackedCloud

FORMATS = ('mcap', 'sqlite3', 'ros1')
#: rosbag2 metadata version written (Jazzy writes 9).
ROSBAG2_VERSION = 9
NS_PER_S = 1_000_000_000
POINTCLOUD2 = 'sensor_msgs/msg/PointCloud2'
ODOMETRY = 'nav_msgs/msg/Odometry'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_COV_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
#: The ROS 1 Noetic store of rosbags lacks tf2_msgs; this is its message definition.
_TF2_MSG_ROS1 = 'geometry_msgs/TransformStamped[] transforms\n'
#: Message types whose poses :func:`read_poses` understands.
POSE_TYPES = (POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY)


@dataclass(frozen=True)
class Topics:
    """Topic names of a localization bag."""

    points: str = '/points'
    odom: str = '/odom'
    ground_truth: str = '/ground_truth'
    tf: str = '/tf'


def format_of(path: str | Path) -> str:
    """``ros1`` for a ``.bag`` file, ``mcap`` / ``sqlite3`` for a ROS 2 bag directory/file."""
    p = Path(path)
    if p.suffix == '.bag':
        return 'ros1'
    if p.suffix == '.mcap' or (p.is_dir() and any(p.glob('*.mcap'))):
        return 'mcap'
    if p.suffix == '.db3' or (p.is_dir() and any(p.glob('*.db3'))):
        return 'sqlite3'
    raise BagError(f'{p}: not a ROS 1 .bag file or a ROS 2 bag directory (.mcap / .db3)')


def _typestore(fmt: str) -> Any:
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores

    if fmt == 'ros1':
        store = get_typestore(Stores.ROS1_NOETIC)
        store.register(get_types_from_msg(_TF2_MSG_ROS1, TF_MESSAGE))
        return store
    return get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """Write a bag (context manager). ``fmt``: ``mcap``, ``sqlite3`` or ``ros1``.

    A ROS 2 bag ``path`` is the bag directory (must not exist); a ROS 1 path is the ``.bag``
    file. Every ``write_*`` takes the stamp in integer nanoseconds; it is both the header
    stamp and the bag's log time unless ``log_time_ns`` is given.
    """

    def __init__(self, path: str | Path, fmt: str = 'mcap') -> None:
        if fmt not in FORMATS:
            raise BagError(f'bag format "{fmt}" is not one of {FORMATS}')
        self.path = Path(path)
        self.fmt = fmt
        self.store = _typestore(fmt)
        self._types = self.store.types
        self._conns: dict[str, Any] = {}
        self._writer: Any = None
        self._seq: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        if self.path.exists():
            raise BagError(f'{self.path} exists; remove it or choose another --out')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.fmt == 'ros1':
            from rosbags.rosbag1 import Writer as Writer1

            self._writer = Writer1(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

            plugin = StoragePlugin.MCAP if self.fmt == 'mcap' else StoragePlugin.SQLITE3
            self._writer = Writer2(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._writer.open()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # ------------------------------------------------------------------ generic
    def write(self, topic: str, msgtype: str, msg: Any, log_time_ns: int) -> None:
        """Serialize one message object of this writer's type store (:meth:`make`)."""
        if self._writer is None:
            raise BagError('BagWriter is not open; use it as a context manager')
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.store)
            self._conns[topic] = conn
        if self.fmt == 'ros1':
            data = self.store.serialize_ros1(msg, msgtype)
        else:
            data = self.store.serialize_cdr(msg, msgtype)
        self._writer.write(conn, int(log_time_ns), data)

    def make(self, msgtype: str, **fields: Any) -> Any:
        """A message object of the type store (``make('geometry_msgs/msg/Point', x=..)``)."""
        return self._types[msgtype](**fields)

    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        stamp = self.make('builtin_interfaces/msg/Time', sec=int(stamp_ns) // NS_PER_S,
                          nanosec=int(stamp_ns) % NS_PER_S)
        if self.fmt == 'ros1':
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self.make('std_msgs/msg/Header', seq=seq, stamp=stamp, frame_id=frame_id)
        return self.make('std_msgs/msg/Header', stamp=stamp, frame_id=frame_id)

    def _pose(self, pose: np.ndarray) -> Any:
        p = [float(v) for v in np.asarray(pose, dtype=np.float64).reshape(7)]
        return self.make(
            'geometry_msgs/msg/Pose',
            position=self.make('geometry_msgs/msg/Point', x=p[0], y=p[1], z=p[2]),
            orientation=self.make('geometry_msgs/msg/Quaternion', x=p[3], y=p[4], z=p[5],
                                  w=p[6]))

    def _vector(self, v: Iterable[float]) -> Any:
        x, y, z = (float(a) for a in v)
        return self.make('geometry_msgs/msg/Vector3', x=x, y=y, z=z)

    # ------------------------------------------------------------------ typed helpers
    def write_cloud(self, topic: str, stamp_ns: int, frame_id: str, cloud: PackedCloud,
                    log_time_ns: Optional[int] = None) -> None:
        """A ``sensor_msgs/PointCloud2`` from a packed body (:mod:`.pointcloud2`)."""
        msg = self.make(
            POINTCLOUD2, header=self.header(topic, stamp_ns, frame_id), height=cloud.height,
            width=cloud.width,
            fields=[self.make('sensor_msgs/msg/PointField', name=f.name, offset=f.offset,
                              datatype=f.datatype, count=f.count) for f in cloud.fields],
            is_bigendian=cloud.is_bigendian, point_step=cloud.point_step,
            row_step=cloud.row_step, data=np.asarray(cloud.data, dtype=np.uint8),
            is_dense=cloud.is_dense)
        self.write(topic, POINTCLOUD2, msg, stamp_ns if log_time_ns is None else log_time_ns)

    def write_odometry(self, topic: str, stamp_ns: int, frame_id: str, child_frame_id: str,
                       pose: np.ndarray, twist: Optional[np.ndarray] = None,
                       pose_covariance: Optional[np.ndarray] = None,
                       log_time_ns: Optional[int] = None) -> None:
        """``nav_msgs/Odometry``: ``pose`` ``(7,)`` frame -> child, ``twist`` ``(6,)``
        (linear m/s, angular rad/s, child frame), covariances ``(6, 6)`` (default zero)."""
        tw = np.zeros(6) if twist is None else np.asarray(twist, dtype=np.float64)
        cov = np.zeros(36) if pose_covariance is None else \
            np.asarray(pose_covariance, dtype=np.float64).reshape(36)
        msg = self.make(
            ODOMETRY, header=self.header(topic, stamp_ns, frame_id), child_frame_id=child_frame_id,
            pose=self.make('geometry_msgs/msg/PoseWithCovariance', pose=self._pose(pose),
                           covariance=cov),
            twist=self.make('geometry_msgs/msg/TwistWithCovariance',
                            twist=self.make('geometry_msgs/msg/Twist',
                                            linear=self._vector(tw[:3]),
                                            angular=self._vector(tw[3:])),
                            covariance=np.zeros(36)))
        self.write(topic, ODOMETRY, msg, stamp_ns if log_time_ns is None else log_time_ns)

    def write_pose(self, topic: str, stamp_ns: int, frame_id: str, pose: np.ndarray,
                   log_time_ns: Optional[int] = None) -> None:
        """``geometry_msgs/PoseStamped`` (the ground-truth topic)."""
        msg = self.make(POSE_STAMPED, header=self.header(topic, stamp_ns, frame_id),
                        pose=self._pose(pose))
        self.write(topic, POSE_STAMPED, msg, stamp_ns if log_time_ns is None else log_time_ns)

    def write_tf(self, topic: str, stamp_ns: int,
                 transforms: list[tuple[str, str, np.ndarray]],
                 log_time_ns: Optional[int] = None) -> None:
        """``tf2_msgs/TFMessage`` of ``(parent, child, pose (7,))`` transforms."""
        items = []
        for parent, child, pose in transforms:
            p = np.asarray(pose, dtype=np.float64)
            items.append(self.make(
                'geometry_msgs/msg/TransformStamped',
                header=self.header(topic, stamp_ns, parent), child_frame_id=child,
                transform=self.make('geometry_msgs/msg/Transform',
                                    translation=self._vector(p[:3]),
                                    rotation=self.make('geometry_msgs/msg/Quaternion',
                                                       x=p[3], y=p[4], z=p[5], w=p[6]))))
        msg = self.make(TF_MESSAGE, transforms=items)
        self.write(topic, TF_MESSAGE, msg, stamp_ns if log_time_ns is None else log_time_ns)


@dataclass
class BagMessage:
    """One message read back: topic, type, log time (ns), raw bytes as stored, and a lazily
    deserialized message object (``msg``)."""

    topic: str
    msgtype: str
    log_time_ns: int
    rawdata: bytes
    _reader: Any

    @property
    def msg(self) -> Any:
        return self._reader.deserialize(self.rawdata, self.msgtype)

    def cdr(self) -> bytes:
        """The message as ROS 2 CDR bytes (what an rclpy publisher sends raw)."""
        if self._reader.is2:
            return bytes(self.rawdata)
        return bytes(self._reader.cdr_store.serialize_cdr(self.msg, self.msgtype))


class BagReader:
    """Read any of the three formats (context manager around ``rosbags`` ``AnyReader``).

    ``path`` may be a list of bags of one format (GrandTour ships each sensor in its own
    bag): their messages are merged in log-time order.
    """

    def __init__(self, path: str | Path | Sequence[str | Path]) -> None:
        paths = [path] if isinstance(path, (str, Path)) else list(path)
        if not paths:
            raise BagError('no bag given')
        self.paths = [Path(p) for p in paths]
        for p in self.paths:
            if not p.exists():
                raise BagError(f'bag {p} does not exist')
        formats = {format_of(p) for p in self.paths}
        if len(formats) > 1 and 'ros1' in formats:
            raise BagError(f'bags {", ".join(map(str, self.paths))} mix ROS 1 and ROS 2; '
                           'give bags of one kind')
        self.path = self.paths[0]
        self.fmt = format_of(self.path)
        self._any: Any = None
        self.cdr_store = _typestore('mcap')

    def __enter__(self) -> BagReader:
        from rosbags.highlevel import AnyReader

        try:   # (a folder of .mcap files without metadata.yaml fails already here)
            self._any = AnyReader(self.paths, default_typestore=_typestore(self.fmt))
            self._any.open()
        except Exception as exc:
            self._any = None
            raise BagError(f'cannot open bag {", ".join(map(str, self.paths))}: {exc}') \
                from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._any is not None:
            self._any.close()
            self._any = None

    @property
    def is2(self) -> bool:
        return self.fmt != 'ros1'

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> message type (``sensor_msgs/msg/PointCloud2`` style)."""
        return {c.topic: c.msgtype for c in self._any.connections}

    @property
    def start_ns(self) -> int:
        return int(self._any.start_time)

    @property
    def end_ns(self) -> int:
        return int(self._any.end_time)

    def count(self, topic: str) -> int:
        return sum(c.msgcount for c in self._any.connections if c.topic == topic)

    def deserialize(self, rawdata: bytes, msgtype: str) -> Any:
        return self._any.deserialize(rawdata, msgtype)

    def messages(self, topics: Optional[Iterable[str]] = None, start_ns: Optional[int] = None,
                 stop_ns: Optional[int] = None) -> Iterator[BagMessage]:
        """Messages of ``topics`` (default all) in log-time order, ``start_ns <= t < stop_ns``."""
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._any.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        for conn, t, raw in self._any.messages(connections=conns, start=start_ns,
                                               stop=stop_ns):
            yield BagMessage(conn.topic, conn.msgtype, int(t), raw, self)


def read_poses(path: str | Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps ``(T,)`` seconds and poses ``(T, 7)`` of a pose / odometry topic.

    Raises:
        BagError: the topic is missing or not a PoseStamped / PoseWithCovarianceStamped /
            Odometry topic.
    """
    from mesh_mcl_ros.ros.readers import pose_stamped_from_msg

    with BagReader(path) as bag:
        msgtype = bag.topics.get(topic)
        if msgtype is None:
            raise BagError(f'bag {path} has no topic {topic} (it has {sorted(bag.topics)})')
        if msgtype not in POSE_TYPES:
            raise BagError(f'{topic} is {msgtype}; expected one of {POSE_TYPES}')
        stamps, poses = [], []
        for m in bag.messages([topic]):
            try:
                t, pose = pose_stamped_from_msg(m.msg)
            except InputError:
                continue
            stamps.append(t)
            poses.append(pose)
    return np.asarray(stamps, dtype=np.float64), np.asarray(poses, dtype=np.float64).reshape(-1, 7)
