"""Conversions between uav_predict arrays and ROS 2 messages (the package's only message code).

Observations are ``geometry_msgs/PointStamped`` (pixels in ``point.x, point.y``; NaN: not
seen, the track coasts; NaN with ``point.z = 1``: the end of the track); predictions
``sensor_msgs/PointCloud2`` of one point per future step and mixture component (float32
:data:`PREDICTION_FIELDS`, then the uint32 ``coast`` and ``fallback`` flags), stamped with
the observation; multi-target detections and track predictions one ``PointCloud2`` per camera
frame (layouts in :mod:`uav_common.cloud_layout`); camera info for ``position_input`` models.
RViz pictures: :mod:`uav_predict.ros.rviz_conversions`. Every layout in full:
docs/ROS_INTERFACE.md. Stamps and
:class:`~uav_common.ros.messages.MessageError` are :mod:`uav_common.ros.messages`."""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_msgs.msg import Header

from uav_common.cloud_layout import (
    COAST_FIELD,
    FALLBACK_FIELD,
    FLOAT32,
    PREDICTION_FIELDS,
    PREDICTION_FLAG_FIELDS,
    CloudData,
    CloudLayoutError,
    Field,
    pack_detections,
    pack_track_predictions,
    prediction_flags,
    prediction_grid,
    read_points,
    unpack_detections,
    unpack_track_predictions,
)
from uav_common.ros.messages import MessageError, ns_to_stamp, valid_stamp_ns
from uav_common.track_contract import END_OF_TRACK_Z
from uav_predict.predictors.base import Prediction
from uav_predict.tracker import Observation

_PREDICTION_DTYPE = np.dtype([*((name, '<f4') for name in PREDICTION_FIELDS),
                              *((name, '<u4') for name in PREDICTION_FLAG_FIELDS)])
_NS_PER_S = 1_000_000_000


# --- time --------------------------------------------------------------------------------------

def seconds_to_stamp(stamp_s: float) -> Time:
    """Seconds (>= 0) as ``builtin_interfaces/Time``, rounded to the nanosecond."""
    if not math.isfinite(stamp_s):
        msg = f'stamp {stamp_s!r} s is not finite'
        raise MessageError(msg)
    return ns_to_stamp(round(stamp_s * _NS_PER_S))


# --- observations ------------------------------------------------------------------------------

def observation_to_msg(stamp_ns: int, uv_px: np.ndarray | tuple[float, float],
                       frame_id: str, *, ended: bool = False) -> PointStamped:
    """A pixel observation (NaN = not seen) as ``geometry_msgs/PointStamped``; ``ended``:
    the end-of-track marker instead (NaN pixels, ``point.z`` = :data:`END_OF_TRACK_Z`)."""
    u, v = (math.nan, math.nan) if ended else (float(x) for x in uv_px)
    msg = PointStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.point.x = u
    msg.point.y = v
    msg.point.z = END_OF_TRACK_Z if ended else 0.0
    return msg


def msg_to_observation(msg: PointStamped, key: str) -> Observation:
    """An observation message as a tracker :class:`~uav_predict.tracker.Observation` of ``key``.

    NaN pixels are a missed frame (the track coasts), and with ``point.z`` =
    :data:`END_OF_TRACK_Z` an explicit end of the track; an infinite one is passed on as it is
    (the tracker rejects it: an invalid observation ends the track).

    Raises:
        MessageError: For a stamp no output can carry (see :func:`valid_stamp_ns`); the
            caller drops the message.
    """
    stamp_ns = valid_stamp_ns(msg.header.stamp)
    u, v = float(msg.point.x), float(msg.point.y)
    if math.isnan(u) or math.isnan(v):
        u = v = math.nan
    ended = math.isnan(u) and msg.point.z == END_OF_TRACK_Z
    return Observation(key, stamp_ns, np.array([u, v]), msg.header.frame_id, ended)


def camera_info_to_frame(msg: CameraInfo) -> tuple[str, tuple[float, float], float]:
    """``(frame_id, (cx, cy), width)`` px of a CameraInfo: the image frame a
    ``position_input`` model needs.

    Raises:
        MessageError: On a zero image size, or a principal point that is not finite or lies
            outside the image.
    """
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        text = f'camera info of {msg.header.frame_id!r} has no image size ({width}x{height})'
        raise MessageError(text)
    k = np.asarray(msg.k, dtype=float).reshape(-1)
    if k.shape != (9,) or not np.any(k):
        return msg.header.frame_id, (width / 2.0, height / 2.0), float(width)
    cx, cy = float(k[2]), float(k[5])
    if not (math.isfinite(cx) and math.isfinite(cy) and 0 <= cx <= width and 0 <= cy <= height):
        text = (f'camera info of {msg.header.frame_id!r}: principal point ({cx}, {cy}) is '
                f'outside the {width}x{height} image')
        raise MessageError(text)
    return msg.header.frame_id, (cx, cy), float(width)


# --- predictions -------------------------------------------------------------------------------

def header_of(stamp: Time | int, frame_id: str) -> Header:
    header = Header()
    header.stamp = stamp if isinstance(stamp, Time) else ns_to_stamp(stamp)
    header.frame_id = frame_id
    return header


def _prediction_fields() -> list[PointField]:
    floats = len(PREDICTION_FIELDS)
    return [*(PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, name in enumerate(PREDICTION_FIELDS)),
            *(PointField(name=name, offset=4 * (floats + i), datatype=PointField.UINT32, count=1)
              for i, name in enumerate(PREDICTION_FLAG_FIELDS))]


def prediction_to_cloud(prediction: Prediction, stamp: Time | int, frame_id: str,
                        index: int = 0, coast: int = 0, fallback: bool = False) -> PointCloud2:
    """Track ``index`` of ``prediction`` as a PointCloud2 in the documented layout.

    Args:
        prediction: Predictions of ``B`` tracks.
        stamp: The observation's stamp (``Time`` or integer nanoseconds).
        frame_id: The observation's frame.
        index: Which of the ``B`` tracks.
        coast: Frames since the track's last detection (the ``coast`` field).
        fallback: The short-history fallback made it (the ``fallback`` field).
    """
    mean = prediction.mean_px[index]  # [N, K, 2] px
    cov = prediction.cov_px2[index]  # [N, K, 2, 2] px^2
    weight = prediction.weight[index]  # [N, K]
    N, K = weight.shape
    points = np.empty(N * K, dtype=_PREDICTION_DTYPE)
    points['step'] = np.repeat(np.arange(1, N + 1), K)
    points['component'] = np.tile(np.arange(K), N)
    points['weight'] = weight.reshape(-1)
    points['mean_u'] = mean[..., 0].reshape(-1)
    points['mean_v'] = mean[..., 1].reshape(-1)
    points['cov_uu'] = cov[..., 0, 0].reshape(-1)
    points['cov_uv'] = cov[..., 0, 1].reshape(-1)
    points['cov_vv'] = cov[..., 1, 1].reshape(-1)
    points[COAST_FIELD] = coast
    points[FALLBACK_FIELD] = int(fallback)
    msg = PointCloud2()
    msg.header = header_of(stamp, frame_id)
    msg.height = 1
    msg.width = N * K
    msg.fields = _prediction_fields()
    msg.is_bigendian = False
    msg.point_step = _PREDICTION_DTYPE.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.data = array.array('B', points.tobytes())
    msg.is_dense = all(bool(np.isfinite(points[name]).all()) for name in PREDICTION_FIELDS)
    return msg


def _layout(msg: PointCloud2) -> tuple:
    """The arguments of the :mod:`uav_common.cloud_layout` readers, from a message."""
    fields = tuple(Field(f.name, int(f.offset), int(f.datatype)) for f in msg.fields
                   if int(f.count) == 1)
    return (fields, int(msg.point_step), int(msg.width), int(msg.height), int(msg.row_step),
            bool(msg.is_bigendian), bytes(msg.data))


def cloud_message(data: CloudData, stamp: Time | int, frame_id: str) -> PointCloud2:
    """A PointCloud2 (``height`` 1) of packed :class:`~uav_common.cloud_layout.CloudData`."""
    msg = PointCloud2()
    msg.header = header_of(stamp, frame_id)
    msg.height = 1
    msg.width = data.width
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=1)
                  for f in data.fields]
    msg.is_bigendian = False
    msg.point_step = data.point_step
    msg.row_step = data.row_step
    msg.data = array.array('B', data.data)
    msg.is_dense = data.is_dense
    return msg


def cloud_to_prediction(msg: PointCloud2) -> Prediction:
    """Decode a prediction PointCloud2 (any field order or padding) into a ``B = 1`` Prediction.

    Raises:
        MessageError: If a field is missing or not float32, the sizes do not add up, or the
            (step, component) grid is incomplete.
    """
    try:
        points = read_points(*_layout(msg), what='prediction PointCloud2',
                             required=dict.fromkeys(PREDICTION_FIELDS, (FLOAT32,)))
        mean, cov, weight = prediction_grid(points, 'prediction PointCloud2')
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return Prediction(mean[None], cov[None], weight[None])


# --- multi-target clouds (layouts in uav_common.cloud_layout) ----------------------------------

@dataclass(frozen=True)
class Detections:
    """One camera frame of a multi-target detection cloud.

    Attributes:
        stamp_ns: Frame time, integer nanoseconds.
        frame_id: The camera optical frame.
        ids: ``[D]`` target ids (distinct).
        uv_px: ``[D, 2]`` pixel positions, NaN for a target reported lost.
        size_px: ``[D, 2]`` box width and height, or None when the cloud has no ``w``, ``h``.
    """

    stamp_ns: int
    frame_id: str
    ids: np.ndarray
    uv_px: np.ndarray
    size_px: np.ndarray | None = None

    def observations(self, topic: str) -> list[Observation]:
        """One tracker observation per detection, keyed by :func:`target_key`."""
        return [Observation(target_key(topic, int(i)), self.stamp_ns, uv, self.frame_id)
                for i, uv in zip(self.ids.tolist(), self.uv_px, strict=True)]


def target_key(topic: str, target_id: int) -> str:
    """The tracker key of target ``target_id`` of detection topic ``topic``."""
    return f'{topic}#{target_id}'


def detections_to_cloud(stamp: Time | int, frame_id: str, ids: Sequence[int] | np.ndarray,
                        uv_px: np.ndarray, size_px: np.ndarray | None = None) -> PointCloud2:
    """One frame's detections (``[D]`` ids, ``[D, 2]`` px, optional ``[D, 2]`` box sizes)
    as a detection PointCloud2; no detections = an empty cloud (nothing seen)."""
    try:
        data = pack_detections(ids, uv_px, size_px)
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return cloud_message(data, stamp, frame_id)


def cloud_to_detections(msg: PointCloud2) -> Detections:
    """Decode a detection PointCloud2 (any field order, padding or endianness).

    Raises:
        MessageError: For a stamp no output can carry, a missing or mistyped field, sizes
            that do not add up, or a repeated id; the caller drops the message.
    """
    stamp_ns = valid_stamp_ns(msg.header.stamp)
    try:
        ids, uv, size = unpack_detections(*_layout(msg))
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return Detections(stamp_ns, msg.header.frame_id, ids, uv, size)


def track_predictions_to_cloud(ids: Sequence[int], predictions: Sequence[Prediction],
                               stamp: Time | int, frame_id: str,
                               coast: Sequence[int] | None = None,
                               fallback: Sequence[bool] | None = None) -> PointCloud2:
    """The ``B = 1`` forecasts of one frame's tracks (``ids[i]`` for ``predictions[i]``,
    made ``coast[i]`` frames after its last detection, by the fallback where ``fallback[i]``;
    defaults 0 and False) as one track-prediction PointCloud2; none = an empty cloud.

    Raises:
        MessageError: On ids out of the uint32 range or a count mismatch.
    """
    if len(ids) != len(predictions):
        msg = f'{len(ids)} ids for {len(predictions)} forecasts'
        raise MessageError(msg)
    try:
        coasts = [0] * len(ids) if coast is None else list(coast)
        made_by = [False] * len(ids) if fallback is None else list(fallback)
        data = pack_track_predictions([([track_id], p.mean_px[:1], p.cov_px2[:1], p.weight[:1],
                                        [c], f) for track_id, p, c, f
                                       in zip(ids, predictions, coasts, made_by, strict=True)])
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return cloud_message(data, stamp, frame_id)


def cloud_flags(msg: PointCloud2) -> dict[int, tuple[int, bool]]:
    """``{id: (coast, fallback)}`` of a prediction cloud (id -1 for a single-target one), see
    :func:`uav_common.cloud_layout.prediction_flags`.

    Raises:
        MessageError: On a layout error.
    """
    try:
        return prediction_flags(*_layout(msg))
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None


def cloud_to_track_predictions(msg: PointCloud2) -> dict[int, Prediction]:
    """``{id: B = 1 Prediction}`` of a track-prediction PointCloud2, in cloud order.

    Raises:
        MessageError: On a layout error or a track whose points are not a full grid.
    """
    try:
        tracks = unpack_track_predictions(*_layout(msg))
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return {track_id: Prediction(mean[None], cov[None], weight[None])
            for track_id, (mean, cov, weight) in tracks.items()}


def prediction_batches_to_cloud(batches: Sequence[tuple[np.ndarray, Prediction, np.ndarray,
                                                         bool]],
                                stamp: Time | int, frame_id: str) -> PointCloud2:
    """One frame's forecasts, given as batches ``(ids [b], Prediction with B = b, coast [b],
    fallback)`` (e.g. one per predictor call), as one track-prediction PointCloud2 (the layout of
    :func:`track_predictions_to_cloud`, which gives the same bytes for the same tracks in
    the same order); no batches or empty ones = an empty cloud.

    Each batch is packed with a few array operations, whatever its number of tracks.

    Raises:
        MessageError: On ids out of the uint32 range or an id count that does not match.
    """
    try:
        data = pack_track_predictions([(ids, p.mean_px, p.cov_px2, p.weight, coast, fallback)
                                       for ids, p, coast, fallback in batches])
    except CloudLayoutError as exc:
        raise MessageError(str(exc)) from None
    return cloud_message(data, stamp, frame_id)
