"""The predictor's multi-target interface on loopback DDS: real in-process nodes, real clouds.

Detection clouds in, one track-prediction cloud out per frame, markers for all tracks, dynamic
tracks (appear, end, evict, refuse), bad clouds, diagnostics, and the same numbers as the
per-topic interface.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333
TOPIC = '/cam/detections'


class CloudProbe:
    """Publishes detection clouds (and per-topic observations) and collects the answers."""

    def __init__(self, harness, topics=(TOPIC,), observation_topics=()):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from visualization_msgs.msg import MarkerArray

        from uav_predict.ros.predictor_config import prediction_topics, track_prediction_topics

        self.node = harness.node('cloud_probe')
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.received: dict[tuple[str, str], list] = {}
        self.publishers = {}
        self.subscriptions = []
        for topic in topics:
            self.publishers[topic] = self.node.create_publisher(PointCloud2, topic, qos)
            for kind, name, cls in zip(('cloud', 'markers'), track_prediction_topics(topic),
                                       (PointCloud2, MarkerArray), strict=True):
                self._listen(topic, kind, name, cls, qos)
        for topic in observation_topics:
            self.publishers[topic] = self.node.create_publisher(PointStamped, topic, qos)
            self._listen(topic, 'cloud', prediction_topics(topic)[0], PointCloud2, qos)
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self._collect_into(self.diagnostics), 10)

    def _listen(self, topic, kind, name, cls, qos):
        self.received[(topic, kind)] = []
        self.subscriptions.append(self.node.create_subscription(
            cls, name, self._collect_into(self.received[(topic, kind)]), qos))

    def _collect_into(self, store):
        def callback(msg):
            with self.lock:
                store.append(msg)
        return callback

    def connected(self):
        return (all(p.get_subscription_count() > 0 for p in self.publishers.values())
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def send(self, frame, ids, uv=None, *, topic=TOPIC, stamp_ns=None, frame_id='cam'):
        from uav_predict.ros.conversions import detections_to_cloud

        if uv is None:
            uv = np.array([[100.0 + 3.0 * frame + 7.0 * i, 200.0 - 2.0 * frame + i]
                           for i in ids]).reshape(-1, 2)
        stamp = frame * FRAME_NS if stamp_ns is None else stamp_ns
        self.publishers[topic].publish(detections_to_cloud(stamp, frame_id, ids, uv))

    def send_raw(self, msg, topic=TOPIC):
        self.publishers[topic].publish(msg)

    def messages(self, topic=TOPIC, kind='cloud'):
        with self.lock:
            return list(self.received[(topic, kind)])

    def count(self, topic=TOPIC, kind='cloud'):
        with self.lock:
            return len(self.received[(topic, kind)])

    def answer(self, index, topic=TOPIC):
        """``(stamp_ns, frame_id, {id: Prediction})`` of answer ``index``."""
        from uav_common.ros.messages import stamp_to_ns
        from uav_predict.ros.conversions import cloud_to_track_predictions

        msg = self.messages(topic)[index]
        return (stamp_to_ns(msg.header.stamp), msg.header.frame_id,
                cloud_to_track_predictions(msg))


def _start(harness, wait_for, topics=(TOPIC,), observation_topics=(), **parameters):
    from rclpy.parameter import Parameter

    from uav_predict.ros.predictor_node import PredictorNode

    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    overrides.append(Parameter('detection_topics', value=list(topics)))
    if observation_topics:
        overrides.append(Parameter('observation_topics', value=list(observation_topics)))
    else:  # none: what ':=[]' on the command line gives (an unset parameter)
        overrides.append(Parameter('observation_topics', Parameter.Type.NOT_SET))
    node = harness.add(PredictorNode(context=harness.context, parameter_overrides=overrides))
    probe = CloudProbe(harness, topics, observation_topics)
    assert wait_for(probe.connected), 'predictor and probe did not discover each other'
    return node, probe


def _exchange(probe, wait_for, frame, ids, uv=None, **kwargs):
    """Send one frame, wait for its answer, return it."""
    before = probe.count()
    probe.send(frame, ids, uv, **kwargs)
    assert wait_for(lambda: probe.count() == before + 1), f'no answer to frame {frame}'
    return probe.answer(before)


def test_one_answer_per_cloud_as_ids_appear_and_disappear(ros_context, wait_for, model_dir):
    node, probe = _start(ros_context, wait_for, model_dir=str(model_dir), rviz_max_load=1.0)
    assert node.config.observation_topics == ()
    from uav_predict.ros.conversions import cloud_flags

    frames = [[1, 2], [1, 2, 3], [2, 3], [], [2, 3, 9], [2, 3, 9], [2, 3, 9], [3, 9]]
    live: set[int] = set()
    for f, ids in enumerate(frames, start=1):
        stamp, frame_id, tracks = _exchange(probe, wait_for, f, ids)
        assert stamp == f * FRAME_NS and frame_id == 'cam'
        live |= set(ids)
        assert sorted(tracks) == sorted(live)  # every target of the frame and every coasting
        assert {p.horizon for p in tracks.values()} <= {10}  # track of the topic, no more
        coast = {i: c for i, (c, _) in cloud_flags(probe.messages()[f - 1]).items()}
        assert {i for i, c in coast.items() if c == 0} == set(ids)  # the others coast
    stats = node.tracker.stats
    assert stats.tracks_started == 4 and stats.coasted == 9
    assert stats.predictions_by_source['rnn_mdn'] > 0  # track 2 reached 4 points
    # the empty frame got the coasting tracks' forecasts
    assert probe.messages()[3].width > 0
    # a NaN point of an id ends its track at once
    _, _, tracks = _exchange(probe, wait_for, 9, [3, 9], np.array([[math.nan, math.nan],
                                                                   [120.0, 210.0]]))
    assert sorted(tracks) == [1, 2, 9]
    # one MarkerArray per frame (no load limit), a namespace per track, DELETE for ended ones
    assert wait_for(lambda: probe.count(kind='markers') == len(frames) + 1)
    markers = probe.messages(kind='markers')
    last = markers[-1].markers
    added = {m.ns for m in last if m.action == m.ADD}
    assert added == {f'{TOPIC}#1', f'{TOPIC}#2', f'{TOPIC}#9'}
    assert {m.ns for m in last if m.action == m.DELETE} == {f'{TOPIC}#3'}
    assert all(m.header.frame_id == 'cam' for m in last)


def test_nan_ends_a_track_and_a_backwards_stamp_restarts(ros_context, wait_for):
    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False)
    for f in range(1, 4):
        _exchange(probe, wait_for, f, [5, 6])
    _, _, tracks = _exchange(probe, wait_for, 4, [5, 6], np.array([[math.nan, 1.0],
                                                                    [40.0, 50.0]]))
    assert sorted(tracks) == [6]  # a NaN point ends the track of its id
    assert node.tracker.stats.tracks_ended['ended'] == 1
    stamp, _, tracks = _exchange(probe, wait_for, 2, [5, 6])  # back in time
    assert stamp == 2 * FRAME_NS and sorted(tracks) == [5, 6]
    assert node.tracker.stats.tracks_ended['stamp went backwards'] == 1
    assert node.tracker.live_tracks() == {f'{TOPIC}#5': 1, f'{TOPIC}#6': 1}


def test_tracks_are_evicted_by_timeout_and_refused_beyond_max_tracks(ros_context, wait_for):
    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False,
                         **{'tracker.track_timeout_s': 0.3, 'tracker.max_tracks': 3})
    _, _, tracks = _exchange(probe, wait_for, 1, [1, 2, 3, 4])
    assert sorted(tracks) == [1, 2, 3]
    assert node.tracker.stats.refused_tracks == 1
    _, _, tracks = _exchange(probe, wait_for, 2, [1])
    assert sorted(tracks) == [1, 2, 3]  # 2 and 3 are missed: they coast
    # frame 13 is more than 0.3 s after frame 2: every track is evicted first (room for 4
    # and 5), and 1 starts anew
    _, _, tracks = _exchange(probe, wait_for, 13, [1, 4, 5])
    assert sorted(tracks) == [1, 4, 5]
    assert node.tracker.stats.tracks_ended['timeout'] == 3
    assert node.tracker.stats.refused_tracks == 1


def test_bad_clouds_are_dropped_and_counted_and_the_node_answers(ros_context, wait_for):
    import array

    from sensor_msgs.msg import PointCloud2, PointField

    from uav_predict.ros.conversions import detections_to_cloud

    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False)
    missing = PointCloud2()  # no v field
    missing.header.frame_id = 'cam'
    missing.header.stamp.sec = 1
    missing.height, missing.width, missing.point_step, missing.row_step = 1, 1, 8, 8
    missing.fields = [PointField(name='id', offset=0, datatype=PointField.UINT32, count=1),
                      PointField(name='u', offset=4, datatype=PointField.FLOAT32, count=1)]
    missing.data = array.array('B', bytes(8))
    repeated = detections_to_cloud(2 * FRAME_NS, 'cam', [1, 2], np.ones((2, 2)))
    raw = bytearray(repeated.data)
    raw[12:16] = raw[0:4]  # the second point gets the first one's id
    repeated.data = array.array('B', bytes(raw))
    bad_stamp = detections_to_cloud(3 * FRAME_NS, 'cam', [1], np.ones((1, 2)))
    bad_stamp.header.stamp.nanosec = 1_000_000_000
    short = detections_to_cloud(4 * FRAME_NS, 'cam', [1], np.ones((1, 2)))
    short.data = array.array('B', bytes(short.data)[:-1])
    for msg in (missing, repeated, bad_stamp, short):
        probe.send_raw(msg)
    assert wait_for(lambda: node.inputs.invalid == 4)
    _, _, tracks = _exchange(probe, wait_for, 5, [1, 2])
    assert sorted(tracks) == [1, 2]
    assert probe.count() == 1  # the bad clouds got no answer


def test_diagnostics_report_tracks_rates_drops_latency_and_the_fallback(ros_context, wait_for):
    from diagnostic_msgs.msg import DiagnosticStatus

    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False,
                         diagnostics_period_s=0.2)
    for f in range(1, 6):
        _exchange(probe, wait_for, f, [1, 2, 3])
    _exchange(probe, wait_for, 8, [1, 2, 3])  # frames 6 and 7 lost upstream

    def report():
        with probe.lock:
            arrays = list(probe.diagnostics)
        for array in arrays:
            (status,) = array.status
            values = {kv.key: kv.value for kv in status.values}
            if int(values['latency samples']) > 0:
                return status, values
        return None

    assert wait_for(lambda: report() is not None)
    status, values = report()
    assert status.name == f'predictor: {node.get_name()}'
    assert status.hardware_id == node.get_fully_qualified_name()
    assert status.level == DiagnosticStatus.WARN  # no model
    assert 'kalman_cv only' in values['model'] and 'use_model is false' in values['model']
    assert int(values['live tracks']) == 3
    assert int(values['tracks started']) == 3
    for key in ('tracks ended', 'tracks evicted', 'tracks refused', 'dropped invalid',
                'dropped shed', 'predictions model'):
        assert values[key] == '0', key
    assert float(values['latency p50 ms']) <= float(values['latency p99 ms'])
    assert float(values['input frames/s']) > 0 and float(values['input observations/s']) > 0
    # over all reports: the two frames lost upstream, 18 predictions by the fallback
    with probe.lock:
        arrays = list(probe.diagnostics)
    upstream = sum(int({kv.key: kv.value for kv in a.status[0].values}['dropped upstream'])
                   for a in arrays)
    assert wait_for(lambda: node.inputs.upstream == 2)
    assert upstream <= 2
    assert node.tracker.stats.predictions_by_source['kalman_cv'] == 18


def test_the_multi_target_path_predicts_what_the_per_topic_path_does(ros_context, wait_for,
                                                                     model_dir):
    """Two targets sent both ways in one node (separate cameras, so the self-scoring pools
    do not mix) get the same forecasts: one Tracker, the same maths."""
    from uav_predict.ros.conversions import cloud_to_prediction, observation_to_msg

    per_topic = ('/t0/observation', '/t1/observation')
    node, probe = _start(ros_context, wait_for, observation_topics=per_topic,
                         model_dir=str(model_dir), batch_window_s=0.05,
                         publish_markers=False, publish_path=False)
    rng = np.random.default_rng(5)
    track = np.cumsum(rng.normal(0.0, 3.0, (12, 2, 2)), axis=0) + 300.0  # [F, target, 2]
    track = track.astype(np.float32).astype(np.float64)  # what a detection cloud can carry
    for f in range(1, 13):
        _exchange(probe, wait_for, f, [0, 1], track[f - 1], frame_id='cam_multi')
        for i, topic in enumerate(per_topic):
            probe.publishers[topic].publish(observation_to_msg(f * FRAME_NS, track[f - 1, i],
                                                               'cam_single'))
        assert wait_for(lambda f=f: all(probe.count(t) == f for t in per_topic))
    for f in range(12):
        _, _, tracks = probe.answer(f)
        for i, topic in enumerate(per_topic):
            single = cloud_to_prediction(probe.messages(topic)[f])
            np.testing.assert_allclose(tracks[i].mean_px, single.mean_px, rtol=1e-6)
            np.testing.assert_allclose(tracks[i].cov_px2, single.cov_px2, rtol=1e-6)
            np.testing.assert_allclose(tracks[i].weight, single.weight, rtol=1e-6)
    stats = node.tracker.stats
    assert stats.model_batch_sizes == {2: 18}  # frames 4..12, both paths


def test_ten_thousand_ids_keep_the_live_tracks_within_the_timeout(ros_context, wait_for):
    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False,
                         diagnostics_period_s=0.0, **{'tracker.track_timeout_s': 0.25})
    from uav_predict.track_types import TrackerConfig

    per_frame = 40
    window = TrackerConfig().max_coast_frames  # frames a track coasts after its last one
    peak = 0
    for f in range(1, 10_000 // per_frame + 1):
        ids = list(range((f - 1) * per_frame, f * per_frame))  # every id seen once
        before = probe.count()
        probe.send(f, ids, np.full((per_frame, 2), 100.0))
        assert wait_for(lambda before=before: probe.count() == before + 1)
        peak = max(peak, node.tracker.live_count)
    assert node.tracker.stats.tracks_started == 10_000
    assert peak <= per_frame * (window + 1)
    assert node.tracker._length.size <= 2 * per_frame * (window + 1)


def test_a_silent_topic_frees_its_tracks_on_the_wall_clock(ros_context, wait_for):
    from uav_predict.ros.conversions import observation_to_msg

    node, probe = _start(ros_context, wait_for, observation_topics=('/one/observation',),
                         use_model=False, publish_markers=False, publish_path=False,
                         idle_timeout_s=0.3)
    _exchange(probe, wait_for, 1, [1, 2])
    probe.publishers['/one/observation'].publish(observation_to_msg(FRAME_NS, (1.0, 2.0), 'c'))
    assert wait_for(lambda: node.tracker.stats.tracks_started == 3)
    assert wait_for(lambda: node.tracker.live_count == 0, timeout_s=5.0)
    assert node.tracker.stats.tracks_ended['idle'] == 3
    # the topic speaks again: new tracks, answered as before
    _, _, tracks = _exchange(probe, wait_for, 2, [1])
    assert sorted(tracks) == [1] and node.tracker.live_count == 1


def test_no_input_takes_the_message_lost_event(ros_context, wait_for):
    """No input subscription has a ``message_lost`` handler: taking that event deadlocks
    rmw_fastrtps_cpp 8.4.3 against its receive thread (ros2/rmw_fastrtps#890, see
    ``PredictorNode._subscribe``; test_node_shutdown.py stops a node under best-effort load)."""
    from rclpy.event_handler import QoSSubscriptionEventType

    node, _ = _start(ros_context, wait_for, use_model=False, diagnostics_period_s=0.0)
    lost_event = QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST
    inputs = [s for s in node.subscriptions if s.topic_name == TOPIC]
    assert len(inputs) == 1
    assert lost_event not in [h.event_type for h in inputs[0].event_handlers]


def test_batched_packing_gives_the_bytes_of_the_per_track_packing():
    from uav_predict.predictors.base import Prediction
    from uav_predict.ros.conversions import (
        cloud_to_track_predictions,
        prediction_batches_to_cloud,
        track_predictions_to_cloud,
    )

    rng = np.random.default_rng(0)

    def forecasts(B, N, K):
        a = rng.normal(size=(B, N, K, 2, 2))
        weight = rng.random((B, N, K))
        return Prediction(rng.normal(size=(B, N, K, 2)) * 100.0,
                          a @ np.swapaxes(a, -1, -2) + np.eye(2),
                          weight / weight.sum(axis=-1, keepdims=True))

    model, kalman = forecasts(3, 12, 4), forecasts(2, 12, 1)
    ids = [np.array([5, 9, 2]), np.array([7, 2**32 - 1])]
    batched = prediction_batches_to_cloud([(ids[0], model, np.zeros(3), False),
                                           (ids[1], kalman, np.array([0, 2]), True)], 12, 'cam')
    singles = ([model.select(slice(b, b + 1)) for b in range(3)]
               + [kalman.select(slice(b, b + 1)) for b in range(2)])
    one_by_one = track_predictions_to_cloud([5, 9, 2, 7, 2**32 - 1], singles, 12, 'cam',
                                            coast=[0, 0, 0, 0, 2],
                                            fallback=[False] * 3 + [True] * 2)
    assert bytes(batched.data) == bytes(one_by_one.data)
    for name in ('fields', 'point_step', 'row_step', 'width', 'height', 'is_dense', 'header'):
        assert getattr(batched, name) == getattr(one_by_one, name), name
    assert sorted(cloud_to_track_predictions(batched)) == [2, 5, 7, 9, 2**32 - 1]
    empty = prediction_batches_to_cloud([], 12, 'cam')
    assert empty.width == 0 and len(empty.data) == 0


def test_a_pause_after_every_target_ended_is_not_a_loss(ros_context, wait_for):
    """As between the sequences of a multi-target bag: the last frame of a sequence holds
    only NaN points (every track ended), then the stamps jump; a jump while targets are in
    sight counts its missing frames."""
    node, probe = _start(ros_context, wait_for, use_model=False, publish_markers=False)
    for f in range(1, 6):
        _exchange(probe, wait_for, f, [1])
    _exchange(probe, wait_for, 6, [1], np.full((1, 2), np.nan))  # the sequence ends
    _exchange(probe, wait_for, 66, [2])  # 2 s later, the next one starts
    assert node.inputs.upstream == 0
    for f in range(67, 71):
        _exchange(probe, wait_for, f, [2])
    _exchange(probe, wait_for, 74, [2])  # frames 71-73 lost while target 2 was in sight
    assert node.inputs.upstream == 3


def test_on_simulated_time_with_no_clock_it_still_answers_and_reports(ros_context, wait_for):
    """use_sim_time with no /clock (a bag played without --clock): ROS time stands still, but
    the batch window, idle eviction and diagnostics are wall-clock duties (their timers run
    on the steady clock), so frames are answered, reported and evicted as on system time."""
    node, probe = _start(ros_context, wait_for, use_model=False, use_sim_time=True,
                         batch_window_s=0.01, diagnostics_period_s=0.2, idle_timeout_s=1.0)
    assert node.get_clock().now().nanoseconds == 0  # no /clock: time stands still
    for frame in range(1, 4):
        _exchange(probe, wait_for, frame, [1, 2])

    def reports() -> int:
        with probe.lock:
            arrays = list(probe.diagnostics)
        return sum(a.status[0].hardware_id == node.get_fully_qualified_name() for a in arrays)

    assert wait_for(lambda: reports() > 0), 'no diagnostics on simulated time'
    assert wait_for(lambda: node.tracker.live_count == 0, timeout_s=5.0)  # evicted when idle
