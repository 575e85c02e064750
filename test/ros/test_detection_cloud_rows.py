"""A detection cloud whose header claims billions of empty rows costs the predictor nothing:
the real 60-byte message, sent on loopback DDS to a real node process, is answered (as the
empty frame it is) and the node goes on answering."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest
from process_tree import interrupt

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333
TOPIC = '/rows/detections'


class Probe:
    """Publishes detection clouds on :data:`TOPIC` and collects the answers' stamps."""

    def __init__(self, harness):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        from uav_predict.ros.predictor_config import track_prediction_topics

        self.node = harness.node('rows_probe')
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.answers: dict[int, object] = {}
        self.publisher = self.node.create_publisher(PointCloud2, TOPIC, qos)
        self.subscription = self.node.create_subscription(
            PointCloud2, track_prediction_topics(TOPIC)[0], self._collect, qos)

    def _collect(self, msg):
        from uav_common.ros.messages import stamp_to_ns

        with self.lock:
            self.answers[stamp_to_ns(msg.header.stamp)] = msg

    def connected(self) -> bool:
        return (self.publisher.get_subscription_count() > 0
                and self.subscription.get_publisher_count() > 0)

    def answered(self, frame: int):
        with self.lock:
            return self.answers.get(frame * FRAME_NS)


def _tall_empty_cloud(frame: int, height: int):
    """A detection cloud of no points whose header claims ``height`` rows of width 0."""
    from uav_predict.ros.conversions import detections_to_cloud

    msg = detections_to_cloud(frame * FRAME_NS, 'cam', [], np.zeros((0, 2)))
    msg.height, msg.width, msg.row_step = height, 0, 0
    return msg


@pytest.mark.parametrize('height', [2**30, 2**32 - 1])
def test_a_cloud_of_billions_of_empty_rows_is_answered_at_once(ros_context, wait_for, dds_env,
                                                               first_answered, project_root,
                                                               tmp_path, height):
    from uav_predict.ros.conversions import cloud_to_track_predictions, detections_to_cloud

    log_path = tmp_path / 'predictor.log'
    command = [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
               '-p', 'use_model:=false', '-p', 'observation_topics:=[]',
               '-p', f"detection_topics:=['{TOPIC}']", '-p', 'publish_markers:=false']
    with log_path.open('w') as log:
        process = subprocess.Popen(command, env=dds_env, cwd=project_root, stdout=log,
                                   stderr=subprocess.STDOUT, text=True)
    try:
        probe = Probe(ros_context)
        assert wait_for(probe.connected, timeout_s=30.0), 'no discovery with the node'
        warm = first_answered(  # ordinary empty frames, until one is answered
            lambda f: probe.publisher.publish(detections_to_cloud(f * FRAME_NS, 'cam', [],
                                                                  np.zeros((0, 2)))),
            lambda f: probe.answered(f) is not None)
        tall = _tall_empty_cloud(warm + 1, height)
        assert len(bytes(tall.data)) == 0
        probe.publisher.publish(tall)
        # a functional deadline: walking the rows took 33 s at 2^30, minutes at 2^32 - 1
        assert wait_for(lambda: probe.answered(warm + 1) is not None, timeout_s=15.0), \
            'no answer to the tall empty cloud'
        assert cloud_to_track_predictions(probe.answered(warm + 1)) == {}
        for frame in (warm + 2, warm + 3):
            probe.publisher.publish(detections_to_cloud(frame * FRAME_NS, 'cam', [4],
                                                        np.array([[10.0 * frame, 5.0]])))
        assert wait_for(lambda: probe.answered(warm + 3) is not None, timeout_s=15.0)
        assert set(cloud_to_track_predictions(probe.answered(warm + 3))) == {4}
        assert process.poll() is None, 'the node exited'
    finally:
        interrupt(process)
    output = log_path.read_text()
    assert process.returncode == 0, output
    assert 'Traceback' not in output and '[FATAL]' not in output, output
