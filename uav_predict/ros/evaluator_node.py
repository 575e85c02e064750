"""The ``evaluator`` node: replays a bag into the live predictor and scores what comes back.

It publishes each recorded observation's CDR bytes unchanged (:mod:`uav_predict.bag_replay`;
either form of the track contract, told apart by the recorded type of ``topic``), collects
the predictor's answers keyed by their header stamp, and writes ``metrics.csv``,
``metrics.md``, ``calibration.csv`` and ``missing.csv`` into ``output_dir`` with the same
code as ``uav-predict evaluate`` (one folder, appearing only when complete; checked before the
bag is read, replaced only with ``overwrite``). Pacing: ``rate: 0`` is as fast as the
predictor keeps up (at most ``max_in_flight`` unanswered), ``rate: r`` the bag's own timing
times ``r``; no answer for ``timeout_s`` stops the replay and scores what was answered.

It scores only the predictor it checked (:mod:`uav_predict.ros.graph_trust`): any other
publisher on the topics it reads or replays ends the run with no metrics and exit code 1, as
does a predictor running another model than ``expected_model``. Self-scoring's own report is
copied into ``metrics.md`` (:mod:`uav_predict.ros.self_scoring_reader`). The replay loop is
:mod:`uav_predict.ros.evaluator_replay`, the files :mod:`uav_predict.ros.evaluator_report`.
The node exits when done. Details: docs/ROS_INTERFACE.md ("Bag replay", "Trust on the DDS
graph").
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import String

from uav_common.bag_reader import ObservationBag, read_observation_bag
from uav_common.configuration import require
from uav_common.errors import UavTrajError
from uav_common.output_checks import OutputError
from uav_common.ros.messages import MessageError, stamp_to_ns
from uav_common.ros.node_main import run_node
from uav_common.topic_names import require_topic_name
from uav_predict.bag_replay import (
    TargetStamp,
    missing_summary,
    replayed_sequences,
    score_replay,
)
from uav_predict.data.windows import WindowConfig
from uav_predict.predictors.base import Prediction
from uav_predict.ros.conversions import (
    cloud_flags,
    cloud_to_prediction,
    cloud_to_track_predictions,
)
from uav_predict.ros.evaluator_replay import replay, spin_until
from uav_predict.ros.evaluator_report import self_score_report, write_report
from uav_predict.ros.graph_trust import GraphTrust
from uav_predict.ros.predictor_config import prediction_topics
from uav_predict.ros.predictor_node import MODEL_TOPIC
from uav_predict.ros.self_scoring_reader import SelfScoringReader

#: The window protocol's defaults (the evaluator's parameters default to them).
_WINDOWS = WindowConfig()


@dataclass(frozen=True)
class EvaluatorConfig:
    """Parameters of the evaluator node (``config/evaluator.yaml``).

    Attributes:
        bag: The rosbag2 to replay.
        topic: Its observation (PointStamped) or detection (PointCloud2) topic, republished
            under the same name; empty = ``/uav/observation`` if the bag has it, else
            ``/camera/detections``.
        predictions_topic: Where the predictor publishes its PointCloud2 predictions; empty =
            the predictor's rule, ``<topic>/prediction`` (``<topic>/predictions`` for
            detection clouds).
        output_dir: Folder for metrics.csv, metrics.md, calibration.csv and missing.csv.
        overwrite: Replace a non-empty ``output_dir`` holding an earlier evaluation.
        model: The ``model`` column of the metrics (the predictor being judged).
        rate: 0 = as fast as possible with flow control, else the bag's speed factor.
        max_in_flight: Flow control: finite observations allowed without a prediction yet.
        timeout_s: Longest wait for a due prediction before the predictor is declared stalled.
        startup_timeout_s: Longest wait for the predictor to subscribe and publish.
        predictor_node: Fully qualified name of the predictor whose predictions are scored
            (any other publisher on the topics read is a violation); empty = the first node
            that publishes predictions.
        predictor_pid: Process id of that predictor as its launcher knows it (0 = not
            checked): its publishers must come from that process on this host.
        expected_model: The model the predictor must report on ``<predictor_node>/model``
            (``rnn_mdn``, ``kalman_cv``, ...); empty = not checked.
        progress: Show a progress bar (only when stderr is a terminal).
        observed, future, stride, clean_threshold_px: The window protocol.
    """

    bag: str = ''
    topic: str = ''
    predictions_topic: str = ''
    output_dir: str = 'evaluation_live'
    overwrite: bool = False
    model: str = 'predictor'
    rate: float = 0.0
    max_in_flight: int = 8
    timeout_s: float = 5.0
    startup_timeout_s: float = 20.0
    predictor_node: str = '/predictor'
    predictor_pid: int = 0
    expected_model: str = ''
    progress: bool = True
    observed: int = _WINDOWS.observed
    future: int = _WINDOWS.future
    stride: int = _WINDOWS.stride
    clean_threshold_px: float = _WINDOWS.clean_threshold_px

    def __post_init__(self) -> None:
        require(bool(self.bag), 'bag', self.bag, 'the path of a rosbag2 folder')
        if self.topic != '':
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
        if self.predictor_node != '':
            require_topic_name(self.predictor_node, 'predictor_node', absolute=True)
        require(0 <= self.predictor_pid < 2**31, 'predictor_pid', self.predictor_pid,
                'a process id, or 0 (not checked)')
        require(self.expected_model == '' or self.expected_model.strip() == self.expected_model,
                'expected_model', self.expected_model, 'a model name or empty')
        require(self.expected_model == '' or self.predictor_node != '', 'expected_model',
                self.expected_model, 'empty when predictor_node is empty (who would report it?)')

    def prediction_topic(self, topic: str, multi_target: bool) -> str:
        """The topic the predictions are read from, for the bag's ``topic`` and form."""
        if self.predictions_topic:
            return self.predictions_topic
        return f'{topic}/predictions' if multi_target else prediction_topics(topic)[0]

    @property
    def window_config(self) -> WindowConfig:
        return WindowConfig(observed=self.observed, future=self.future, stride=self.stride,
                            clean_threshold_px=self.clean_threshold_px)


_DESCRIPTIONS = {
    'bag': 'rosbag2 folder to replay',
    'topic': 'observation or detection topic in the bag, republished under this name '
             '(empty: /uav/observation, else /camera/detections)',
    'predictions_topic': 'PointCloud2 predictions (empty: <topic>/prediction, or '
                         '<topic>/predictions for detection clouds)',
    'output_dir': 'folder for metrics.csv, metrics.md, calibration.csv, missing.csv',
    'overwrite': 'replace a non-empty output_dir that holds an earlier evaluation',
    'model': 'model column of metrics.csv',
    'rate': '0: as fast as possible with flow control; r > 0: bag timing sped up by r',
    'max_in_flight': 'flow control: observations allowed without a prediction yet',
    'timeout_s': 'wait this long for a due prediction, then report it missing',
    'startup_timeout_s': 'wait this long for the predictor to connect',
    'predictor_node': 'the predictor whose predictions count (empty: the first that answers)',
    'predictor_pid': "the predictor's process id, checked in its publishers' gids (0: not)",
    'expected_model': 'model the predictor must report on <predictor_node>/model (empty: any)',
    'progress': 'progress bar over the observations sent (only on a terminal)',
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
        self.config = self._declare_config()
        _check_output(self.config)  # before the bag is read: a bad output_dir fails at once
        self.bag: ObservationBag = read_observation_bag(self.config.bag, self.config.topic)
        #: The replayed topic and the predictions topic (from the bag and its form).
        self.topic = self.bag.topic
        self.multi_target = self.bag.multi_target
        self.prediction_topic = self.config.prediction_topic(self.topic, self.multi_target)
        self._init_publishers()
        #: Answers by stamp: a Prediction, or ``{target id: Prediction}`` for a cloud.
        self.predictions: dict[int, Prediction | dict[int, Prediction]] = {}
        self._prediction_data: dict[int, bytes] = {}  # the kept answers' point data
        #: Per kept answer, ``{id: (coast, fallback)}`` of its forecasts (-1: single target).
        self._flags: dict[int, dict[int, tuple[int, bool]]] = {}
        #: Stamps published so far (only answers to these count).
        self.sent: set[int] = set()
        self.rejected = 0  # malformed
        self.unsent = 0  # for a stamp never published
        self.duplicates = 0  # a second answer for a stamp (the first is kept) ...
        self.conflicting = 0  # ... of which differed from the kept one
        self.unattributed = 0  # before the predictor was identified on the topic
        #: Who may publish where (a violation ends the run without metrics).
        self.trust = GraphTrust(self, self.config.predictor_node, self.config.predictor_pid)
        self.trust.watch_inputs([self.topic, *self._info_publishers])
        self._init_subscriptions()

    def _declare_config(self) -> EvaluatorConfig:
        """Declare every parameter; the configuration of their values."""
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
        return EvaluatorConfig(**values)

    def _init_publishers(self) -> None:
        """The replayed topic's publisher and the camera infos' (latched)."""
        qos = self.bag.qos[0] if self.bag.qos else None
        depth = max(10, self.config.max_in_flight * 2, qos.depth if qos else 0)
        # Reliable even if the recording was best effort: a replay must not lose frames.
        self._publisher = self.create_publisher(
            PointCloud2 if self.multi_target else PointStamped, self.topic,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE))
        # The bag's camera info, latched like the recording (position_input models read it).
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._info_publishers = {topic: self.create_publisher(CameraInfo, topic, latched)
                                 for topic in sorted({t for _, t, _ in self.bag.camera_infos})}

    def _init_subscriptions(self) -> None:
        """The predictions reader and, with ``predictor_node``, the model and self-scoring
        readers."""
        #: What the predictor reports on <predictor_node>/model (None until it does).
        self.reported_model: dict[str, str] | None = None
        # rclpy passes the message info to a two-argument callback (Subscription.callback
        # inspects the signature), but create_subscription is annotated one-argument only
        subscription = self.create_subscription(
            PointCloud2, self.prediction_topic, self._on_prediction,  # type: ignore[arg-type]
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE))
        self.trust.watch_output(self.prediction_topic, subscription)
        #: The predictor's own score on /diagnostics, and when its last prediction came
        #: (wall clock, ns).
        self.self_scores = (SelfScoringReader(self, self.config.predictor_node, self.trust)
                            if self.config.predictor_node else None)
        self.last_answer_ns = 0
        #: :meth:`ignored_summary` when the replay ended (later answers are not scored).
        self.replay_summary = ''
        if self.config.predictor_node:
            self.trust.watch_output(self.model_topic, self.create_subscription(
                String, self.model_topic, self._on_model,  # type: ignore[arg-type]  # as above
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)))

    @property
    def model_topic(self) -> str:
        """Where the predictor reports its model (``<predictor_node>/model``)."""
        return self.config.predictor_node.rstrip('/') + '/' + MODEL_TOPIC.removeprefix('~/')

    def _on_model(self, msg: String, info: dict[str, Any]) -> None:
        attributed = self.trust.message(self.model_topic, info)
        if not attributed and self.trust.violations:
            return
        try:
            report = json.loads(msg.data)
            if not isinstance(report, dict) or not isinstance(report.get('model'), str):
                raise ValueError('no "model" string')
        except ValueError as exc:
            self.get_logger().warning(f'ignored a malformed model report on '
                                      f'{self.model_topic}: {exc}')
            return
        report = {'model': report['model'], 'description': str(report.get('description', ''))}
        if attributed:
            self.reported_model = report
        else:  # latched and sent once: kept until discovery names its publisher
            self.trust.hold(self.model_topic, report)

    def model_report(self) -> dict[str, str] | None:
        """What the predictor reported on :attr:`model_topic` (None until it did), including
        a report that arrived before its publisher was identified, once it is."""
        if self.reported_model is None and self.config.predictor_node:
            self.reported_model = self.trust.released(self.model_topic)
        return self.reported_model

    def _on_prediction(self, msg: PointCloud2, info: dict[str, Any]) -> None:
        if not self.trust.message(self.prediction_topic, info):
            if not self.trust.violations:
                self.unattributed += 1
                self.get_logger().warning(
                    f'ignored a prediction: its publisher on {self.prediction_topic} is not '
                    f'identified as {self.config.predictor_node or "the predictor"} yet '
                    f'({self.unattributed} so far)', throttle_duration_sec=5.0)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp not in self.sent:
            self.unsent += 1
            self.get_logger().warning(
                f'ignored a prediction for stamp {stamp}, which was never sent '
                f'({self.unsent} so far)', throttle_duration_sec=5.0)
            return
        if stamp in self.predictions:
            self.duplicates += 1
            self.conflicting += bytes(msg.data) != self._prediction_data[stamp]
            self.get_logger().warning(
                f'ignored a second prediction for stamp {stamp} ({self.duplicates} so far, '
                f'{self.conflicting} differing from the first)', throttle_duration_sec=5.0)
            return
        try:
            prediction: Prediction | dict[int, Prediction] = (
                cloud_to_track_predictions(msg) if self.multi_target
                else cloud_to_prediction(msg))
            flags = cloud_flags(msg)
        except MessageError as exc:
            self.rejected += 1
            self.get_logger().warning(f'ignored a malformed prediction: {exc}')
            return
        self.predictions[stamp] = prediction
        self._flags[stamp] = flags
        self._prediction_data[stamp] = bytes(msg.data)
        self.last_answer_ns = time.time_ns()

    def scored_predictions(self) -> dict[int, Prediction] | dict[TargetStamp, Prediction]:
        """The kept answers as :func:`uav_predict.bag_replay.score_replay` takes them: by
        stamp, or by ``(target id, stamp)`` in the multi-target form."""
        if not self.multi_target:
            return {t: p for t, p in self.predictions.items() if isinstance(p, Prediction)}
        return {(i, t): p for t, tracks in self.predictions.items() if isinstance(tracks, dict)
                for i, p in tracks.items()}

    def scored_from_model(self) -> dict[int, bool] | dict[TargetStamp, bool]:
        """Whether the learned model (not its fallback) made each kept answer, keyed as
        :meth:`scored_predictions`."""
        if not self.multi_target:
            return {t: not flags.get(-1, (0, False))[1] for t, flags in self._flags.items()}
        return {(i, t): not fallback for t, flags in self._flags.items()
                for i, (_, fallback) in flags.items()}

    def connected(self) -> bool:
        """True once the predictor subscribes to the observations, publishes predictions
        and (with ``expected_model``) has said which model it runs."""
        if self._publisher.get_subscription_count() == 0:
            return False
        if self.config.expected_model and self.model_report() is None:
            return False
        if not self.config.predictor_node:
            return self.count_publishers(self.prediction_topic) > 0
        # a publisher the graph has not named yet may be foreign: wait for its name
        return self.trust.ready(self.prediction_topic) and not self.trust.unidentified()

    def ignored_summary(self) -> str:
        """One line on the predictor's answers that were not scored."""
        return (f'ignored predictions: {self.unsent} for stamps never sent, {self.duplicates} '
                f'duplicate(s) ({self.conflicting} differing from the first), {self.rejected} '
                f'malformed, {self.unattributed} before the predictor was identified')

    def publish_raw(self, data: bytes, stamp_ns: int | None = None) -> None:
        if stamp_ns is not None:
            self.sent.add(stamp_ns)
        self._publisher.publish(data)

    def publish_camera_info(self, topic: str, data: bytes) -> None:
        self._info_publishers[topic].publish(data)


def check_model(node: EvaluatorNode) -> tuple[str, str | None]:
    """``(label of the rows, error or None)``: the ``model`` parameter, unless the predictor
    reports another model than ``expected_model`` (then what answered, and the error)."""
    config = node.config
    if not config.expected_model:
        return config.model, None
    report = node.model_report()
    if report is None:
        return config.model, (f'the predictor did not report its model on {node.model_topic}: '
                              f'cannot confirm that {config.expected_model} answered')
    if report['model'] != config.expected_model:
        return report['model'], (f'requested model {config.expected_model}, but the predictor '
                                 f'runs {report["description"] or report["model"]}: the rows '
                                 f'are labelled {report["model"]}')
    return config.model, None


def _untrusted(node: EvaluatorNode) -> int:
    """Log why the run cannot be trusted (one line) and return its exit code, 1."""
    first, more = node.trust.violations[0], len(node.trust.violations) - 1
    node.get_logger().error(
        f'no metrics written, exit code 1: untrusted evaluation: {first}'
        + (f' (and {more} more reason(s), logged above)' if more else ''))
    return 1


def _final_check(node: EvaluatorNode, executor: SingleThreadedExecutor) -> bool:
    """True if nothing foreign was seen: a last graph scan once discovery has named every
    publisher on the watched topics (awaited up to ``timeout_s``); one still unnamed then
    counts as foreign."""
    def settled() -> bool:
        node.trust.scan(force=True)
        return bool(node.trust.violations) or not node.trust.unidentified()

    spin_until(executor, settled, node.config.timeout_s)
    for topic in node.trust.unidentified():
        node.trust.violate(f'a publisher on {topic} whose node the ROS graph never named')
    return not node.trust.violations


def run(node: EvaluatorNode, executor: SingleThreadedExecutor) -> int:
    """Wait for the predictor, replay, score; returns the process exit code."""
    config = node.config
    log = node.get_logger()
    connected = spin_until(executor, lambda: node.connected() or bool(node.trust.violations),
                            config.startup_timeout_s)
    if node.trust.violations:
        return _untrusted(node)
    if not connected:
        who = config.predictor_node or 'nobody'
        verb = 'does not publish' if config.predictor_node else 'publishes'
        log.error(f'predictor not connected after {config.startup_timeout_s:g} s: nobody '
                  f'subscribes to {node.topic}, or {who} {verb} {node.prediction_topic}'
                  + (f' or report its model on {node.model_topic}'
                     if config.expected_model and config.predictor_node else ''))
    label, model_error = check_model(node)
    if model_error:
        log.error(model_error)
    elif node.reported_model is not None:
        log.info(f'the predictor runs {node.reported_model["description"]}')
    missing = replay(node, executor)
    if node.trust.violations:
        return _untrusted(node)
    try:
        score = score_replay(replayed_sequences(node.bag), node.scored_predictions(), label,
                             config.window_config, from_model=node.scored_from_model())
    except UavTrajError as exc:
        if missing:
            log.warning(f'{missing} observation(s) got no prediction')
        log.error(f'no metrics: {exc}')
        return 1
    if missing or score.missing:
        log.warning(missing_summary(missing, score.missing, len(score.windows)))
    own = self_score_report(node, executor, label)
    if not _final_check(node, executor):
        return _untrusted(node)
    written = write_report(node, score, label, model_error, own)
    log.info(f'{len(score.windows)} windows, {score.missing} without a prediction; wrote '
             + ', '.join(str(p) for p in written))
    if model_error:
        log.error(f'exit code 1: {model_error}')
        return 1
    return 0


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
                    errors=(UavTrajError,
                            rclpy.exceptions.InvalidParameterTypeException),  # rate:=true
                    report=_report)


if __name__ == '__main__':
    raise SystemExit(main())
