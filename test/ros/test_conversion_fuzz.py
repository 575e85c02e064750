"""Property tests of the message conversions with hypothesis: any field values, stamps, frame
ids and sizes give a valid result or a MessageError (the node drops the message), never
another exception. Messages are the real rclpy message classes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.ros

#: Inputs per conversion and run (hypothesis' example count).
EXAMPLES = 300
SETTINGS = settings(max_examples=EXAMPLES, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

INT32 = st.integers(-2**31, 2**31 - 1)
UINT32 = st.integers(0, 2**32 - 1)
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
TEXT = st.text(max_size=300)


@SETTINGS
@given(sec=INT32, nanosec=UINT32, u=FLOATS, v=FLOATS, z=FLOATS, frame_id=TEXT)
def test_msg_to_observation(sec, nanosec, u, v, z, frame_id) -> None:
    from geometry_msgs.msg import PointStamped

    from uav_common.ros.messages import MessageError, ns_to_stamp
    from uav_predict.ros.conversions import msg_to_observation

    msg = PointStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    msg.point.x, msg.point.y, msg.point.z = u, v, z
    try:
        observation = msg_to_observation(msg, '/k')
    except MessageError:
        assert sec < 0 or nanosec >= 10**9
        return
    assert observation.stamp_ns == sec * 10**9 + nanosec
    ns_to_stamp(observation.stamp_ns)  # every accepted stamp can stamp an output
    finite = math.isfinite(u) and math.isfinite(v)
    assert np.isfinite(observation.uv_px).all() == finite
    assert observation.frame_id == frame_id


FIELD_NAMES = st.sampled_from(['step', 'component', 'weight', 'mean_u', 'mean_v', 'cov_uu',
                               'cov_uv', 'cov_vv', 'x', ''])


@st.composite
def clouds(draw):
    from sensor_msgs.msg import PointCloud2, PointField

    msg = PointCloud2()
    fields = draw(st.lists(st.tuples(FIELD_NAMES, st.integers(0, 64), st.integers(1, 8),
                                     st.integers(0, 3)), max_size=10))
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.height = draw(st.integers(0, 4))
    msg.width = draw(st.integers(0, 40))
    msg.point_step = draw(st.integers(0, 64))
    msg.row_step = draw(st.integers(0, 2000))
    msg.is_bigendian = draw(st.booleans())
    msg.data = draw(st.binary(max_size=4000))
    return msg


@SETTINGS
@given(msg=clouds())
def test_cloud_to_prediction_on_arbitrary_clouds(msg) -> None:
    from uav_common.ros.messages import MessageError
    from uav_predict.ros.conversions import cloud_to_prediction

    try:
        prediction = cloud_to_prediction(msg)
    except MessageError:
        return
    assert prediction.batch == 1


@SETTINGS
@given(steps=st.integers(1, 6), components=st.integers(1, 3),
       values=st.lists(FLOATS, min_size=8 * 18, max_size=8 * 18), flip=st.integers(0, 8 * 18))
def test_cloud_round_trip_with_corrupted_values(steps, components, values, flip) -> None:
    """A well-formed cloud whose float values are replaced: decoded, or refused by name."""
    from uav_common.ros.messages import MessageError
    from uav_predict.predictors.base import Prediction
    from uav_predict.ros.conversions import cloud_to_prediction, prediction_to_cloud

    mean = np.zeros((1, steps, components, 2))
    cov = np.broadcast_to(np.eye(2), (1, steps, components, 2, 2)).copy()
    weight = np.full((1, steps, components), 1.0 / components)
    msg = prediction_to_cloud(Prediction(mean, cov, weight), 5, 'cam')
    data = np.frombuffer(bytes(msg.data), dtype='<f4').copy()
    n = min(len(values), len(data))
    data[:n][flip % max(n, 1):] = np.asarray(values[:n], dtype=np.float64)[flip % max(n, 1):]
    msg.data = data.tobytes()
    try:
        prediction = cloud_to_prediction(msg)
    except MessageError:
        return
    assert prediction.mean_px.shape[0] == 1


@SETTINGS
@given(width=UINT32, height=UINT32, k=st.lists(FLOATS, min_size=9, max_size=9),
       frame_id=TEXT)
def test_camera_info_to_frame(width, height, k, frame_id) -> None:
    from sensor_msgs.msg import CameraInfo

    from uav_common.ros.messages import MessageError
    from uav_predict.ros.conversions import camera_info_to_frame

    msg = CameraInfo()
    msg.width, msg.height = width, height
    msg.k = k
    msg.header.frame_id = frame_id
    try:
        got_frame, (cx, cy), got_width = camera_info_to_frame(msg)
    except MessageError:
        return
    assert got_frame == frame_id and got_width == width > 0
    assert 0 <= cx <= width and 0 <= cy <= height
