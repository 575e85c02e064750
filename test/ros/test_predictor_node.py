"""The predictor node on loopback DDS: in-process nodes in private contexts, plus one
cross-process run of ``python -m uav_predict.ros.predictor_node``."""

from __future__ import annotations

import math
import subprocess
import sys
import threading

import numpy as np
import pytest
import torch
from process_tree import interrupt

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333


class Probe:
    """Publishes observations on some topics and collects everything the predictor says."""

    def __init__(self, harness, topics):
        from geometry_msgs.msg import PointStamped
        from nav_msgs.msg import Path
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from visualization_msgs.msg import MarkerArray

        from uav_predict.ros.predictor_config import prediction_topics

        self.node = harness.node('probe')
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.received = {}
        self.publishers = {}
        self.subscriptions = []
        for topic in topics:
            self.publishers[topic] = self.node.create_publisher(PointStamped, topic, qos)
            for kind, name, cls in zip(('cloud', 'markers', 'path'), prediction_topics(topic),
                                       (PointCloud2, MarkerArray, Path), strict=True):
                self.received[(topic, kind)] = []
                self.subscriptions.append(self.node.create_subscription(
                    cls, name, self._collect(topic, kind), qos))

    def _collect(self, topic, kind):
        def callback(msg):
            with self.lock:
                self.received[(topic, kind)].append(msg)
        return callback

    def connected(self):
        return (all(p.get_subscription_count() > 0 for p in self.publishers.values())
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def publish(self, topic, frame, u, v):
        from uav_predict.ros.conversions import observation_to_msg

        self.publishers[topic].publish(observation_to_msg(frame * FRAME_NS, (u, v), 'cam'))

    def count(self, topic, kind='cloud'):
        with self.lock:
            return len(self.received[(topic, kind)])

    def stamps(self, topic, kind='cloud'):
        from uav_common.ros.messages import stamp_to_ns

        with self.lock:
            messages = list(self.received[(topic, kind)])
        if kind == 'markers':  # a MarkerArray has no header: every marker carries the stamp
            stamps = [{stamp_to_ns(m.header.stamp) for m in a.markers} for a in messages]
            assert all(len(s) == 1 for s in stamps)
            return [s.pop() for s in stamps]
        return [stamp_to_ns(m.header.stamp) for m in messages]


def _start(harness, wait_for, topics=('/uav/observation',), **parameters):
    from rclpy.parameter import Parameter

    from uav_predict.ros.predictor_node import PredictorNode

    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    overrides.append(Parameter('observation_topics', value=list(topics)))
    node = harness.add(PredictorNode(context=harness.context, parameter_overrides=overrides))
    probe = Probe(harness, topics)
    assert wait_for(probe.connected), 'predictor and probe did not discover each other'
    return node, probe


def test_a_prediction_per_observation_with_its_stamp_and_layout(ros_context, wait_for,
                                                                model_dir):
    from uav_predict.ros.conversions import cloud_to_prediction
    from uav_predict.ros.rviz_conversions import path_to_points_px

    # rviz_max_load 1: no limit, so every prediction also has its markers and path
    node, probe = _start(ros_context, wait_for, model_dir=str(model_dir), rviz_max_load=1.0)
    topic = '/uav/observation'
    frames = range(1, 9)
    for f in frames:
        probe.publish(topic, f, 100.0 + 4.0 * f, 300.0 - 2.0 * f)
    assert wait_for(lambda: all(probe.count(topic, k) == len(frames)
                                for k in ('cloud', 'markers', 'path')))
    expected = [f * FRAME_NS for f in frames]
    for kind in ('cloud', 'markers', 'path'):
        assert probe.stamps(topic, kind) == expected
    clouds = probe.received[(topic, 'cloud')]
    assert all(m.header.frame_id == 'cam' for m in clouds)
    predictions = [cloud_to_prediction(m) for m in clouds]
    assert {p.horizon for p in predictions} == {10}  # the model's horizon, fallback matched
    # (how many calls depends on how the frames were batched; what each track got does not)
    stats = node.tracker.stats
    model_predictions = sum(size * n for size, n in stats.model_batch_sizes.items())
    assert model_predictions == 5  # lengths 4..8
    assert stats.predictions - model_predictions == 3  # lengths 1..3: the Kalman filter
    last = predictions[-1]
    # the predicted motion continues the observed one (the untrained model is residual on
    # the line fit, so it extrapolates the line)
    assert last.point_px()[0, 0, 0] > 100.0 + 4.0 * 8
    path = probe.received[(topic, 'path')][-1]
    np.testing.assert_allclose(path_to_points_px(path), last.point_px()[0], rtol=1e-4)
    markers = probe.received[(topic, 'markers')][-1]
    assert [m.id for m in markers.markers] == [0, 1]
    assert markers.markers[0].ns == topic


@pytest.mark.parametrize('executor', ['events', 'single_threaded'])
def test_nan_coasts_and_out_of_order_observations_end_tracks_without_crashing(
        ros_context, wait_for, executor):
    # 'single_threaded' flushes by guard condition, 'events' by the one-shot window timer
    node, probe = _start(ros_context, wait_for, use_model=False, executor=executor)
    topic = '/uav/observation'
    sequence = [(1, 10.0, 10.0), (2, 11.0, 11.0), (3, math.nan, math.nan), (4, 13.0, 13.0),
                (5, 14.0, 14.0), (2, 50.0, 50.0), (6, math.inf, 1.0), (7, 16.0, 16.0)]
    for f, u, v in sequence:
        probe.publish(topic, f, u, v)
    # the NaN frame is missed: the track coasts through it (an answer); inf is invalid
    answered = [f for f, u, v in sequence if not math.isinf(u)]
    assert wait_for(lambda: probe.count(topic) == len(answered))
    assert probe.stamps(topic) == [f * FRAME_NS for f in answered]
    stats = node.tracker.stats
    assert stats.coasted == 1 and stats.tracks_ended['not seen'] == 1  # (the inf)
    assert stats.tracks_ended['stamp went backwards'] == 1
    assert stats.tracks_started == 3  # 1-5 | 2 | 7


def test_parameters_are_validated_and_rejections_name_the_reason(ros_context, wait_for):
    from rclpy.parameter import Parameter

    node, _ = _start(ros_context, wait_for, use_model=False)
    (wrong_type,) = node.set_parameters([Parameter('tracker.max_gap_s', value='soon')])
    assert not wrong_type.successful
    assert 'tracker.max_gap_s' in wrong_type.reason and 'float' in wrong_type.reason
    (bad_value,) = node.set_parameters([Parameter('tracker.max_gap_s', value=-1.0)])
    assert not bad_value.successful and 'max_gap_s' in bad_value.reason
    (read_only,) = node.set_parameters([Parameter('depth', value=5)])
    assert not read_only.successful and 'read-only' in read_only.reason
    assert node.tracker.config.max_gap_s == 0.25
    (good,) = node.set_parameters([Parameter('tracker.max_gap_s', value=2)])
    assert good.successful
    assert node.tracker.config.max_gap_s == 2.0
    assert node.get_parameter('tracker.max_gap_s').value == 2


def test_invalid_start_parameters_fail_with_the_field_name(ros_context):
    from rclpy.parameter import Parameter

    from uav_common.errors import ConfigError
    from uav_predict.ros.predictor_node import PredictorNode

    with pytest.raises(ConfigError, match='reliability'):
        PredictorNode(context=ros_context.context,
                      parameter_overrides=[Parameter('reliability', value='sometimes')])
    with pytest.raises(ConfigError, match='image_width_px'):
        PredictorNode(context=ros_context.context,
                      parameter_overrides=[Parameter('image_width_px', value=640)])
    for share in (0.0, 1.5):
        with pytest.raises(ConfigError, match='rviz_max_load'):
            PredictorNode(context=ros_context.context,
                          parameter_overrides=[Parameter('rviz_max_load', value=share)])


def test_two_topics_with_the_same_stamp_share_one_model_call(ros_context, wait_for,
                                                             model_dir):
    topics = ('/uav0/observation', '/uav1/observation')
    node, probe = _start(ros_context, wait_for, topics, model_dir=str(model_dir),
                         batch_window_s=0.05, publish_markers=False, publish_path=False)
    frames = 6
    for f in range(1, frames + 1):
        for i, topic in enumerate(topics):
            probe.publish(topic, f, 100.0 * i + f, 50.0 + 2.0 * f)
        # wait for this frame's answers so the frames do not merge into one batch
        assert wait_for(lambda f=f: all(probe.count(t) == f for t in topics))
    for topic in topics:
        assert probe.stamps(topic) == [f * FRAME_NS for f in range(1, frames + 1)]
    stats = node.tracker.stats
    # frames 4..6 have model-ready tracks on both topics: one call of batch 2 each
    assert stats.calls['rnn_mdn'] == 3
    assert stats.model_batch_sizes == {2: 3}


def test_rviz_outputs_can_be_thinned_out(ros_context, wait_for):
    _, probe = _start(ros_context, wait_for, use_model=False, rviz_every_n=3, rviz_max_load=1.0)
    for f in range(1, 8):
        probe.publish('/uav/observation', f, 3.0 * f, 1.0)
    assert wait_for(lambda: probe.count('/uav/observation') == 7
                    and probe.count('/uav/observation', 'path') == 3)
    assert probe.stamps('/uav/observation', 'markers') == [f * FRAME_NS for f in (1, 4, 7)]


def test_rviz_load_limit_defers_pictures_not_predictions(ros_context, wait_for):
    topics = ('/uav0/observation', '/uav1/observation', '/uav2/observation')
    # a share of time nothing fits in: the first RViz output only, every cloud still
    node, probe = _start(ros_context, wait_for, topics, use_model=False, batch_window_s=0.05,
                         rviz_max_load=1e-9)
    frames = 4
    for f in range(1, frames + 1):
        for topic in topics:
            probe.publish(topic, f, 3.0 * f, 1.0)
        assert wait_for(lambda f=f: all(probe.count(t) == f for t in topics))
    for topic in topics:
        assert probe.stamps(topic) == [f * FRAME_NS for f in range(1, frames + 1)]
    assert node.rviz_published == 1
    assert wait_for(lambda: sum(probe.count(t, 'path') for t in topics) == 1)
    assert wait_for(lambda: sum(probe.count(t, 'markers') for t in topics) == 1)
    assert node.rviz_deferred == frames * len(topics) - 1


def test_a_deferred_topic_counts_once_per_batch(ros_context, wait_for):
    topic = '/uav/observation'
    node, probe = _start(ros_context, wait_for, use_model=False, batch_window_s=0.1,
                         rviz_max_load=1e-9)
    for pair in range(3):  # two frames per batch: the first batch publishes its first frame
        for f in (2 * pair + 1, 2 * pair + 2):
            probe.publish(topic, f, 3.0 * f, 1.0)
        assert wait_for(lambda pair=pair: probe.count(topic) == 2 * pair + 2)
    assert node.tracker.stats.predictions == 6 and node.rviz_published == 1
    assert node.rviz_deferred == 3  # one per batch, not one per prediction


def test_rviz_output_under_a_load_limit_takes_turns_across_topics(ros_context, wait_for):
    topics = tuple(f'/uav{i}/observation' for i in range(4))
    # well under a ms of RViz time per frame (one 50 ms batch) against about a ms per output:
    # most are deferred, and the longest-waiting topic goes first, so all get the same share
    node, probe = _start(ros_context, wait_for, topics, use_model=False, batch_window_s=0.05,
                         rviz_max_load=0.01)
    # how many outputs the budget allows depends on this machine's speed and load (a fast one
    # drew 8 from the full bucket at 0.05 before deferring any): publish frames until two
    # rounds of turns were made and some output was deferred (at most 400 frames)
    f = 0
    while (node.rviz_published < 2 * len(topics) or node.rviz_deferred == 0) and f < 400:
        f += 1
        for topic in topics:
            probe.publish(topic, f, 3.0 * f, 1.0)
        assert wait_for(lambda f=f: all(probe.count(t) == f for t in topics))
    assert node.rviz_published >= 2 * len(topics), (f, node.rviz_published)
    assert node.rviz_deferred > 0
    assert wait_for(lambda: sum(probe.count(t, 'markers') for t in topics)
                    == node.rviz_published)
    counts = [probe.count(t, 'markers') for t in topics]
    assert min(counts) >= 1 and max(counts) - min(counts) <= 1, counts


def test_a_broken_model_falls_back_to_the_kalman_filter(ros_context, wait_for, tmp_path,
                                                        capfd):
    broken = tmp_path / 'model'
    broken.mkdir()
    (broken / 'model.pt').write_bytes(b'not a checkpoint')
    node, probe = _start(ros_context, wait_for, model_dir=str(broken), horizon=7)
    assert node.tracker.model is None
    # said once, by the node's logger (not again by stdlib logging)
    assert capfd.readouterr().err.count('cannot load model') == 1
    for f in range(1, 4):
        probe.publish('/uav/observation', f, 5.0 * f, 5.0)
    assert wait_for(lambda: probe.count('/uav/observation') == 3)
    from uav_predict.ros.conversions import cloud_to_prediction

    assert cloud_to_prediction(probe.received[('/uav/observation', 'cloud')][0]).horizon == 7


def test_cross_process_node_answers_and_stays_on_loopback(ros_context, wait_for, dds_env,
                                                          first_answered, project_root,
                                                          non_loopback_tx_packets):
    tx_before = non_loopback_tx_packets()
    command = [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
               '--params-file', str(project_root / 'config' / 'predictor.yaml'),
               '-p', 'use_model:=false', '-p', "observation_topics:=['/ext/observation']",
               '-p', 'executor:=events']
    process = subprocess.Popen(command, env=dds_env, cwd=project_root,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        probe = Probe(ros_context, ['/ext/observation'])
        assert wait_for(probe.connected, timeout_s=30.0), 'no discovery with the subprocess'
        topic = '/ext/observation'
        warm = first_answered(lambda f: probe.publish(topic, f, 20.0 * f, 10.0),
                              lambda f: f * FRAME_NS in probe.stamps(topic))
        frames = range(warm + 1, warm + 6)
        for f in frames:
            probe.publish(topic, f, 20.0 * f, 10.0)
        assert wait_for(lambda: (warm + 5) * FRAME_NS in probe.stamps(topic), timeout_s=20.0)
        assert probe.stamps(topic)[-5:] == [f * FRAME_NS for f in frames]
    finally:
        output = interrupt(process)
    assert process.returncode == 0, output
    assert 'Kalman filter predicts every track' in output or 'kalman_cv only' in output
    assert non_loopback_tx_packets() == tx_before, 'DDS traffic left the loopback interface'


def _flatten(mapping, prefix=''):
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def test_config_file_lists_every_parameter_with_its_default(project_root):
    import yaml

    from uav_common.ros.parameters import config_from_values, parameter_specs
    from uav_predict.ros.predictor_config import PredictorNodeConfig

    data = yaml.safe_load((project_root / 'config' / 'predictor.yaml').read_text())
    values = _flatten(data['predictor']['ros__parameters'])
    specs = parameter_specs(PredictorNodeConfig)
    assert set(values) == {s.name for s in specs}
    assert config_from_values(PredictorNodeConfig, specs, values) == PredictorNodeConfig()


def test_a_position_model_reads_the_latched_camera_info(ros_context, wait_for, tmp_path):
    """A ``position_input`` model predicts once the camera's CameraInfo (published latched,
    before the node started) has arrived; without one its tracks get the Kalman filter."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo

    from uav_common.sensors import Intrinsics
    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig
    from uav_synth.ros.conversions import intrinsics_to_camera_info

    torch.manual_seed(0)
    save_checkpoint(tmp_path / 'model.pt', MdnLstm(ModelConfig(
        observed=4, horizon=10, embedding_size=8, hidden_size=8, head_size=8, components=1,
        position_input=True)))
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = ros_context.node('camera').create_publisher(CameraInfo, '/cam/camera_info',
                                                            latched)
    publisher.publish(intrinsics_to_camera_info(Intrinsics(width_px=640, height_px=512,
                                                           cx_px=300.0, cy_px=250.0), 0, 'cam'))
    node, probe = _start(ros_context, wait_for, model_dir=str(tmp_path),
                         camera_info_topics=['/cam/camera_info'], publish_markers=False,
                         publish_path=False)
    assert wait_for(lambda: node.tracker.image_frame('cam') == ((300.0, 250.0), 640.0))
    topic = '/uav/observation'
    for f in range(1, 7):
        probe.publish(topic, f, 100.0 + 4.0 * f, 300.0 - 2.0 * f)
    assert wait_for(lambda: probe.count(topic) == 6)
    stats = node.tracker.stats
    assert sum(size * n for size, n in stats.model_batch_sizes.items()) == 3  # lengths 4..6
    assert stats.model_failures == 0


def test_a_position_model_without_camera_info_uses_the_kalman_filter(ros_context, wait_for,
                                                                     tmp_path):
    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig

    torch.manual_seed(0)
    save_checkpoint(tmp_path / 'model.pt', MdnLstm(ModelConfig(
        observed=4, horizon=10, embedding_size=8, hidden_size=8, head_size=8, components=1,
        position_input=True)))
    node, probe = _start(ros_context, wait_for, model_dir=str(tmp_path),
                         camera_info_topics=['/nobody/camera_info'], publish_markers=False,
                         publish_path=False)
    topic = '/uav/observation'
    for f in range(1, 7):
        probe.publish(topic, f, 100.0 + 4.0 * f, 300.0 - 2.0 * f)
    assert wait_for(lambda: probe.count(topic) == 6)
    assert node.tracker.stats.calls['rnn_mdn'] == 0
    assert node.tracker.stats.calls['kalman_cv'] >= 1
    # A default image size then lets the model predict.
    node2, probe2 = _start(ros_context, wait_for, topics=('/uav2/observation',),
                           model_dir=str(tmp_path), image_width_px=640, image_height_px=512,
                           publish_markers=False, publish_path=False)
    for f in range(1, 7):
        probe2.publish('/uav2/observation', f, 100.0 + 4.0 * f, 300.0 - 2.0 * f)
    assert wait_for(lambda: probe2.count('/uav2/observation') == 6)
    assert node2.tracker.stats.calls['rnn_mdn'] >= 1
