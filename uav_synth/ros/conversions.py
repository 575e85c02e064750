"""Conversions between uav_synth objects and ROS 2 messages.

* Intrinsics <-> ``sensor_msgs/CameraInfo`` (``plumb_bob``, ``K``, ``P`` = ``[K | 0]``,
  ``R`` = identity, distortion ``(k1, k2, p1, p2, k3)``).
* World points ``[3]`` m <-> ``geometry_msgs/PointStamped`` in the world frame (ground truth).
* RViz ``visualization_msgs/Marker``: camera frustum (LINE_LIST), waypoints (SPHERE_LIST) and
  the 3D path (LINE_STRIP), all in the world frame; one target's three in a MarkerArray.
* A camera pose -> ``geometry_msgs/TransformStamped`` (world -> optical frame) and
  ``PoseStamped``; packed detections -> ``sensor_msgs/PointCloud2``.

Stamps, headers and :class:`~uav_common.ros.messages.MessageError` are
:mod:`uav_common.ros.messages`; config dataclasses <-> ROS parameters are
:mod:`uav_common.ros.parameters`.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TransformStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from uav_common.cloud_layout import CloudData
from uav_common.errors import ConfigError
from uav_common.ros.messages import MessageError, header
from uav_common.sensors import Intrinsics

# --- camera ------------------------------------------------------------------------------------

def intrinsics_to_camera_info(intrinsics: Intrinsics, stamp_ns: int,
                              frame_id: str) -> CameraInfo:
    """``Intrinsics`` as a ``plumb_bob`` CameraInfo of an unrectified monocular camera."""
    msg = CameraInfo()
    msg.header = header(stamp_ns, frame_id)
    msg.width = intrinsics.width_px
    msg.height = intrinsics.height_px
    msg.distortion_model = 'plumb_bob'
    msg.d = [float(d) for d in intrinsics.distortion]
    K = intrinsics.matrix  # [3, 3]
    msg.k = [float(x) for x in K.reshape(-1)]
    msg.r = [float(x) for x in np.eye(3).reshape(-1)]
    msg.p = [float(x) for x in np.hstack([K, np.zeros((3, 1))]).reshape(-1)]
    return msg


def camera_info_to_intrinsics(msg: CameraInfo) -> Intrinsics:
    """The intrinsics of a CameraInfo (``plumb_bob`` or an empty distortion model).

    Raises:
        MessageError: On another distortion model, a zero focal length or a malformed K.
    """
    if msg.distortion_model not in ('plumb_bob', ''):
        msg_text = f'camera info distortion model {msg.distortion_model!r} is not plumb_bob'
        raise MessageError(msg_text)
    d = list(msg.d)
    if len(d) not in (0, 5):
        msg_text = f'camera info has {len(d)} distortion coefficients, expected 5'
        raise MessageError(msg_text)
    k = np.asarray(msg.k, dtype=float).reshape(3, 3)
    try:
        return Intrinsics(width_px=int(msg.width), height_px=int(msg.height),
                          fx_px=float(k[0, 0]), fy_px=float(k[1, 1]), cx_px=float(k[0, 2]),
                          cy_px=float(k[1, 2]), distortion=tuple(d or [0.0] * 5))
    except ConfigError as exc:
        msg_text = f'camera info is not a valid camera: {exc}'
        raise MessageError(msg_text) from exc


# --- world points ------------------------------------------------------------------------------

def point_world_to_msg(point_world: np.ndarray, stamp_ns: int, frame_id: str) -> PointStamped:
    """A ``[3]`` m world point as PointStamped."""
    x, y, z = (float(c) for c in np.asarray(point_world).reshape(3))
    msg = PointStamped()
    msg.header = header(stamp_ns, frame_id)
    msg.point = Point(x=x, y=y, z=z)
    return msg


def msg_to_point_world(msg: PointStamped) -> np.ndarray:
    """``[3]`` m of a PointStamped."""
    return np.array([msg.point.x, msg.point.y, msg.point.z], dtype=float)


def _points(points: np.ndarray) -> list[Point]:
    return [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]


def _marker(kind: int, stamp_ns: int, frame_id: str, namespace: str, marker_id: int,
            rgba: tuple[float, float, float, float], width_m: float) -> Marker:
    marker = Marker()
    marker.header = header(stamp_ns, frame_id)
    marker.ns = namespace
    marker.id = marker_id
    marker.type = kind
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = float(width_m)
    marker.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    return marker


def frustum_marker(corners_world: np.ndarray, stamp_ns: int, frame_id: str, *,
                   namespace: str = 'frustum', marker_id: int = 0) -> Marker:
    """LINE_LIST of a frustum from ``[2, 4, 3]`` near/far corner points (world, m)."""
    near, far = np.asarray(corners_world, dtype=float)
    edges = []
    for i in range(4):
        j = (i + 1) % 4
        edges += [near[i], near[j], far[i], far[j], near[i], far[i]]
    marker = _marker(Marker.LINE_LIST, stamp_ns, frame_id, namespace, marker_id,
                     (0.9, 0.9, 0.2, 0.8), 0.05)
    marker.points = _points(np.array(edges))
    return marker


def waypoints_marker(waypoints_world: np.ndarray, stamp_ns: int, frame_id: str, *,
                     namespace: str = 'waypoints', marker_id: int = 0) -> Marker:
    """SPHERE_LIST of ``[M, 3]`` m waypoints."""
    marker = _marker(Marker.SPHERE_LIST, stamp_ns, frame_id, namespace, marker_id,
                     (1.0, 0.3, 0.1, 1.0), 0.4)
    marker.points = _points(np.asarray(waypoints_world, dtype=float).reshape(-1, 3))
    return marker


def path_marker(points_world: np.ndarray, stamp_ns: int, frame_id: str, *,
                namespace: str = 'path', marker_id: int = 0) -> Marker:
    """LINE_STRIP through ``[T, 3]`` m points."""
    marker = _marker(Marker.LINE_STRIP, stamp_ns, frame_id, namespace, marker_id,
                     (0.2, 0.8, 0.3, 1.0), 0.08)
    marker.points = _points(np.asarray(points_world, dtype=float).reshape(-1, 3))
    return marker


def camera_transform(stamp_ns: int, world_frame: str, camera_frame: str,
                     position_world: np.ndarray, rotation_world_from_camera: np.ndarray
                     ) -> TransformStamped:
    """The transform ``world_frame`` -> ``camera_frame`` (optical: x right, y down, z forward)
    of a camera at ``position_world [3]`` m with ``rotation_world_from_camera [3, 3]``."""
    msg = TransformStamped()
    msg.header = header(stamp_ns, world_frame)
    msg.child_frame_id = camera_frame
    x, y, z = (float(c) for c in np.asarray(position_world).reshape(3))
    msg.transform.translation.x, msg.transform.translation.y = x, y
    msg.transform.translation.z = z
    q = Rotation.from_matrix(rotation_world_from_camera).as_quat()  # [x, y, z, w]
    rotation = msg.transform.rotation
    rotation.x, rotation.y, rotation.z, rotation.w = (float(c) for c in q)
    return msg


def transform_to_pose(transform: TransformStamped) -> PoseStamped:
    """The camera pose in the parent frame of ``transform``."""
    msg = PoseStamped()
    msg.header = transform.header
    t = transform.transform.translation
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = t.x, t.y, t.z
    msg.pose.orientation = transform.transform.rotation
    return msg


def detections_message(cloud: CloudData, stamp_ns: int, frame_id: str) -> PointCloud2:
    """Packed detections (:func:`uav_common.cloud_layout.pack_detections`) as a PointCloud2."""
    msg = PointCloud2()
    msg.header = header(stamp_ns, frame_id)
    msg.height, msg.width = 1, cloud.width
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=1)
                  for f in cloud.fields]
    msg.is_bigendian = False
    msg.point_step, msg.row_step = cloud.point_step, cloud.row_step
    msg.data = cloud.data
    msg.is_dense = cloud.is_dense
    return msg


def scene_markers(corners_world: np.ndarray, waypoints_world: np.ndarray,
                  points_world: np.ndarray, stamp_ns: int, frame_id: str, *,
                  namespace: str) -> MarkerArray:
    """One target's scene for RViz: a DELETEALL, then its frustum, waypoints and path.

    Args:
        corners_world: [8, 3] m, the camera frustum (:func:`uav_synth.camera.frustum_corners`).
        waypoints_world: [M, 3] m.
        points_world: [T, 3] m, the sampled trajectory.
        stamp_ns: Header stamp, ns.
        frame_id: The world frame of the three arrays.
        namespace: Marker namespace prefix; the markers use ``<namespace>/frustum`` etc.
    """
    clear = Marker()
    clear.header = header(stamp_ns, frame_id)
    clear.action = Marker.DELETEALL
    clear.ns = ''
    markers = MarkerArray()
    markers.markers = [
        clear,
        frustum_marker(corners_world, stamp_ns, frame_id, namespace=f'{namespace}/frustum'),
        waypoints_marker(waypoints_world, stamp_ns, frame_id, namespace=f'{namespace}/waypoints'),
        path_marker(points_world, stamp_ns, frame_id, namespace=f'{namespace}/path'),
    ]
    return markers
