"""Core objects <-> ROS messages, at the node's boundary.

The readers (``*_from_msg``, duck-typed, ROS-free) live in :mod:`.readers` and are re-exported
here. The writers build rclpy messages: the filter estimate as ``PoseWithCovarianceStamped``
(full 6x6 covariance, row-major, x y z then rotation about fixed x y z), the particles as
``PoseArray``, the MoG as a ``MarkerArray`` and the counters as a ``DiagnosticArray``.
"""

from __future__ import annotations

import struct
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped, TransformStamped
import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.ros.readers import (  # noqa: F401 (re-exported)
    covariance_from_msg, NS_PER_S, odometry_from_msg, pose_from_msg, pose_stamped_from_msg,
    stamp_ns, stamp_s)

#: MarkerArray: namespaces of the MoG spheres and of their weight labels.
MARKER_NS_SPHERES = 'mog_components'
MARKER_NS_LABELS = 'mog_weights'
#: Sphere alpha = ALPHA_MIN + (1 - ALPHA_MIN) * w / max(w); labels float this high (m).
ALPHA_MIN = 0.15
LABEL_HEIGHT_M = 0.4
LABEL_OFFSET_M = 0.6
#: Sphere size: a radius of this many sigmas (scale = diameter).
SPHERE_SIGMAS = 1.0
#: CDR encapsulation header: little-endian plain CDR.
CDR_LE_HEADER = bytes([0, 1, 0, 0])


# ------------------------------------------------------------------------------ writers
def stamp_msg(ns: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def pose_to_msg(pose: np.ndarray) -> Pose:
    """``(7,)`` -> ``geometry_msgs/Pose``."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in np.asarray(pose, dtype=np.float64))
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = x, y, z
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = qx, qy, qz, qw
    return msg


def map_to_odom_msg(map_base: np.ndarray, odom_base: np.ndarray, stamp: int,
                    map_frame: str, odom_frame: str) -> TransformStamped:
    """The ``map_frame -> odom_frame`` transform (:func:`mesh_mcl_ros.geometry.map_to_odom`)
    of a base pose in the map and the odometry's base pose at the same instant, stamped
    ``stamp`` (integer nanoseconds; the node adds ``node.transform_tolerance_s``)."""
    from mesh_mcl_ros.geometry import map_to_odom

    x, y, z, qx, qy, qz, qw = (float(v) for v in map_to_odom(map_base, odom_base))
    msg = TransformStamped()
    msg.header.stamp = stamp_msg(stamp)
    msg.header.frame_id = map_frame
    msg.child_frame_id = odom_frame
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = x, y, z
    r.x, r.y, r.z, r.w = qx, qy, qz, qw
    return msg


def estimate_to_msg(pose: np.ndarray, covariance: np.ndarray, stamp: int,
                    frame_id: str) -> PoseWithCovarianceStamped:
    """Base pose ``(7,)`` and ``(6, 6)`` covariance -> ``PoseWithCovarianceStamped``.

    ``stamp`` is integer nanoseconds (the cloud's stamp).
    """
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp_msg(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_to_msg(pose)
    cov = np.asarray(covariance, dtype=np.float64).reshape(6, 6)
    msg.pose.covariance = np.ascontiguousarray(0.5 * (cov + cov.T)).reshape(36)
    return msg


def particles_to_msg(poses: np.ndarray, stamp: int, frame_id: str) -> PoseArray:
    """Particles ``(N, 7)`` (base poses) -> ``PoseArray`` (nav2_amcl ``particle_cloud``)."""
    msg = PoseArray()
    msg.header.stamp = stamp_msg(stamp)
    msg.header.frame_id = frame_id
    msg.poses = [pose_to_msg(p) for p in np.asarray(poses, dtype=np.float64)]
    return msg


def particles_to_cdr(poses: np.ndarray, stamp: int, frame_id: str) -> bytes:
    """:func:`particles_to_msg` serialized directly (CDR, little-endian), for
    ``publisher.publish(bytes)``: ~100x cheaper than building 1000 Python ``Pose`` objects.

    Layout: encapsulation header, ``Header`` (int32 sec, uint32 nanosec, string), uint32
    count, padding to 8 bytes (counted from after the encapsulation header), 7 float64 per pose.
    """
    arr = np.ascontiguousarray(np.asarray(poses, dtype='<f8').reshape(-1, 7))
    ns = int(stamp)
    frame = frame_id.encode() + b'\0'
    body = struct.pack('<iII', ns // NS_PER_S, ns % NS_PER_S, len(frame)) + frame
    body += bytes(-len(body) % 4) + struct.pack('<I', len(arr))
    if len(arr):
        body += bytes(-len(body) % 8)
    return CDR_LE_HEADER + body + arr.tobytes()


def mog_to_markers(mog: MoG, stamp: int, frame_id: str) -> MarkerArray:
    """The K hypotheses: spheres at the means (diameter 2 sigma per axis, alpha ~ weight) and
    text labels with the weight and beta. A DELETEALL marker first clears the previous ones."""
    out = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    top = float(np.max(mog.weights)) or 1.0
    for i, (mean, sigma, w) in enumerate(zip(mog.means, mog.sigmas, mog.weights)):
        for kind in (Marker.SPHERE, Marker.TEXT_VIEW_FACING):
            m = Marker()
            m.header.stamp = stamp_msg(stamp)
            m.header.frame_id = frame_id
            m.id = i
            m.type = kind
            m.action = Marker.ADD
            m.pose.position.x, m.pose.position.y = float(mean[0]), float(mean[1])
            m.pose.position.z = float(mean[2])
            m.pose.orientation.w = 1.0
            if kind == Marker.SPHERE:
                m.ns = MARKER_NS_SPHERES
                m.scale.x = m.scale.y = float(2.0 * SPHERE_SIGMAS * sigma[0])
                m.scale.z = float(2.0 * SPHERE_SIGMAS * sigma[1])
                m.color.r, m.color.g, m.color.b = 0.1, 0.8, 0.2
                m.color.a = float(ALPHA_MIN + (1.0 - ALPHA_MIN) * float(w) / top)
            else:
                m.ns = MARKER_NS_LABELS
                m.pose.position.z += LABEL_OFFSET_M
                m.scale.z = LABEL_HEIGHT_M
                m.color.r = m.color.g = m.color.b = m.color.a = 1.0
                m.text = f'w={float(w):.2f} beta={mog.beta:.2f}'
            out.markers.append(m)
    return out


#: Marker namespace of the map mesh, and its colour (light grey, opaque).
MARKER_NS_MAP = 'map_mesh'
MAP_COLOR = (0.75, 0.75, 0.78, 1.0)


def decimate_mesh(vertices: np.ndarray, faces: np.ndarray,
                  max_triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_triangles`` faces: Open3D quadric decimation when there are more (the
    building keeps its walls and floors; a triangle budget keeps RViz responsive)."""
    faces = np.asarray(faces, dtype=np.int64)
    if max_triangles <= 0 or len(faces) <= max_triangles:
        return np.asarray(vertices, dtype=np.float64), faces
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, float)),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    small = mesh.simplify_quadric_decimation(int(max_triangles))
    return np.asarray(small.vertices), np.asarray(small.triangles, dtype=np.int64)


def mesh_to_marker(vertices: np.ndarray, faces: np.ndarray, stamp: int, frame_id: str,
                   max_triangles: int) -> Marker:
    """The map as one ``TRIANGLE_LIST`` marker (decimated to ``max_triangles``; 0: all)."""
    from geometry_msgs.msg import Point

    v, f = decimate_mesh(vertices, faces, max_triangles)
    m = Marker()
    m.header.stamp = stamp_msg(stamp)
    m.header.frame_id = frame_id
    m.ns = MARKER_NS_MAP
    m.id = 0
    m.type = Marker.TRIANGLE_LIST
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = MAP_COLOR
    corners = v[f.reshape(-1)]
    m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in corners]
    return m


def diagnostics_to_msg(name: str, hardware_id: str, level_ok: bool, message: str,
                       values: dict[str, Any], stamp: int) -> DiagnosticArray:
    """One ``DiagnosticStatus`` (OK or WARN) with the given key/value pairs."""
    status = DiagnosticStatus()
    status.level = DiagnosticStatus.OK if level_ok else DiagnosticStatus.WARN
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp_msg(stamp)
    msg.status = [status]
    return msg


def diagnostics_values(msg: DiagnosticArray) -> dict[str, str]:
    """Key -> value of the first status (tests, tools)."""
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.4g}'
    return str(value)
