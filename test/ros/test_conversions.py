"""Array <-> message conversions of both packages, against the real message classes.

Round trips go through real CDR serialisation (rclpy.serialization), so a layout that only
survives in Python objects would fail here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def _cdr_round_trip(msg):
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))


def _random_prediction(rng: np.random.Generator, B: int, N: int, K: int):
    from uav_predict.predictors.base import Prediction

    mean = rng.uniform(0, 1000, size=(B, N, K, 2))
    A = rng.normal(size=(B, N, K, 2, 2))
    cov = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(2)
    weight = rng.dirichlet(np.ones(K), size=(B, N))
    return Prediction(mean, cov, weight)


def test_stamp_round_trip_and_bounds():
    from uav_common.ros.messages import MessageError, ns_to_stamp, stamp_to_ns

    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789):
        assert stamp_to_ns(_cdr_round_trip(ns_to_stamp(ns))) == ns
    with pytest.raises(MessageError, match='outside'):
        ns_to_stamp(-1)


def test_one_stamp_check_and_one_message_error_serve_both_packages():
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import CameraInfo

    from uav_common.errors import UavTrajError
    from uav_common.ros.messages import MessageError, header, ns_to_stamp, valid_stamp_ns
    from uav_predict.ros.conversions import camera_info_to_frame
    from uav_synth.ros.conversions import camera_info_to_intrinsics

    last_ns = 2**31 * 1_000_000_000 - 1
    assert valid_stamp_ns(ns_to_stamp(last_ns)) == last_ns
    with pytest.raises(MessageError, match='outside'):
        ns_to_stamp(last_ns + 1)
    with pytest.raises(MessageError, match='outside'):
        header(-1, 'cam')  # the generator's headers are checked like the predictor's stamps
    # the wire type carries what no output can: before the epoch, nanosec not normalised
    for sec, nanosec in ((-1, 0), (0, 1_000_000_000), (5, 2**32 - 1)):
        with pytest.raises(MessageError, match='normalised'):
            valid_stamp_ns(Time(sec=sec, nanosec=nanosec))
    assert issubclass(MessageError, UavTrajError) and issubclass(MessageError, ValueError)
    for convert in (camera_info_to_intrinsics, camera_info_to_frame):
        with pytest.raises(MessageError):
            convert(CameraInfo(distortion_model='equidistant', width=0))


def test_observation_round_trip_keeps_nan():
    from uav_predict.ros.conversions import msg_to_observation, observation_to_msg

    msg = _cdr_round_trip(observation_to_msg(1_234_567_890, (12.5, 640.25), 'cam_optical'))
    obs = msg_to_observation(msg, '/uav/observation')
    assert obs.key == '/uav/observation'
    assert obs.stamp_ns == 1_234_567_890
    assert obs.frame_id == 'cam_optical'
    np.testing.assert_array_equal(obs.uv_px, [12.5, 640.25])
    unseen = msg_to_observation(_cdr_round_trip(observation_to_msg(5, (math.nan, 3.0), 'c')),
                                'k')
    assert np.isnan(unseen.uv_px).all() and not unseen.ended  # missed: the track coasts
    msg.point.x = math.inf  # invalid: passed on for the tracker to reject (the track ends)
    assert math.isinf(msg_to_observation(msg, 'k').uv_px[0])
    end = msg_to_observation(_cdr_round_trip(observation_to_msg(7, (0.0, 0.0), 'c',
                                                                ended=True)), 'k')
    assert end.ended and np.isnan(end.uv_px).all()


@pytest.mark.parametrize(('N', 'K'), [(12, 1), (8, 3)])
def test_prediction_cloud_round_trip(N, K):
    from sensor_msgs.msg import PointField

    from uav_common.cloud_layout import PREDICTION_FLAG_FIELDS
    from uav_predict.ros.conversions import (
        PREDICTION_FIELDS,
        cloud_flags,
        cloud_to_prediction,
        prediction_to_cloud,
    )

    pred = _random_prediction(np.random.default_rng(3), 2, N, K)
    msg = _cdr_round_trip(prediction_to_cloud(pred, 42_000_000_017, 'cam', index=1, coast=3,
                                              fallback=K == 1))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (42, 17)
    assert msg.header.frame_id == 'cam'
    assert [f.name for f in msg.fields] == [*PREDICTION_FIELDS, *PREDICTION_FLAG_FIELDS]
    assert [f.datatype for f in msg.fields] == [PointField.FLOAT32] * 8 + [PointField.UINT32] * 2
    assert (msg.height, msg.width, msg.point_step) == (1, N * K, 40)
    assert cloud_flags(msg) == {-1: (3, K == 1)}
    back = cloud_to_prediction(msg)
    assert (back.batch, back.horizon, back.components) == (1, N, K)
    # float32 storage: relative precision ~6e-8
    np.testing.assert_allclose(back.mean_px[0], pred.mean_px[1], rtol=1e-6)
    np.testing.assert_allclose(back.cov_px2[0], pred.cov_px2[1], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(back.weight[0], pred.weight[1], rtol=1e-6)
    np.testing.assert_array_equal(back.cov_px2[..., 0, 1], back.cov_px2[..., 1, 0])


def test_cloud_decoding_accepts_reordered_padded_fields():
    """A foreign writer may order fields differently and pad points; decode by name."""
    import array

    from sensor_msgs.msg import PointCloud2, PointField

    from uav_predict.ros.conversions import PREDICTION_FIELDS, cloud_to_prediction

    names = list(reversed(PREDICTION_FIELDS))
    dtype = np.dtype({'names': names, 'formats': ['<f4'] * 8,
                      'offsets': [4 * i for i in range(8)], 'itemsize': 40})
    N = 3
    points = np.zeros(N, dtype=dtype)
    points['step'] = [3, 1, 2]  # out of order on purpose
    points['component'] = 0
    points['weight'] = 1
    points['mean_u'] = [30, 10, 20]
    points['mean_v'] = [-3, -1, -2]
    points['cov_uu'] = points['cov_vv'] = 4
    points['cov_uv'] = 1
    msg = PointCloud2(height=1, width=N, point_step=40, row_step=40 * N, is_dense=True)
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate(names)]
    msg.data = array.array('B', points.tobytes())
    pred = cloud_to_prediction(msg)
    np.testing.assert_array_equal(pred.mean_px[0, :, 0], [[10, -1], [20, -2], [30, -3]])


def test_cloud_decoding_rejects_bad_layouts():
    from uav_common.ros.messages import MessageError
    from uav_predict.ros.conversions import cloud_to_prediction, prediction_to_cloud

    pred = _random_prediction(np.random.default_rng(0), 1, 4, 2)
    good = prediction_to_cloud(pred, 0, 'cam')

    missing = _cdr_round_trip(good)
    missing.fields = [f for f in missing.fields if f.name != 'cov_uv']
    with pytest.raises(MessageError, match='cov_uv'):
        cloud_to_prediction(missing)

    truncated = _cdr_round_trip(good)
    truncated.data = truncated.data[:-4]
    with pytest.raises(MessageError, match='bytes'):
        cloud_to_prediction(truncated)

    incomplete = _cdr_round_trip(good)
    incomplete.width -= 1
    incomplete.row_step = incomplete.point_step * incomplete.width
    incomplete.data = incomplete.data[:incomplete.row_step]
    with pytest.raises(MessageError, match='grid'):
        cloud_to_prediction(incomplete)


def test_ellipse_points_lie_on_the_sigma_contour():
    from uav_predict.ros.rviz_conversions import ellipse_points_px

    mean = np.array([100.0, 50.0])
    cov = np.array([[9.0, 2.0], [2.0, 4.0]])
    for sigma in (1.0, 2.0):
        pts = ellipse_points_px(mean, cov, sigma, segments=36)
        d = pts - mean
        mahalanobis = np.sqrt(np.einsum('si,ij,sj->s', d, np.linalg.inv(cov), d))
        np.testing.assert_allclose(mahalanobis, sigma, rtol=1e-9)
        np.testing.assert_allclose(pts[0], pts[-1])  # closed outline


def test_markers_and_path_follow_the_prediction():
    from visualization_msgs.msg import Marker

    from uav_predict.ros.rviz_conversions import (
        path_to_points_px,
        prediction_to_markers,
        prediction_to_path,
    )

    pred = _random_prediction(np.random.default_rng(1), 1, 12, 2)
    markers = _cdr_round_trip(prediction_to_markers(pred, 7, 'cam', segments=16,
                                                    m_per_px=0.01))
    assert [m.id for m in markers.markers] == [0, 1]
    for marker in markers.markers:
        assert marker.type == Marker.LINE_LIST
        assert (marker.header.stamp.sec, marker.header.stamp.nanosec) == (0, 7)
        assert len(marker.points) == 12 * 16 * 2  # steps x segments x ends
    # by default each step's outline is the moment-matched Gaussian of the whole mixture
    mean = pred.point_px()[0, 11]
    inverse = np.linalg.inv(pred.moment_matched_cov_px2()[0, 11])
    for marker, sigma in zip(markers.markers, (1.0, 2.0), strict=True):
        last = np.array([(p.x, p.y) for p in marker.points[-16 * 2:]]) / 0.01 - mean
        np.testing.assert_allclose(np.sqrt(np.einsum('si,ij,sj->s', last, inverse, last)),
                                   sigma, rtol=1e-6)
    each = prediction_to_markers(pred, 7, 'cam', segments=16, components=True)
    assert [len(m.points) for m in each.markers] == [12 * 2 * 16 * 2] * 2  # x components
    path = _cdr_round_trip(prediction_to_path(pred, 7, 'cam', m_per_px=0.01))
    assert all(p.header.stamp.nanosec == 7 for p in path.poses)
    np.testing.assert_allclose(path_to_points_px(path, 0.01), pred.point_px()[0], rtol=1e-9)


def test_camera_info_round_trip():
    from sensor_msgs.msg import CameraInfo

    from uav_common.ros.messages import MessageError
    from uav_common.sensors import Intrinsics
    from uav_synth.ros.conversions import camera_info_to_intrinsics, intrinsics_to_camera_info

    intrinsics = Intrinsics(1920, 1080, 1500.0, 1490.0, 960.5, 540.25,
                            (-0.1, 0.01, 0.001, -0.002, 0.0005))
    msg = _cdr_round_trip(intrinsics_to_camera_info(intrinsics, 10, 'cam_optical'))
    assert msg.distortion_model == 'plumb_bob'
    np.testing.assert_allclose(np.reshape(msg.p, (3, 4))[:, :3], intrinsics.matrix)
    assert camera_info_to_intrinsics(msg) == intrinsics
    bad = CameraInfo(distortion_model='equidistant')
    with pytest.raises(MessageError, match='equidistant'):
        camera_info_to_intrinsics(bad)
    zero = _cdr_round_trip(msg)
    zero.k = [0.0] * 9
    with pytest.raises(MessageError, match='fx_px'):
        camera_info_to_intrinsics(zero)


def test_world_point_and_scene_markers():
    from visualization_msgs.msg import Marker

    from uav_synth.ros.conversions import (
        frustum_marker,
        msg_to_point_world,
        path_marker,
        point_world_to_msg,
        waypoints_marker,
    )

    p = np.array([1.5, -2.0, 30.25])
    msg = _cdr_round_trip(point_world_to_msg(p, 3, 'world'))
    np.testing.assert_array_equal(msg_to_point_world(msg), p)
    corners = np.arange(24, dtype=float).reshape(2, 4, 3)
    frustum = _cdr_round_trip(frustum_marker(corners, 3, 'world'))
    assert frustum.type == Marker.LINE_LIST and len(frustum.points) == 24  # 12 edges
    drawn = {tuple(round(c, 6) for c in (q.x, q.y, q.z)) for q in frustum.points}
    assert drawn == {tuple(c) for c in corners.reshape(-1, 3)}
    assert len(waypoints_marker(np.zeros((5, 3)), 3, 'world').points) == 5
    assert path_marker(np.zeros((40, 3)), 3, 'world').type == Marker.LINE_STRIP


def test_dataclass_parameters_round_trip_and_type_checks():
    from uav_common.errors import ConfigError
    from uav_common.ros.parameters import (
        check_parameter_value,
        config_from_values,
        parameter_specs,
    )
    from uav_predict.ros.predictor_config import PredictorNodeConfig

    specs = parameter_specs(PredictorNodeConfig)
    by_name = {s.name: s for s in specs}
    assert by_name['tracker.max_gap_s'].default == 0.25
    assert by_name['observation_topics'].default == ['/uav/observation']
    assert by_name['depth'].description.startswith('Keep-last depth')
    defaults = {s.name: s.default for s in specs}
    assert config_from_values(PredictorNodeConfig, specs, defaults) == PredictorNodeConfig()
    changed = config_from_values(PredictorNodeConfig, specs,
                                 {'tracker.max_gap_s': 1, 'observation_topics': ['/a', '/b']})
    assert changed.tracker.max_gap_s == 1.0 and isinstance(changed.tracker.max_gap_s, float)
    assert changed.observation_topics == ('/a', '/b')
    assert dataclasses.replace(changed, observation_topics=('/uav/observation',),
                               tracker=PredictorNodeConfig().tracker) == PredictorNodeConfig()
    with pytest.raises(ConfigError, match=r'tracker\.max_gap_s.*wrong type.*float'):
        check_parameter_value(by_name['tracker.max_gap_s'], 'soon')
    with pytest.raises(ConfigError, match=r'depth.*int'):
        check_parameter_value(by_name['depth'], True)
    with pytest.raises(ConfigError, match='max_gap_s'):
        config_from_values(PredictorNodeConfig, specs, {'tracker.max_gap_s': -1.0})
