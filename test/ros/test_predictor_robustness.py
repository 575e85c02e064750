"""No input message ends the predictor: malformed stamps, random values and a flood of messages,
sent as real PointStamped messages on loopback DDS to a real node (in a subprocess where the
probe killed one)."""

from __future__ import annotations

import math
import random
import subprocess
import sys
import threading

import numpy as np
import pytest
from process_tree import interrupt

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333
#: The two stamps of the probe that killed the node, and one more non-normalised one.
BAD_STAMPS = ((-5, 0), (2**31 - 1, 2**32 - 1), (10, 1_000_000_000))


class Sender:
    """Publishes raw PointStamped messages and collects the predictions of the topics."""

    def __init__(self, harness, topics):
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        from uav_predict.ros.predictor_config import prediction_topics

        self.node = harness.node('sender')
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.clouds = {topic: [] for topic in topics}
        self.publishers = {t: self.node.create_publisher(PointStamped, t, qos) for t in topics}
        self.subscriptions = [
            self.node.create_subscription(PointCloud2, prediction_topics(t)[0],
                                          self._collect(t), qos) for t in topics]

    def _collect(self, topic):
        def callback(msg):
            with self.lock:
                self.clouds[topic].append(msg)
        return callback

    def connected(self):
        return (all(p.get_subscription_count() > 0 for p in self.publishers.values())
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def send(self, topic, sec, nanosec, u, v, frame_id='cam'):
        from geometry_msgs.msg import PointStamped

        msg = PointStamped()
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = nanosec
        msg.header.frame_id = frame_id
        msg.point.x, msg.point.y = u, v
        self.publishers[topic].publish(msg)

    def send_frame(self, topic, frame, u, v):
        stamp = frame * FRAME_NS
        self.send(topic, stamp // 10**9, stamp % 10**9, u, v)

    def count(self, topic):
        with self.lock:
            return len(self.clouds[topic])

    def answered(self, topic, frame):
        """Whether the prediction of ``send_frame(topic, frame, ...)`` arrived."""
        from uav_common.ros.messages import stamp_to_ns

        with self.lock:
            return any(stamp_to_ns(m.header.stamp) == frame * FRAME_NS
                       for m in self.clouds[topic])

    def all_clouds(self):
        with self.lock:
            return [m for messages in self.clouds.values() for m in messages]


def _start(harness, wait_for, topics, **parameters):
    from rclpy.parameter import Parameter

    from uav_predict.ros.predictor_node import PredictorNode

    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    overrides.append(Parameter('observation_topics', value=list(topics)))
    node = harness.add(PredictorNode(context=harness.context, parameter_overrides=overrides))
    sender = Sender(harness, topics)
    assert wait_for(sender.connected), 'predictor and sender did not discover each other'
    return node, sender


def _assert_finite(clouds):
    from uav_predict.ros.conversions import cloud_to_prediction

    for msg in clouds:
        prediction = cloud_to_prediction(msg)
        assert np.isfinite(prediction.mean_px).all()
        assert np.isfinite(prediction.cov_px2).all() and np.isfinite(prediction.weight).all()


def test_malformed_stamps_are_dropped_counted_and_the_node_answers(ros_context, wait_for):
    topic = '/uav/observation'
    node, sender = _start(ros_context, wait_for, [topic], use_model=False,
                          publish_markers=False, publish_path=False)
    for frame in range(1, 4):
        sender.send_frame(topic, frame, 100.0 + frame, 200.0)
    assert wait_for(lambda: sender.count(topic) == 3)
    for sec, nanosec in BAD_STAMPS:
        sender.send(topic, sec, nanosec, 110.0, 200.0)
    assert wait_for(lambda: node.inputs.invalid == len(BAD_STAMPS))
    for frame in range(4, 7):
        sender.send_frame(topic, frame, 100.0 + frame, 200.0)
    assert wait_for(lambda: sender.count(topic) == 6)
    assert node.inputs.invalid == len(BAD_STAMPS)
    assert node.inputs.received == 6  # the invalid ones never reached the tracker


def test_a_node_process_survives_the_probes_stamps(ros_context, wait_for, dds_env,
                                                   first_answered, project_root):
    topic = '/probe/observation'
    command = [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
               '-p', 'use_model:=false', '-p', f"observation_topics:=['{topic}']"]
    process = subprocess.Popen(command, env=dds_env, cwd=project_root, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        sender = Sender(ros_context, [topic])
        assert wait_for(sender.connected, timeout_s=30.0), 'no discovery with the subprocess'
        warm = first_answered(lambda f: sender.send_frame(topic, f, 50.0 * f, 10.0),
                              lambda f: sender.answered(topic, f))
        for frame in range(warm + 1, warm + 4):
            sender.send_frame(topic, frame, 50.0 * frame, 10.0)
        for sec, nanosec in BAD_STAMPS:
            sender.send(topic, sec, nanosec, 200.0, 10.0)
        for frame in range(warm + 4, warm + 8):
            sender.send_frame(topic, frame, 50.0 * frame, 10.0)
        assert wait_for(lambda: all(sender.answered(topic, f) for f in range(warm + 1, warm + 8)),
                        timeout_s=20.0)
        assert process.poll() is None, 'the node died'
    finally:
        output = interrupt(process)
    assert process.returncode == 0, output
    assert '[FATAL]' not in output and 'Traceback' not in output, output
    assert 'dropped an observation' in output and '3 invalid' in output, output


def _random_value(rng):
    return rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e30, 0.0, -0.0,
                       5e-324, rng.uniform(-1e4, 1e4), rng.uniform(0, 640),
                       rng.uniform(-1e38, 1e38)])


def _random_frame_id(rng):
    return rng.choice(['cam', '', 'x' * rng.randint(1, 3000), 'ü→📷', 'a/b/c', ' ', 'cam\t1'])


FUZZ_MESSAGES = 3000


def test_fuzz_thousands_of_random_messages(ros_context, wait_for):
    topics = [f'/fuzz{i}/observation' for i in range(4)]
    node, sender = _start(ros_context, wait_for, topics, use_model=False,
                          publish_markers=True, publish_path=True, rviz_max_load=1.0)
    rng = random.Random(1234)

    def seen():
        return node.inputs.received + node.inputs.invalid

    for sent in range(1, FUZZ_MESSAGES + 1):
        sec = rng.choice([rng.randint(-2**31, 2**31 - 1), rng.randint(0, 100), 0, 2**31 - 1])
        nanosec = rng.choice([rng.randint(0, 2**32 - 1), rng.randint(0, 10**9 - 1), 0])
        sender.send(rng.choice(topics), sec, nanosec, _random_value(rng), _random_value(rng),
                    _random_frame_id(rng))
        if sent % 25 == 0:  # paced, so that every message reaches the node (none lost in DDS)
            assert wait_for(lambda sent=sent: seen() == sent, timeout_s=30.0), (sent, seen())
    assert wait_for(lambda: seen() == FUZZ_MESSAGES, timeout_s=30.0), seen()
    assert node.inputs.invalid > 0 and node.inputs.received > 0
    # alive and answering normal messages afterwards, for every topic
    before = {t: sender.count(t) for t in topics}
    for frame in range(10**6, 10**6 + 5):
        for topic in topics:
            sender.send_frame(topic, frame, 300.0 + frame % 7, 200.0)
    assert wait_for(lambda: all(sender.count(t) >= before[t] + 5 for t in topics),
                    timeout_s=30.0)
    _assert_finite(sender.all_clouds())
