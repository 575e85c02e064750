"""The multi-target ``sensor_msgs/PointCloud2`` layouts, without ROS: bytes and field tables.

One camera frame of a multi-target tracker is one cloud (docs/ROS_INTERFACE.md):

* **Detections** (input of the predictor): one point per target seen in the frame, fields
  ``id`` (uint32, the tracker's target id), ``u``, ``v`` (float32 pixels) and optionally
  ``w``, ``h`` (float32 box size, pixels). ``header.stamp`` is the frame time,
  ``header.frame_id`` the camera optical frame. An empty cloud (``width`` 0) says that
  nothing was seen; a NaN ``u`` or ``v`` says that target ``id`` was lost.
* **Track predictions** (output): one point per track, future step and mixture component,
  fields ``id`` (uint32) then the float32 fields of the single-target prediction cloud
  (``step``, ``component``, ``weight``, ``mean_u``, ``mean_v``, ``cov_uu``, ``cov_uv``,
  ``cov_vv``); the points of a track are contiguous, step-major. Tracks may differ in
  their number of components (the model's mixture, or one Gaussian from the Kalman filter).

This module packs and unpacks the point data only, so that the rclpy messages
(:mod:`uav_predict.ros.conversions`), the rosbags messages of the bag writers
(:mod:`uav_common.bags`) and the generator use one definition. A reader accepts any
field order, padding, row layout and endianness, and float64 as well as float32 values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: ``sensor_msgs/PointField`` datatype codes.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY_OF = {INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2', INT32: 'i4', UINT32: 'u4',
             FLOAT32: 'f4', FLOAT64: 'f8'}
_FLOATS = (FLOAT32, FLOAT64)

#: Fields of a detection cloud without / with the box size, in storage order.
DETECTION_FIELDS = ('id', 'u', 'v')
DETECTION_SIZE_FIELDS = ('w', 'h')
#: Float32 fields of a prediction point (after ``id`` in a track-prediction cloud).
PREDICTION_FIELDS = ('step', 'component', 'weight', 'mean_u', 'mean_v',
                     'cov_uu', 'cov_uv', 'cov_vv')
#: Uint32 field of every prediction point: frames since the track's last detection (0: the
#: forecast was made at a detection; ``c > 0``: the track coasts through ``c`` missed frames).
COAST_FIELD = 'coast'
#: Uint32 field of every prediction point: 1 if the short-history fallback (the Kalman
#: filter) made the forecast, 0 if the learned model did.
FALLBACK_FIELD = 'fallback'
#: The uint32 fields after the float32 ones in every prediction cloud.
PREDICTION_FLAG_FIELDS = (COAST_FIELD, FALLBACK_FIELD)
TRACK_PREDICTION_FIELDS = ('id', *PREDICTION_FIELDS, *PREDICTION_FLAG_FIELDS)
_UINT_FIELDS = ('id', *PREDICTION_FLAG_FIELDS)
#: Largest target id (the ``id`` field is uint32).
MAX_TARGET_ID = 2**32 - 1


class CloudLayoutError(ValueError):
    """Point data that does not follow the documented layout (the message says how)."""


@dataclass(frozen=True)
class Field:
    """One ``sensor_msgs/PointField`` (count 1)."""

    name: str
    offset: int
    datatype: int


@dataclass(frozen=True)
class CloudData:
    """What a PointCloud2 carries besides its header: ``height`` 1, little-endian, dense
    unless a value is NaN."""

    fields: tuple[Field, ...]
    point_step: int
    width: int
    data: bytes
    is_dense: bool

    @property
    def row_step(self) -> int:
        return self.point_step * self.width


def _packed(names: Sequence[str]) -> tuple[np.dtype, tuple[Field, ...]]:
    formats = ['<u4' if name in _UINT_FIELDS else '<f4' for name in names]
    dtype = np.dtype({'names': list(names), 'formats': formats})
    offsets = [4 * i for i in range(len(names))]  # packed: every field is 4 bytes
    fields = tuple(Field(name, offset, UINT32 if name in _UINT_FIELDS else FLOAT32)
                   for name, offset in zip(names, offsets, strict=True))
    return dtype, fields


def _ids(ids: Sequence[int] | np.ndarray, count: int, what: str = 'points') -> np.ndarray:
    values = np.asarray(ids).reshape(-1)
    if values.shape != (count,):
        msg = f'{values.size} ids for {count} {what}'
        raise CloudLayoutError(msg)
    if values.size and (not np.issubdtype(values.dtype, np.integer)
                        or values.min() < 0 or values.max() > MAX_TARGET_ID):
        msg = f'target ids must be integers in 0..{MAX_TARGET_ID}'
        raise CloudLayoutError(msg)
    return values.astype(np.uint32)


def pack_detections(ids: Sequence[int] | np.ndarray, uv_px: np.ndarray,
                    size_px: np.ndarray | None = None) -> CloudData:
    """One frame's detections as cloud data.

    Args:
        ids: ``[D]`` distinct target ids (0 .. 2^32 - 1).
        uv_px: ``[D, 2]`` pixel positions (NaN: the target was lost).
        size_px: ``[D, 2]`` box width and height, pixels, or None (no ``w``, ``h`` fields).

    Raises:
        CloudLayoutError: On mismatched shapes, ids out of range or repeated.
    """
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    count = uv.shape[0]
    values = _ids(ids, count)
    if np.unique(values).size != count:
        raise CloudLayoutError('a target id appears twice in one frame')
    names = DETECTION_FIELDS + (DETECTION_SIZE_FIELDS if size_px is not None else ())
    dtype, fields = _packed(names)
    points = np.empty(count, dtype=dtype)
    points['id'] = values
    points['u'], points['v'] = uv[:, 0], uv[:, 1]
    if size_px is not None:
        size = np.asarray(size_px, dtype=np.float64).reshape(-1, 2)
        if size.shape[0] != count:
            msg = f'{size.shape[0]} box sizes for {count} detections'
            raise CloudLayoutError(msg)
        points['w'], points['h'] = size[:, 0], size[:, 1]
    return CloudData(fields, dtype.itemsize, count, points.tobytes(),
                     bool(np.isfinite(uv.astype(np.float32)).all()))


def pack_track_predictions(batches: Sequence[tuple[Sequence[int] | np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray,
                                                   Sequence[int] | np.ndarray, bool]]
                           ) -> CloudData:
    """Every track's forecast of one frame as cloud data, tracks in the order given.

    Args:
        batches: ``(ids [b], mean_px [b, N, K, 2], cov_px2 [b, N, K, 2, 2], weight [b, N, K],
            coast [b], fallback)`` per group of tracks with one horizon and component count
            (e.g. one predictor call; ``K`` may differ between groups, ``b = 1`` packs a track
            on its own; ``coast`` and ``fallback``: see :data:`COAST_FIELD` and
            :data:`FALLBACK_FIELD`). Each group is packed with a few array operations,
            whatever its size.

    Raises:
        CloudLayoutError: On ids out of the uint32 range or an id count that does not match.
    """
    sizes = []
    for ids, _, _, weight, _, _ in batches:
        _ids(ids, np.shape(weight)[0], 'forecasts')
        sizes.append(int(np.size(weight)))
    dtype, fields = _packed(TRACK_PREDICTION_FIELDS)
    points = np.empty(sum(sizes), dtype=dtype)
    start = 0
    for (ids, mean_px, cov_px2, weight, coast, fallback), size in zip(batches, sizes,
                                                                       strict=True):
        if size == 0:
            continue
        B, N, K = np.shape(weight)
        block = points[start:start + size]
        start += size
        block['id'] = np.repeat(_ids(ids, B, 'forecasts'), N * K)
        block[COAST_FIELD] = np.repeat(np.asarray(coast, dtype=np.uint32).reshape(B), N * K)
        block[FALLBACK_FIELD] = int(bool(fallback))
        block['step'] = np.tile(np.repeat(np.arange(1, N + 1), K), B)
        block['component'] = np.tile(np.arange(K), B * N)
        block['weight'] = np.asarray(weight).reshape(-1)
        mean = np.asarray(mean_px).reshape(-1, 2)
        cov = np.asarray(cov_px2).reshape(-1, 4)
        block['mean_u'], block['mean_v'] = mean[:, 0], mean[:, 1]
        block['cov_uu'], block['cov_uv'], block['cov_vv'] = cov[:, 0], cov[:, 1], cov[:, 3]
    dense = all(bool(np.isfinite(points[name]).all()) for name in PREDICTION_FIELDS)
    return CloudData(fields, dtype.itemsize, len(points), points.tobytes(), dense)


def _point_fields(fields: Sequence[Field], point_step: int, is_bigendian: bool, *, what: str,
                  required: dict[str, tuple[int, ...]],
                  optional: dict[str, tuple[int, ...]] | None
                  ) -> tuple[list[str], list[str], list[int]]:
    """``(names, numpy formats, offsets)`` of the wanted fields of one point (see
    :func:`read_points`).

    Raises:
        CloudLayoutError: On a missing or mistyped field, or a field past ``point_step``.
    """
    by_name = {f.name: f for f in fields}
    missing = [name for name in required if name not in by_name]
    if missing:
        msg = (f'{what} lacks field(s) {", ".join(missing)} '
               f'(has {", ".join(by_name) or "none"})')
        raise CloudLayoutError(msg)
    wanted = dict(required)
    wanted.update({n: t for n, t in (optional or {}).items() if n in by_name})
    order = '>' if is_bigendian else '<'
    names, formats, offsets = [], [], []
    for name, types in wanted.items():
        field = by_name[name]
        if field.datatype not in types:
            msg = (f'{what} field {name!r} has datatype {field.datatype}; expected one of '
                   f'{", ".join(str(t) for t in types)} (sensor_msgs/PointField codes)')
            raise CloudLayoutError(msg)
        size = np.dtype(_NUMPY_OF[field.datatype]).itemsize
        if field.offset < 0 or field.offset + size > point_step:
            msg = (f'{what} field {name!r} at offset {field.offset} exceeds point_step '
                   f'{point_step}')
            raise CloudLayoutError(msg)
        names.append(name)
        formats.append(order + _NUMPY_OF[field.datatype])
        offsets.append(field.offset)
    return names, formats, offsets


def read_points(fields: Sequence[Field], point_step: int, width: int, height: int,
                row_step: int, is_bigendian: bool, data: bytes, *, what: str,
                required: dict[str, tuple[int, ...]],
                optional: dict[str, tuple[int, ...]] | None = None) -> np.ndarray:
    """The points of a cloud as a structured array of the wanted fields (native types).

    Args:
        fields: The cloud's fields (any order; others are ignored).
        point_step, width, height, row_step, is_bigendian, data: As in PointCloud2.
        what: What the cloud is, for error messages (``detection PointCloud2``).
        required: Field name -> accepted PointField datatypes.
        optional: The same for fields that may be absent (absent ones are left out).

    The sizes are checked (``row_step x height`` must be the data's length) before any point
    is read, and the read is one strided copy: its cost follows the data's size, never the
    ``height`` a header claims (a cloud of no points with ``height`` 2^32 - 1 is as cheap as
    any empty one).

    Raises:
        CloudLayoutError: On a missing or mistyped field, a field past ``point_step``, or
            sizes that do not add up.
    """
    names, formats, offsets = _point_fields(fields, point_step, is_bigendian, what=what,
                                            required=required, optional=optional)
    if (width < 0 or height < 0 or row_step < 0 or row_step * height != len(data)
            or point_step * width > row_step or (width > 0 and point_step < 1)):
        msg = (f'{what} holds {len(data)} bytes, expected row_step {row_step} x height '
               f'{height} with width {width} x point_step {point_step}')
        raise CloudLayoutError(msg)
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': point_step})
    native = [(n, dtype[n].newbyteorder('=')) for n in names]
    if width == 0 or height == 0:
        # no point, however many (empty) rows the header claims: no per-row work
        return np.empty(0, dtype=native)
    # One strided view of all rows: row_step >= width x point_step >= 1 here, so height is
    # at most len(data) and the read costs O(data), not O(height).
    rows = np.ndarray((height, width), dtype=dtype, buffer=data,
                      strides=(row_step, point_step))
    return rows.reshape(-1).astype(native)


def unpack_detections(fields: Sequence[Field], point_step: int, width: int, height: int,
                      row_step: int, is_bigendian: bool, data: bytes
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(ids [D] int64, uv_px [D, 2], size_px [D, 2] or None)`` of a detection cloud;
    non-finite positions become NaN (the target was lost).

    Raises:
        CloudLayoutError: On a layout error (see :func:`read_points`) or a repeated id.
    """
    what = 'detection PointCloud2'
    ids_types = (UINT32, UINT16, UINT8)
    points = read_points(fields, point_step, width, height, row_step, is_bigendian, data,
                         what=what, required={'id': ids_types, 'u': _FLOATS, 'v': _FLOATS},
                         optional={'w': _FLOATS, 'h': _FLOATS})
    ids = points['id'].astype(np.int64)
    if np.unique(ids).size != ids.size:
        values, counts = np.unique(ids, return_counts=True)
        msg = f'{what} repeats target id {int(values[counts > 1][0])} in one frame'
        raise CloudLayoutError(msg)
    uv = np.stack([points['u'], points['v']], axis=-1).astype(np.float64).reshape(-1, 2)
    uv[~np.isfinite(uv).all(axis=1)] = np.nan
    names = points.dtype.names or ()
    size = (np.stack([points['w'], points['h']], axis=-1).astype(np.float64).reshape(-1, 2)
            if 'w' in names and 'h' in names else None)
    return ids, uv, size


def prediction_flags(fields: Sequence[Field], point_step: int, width: int, height: int,
                     row_step: int, is_bigendian: bool, data: bytes
                     ) -> dict[int, tuple[int, bool]]:
    """``{id: (coast, fallback)}`` of a prediction cloud (id -1 for a single-target one;
    a cloud without the flag fields: ``(0, False)``).

    Raises:
        CloudLayoutError: On a layout error.
    """
    optional: dict[str, tuple[int, ...]] = dict.fromkeys(PREDICTION_FLAG_FIELDS, (UINT32,))
    optional['id'] = (UINT32,)
    points = read_points(fields, point_step, width, height, row_step, is_bigendian, data,
                         what='prediction PointCloud2', required={}, optional=optional)
    names = points.dtype.names or ()
    ids = points['id'].astype(np.int64) if 'id' in names else np.full(points.size, -1)
    coast = points[COAST_FIELD] if COAST_FIELD in names else np.zeros(points.size, np.uint32)
    fallback = (points[FALLBACK_FIELD] if FALLBACK_FIELD in names
                else np.zeros(points.size, np.uint32))
    out: dict[int, tuple[int, bool]] = {}
    for i, c, f in zip(ids.tolist(), coast.tolist(), fallback.tolist(), strict=True):
        out.setdefault(int(i), (int(c), bool(f)))
    return out


def unpack_track_predictions(fields: Sequence[Field], point_step: int, width: int,
                             height: int, row_step: int, is_bigendian: bool, data: bytes
                             ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{id: (mean [N, K, 2], cov [N, K, 2, 2], weight [N, K])}`` of a track-prediction cloud.

    Raises:
        CloudLayoutError: On a layout error, or a track whose points are not a full grid of
            steps 1..N x components 0..K-1.
    """
    what = 'track-prediction PointCloud2'
    required: dict[str, tuple[int, ...]] = {'id': (UINT32,)}
    required.update(dict.fromkeys(PREDICTION_FIELDS, _FLOATS))
    points = read_points(fields, point_step, width, height, row_step, is_bigendian, data,
                         what=what, required=required)
    out: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    ids = points['id'].astype(np.int64)
    for track_id in dict.fromkeys(ids.tolist()):
        out[int(track_id)] = prediction_grid(points[ids == track_id],
                                             f'{what}, track {track_id}')
    return out


def prediction_grid(points: np.ndarray, what: str
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mean [N, K, 2], cov [N, K, 2, 2], weight [N, K])`` of one forecast's points
    (structured, with the :data:`PREDICTION_FIELDS`), any point order.

    Raises:
        CloudLayoutError: If the points are not a full grid of steps 1..N x components
            0..K-1 (empty, non-finite, fractional or duplicate step or component).
    """
    count = points.size
    if count == 0:
        msg = f'{what} is empty'
        raise CloudLayoutError(msg)
    step = points['step'].astype(np.float64)
    comp = points['component'].astype(np.float64)
    if not (np.isfinite(step).all() and np.isfinite(comp).all()):
        msg = f'{what} has non-finite step or component values'
        raise CloudLayoutError(msg)
    N, K = int(step.max()), int(comp.max()) + 1
    if step.min() < 1 or comp.min() < 0 or count != N * K:
        msg = (f'{what} has {count} points, not a full grid of steps 1..{N} x components '
               f'0..{K - 1}')
        raise CloudLayoutError(msg)
    s = step.astype(np.int64) - 1
    k = comp.astype(np.int64)
    grid = np.zeros((N, K), dtype=bool)
    grid[s, k] = True
    if not grid.all() or not (np.array_equal(s, step - 1) and np.array_equal(k, comp)):
        msg = f'{what} has duplicate or fractional (step, component) pairs'
        raise CloudLayoutError(msg)
    mean = np.empty((N, K, 2))
    cov = np.empty((N, K, 2, 2))
    weight = np.empty((N, K))
    mean[s, k, 0] = points['mean_u']
    mean[s, k, 1] = points['mean_v']
    cov[s, k, 0, 0] = points['cov_uu']
    cov[s, k, 0, 1] = cov[s, k, 1, 0] = points['cov_uv']
    cov[s, k, 1, 1] = points['cov_vv']
    weight[s, k] = points['weight']
    return mean, cov, weight
