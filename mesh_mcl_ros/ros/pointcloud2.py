"""``sensor_msgs/PointCloud2`` <-> numpy, for any point layout (sensor_msgs_py replacement).

Reading is duck-typed: it needs only the message's attributes (``height``, ``width``,
``fields`` with ``name``/``offset``/``datatype``/``count``, ``is_bigendian``, ``point_step``,
``row_step``, ``data``), so it accepts rclpy messages and the message objects ``rosbags``
deserializes alike. Every malformed message raises :class:`PointCloudError` (never a numpy or
struct error), which the node logs throttled and skips.

Writing builds the Hesai PandarXT ROS driver layout (PCL ``PointXYZIT``, 16-byte aligned), the
format of the Hilti 2022 bags: ``x y z`` float32 at 0/4/8, ``intensity`` float32 at 16,
``timestamp`` float64 (absolute, seconds) at 24, ``ring`` uint16 at 32, ``point_step`` 48.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
from typing import Any

import numpy as np

from mesh_mcl_ros.errors import InputError

#: ``sensor_msgs/PointField`` datatype constants -> numpy scalar type (little-endian codes).
DATATYPES: dict[int, str] = {
    1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8',
}
FLOAT32 = 7
FLOAT64 = 8
UINT16 = 4
#: Refuse clouds with more points than this (an Ouster OS-128 has 262k; 16.7 M is absurd).
MAX_POINTS = 1 << 24
#: Refuse a point_step beyond this many bytes (real layouts are 16-64 bytes).
MAX_POINT_STEP = 1 << 12
#: Refuse a field count beyond this (a count > 1 is an array field, e.g. a descriptor).
MAX_FIELD_COUNT = 1 << 10


class PointCloudError(InputError):
    """A PointCloud2 message is malformed or has no valid point; the node skips it."""


@dataclass(frozen=True)
class FieldSpec:
    """One ``sensor_msgs/PointField``: byte offset in the point, PointField datatype, count."""

    name: str
    offset: int
    datatype: int
    count: int = 1


#: The XT32 layout written by :func:`pack_xt32` (see module docstring).
XT32_FIELDS = (
    FieldSpec('x', 0, FLOAT32), FieldSpec('y', 4, FLOAT32), FieldSpec('z', 8, FLOAT32),
    FieldSpec('intensity', 16, FLOAT32), FieldSpec('timestamp', 24, FLOAT64),
    FieldSpec('ring', 32, UINT16),
)
XT32_POINT_STEP = 48


@dataclass
class PackedCloud:
    """A PointCloud2 body without header: what :func:`to_msg` and the bag writer fill in.

    ``data`` is ``(height * row_step,)`` uint8.
    """

    fields: tuple[FieldSpec, ...]
    point_step: int
    height: int
    width: int
    row_step: int
    data: np.ndarray
    is_bigendian: bool = False
    is_dense: bool = True


# ---------------------------------------------------------------------------------- reading
def _field_dtype(spec: FieldSpec, bigendian: bool) -> np.dtype:
    code = DATATYPES.get(spec.datatype)
    if code is None:
        raise PointCloudError(
            f'field "{spec.name}" has unknown PointField datatype {spec.datatype} '
            f'(valid: 1-8); fix the publisher')
    dt = np.dtype(('>' if bigendian else '<') + code)
    return dt if spec.count == 1 else np.dtype((dt, (spec.count,)))


def _specs(msg: Any) -> list[FieldSpec]:
    try:
        specs = [FieldSpec(str(f.name), int(f.offset), int(f.datatype), int(f.count))
                 for f in msg.fields]
    except (AttributeError, TypeError, ValueError) as exc:
        raise PointCloudError(f'PointCloud2 fields are unreadable ({exc})') from None
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PointCloudError(f'PointCloud2 has duplicate field names {dup}; which one is meant '
                              'is undefined (sensor_msgs_py would silently take the last)')
    return specs


_log = logging.getLogger(__name__)
#: A single-row cloud whose row_step is 0 or smaller than width x point_step (the Velodyne
#: ROS 2 driver, ros-drivers/velodyne#279) is read as width x point_step; warned once.
_warned_row_step = False


def _geometry(msg: Any) -> tuple[int, int, int, int]:
    try:
        height, width = int(msg.height), int(msg.width)
        point_step, row_step = int(msg.point_step), int(msg.row_step)
    except (AttributeError, TypeError, ValueError) as exc:
        raise PointCloudError(f'PointCloud2 header fields are unreadable ({exc})') from None
    if height < 0 or width < 0 or height * width == 0:
        raise PointCloudError(f'PointCloud2 is empty ({height} x {width} points)')
    if height * width > MAX_POINTS:
        raise PointCloudError(
            f'PointCloud2 claims {height} x {width} points (> {MAX_POINTS}); refusing it')
    if not 0 < point_step <= MAX_POINT_STEP:
        raise PointCloudError(f'PointCloud2 point_step {point_step} is not in 1..'
                              f'{MAX_POINT_STEP}')
    if height == 1 and row_step < width * point_step:
        global _warned_row_step
        if not _warned_row_step:
            _warned_row_step = True
            _log.warning('PointCloud2 row_step %d < width %d x point_step %d in a single-row '
                         'cloud (a driver bug, e.g. ros-drivers/velodyne#279): reading it as '
                         '%d; warned once', row_step, width, point_step, width * point_step)
        row_step = width * point_step
    if row_step < width * point_step or (height > 1 and row_step > MAX_POINT_STEP * width):
        raise PointCloudError(
            f'PointCloud2 row_step {row_step} is inconsistent with width {width} x '
            f'point_step {point_step} (row_step must be >= {width * point_step})')
    return height, width, point_step, row_step


def _buffer(msg: Any) -> np.ndarray:
    data = msg.data
    try:
        if isinstance(data, np.ndarray):
            return data.reshape(-1).view(np.uint8)
        return np.frombuffer(memoryview(data).cast('B'), dtype=np.uint8)
    except (TypeError, ValueError):
        try:
            return np.asarray(data, dtype=np.uint8).reshape(-1)
        except (TypeError, ValueError, OverflowError) as exc:
            raise PointCloudError(f'PointCloud2 data is not a byte buffer ({exc})') from None


def _point_bytes(msg: Any, height: int, width: int, point_step: int,
                 row_step: int) -> np.ndarray:
    """The ``height * width * point_step`` bytes of the points (row padding removed)."""
    data = _buffer(msg)
    need = row_step * (height - 1) + width * point_step
    if data.size < need:
        raise PointCloudError(
            f'PointCloud2 data has {data.size} bytes, {height} x {width} points at '
            f'point_step {point_step} / row_step {row_step} need {need}')
    if row_step == width * point_step:
        return data[:height * width * point_step]
    idx = np.arange(height)[:, None] * row_step + np.arange(width * point_step)[None, :]
    return data[idx.reshape(-1)]


def _layout(msg: Any, wanted: tuple[str, ...] | None,
            point_step: int) -> list[tuple[str, FieldSpec, np.dtype]]:
    """Checked ``(name, spec, dtype)`` of the wanted fields (default: all)."""
    by_name = {s.name: s for s in _specs(msg)}
    wanted = tuple(wanted) if wanted is not None else tuple(by_name)
    missing = [n for n in wanted if n not in by_name]
    if missing:
        raise PointCloudError(
            f'PointCloud2 has no field(s) {missing} (it has {sorted(by_name)})')
    out = []
    for name in wanted:
        spec = by_name[name]
        if not 0 < spec.count <= MAX_FIELD_COUNT:
            raise PointCloudError(f'field "{name}" has count {spec.count}')
        dt = _field_dtype(spec, bool(msg.is_bigendian))
        if spec.offset < 0 or spec.offset + dt.itemsize > point_step:
            raise PointCloudError(
                f'field "{name}" (offset {spec.offset}, {dt.itemsize} bytes) does not fit '
                f'in point_step {point_step}')
        out.append((name, spec, dt))
    return out


def _column(raw: np.ndarray, n: int, offset: int, dt: np.dtype, step: int) -> np.ndarray:
    """A strided view of one field of ``n`` points (no copy)."""
    return np.ndarray((n,), dtype=dt, buffer=raw, offset=offset, strides=(step,))


def read_points(msg: Any, fields: tuple[str, ...] | None = None) -> np.ndarray:
    """All points of a PointCloud2 as a structured array ``(height * width,)``.

    Args:
        msg: a ``sensor_msgs/PointCloud2`` (rclpy or rosbags object).
        fields: names to read (default: every field); missing names raise PointCloudError.

    Returns:
        a packed structured array in native byte order, one record per point, rows
        concatenated (organised clouds are flattened row-major); no filtering.
    """
    height, width, point_step, row_step = _geometry(msg)
    if fields is None and any(not s.name for s in _specs(msg)):
        raise PointCloudError('PointCloud2 has a field without a name; name the fields to '
                              'read with read_points(msg, fields=(...))')
    layout = _layout(msg, fields, point_step)
    raw = np.ascontiguousarray(_point_bytes(msg, height, width, point_step, row_step))
    n = height * width
    native = [(name, dt.newbyteorder('=') if dt.subdtype is None
               else np.dtype((dt.subdtype[0].newbyteorder('='), dt.shape)))
              for name, _, dt in layout]
    out = np.empty(n, dtype=np.dtype(native))
    for name, spec, dt in layout:
        one = np.dtype({'names': [name], 'formats': [dt], 'offsets': [spec.offset],
                        'itemsize': point_step})
        out[name] = np.ndarray((n,), dtype=one, buffer=raw)[name]
    return out


def read_xyz(msg: Any, return_mask: bool = False) -> np.ndarray:
    """Finite x, y, z of a PointCloud2: ``(N, 3)`` float32, metres, in ``msg.header.frame_id``.

    Accepts float32 or float64 coordinates, any offsets / padding, organised clouds and either
    byte order. NaN / Inf points (and float64 values beyond float32 range) are removed;
    ``return_mask``: also the ``(height * width,)`` bool mask of the points kept.

    Raises:
        PointCloudError: malformed message, no x/y/z, or no finite point left.
    """
    height, width, point_step, row_step = _geometry(msg)
    for name in ('x', 'y', 'z'):
        spec = next((s for s in _specs(msg) if s.name == name), None)
        if spec is None:
            raise PointCloudError(f'PointCloud2 has no "{name}" field; cannot localize')
        if spec.datatype not in (FLOAT32, FLOAT64) or spec.count != 1:
            raise PointCloudError(
                f'PointCloud2 field "{name}" has datatype {spec.datatype} count {spec.count}; '
                f'x/y/z must be single float32 (7) or float64 (8)')
    layout = _layout(msg, ('x', 'y', 'z'), point_step)
    raw = _point_bytes(msg, height, width, point_step, row_step)
    n = height * width
    pts = np.empty((n, 3), dtype=np.float32)
    with np.errstate(all='ignore'):  # garbage bytes may hold signalling NaNs / huge values
        for i, (_, spec, dt) in enumerate(layout):
            pts[:, i] = _column(raw, n, spec.offset, dt, point_step)
    finite = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 2])
    if not finite.all():
        pts = pts[finite]
    if pts.shape[0] == 0:
        raise PointCloudError('PointCloud2 has no finite point (all NaN / Inf)')
    if return_mask:
        return pts, finite
    return pts


#: Per-point time fields of common drivers: name -> (seconds per unit, absolute?). Hesai
#: (PandarXT): ``timestamp`` float64 absolute seconds; Livox: ``timestamp`` float64 absolute
#: nanoseconds; Velodyne: ``time`` float32 seconds after the header stamp; Ouster: ``t``
#: uint32 nanoseconds after the header stamp; Livox ``CustomMsg`` converted to PointCloud2:
#: ``offset_time`` uint32 nanoseconds after the header stamp. A ``timestamp`` is read in
#: whichever of absolute seconds, absolute nanoseconds or seconds after the stamp lands
#: nearest the stamp.
TIME_FIELDS = {'timestamp': (1.0, True), 'time': (1.0, False), 't': (1e-9, False),
               'offset_time': (1e-9, False)}
#: Point times further than this from the header stamp (median), or spanning more than this,
#: are on another clock or in another unit (a LiDAR not synchronised with the host): they are
#: ignored (no de-skew) rather than trusted to move every point by the clock offset times
#: the robot's speed. Seconds.
MAX_POINT_TIME_OFFSET_S = 0.5


def read_xyz_time(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`read_xyz` plus each kept point's capture time ``(N,)`` float64 absolute
    seconds, from the first of :data:`TIME_FIELDS` the cloud has (None when it has none, the
    field is malformed or not numeric, or the times are not near the header stamp:
    :data:`MAX_POINT_TIME_OFFSET_S`)."""
    pts, finite = read_xyz(msg, return_mask=True)
    names = {s.name for s in _specs(msg)}
    name = next((n for n in TIME_FIELDS if n in names), None)
    if name is None:
        return pts, None
    try:
        raw = read_points(msg, (name,))[name]
    except PointCloudError:          # a bad time field costs the de-skew, not the cloud
        return pts, None
    if raw.dtype.kind not in 'fiu' or raw.ndim != 1:
        return pts, None
    scale, absolute = TIME_FIELDS[name]
    times = raw.astype(np.float64)[finite] * scale
    if len(times) == 0 or not np.all(np.isfinite(times)):
        return pts, None
    header = int(msg.header.stamp.sec) + int(msg.header.stamp.nanosec) * 1e-9
    mid = float(np.median(times))
    if absolute:
        # absolute seconds, absolute nanoseconds (Livox) or offsets: the nearest the stamp
        readings = [(abs(mid - header), times), (abs(mid * 1e-9 - header), times * 1e-9),
                    (abs(mid), times + header)]
        times = min(readings, key=lambda r: r[0])[1]
    else:
        times = times + header
    if abs(float(np.median(times)) - header) > MAX_POINT_TIME_OFFSET_S \
            or float(times.max() - times.min()) > MAX_POINT_TIME_OFFSET_S:
        return pts, None
    return pts, times


# ---------------------------------------------------------------------------------- writing
def pack_structured(points: np.ndarray, fields: tuple[FieldSpec, ...] | None = None,
                    point_step: int | None = None, height: int = 1,
                    bigendian: bool = False, row_padding: int = 0) -> PackedCloud:
    """Pack a structured array ``(M,)`` (or ``(height, width)``) into a PointCloud2 body.

    Args:
        points: structured array; each field's numpy type must be one of :data:`DATATYPES`.
        fields: layout to write (default: the array's own fields at its own offsets).
        point_step: bytes per point (default: the array's itemsize / the largest field end).
        height: rows of an organised cloud; ``points.size`` must divide by it.
        bigendian: write big-endian values (``is_bigendian = True``).
        row_padding: extra zero bytes at the end of every row (``row_step`` > width*step).
    """
    flat = np.asarray(points).reshape(-1)
    if flat.dtype.names is None:
        raise InputError('pack_structured needs a structured array (named fields)')
    if height < 1 or flat.size % height:
        raise InputError(f'{flat.size} points do not split into {height} rows')
    codes = {v: k for k, v in DATATYPES.items()}
    if fields is None:
        fields = tuple(
            FieldSpec(n, flat.dtype.fields[n][1],
                      codes[(flat.dtype[n].base if flat.dtype[n].subdtype else
                             flat.dtype[n]).newbyteorder('<').str[1:]],
                      int(np.prod(flat.dtype[n].shape)) if flat.dtype[n].shape else 1)
            for n in flat.dtype.names)
    order = '>' if bigendian else '<'
    dtypes = [np.dtype(order + DATATYPES[f.datatype]) for f in fields]
    end = max(f.offset + d.itemsize * f.count for f, d in zip(fields, dtypes))
    step = point_step if point_step is not None else max(end, flat.dtype.itemsize)
    if step < end:
        raise InputError(f'point_step {step} is smaller than the layout ({end} bytes)')
    layout = np.dtype({
        'names': [f.name for f in fields],
        'formats': [d if f.count == 1 else np.dtype((d, (f.count,)))
                    for f, d in zip(fields, dtypes)],
        'offsets': [f.offset for f in fields], 'itemsize': step})
    body = np.zeros(flat.size, dtype=layout)
    for f in fields:
        body[f.name] = flat[f.name]
    width = flat.size // height
    rows = body.view(np.uint8).reshape(height, width * step)
    if row_padding:
        rows = np.concatenate([rows, np.zeros((height, row_padding), np.uint8)], axis=1)
    dense = all(np.all(np.isfinite(flat[f.name])) for f in fields
                if flat.dtype[f.name].base.kind == 'f')
    return PackedCloud(tuple(fields), step, height, width, width * step + row_padding,
                       np.ascontiguousarray(rows).reshape(-1), bigendian, bool(dense))


def pack_xt32(points: np.ndarray, timestamps: np.ndarray, rings: np.ndarray,
              intensity: np.ndarray | None = None) -> PackedCloud:
    """An XT32-like cloud (layout :data:`XT32_FIELDS`, unorganised, height 1).

    Args:
        points: ``(N, 3)`` metres, sensor frame.
        timestamps: ``(N,)`` absolute per-point time, seconds (float64).
        rings: ``(N,)`` laser channel index (0 = lowest beam).
        intensity: ``(N,)`` reflectivity (default zeros: the simulation has none).
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = pts.shape[0]
    rec = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('intensity', '<f4'),
                             ('timestamp', '<f8'), ('ring', '<u2')])
    rec['x'], rec['y'], rec['z'] = pts[:, 0], pts[:, 1], pts[:, 2]
    rec['intensity'] = 0.0 if intensity is None else np.asarray(intensity, np.float32)
    rec['timestamp'] = np.asarray(timestamps, np.float64)
    rec['ring'] = np.asarray(rings, np.uint16)
    return pack_structured(rec, XT32_FIELDS, XT32_POINT_STEP)


def to_msg(packed: PackedCloud, stamp_ns: int, frame_id: str) -> Any:
    """A ``sensor_msgs.msg.PointCloud2`` (rclpy) from a packed body and a stamp (ns)."""
    import array

    from sensor_msgs.msg import PointCloud2, PointField

    from mesh_mcl_ros.ros.conversions import stamp_msg

    msg = PointCloud2()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = packed.height, packed.width
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                  for f in packed.fields]
    msg.is_bigendian = packed.is_bigendian
    msg.point_step, msg.row_step = packed.point_step, packed.row_step
    buf = array.array('B')
    buf.frombytes(packed.data.tobytes())
    msg.data = buf
    msg.is_dense = packed.is_dense
    return msg
