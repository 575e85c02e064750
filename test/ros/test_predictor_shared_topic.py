"""Two publishers on one per-target topic: their stamps interleave and the predictor merges
them into one zig-zag track, so it says so, once per topic (real nodes on loopback DDS)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333
TOPIC = '/shared/observation'
OTHER = '/alone/observation'
WARNING = f'{TOPIC} has 2 publishers'


class Log:
    """What the process wrote to stderr so far (``capfd`` hands out each part once)."""

    def __init__(self, capfd):
        self.capfd = capfd
        self.text = ''

    def read(self) -> str:
        self.text += self.capfd.readouterr().err
        return self.text


@pytest.mark.slow
def test_a_second_publisher_on_an_input_topic_is_warned_about_once(ros_context, wait_for,
                                                                    capfd):
    from geometry_msgs.msg import PointStamped
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from uav_predict.ros.conversions import observation_to_msg
    from uav_predict.ros.predictor_node import PredictorNode

    node = ros_context.add(PredictorNode(context=ros_context.context, parameter_overrides=[
        Parameter('use_model', value=False), Parameter('observation_topics', value=[TOPIC, OTHER]),
        Parameter('publish_markers', value=False), Parameter('publish_path', value=False)]))
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    first = ros_context.node('camera_a').create_publisher(PointStamped, TOPIC, qos)
    alone = ros_context.node('camera_c').create_publisher(PointStamped, OTHER, qos)
    assert wait_for(lambda: first.get_subscription_count() > 0
                    and alone.get_subscription_count() > 0), 'no discovery'
    log = Log(capfd)
    checks = node.graph_checks
    assert wait_for(lambda: node.graph_checks >= checks + 2)  # one publisher per topic: fine
    assert 'publishers (' not in log.read(), log.text

    second = ros_context.node('camera_b').create_publisher(PointStamped, TOPIC, qos)
    assert wait_for(lambda: second.get_subscription_count() > 0), 'no discovery'
    for frame in range(1, 11):  # two senders, their stamps interleaved
        sender = first if frame % 2 else second
        sender.publish(observation_to_msg(frame * FRAME_NS, (100.0 + frame, 50.0), 'cam'))
        alone.publish(observation_to_msg(frame * FRAME_NS, (10.0 * frame, 5.0), 'cam'))
    assert wait_for(lambda: WARNING in log.read(), timeout_s=20.0), log.text
    checks = node.graph_checks
    assert wait_for(lambda: node.graph_checks >= checks + 3)  # later checks stay silent
    text = log.read()
    assert text.count(WARNING) == 1 and text.count('publishers (') == 1, text
    line = next(line for line in text.splitlines() if WARNING in line)
    assert '[WARN]' in line and '/camera_a' in line and '/camera_b' in line, line
    assert wait_for(lambda: node.inputs.received == 20) and node.inputs.invalid == 0
