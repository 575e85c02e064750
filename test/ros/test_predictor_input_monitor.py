"""The predictor's input accounting on loopback DDS: one extra frame in a steady stream is not
taken for the frame period (which turned every later step into frames "lost upstream")."""

from __future__ import annotations

import threading

import pytest

pytestmark = pytest.mark.ros

PERIOD_NS = 40_000_000  # 25 Hz
TOPIC = '/monitor/observation'


def test_one_extra_frame_reports_no_loss_and_no_warning(ros_context, wait_for, capfd):
    from geometry_msgs.msg import PointStamped
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_predict.ros.conversions import observation_to_msg
    from uav_predict.ros.predictor_config import prediction_topics
    from uav_predict.ros.predictor_node import PredictorNode

    node = ros_context.add(PredictorNode(context=ros_context.context, parameter_overrides=[
        Parameter('use_model', value=False), Parameter('observation_topics', value=[TOPIC]),
        Parameter('publish_markers', value=False), Parameter('publish_path', value=False)]))
    probe = ros_context.node('monitor_probe')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    lock = threading.Lock()
    answers = []

    def collect(msg):
        with lock:
            answers.append(msg)

    publisher = probe.create_publisher(PointStamped, TOPIC, qos)
    subscription = probe.create_subscription(PointCloud2, prediction_topics(TOPIC)[0],
                                             collect, qos)
    assert wait_for(lambda: publisher.get_subscription_count() > 0
                    and subscription.get_publisher_count() > 0), 'no discovery'
    stamps = [f * PERIOD_NS for f in range(1, 36)]
    stamps.insert(10, 10 * PERIOD_NS + 1_000_000)  # an extra frame 1 ms after frame 10
    for k, stamp in enumerate(stamps):
        publisher.publish(observation_to_msg(stamp, (100.0 + k, 50.0), 'cam'))

    def answered():
        with lock:
            return len(answers) == len(stamps)
    assert wait_for(answered, timeout_s=20.0)
    assert node.inputs.received == len(stamps)
    assert node.inputs.upstream == 0, node.inputs.summary()
    publisher.publish(observation_to_msg(37 * PERIOD_NS, (140.0, 50.0), 'cam'))  # 36 lost
    assert wait_for(lambda: node.inputs.received == len(stamps) + 1)
    assert node.inputs.upstream == 1, node.inputs.summary()
    log = capfd.readouterr().err
    assert log.count('inputs: ') == 1 and '1 lost upstream' in log, log
