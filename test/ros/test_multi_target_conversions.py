"""The multi-target PointCloud2 layouts: rclpy messages, rosbags CDR and the ROS-free packer
agree, both ways, for any ids, positions and mixtures; foreign layouts decode; bad ones give
one ``MessageError`` line."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.ros

finite = st.floats(-1e5, 1e5, allow_nan=False, width=32)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 2**32 - 1), unique=True, max_size=20), st.data(),
       st.booleans())
def test_detections_round_trip(ids: list[int], data: st.DataObject, with_size: bool) -> None:
    from uav_predict.ros.conversions import cloud_to_detections, detections_to_cloud

    uv = np.array(data.draw(st.lists(st.tuples(finite, finite), min_size=len(ids),
                                     max_size=len(ids))), dtype=float).reshape(-1, 2)
    size = np.abs(uv[:, ::-1]) if with_size else None
    msg = detections_to_cloud(1_500_000_000, 'cam', ids, uv, size)
    back = cloud_to_detections(msg)
    assert back.stamp_ns == 1_500_000_000 and back.frame_id == 'cam'
    assert back.ids.tolist() == ids
    np.testing.assert_array_equal(back.uv_px, uv.astype(np.float32))
    if with_size:
        np.testing.assert_array_equal(back.size_px, size.astype(np.float32))
    else:
        assert back.size_px is None
    assert [o.key for o in back.observations('/det')] == [f'/det#{i}' for i in ids]


def _predictions(rng: np.random.Generator, count: int) -> list:
    from uav_predict.predictors.base import Prediction

    out = []
    for _ in range(count):
        N, K = int(rng.integers(1, 13)), int(rng.choice([1, 3, 9]))
        a = rng.normal(size=(1, N, K, 2, 2))
        weight = rng.dirichlet(np.ones(K), size=(1, N))
        out.append(Prediction(rng.normal(0, 500, (1, N, K, 2)),
                              a @ np.swapaxes(a, -1, -2) + np.eye(2), weight))
    return out


@pytest.mark.parametrize('count', [0, 1, 7])
def test_track_predictions_round_trip_with_mixed_components(count: int) -> None:
    from uav_predict.ros.conversions import cloud_to_track_predictions, track_predictions_to_cloud

    rng = np.random.default_rng(count)
    predictions = _predictions(rng, count)
    ids = rng.choice(2**32, size=count, replace=False).tolist()
    msg = track_predictions_to_cloud(ids, predictions, 7, 'cam')
    back = cloud_to_track_predictions(msg)
    assert list(back) == ids
    for track_id, sent in zip(ids, predictions, strict=True):
        got = back[track_id]
        for name in ('mean_px', 'cov_px2', 'weight'):
            np.testing.assert_allclose(getattr(got, name), getattr(sent, name), rtol=1e-6,
                                       atol=1e-3)


def test_rosbags_cdr_equals_the_rclpy_message() -> None:
    """(rclpy's CDR pads with whatever was in memory, so the messages are compared.)"""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from uav_common.bags import cloud_cdr
    from uav_common.cloud_layout import pack_detections
    from uav_predict.ros.conversions import detections_to_cloud

    ids, uv = [3, 1, 2], np.array([[1.0, 2.0], [np.nan, np.nan], [5.5, 6.25]])
    assert deserialize_message(cloud_cdr(123, 'cam', pack_detections(ids, uv)),
                               PointCloud2) == detections_to_cloud(123, 'cam', ids, uv)


def test_foreign_layout_decodes() -> None:
    """float64 positions, big-endian, padding, fields in another order, two rows."""
    import array

    from sensor_msgs.msg import PointCloud2, PointField

    from uav_predict.ros.conversions import cloud_to_detections

    dtype = np.dtype({'names': ['v', 'pad', 'id', 'u'], 'formats': ['>f8', '>u4', '>u4', '>f8'],
                      'offsets': [0, 8, 12, 16], 'itemsize': 32})
    points = np.zeros(4, dtype=dtype)
    points['id'] = [10, 11, 12, 13]
    points['u'] = [1.0, 2.0, 3.0, np.inf]
    points['v'] = [4.0, 5.0, 6.0, 7.0]
    msg = PointCloud2(height=2, width=2, is_bigendian=True, point_step=32, row_step=64,
                      fields=[PointField(name='v', offset=0, datatype=PointField.FLOAT64, count=1),
                              PointField(name='id', offset=12, datatype=PointField.UINT32,
                                         count=1),
                              PointField(name='u', offset=16, datatype=PointField.FLOAT64,
                                         count=1)])
    msg.data = array.array('B', points.tobytes())
    back = cloud_to_detections(msg)
    assert back.ids.tolist() == [10, 11, 12, 13]
    np.testing.assert_array_equal(back.uv_px[:3], [[1, 4], [2, 5], [3, 6]])
    assert np.isnan(back.uv_px[3]).all()  # inf: the target was lost


def test_bad_clouds_give_one_line_errors() -> None:
    from sensor_msgs.msg import PointField

    from uav_common.ros.messages import MessageError
    from uav_predict.ros.conversions import (
        cloud_to_detections,
        cloud_to_track_predictions,
        detections_to_cloud,
    )

    good = detections_to_cloud(1, 'cam', [1, 2], np.array([[1.0, 2.0], [3.0, 4.0]]))
    cases = []
    missing = detections_to_cloud(1, 'cam', [1], np.array([[1.0, 2.0]]))
    missing.fields = [f for f in missing.fields if f.name != 'v']
    cases.append((missing, 'lacks field'))
    typed = detections_to_cloud(1, 'cam', [1], np.array([[1.0, 2.0]]))
    typed.fields[0] = PointField(name='id', offset=0, datatype=PointField.FLOAT32, count=1)
    cases.append((typed, "field 'id' has datatype 7"))
    short = detections_to_cloud(1, 'cam', [1, 2], np.array([[1.0, 2.0], [3.0, 4.0]]))
    short.data = short.data[:-1]
    cases.append((short, 'holds 23 bytes'))
    twice = detections_to_cloud(1, 'cam', [1, 2], np.array([[1.0, 2.0], [3.0, 4.0]]))
    data = bytearray(twice.data)
    data[12:16] = data[0:4]
    twice.data = bytes(data)
    cases.append((twice, 'repeats target id 1'))
    stamp = detections_to_cloud(1, 'cam', [], np.empty((0, 2)))
    stamp.header.stamp.nanosec = 2_000_000_000
    cases.append((stamp, 'not a normalised time'))
    for msg, text in cases:
        with pytest.raises(MessageError, match=text) as info:
            cloud_to_detections(msg)
        assert '\n' not in str(info.value)
    with pytest.raises(MessageError, match='lacks field'):
        cloud_to_track_predictions(good)
    with pytest.raises(MessageError, match='appears twice'):
        detections_to_cloud(1, 'cam', [4, 4], np.zeros((2, 2)))
    with pytest.raises(MessageError, match='ids must be integers'):
        detections_to_cloud(1, 'cam', [2**32], np.zeros((1, 2)))
    empty = cloud_to_detections(detections_to_cloud(1, 'cam', [], np.empty((0, 2))))
    assert empty.ids.size == 0 and empty.uv_px.shape == (0, 2)
