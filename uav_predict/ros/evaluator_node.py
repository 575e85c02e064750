"""The ``evaluator`` node: replays a bag into the live predictor and scores what comes back.

It reads the bag's observation topic with rosbags (:mod:`uav_predict.bag_replay`), publishes
each recorded message's CDR bytes unchanged (``Publisher.publish`` accepts serialised
``bytes``), collects the predictor's ``sensor_msgs/PointCloud2`` predictions keyed by their
header stamp (the predictor stamps outputs with the observation's stamp), then cuts the
protocol windows from the replayed observations and writes ``metrics.csv`` / ``metrics.md``
with the same code as ``uav-predict evaluate``, plus ``calibration.csv`` and ``missing.csv``
(every window whose last observed frame got no prediction, so it is left out of the metrics).

``output_dir`` is checked before the bag is read: a non-empty folder is refused unless
``overwrite`` is true, and then replaced as a whole only if it holds an evaluation's output
(:data:`uav_predict.evaluation.EVALUATION_OUTPUT`); the new one appears only when complete.

Pacing (parameter ``rate``): ``0`` = as fast as possible with flow control (at most
``max_in_flight`` finite observations without a prediction yet); ``r > 0`` = the bag's own
timing sped up by ``r`` (1 = real time), no flow control. If no prediction arrives for
``timeout_s`` while some are due, the predictor is taken as dead or stalled: the replay stops,
the missing predictions are counted, logged and listed, and metrics are written over the
windows that did get one (an error, exit code 1, if none did). The node exits when done.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2

from uav_predict.bag_convert import OBSERVATION_TOPIC
from uav_predict.bag_replay import (
    ObservationBag,
    read_observation_bag,
    replayed_sequences,
    score_replay,
    write_replay_report,
)
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction
from uav_predict.ros.conversions import MessageError, cloud_to_prediction, stamp_to_ns
from uav_predict.ros.predictor_node import prediction_topics
from uav_predict.windows import WindowConfig
from uav_synth.configuration import require, require_topic_name
from uav_synth.errors import UavSynthError
from uav_synth.files import OutputError, atomic_directory
from uav_synth.ros.node_main import run_node


@dataclass(frozen=True)
class EvaluatorConfig:
    """Parameters of the evaluator node (``config/evaluator.yaml``).

    Attributes:
        bag: The rosbag2 to replay.
        topic: Its observation topic, republished under the same name.
        predictions_topic: Where the predictor publishes its PointCloud2 predictions; empty =
            the predictor's rule, ``<topic>/prediction``.
        output_dir: Folder for metrics.csv, metrics.md, calibration.csv and missing.csv.
        overwrite: Replace a non-empty ``output_dir`` holding an earlier evaluation.
        model: The ``model`` column of the metrics (the predictor being judged).
        rate: 0 = as fast as possible with flow control, else the bag's speed factor.
        max_in_flight: Flow control: finite observations allowed without a prediction yet.
        timeout_s: Longest wait for a due prediction before the predictor is declared stalled.
        startup_timeout_s: Longest wait for the predictor to subscribe and publish.
        observed, future, stride, clean_threshold_px: The window protocol.
    """

    bag: str = ''
    topic: str = OBSERVATION_TOPIC
    predictions_topic: str = ''
    output_dir: str = 'evaluation_live'
    overwrite: bool = False
    model: str = 'predictor'
    rate: float = 0.0
    max_in_flight: int = 8
    timeout_s: float = 5.0
    startup_timeout_s: float = 20.0
    observed: int = 8
    future: int = 12
    stride: int = 5
    clean_threshold_px: float = 15.0

    def __post_init__(self) -> None:
        require(bool(self.bag), 'bag', self.bag, 'the path of a rosbag2 folder')
        require_topic_name(self.topic, 'topic', absolute=True)
        if self.predictions_topic != '':
            require_topic_name(self.predictions_topic, 'predictions_topic', absolute=True)
        require(bool(self.output_dir), 'output_dir', self.output_dir, 'a folder path')
        require(math.isfinite(self.rate) and self.rate >= 0, 'rate', self.rate,
                '0 (flow control) or a positive speed factor')
        require(self.max_in_flight >= 1, 'max_in_flight', self.max_in_flight, '>= 1')
        require(math.isfinite(self.timeout_s) and self.timeout_s > 0, 'timeout_s',
                self.timeout_s, 'a positive number of seconds')
        require(math.isfinite(self.startup_timeout_s) and self.startup_timeout_s > 0,
                'startup_timeout_s', self.startup_timeout_s, 'a positive number of seconds')

    @property
    def prediction_topic(self) -> str:
        """The topic the predictions are read from."""
        return self.predictions_topic or prediction_topics(self.topic)[0]

    @property
    def window_config(self) -> WindowConfig:
        return WindowConfig(observed=self.observed, future=self.future, stride=self.stride,
                            clean_threshold_px=self.clean_threshold_px)


_DESCRIPTIONS = {
    'bag': 'rosbag2 folder to replay',
    'topic': 'observation topic in the bag (republished under this name)',
    'predictions_topic': 'PointCloud2 predictions (empty: <topic>/prediction)',
    'output_dir': 'folder for metrics.csv, metrics.md, calibration.csv, missing.csv',
    'overwrite': 'replace a non-empty output_dir that holds an earlier evaluation',
    'model': 'model column of metrics.csv',
    'rate': '0: as fast as possible with flow control; r > 0: bag timing sped up by r',
    'max_in_flight': 'flow control: observations allowed without a prediction yet',
    'timeout_s': 'wait this long for a due prediction, then report it missing',
    'startup_timeout_s': 'wait this long for the predictor to connect',
    'observed': 'observed frames per window',
    'future': 'future frames per window',
    'stride': 'frames between window starts',
    'clean_threshold_px': 'largest second difference in a clean window, px',
}


def _check_output(config: EvaluatorConfig) -> Path:
    """``output_dir`` resolved, or an OutputError that names this node's parameter."""
    # imported here, like bag_replay does: uav_predict.evaluation loads scipy and matplotlib
    from uav_predict.evaluation import check_evaluation_output

    try:
        return check_evaluation_output(config.output_dir, overwrite=config.overwrite)
    except OutputError as exc:
        msg = str(exc).replace('pass --overwrite', 'set overwrite:=true')
        raise OutputError(msg) from None


class EvaluatorNode(Node):
    """Replays one bag and collects the predictions (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('evaluator')
        defaults = EvaluatorConfig.__dataclass_fields__
        values = {}
        for name, description in _DESCRIPTIONS.items():
            default = defaults[name].default
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
            values[name] = self.get_parameter(name).value
        values['rate'] = float(values['rate'])
        values['timeout_s'] = float(values['timeout_s'])
        values['startup_timeout_s'] = float(values['startup_timeout_s'])
        values['clean_threshold_px'] = float(values['clean_threshold_px'])
        self.config = EvaluatorConfig(**values)
        _check_output(self.config)  # before the bag is read: a bad output_dir fails at once
        self.bag: ObservationBag = read_observation_bag(self.config.bag, self.config.topic)
        qos = self.bag.qos[0] if self.bag.qos else None
        depth = max(10, self.config.max_in_flight * 2, qos.depth if qos else 0)
        # Reliable even if the recording was best effort: a replay must not lose frames.
        self._publisher = self.create_publisher(
            PointStamped, self.config.topic,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE))
        # The bag's camera info, latched like the recording (position_input models read it).
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._info_publishers = {topic: self.create_publisher(CameraInfo, topic, latched)
                                 for topic in sorted({t for _, t, _ in self.bag.camera_infos})}
        self.predictions: dict[int, Prediction] = {}
        self.rejected = 0
        self._subscription = self.create_subscription(
            PointCloud2, self.config.prediction_topic, self._on_prediction,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE))

    def _on_prediction(self, msg: PointCloud2) -> None:
        try:
            prediction = cloud_to_prediction(msg)
        except MessageError as exc:
            self.rejected += 1
            self.get_logger().warning(f'ignored a malformed prediction: {exc}')
            return
        self.predictions[stamp_to_ns(msg.header.stamp)] = prediction

    def connected(self) -> bool:
        """True once the predictor subscribes to the observations and publishes predictions."""
        return (self._publisher.get_subscription_count() > 0
                and self.count_publishers(self.config.prediction_topic) > 0)

    def publish_raw(self, data: bytes) -> None:
        self._publisher.publish(data)

    def publish_camera_info(self, topic: str, data: bytes) -> None:
        self._info_publishers[topic].publish(data)


def _spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
                timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        executor.spin_once(timeout_sec=min(0.05, remaining))
    return True


def replay(node: EvaluatorNode, executor: SingleThreadedExecutor) -> int:
    """Publish every observation, collecting predictions; returns the count left missing."""
    config = node.config
    log = node.get_logger()
    messages = node.bag.messages
    finite = [math.isfinite(m.uv_px[0]) and math.isfinite(m.uv_px[1]) for m in messages]
    infos = node.bag.camera_infos
    next_info = 0
    due: list[int] = []  # stamps published and still waiting for a prediction
    start_wall = time.monotonic()
    start_bag = messages[0].log_time_ns
    last_progress = time.monotonic()
    stalled = False
    pace = 'flow control' if config.rate == 0 else f'{config.rate:g} x bag time'
    log.info(f'replaying {len(messages)} messages from {node.bag.path} on {config.topic} '
             f'({pace})')
    for index, message in enumerate(messages):
        if config.rate > 0:
            target = start_wall + (message.log_time_ns - start_bag) / 1e9 / config.rate
            while (wait := target - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=min(0.05, wait))
        else:
            while True:
                received = len(node.predictions)
                due = [t for t in due if t not in node.predictions]
                if len(due) < config.max_in_flight:
                    break
                executor.spin_once(timeout_sec=0.05)
                if len(node.predictions) > received:
                    last_progress = time.monotonic()
                elif time.monotonic() - last_progress > config.timeout_s:
                    stalled = True
                    break
            if stalled:
                log.error(f'no prediction for {config.timeout_s:g} s with {len(due)} due: '
                          f'predictor dead or stalled; stopping the replay at message '
                          f'{index} of {len(messages)}')
                break
        while next_info < len(infos) and infos[next_info][0] <= message.log_time_ns:
            node.publish_camera_info(infos[next_info][1], infos[next_info][2])
            next_info += 1
        node.publish_raw(message.data)
        if finite[index]:
            if not due:
                last_progress = time.monotonic()
            due.append(message.stamp_ns)
        executor.spin_once(timeout_sec=0.0)
    # Drain: the last predictions may still be on their way.
    if not stalled:
        _spin_until(executor, lambda: all(t in node.predictions for t in due),
                    config.timeout_s)
    expected = [m.stamp_ns for m, ok in zip(messages, finite, strict=True) if ok]
    missing = sum(1 for t in expected if t not in node.predictions)
    log.info(f'replayed {node.bag.path}: {len(expected)} finite observations, '
             f'{len(node.predictions)} predictions received, {missing} missing')
    return missing


def run(node: EvaluatorNode, executor: SingleThreadedExecutor) -> int:
    """Wait for the predictor, replay, score; returns the process exit code."""
    config = node.config
    log = node.get_logger()
    if not _spin_until(executor, node.connected, config.startup_timeout_s):
        log.error(f'predictor not connected after {config.startup_timeout_s:g} s: nobody '
                  f'subscribes to {config.topic} or publishes {config.prediction_topic}')
    missing = replay(node, executor)
    try:
        score = score_replay(replayed_sequences(node.bag), node.predictions, config.model,
                             config.window_config)
    except UavPredictError as exc:
        if missing:
            log.warning(f'{missing} observation(s) got no prediction')
        log.error(f'no metrics: {exc}')
        return 1
    if missing or score.missing:
        log.warning(missing_summary(missing, score.missing, len(score.windows)))
    from uav_predict.evaluation import EVALUATION_OUTPUT

    out = Path(config.output_dir)
    with atomic_directory(out, EVALUATION_OUTPUT, overwrite=config.overwrite) as tmp:
        written = [out / p.name for p in write_replay_report(tmp, score, model=config.model,
                                                             bag=node.bag.path)]
    log.info(f'{len(score.windows)} windows, {score.missing} without a prediction; wrote '
             + ', '.join(str(p) for p in written))
    return 0


def missing_summary(observations: int, windows: int, total: int) -> str:
    """The warning about missing predictions: ``observations`` finite observations got none,
    which leaves ``windows`` of the ``total`` windows (those listed in missing.csv) unscored.

    Only a window's last observed frame carries its prediction, so an observation without
    one costs a window only if it ends a window's observed part.
    """
    text = f'{observations} observation(s) got no prediction; '
    if windows == 0:
        return text + (f'none of them ends the observed part of a window, so all {total} '
                       'windows are scored (missing.csv lists none)')
    return text + (f'{windows} of the {total} windows end on one: they are listed in '
                   'missing.csv and left out of the metrics')


def _spin(node: EvaluatorNode) -> int:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    return run(node, executor)


def _report(node: EvaluatorNode | None, exc: Exception) -> None:
    logger = node.get_logger() if node is not None else rclpy.logging.get_logger('evaluator')
    logger.error(str(exc))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run uav_predict evaluator``."""
    return run_node(EvaluatorNode, _spin, args,
                    errors=(UavPredictError, UavSynthError,
                            rclpy.exceptions.InvalidParameterTypeException),  # rate:=true
                    report=_report)


if __name__ == '__main__':
    raise SystemExit(main())
