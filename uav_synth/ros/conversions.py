"""Conversions between uav_synth objects and ROS 2 messages and parameters.

* Intrinsics <-> ``sensor_msgs/CameraInfo`` (``plumb_bob``, ``K``, ``P`` = ``[K | 0]``,
  ``R`` = identity, distortion ``(k1, k2, p1, p2, k3)``).
* World points ``[3]`` m <-> ``geometry_msgs/PointStamped`` in the world frame (ground truth).
* RViz ``visualization_msgs/Marker``: camera frustum (LINE_LIST), waypoints (SPHERE_LIST) and
  the 3D path (LINE_STRIP), all in the world frame; one target's three in a MarkerArray.
* A camera pose -> ``geometry_msgs/TransformStamped`` (world -> optical frame) and
  ``PoseStamped``; packed detections -> ``sensor_msgs/PointCloud2``.
* Frozen config dataclasses <-> flat ROS parameters: every leaf field of a (nested) dataclass
  becomes a parameter named by its dotted path (``camera.near_m``); ranges and other tuples
  become array parameters. :func:`declare_config_parameters` declares them with the
  dataclass defaults, :func:`config_from_parameters` loads values back through
  :func:`uav_common.configuration.from_mapping` (so the dataclass validates them), and
  :func:`check_parameter_value` checks one incoming value against the field's type. Nested
  dataclass fields whose default is None (optional sections) are not exposed.

Parameters are declared with dynamic typing so that a wrong type reaches the node's
set-parameters callback (which names the field and the expected type) instead of rclpy's
generic message. A field declared with :func:`uav_common.configuration.ranged` carries its
range in the descriptor (an ``IntegerRange`` or ``FloatingPointRange``).
"""

from __future__ import annotations

import array
import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TransformStamped
from rcl_interfaces.msg import ParameterDescriptor
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from uav_common.cloud_layout import CloudData
from uav_common.configuration import ConfigValueError, Range, field_range, from_mapping
from uav_common.errors import ConfigError
from uav_synth.camera import Intrinsics
from uav_synth.errors import UavSynthError

T = TypeVar('T')
_NS_PER_S = 1_000_000_000


class MessageError(UavSynthError, ValueError):
    """A message that cannot be converted (wrong model, sizes, non-finite values)."""


# --- time and headers --------------------------------------------------------------------------

def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds (>= 0) as ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(stamp_ns), _NS_PER_S)
    if not 0 <= sec < 2**31:
        msg = f'stamp {stamp_ns} ns is outside builtin_interfaces/Time (0 .. 2^31 s)'
        raise MessageError(msg)
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def header(stamp_ns: int, frame_id: str) -> Header:
    """A header stamped ``stamp_ns`` in ``frame_id``."""
    out = Header()
    out.stamp = ns_to_stamp(stamp_ns)
    out.frame_id = frame_id
    return out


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


# --- config dataclasses <-> ROS parameters -----------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One leaf field of a config dataclass exposed as a ROS parameter.

    Attributes:
        name: Dotted parameter name (``camera.near_m``).
        hint: The field's type annotation.
        default: The default as a ROS parameter value (tuples as lists).
        description: The field's line from the dataclass docstring, if any.
        bounds: The field's range (:func:`uav_common.configuration.ranged`), or None.
    """

    name: str
    hint: Any
    default: Any
    description: str
    bounds: Range | None = None


def _optional_dataclass(hint: Any) -> type | None:
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return hint
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if dataclasses.is_dataclass(arg) and isinstance(arg, type):
                return arg
    return None


def _docstring_attributes(cls: type) -> dict[str, str]:
    """``{field: description}`` from a Google-style ``Attributes:`` section."""
    out: dict[str, str] = {}
    current = None
    in_section = False
    for raw in (cls.__doc__ or '').splitlines():
        line = raw.strip()
        if line == 'Attributes:':
            in_section = True
            continue
        if not in_section:
            continue
        if not line:
            if out:
                break
            continue
        name, sep, text = line.partition(':')
        if sep and name.isidentifier() and raw.startswith(' ' * 8) and not \
                raw.startswith(' ' * 12):
            current = name
            out[name] = text.strip()
        elif current is not None:
            out[current] += ' ' + line
    return out


def _ros_value(value: Any, hint: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_ros_value(v, None) for v in value]
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def parameter_specs(cls: type, *, prefix: str = '') -> list[ParameterSpec]:
    """The leaf fields of dataclass ``cls`` (recursively), with their defaults."""
    hints = typing.get_type_hints(cls)
    docs = _docstring_attributes(cls)
    default_obj = cls()
    specs: list[ParameterSpec] = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        name = f'{prefix}{f.name}'
        value = getattr(default_obj, f.name)
        sub = _optional_dataclass(hints[f.name])
        if sub is not None:
            if value is not None:
                specs += parameter_specs(sub, prefix=f'{name}.')
            continue  # optional section without a default: not a ROS parameter
        found = field_range(f)
        specs.append(ParameterSpec(name, hints[f.name], _ros_value(value, hints[f.name]),
                                   docs.get(f.name, ''), found[0] if found else None))
    return specs


def _type_name(hint: Any) -> str:
    return getattr(hint, '__name__', None) or str(hint).replace('typing.', '')


def _check_scalar(value: Any, hint: Any) -> Any:
    """``value`` coerced to the scalar type ``hint``, or raise TypeError."""
    if hint is Any or hint is None:
        return value
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is type(None) and value is None:
                return None
            try:
                return _check_scalar(value, arg)
            except TypeError:
                continue
        raise TypeError
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise TypeError
    if hint is str:
        if isinstance(value, str):
            return value
        raise TypeError
    if typing.get_origin(hint) is typing.Literal:
        if value in typing.get_args(hint):
            return value
        raise TypeError
    return value  # an annotation this module does not know: the dataclass validates it


def check_parameter_value(spec: ParameterSpec, value: Any) -> Any:
    """``value`` checked against ``spec``'s field type; tuples for array fields.

    Raises:
        ConfigError: Naming the parameter, the value and the expected type.
    """
    hint = spec.hint
    if isinstance(value, array.array | np.ndarray):
        value = list(value)
    origin = typing.get_origin(hint)
    try:
        if origin is tuple:
            if not isinstance(value, list | tuple):
                raise TypeError
            args = typing.get_args(hint)
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_check_scalar(v, args[0]) for v in value)
            if len(value) != len(args):
                msg = (f'parameter {spec.name}={value!r} must have {len(args)} elements '
                       f'({_type_name(hint)})')
                raise ConfigError(msg)
            return tuple(_check_scalar(v, a) for v, a in zip(value, args, strict=True))
        return _check_scalar(value, hint)
    except TypeError:
        msg = f'parameter {spec.name}={value!r} has the wrong type: expected {_type_name(hint)}'
        raise ConfigError(msg) from None


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split('.')
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return nested


def config_from_values(cls: type[T], specs: Iterable[ParameterSpec],
                       values: Mapping[str, Any], *, prefix: str = '') -> T:
    """Build ``cls`` from ``{parameter name: value}`` (missing names keep their defaults).

    Args:
        cls: The config dataclass.
        specs: Its parameter specs (names with ``prefix``).
        values: Values by full parameter name; names not in ``specs`` are ignored.
        prefix: Stripped from the names before they are matched to fields.

    Raises:
        ConfigError: On a wrong type or a value the dataclass rejects.
    """
    by_name = {spec.name: spec for spec in specs}
    flat = {name.removeprefix(prefix): check_parameter_value(by_name[name], value)
            for name, value in values.items() if name in by_name}
    return from_mapping(cls, _nest(flat))


def declare_config_parameters(node: Any, cls: type, *, prefix: str = '',
                              read_only: Iterable[str] = (),
                              descriptions: Mapping[str, str] | None = None
                              ) -> list[ParameterSpec]:
    """Declare every leaf field of ``cls`` on ``node`` (dynamic typing; see module docstring).

    Args:
        node: An ``rclpy.node.Node``.
        cls: The config dataclass.
        prefix: Prepended to every parameter name (``'tracker.'``).
        read_only: Names (without prefix) that cannot change after start-up.
        descriptions: Overrides of the docstring descriptions, by name without prefix.

    Returns:
        The specs, with prefixed names.
    """
    from rclpy.exceptions import InvalidParameterValueException

    read_only = set(read_only)
    descriptions = descriptions or {}
    specs = []
    for spec in parameter_specs(cls):
        full = dataclasses.replace(spec, name=f'{prefix}{spec.name}',
                                   description=descriptions.get(spec.name, spec.description))
        descriptor = ParameterDescriptor(
            description=f'{full.description} ({_type_name(spec.hint)})'.strip(),
            dynamic_typing=True, read_only=spec.name in read_only)
        if spec.bounds is not None:
            _describe_range(descriptor, spec.bounds, integer=spec.hint is int)
        try:
            node.declare_parameter(full.name, full.default, descriptor)
        except InvalidParameterValueException as exc:
            # an override outside the descriptor's range: the same one-line error as the
            # dataclass gives, not rclpy's exception
            assert spec.bounds is not None
            overrides = getattr(node, '_parameter_overrides', {})  # rclpy has no getter
            value = overrides[full.name].value if full.name in overrides else exc
            raise ConfigValueError(full.name, value,
                                   spec.bounds.describe(integer=spec.hint is int)) from None
        specs.append(full)
    return specs


def _describe_range(descriptor: ParameterDescriptor, bounds: Range, *, integer: bool) -> None:
    """Put ``bounds`` into ``descriptor`` (``ros2 param describe`` shows it; rclpy refuses a
    value of the field's type outside it). A range with 0 as the off value starts at 0, and
    an open lower end is given closed: the config dataclass refuses those values itself."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange

    low = 0.0 if bounds.zero_off else bounds.low
    if integer:
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(bounds.high),
                                                 step=0)]
    else:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(bounds.high), step=0.0)]


def current_values(node: Any, specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """``{name: value}`` of the declared parameters of ``specs`` on ``node``."""
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}
