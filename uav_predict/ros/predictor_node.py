"""The ``predictor`` node: online UAV motion prediction in image space for every input topic.

Subscribes to ``observation_topics`` (``geometry_msgs/PointStamped`` pixels, one target per
topic, NaN = not seen) and answers every usable observation, with its stamp, on
``<topic>/prediction`` (``sensor_msgs/PointCloud2``, layout in
:mod:`uav_predict.ros.conversions`) plus, switchable, ``<topic>/prediction/markers``
(``MarkerArray``: 1- and 2-sigma ellipses) and ``<topic>/prediction/path`` (``nav_msgs/Path``
of the mean). Subscribes to ``detection_topics`` (one multi-target ``PointCloud2`` per camera
frame: ``id``, ``u``, ``v``) and answers every cloud with one ``<topic>/predictions`` cloud
(one ``Tracker.step_frame``: one model call for all its targets) and, rate-limited, one
MarkerArray. Publishes ``~/model`` once, latched (:data:`MODEL_TOPIC`), and
``/diagnostics`` every ``diagnostics_period_s``; a ``position_input`` model also reads
``camera_info_topics``.

All maths is in :class:`uav_predict.tracker.Tracker`, the outputs in
:mod:`uav_predict.ros.prediction_outputs`; per-topic observations that arrive
together are batched into one model call (``executor``, ``batch_window_s``). Topics, layouts,
batching, parameters and overload behaviour: docs/ROS_INTERFACE.md.

Run: ``python -m uav_predict.ros.predictor_node --ros-args -p observation_topics:="['/a']"``.
"""

from __future__ import annotations

import gc
import json
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.timer import Timer
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import String

from uav_common.errors import ConfigError
from uav_common.ros.messages import MessageError
from uav_common.ros.node_main import print_invalid_parameters, run_node, spin_until_stopped
from uav_common.ros.parameters import (
    config_from_values,
    current_values,
    declare_config_parameters,
)
from uav_predict.errors import UavPredictError
from uav_predict.input_monitor import InputMonitor
from uav_predict.predictors.base import Predictor, uses_image_position
from uav_predict.ros.conversions import (
    camera_info_to_frame,
    cloud_to_detections,
    msg_to_observation,
    target_key,
)
from uav_predict.ros.pending_observations import PendingObservations
from uav_predict.ros.prediction_outputs import PredictionOutputs
from uav_predict.ros.predictor_config import (
    READ_ONLY,
    TOPIC_LISTS,
    PredictorNodeConfig,
    load_models,
)
from uav_predict.ros.predictor_diagnostics import (
    DiagnosticsPeriod,
    diagnostic_array,
    shared_input_warning,
)
from uav_predict.tracker import Tracker

NODE_NAME = 'predictor'
#: Latched ``std_msgs/String`` (transient local, depth 1): JSON ``{"model": name of what
#: predicts (``rnn_mdn``, ``kalman_cv``, ...), "description": the 'predicting with' text}``.
MODEL_TOPIC = '~/model'
#: The diagnostics topic (the ROS convention; aggregators and rqt_runtime_monitor read it).
DIAGNOSTICS_TOPIC = '/diagnostics'
#: The same report on the node's own topic: ``/diagnostics`` is every node's, so a reader that
#: must attribute the report (the evaluator) reads this one, where only the predictor publishes.
OWN_DIAGNOSTICS_TOPIC = '~/diagnostics'
#: Batch window when the events executor is used and none is configured: that executor has no
#: guard conditions, so a short one-shot timer collects the observations of one frame.
EVENTS_MIN_WINDOW_S = 0.0005
#: Seconds between two log lines about dropped or failed inputs (they are all counted).
DROP_LOG_PERIOD_S = 5.0
#: Longest period of the steady-clock housekeeping (idle eviction, shared-topic check), s.
GRAPH_CHECK_PERIOD_S = 1.0
#: The QoS of ``~/model`` and of the camera infos read: the last message, kept for late joiners.
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PredictorNode(Node):
    """See the module docstring.

    Args:
        context: rclpy context (tests use their own).
        parameter_overrides: Initial parameter values (as from ``--ros-args -p``).
        **kwargs: Passed to ``rclpy.node.Node``.
    """

    def __init__(self, *, context: rclpy.context.Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         **kwargs)
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)  # see _wall_timer
        self._specs = declare_config_parameters(self, PredictorNodeConfig, read_only=READ_ONLY)
        self.config = config_from_values(PredictorNodeConfig, self._specs, self._values())
        model, fallback, description = load_models(self.config)
        self._announce_model(model, fallback, description)
        self.tracker = Tracker(self.config.tracker, model, fallback)
        self._init_batching()
        self._init_topics()
        self._init_diagnostics()
        self._init_image_frames(model)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        inputs = (list(self.config.observation_topics)
                  + [f'{t} (detections)' for t in self.config.detection_topics])
        self.get_logger().info(
            f'listening on {", ".join(inputs)} '
            f'({self.config.reliability}, depth {self.config.depth})')

    def _announce_model(self, model: Predictor | None, fallback: Predictor,
                        description: str) -> None:
        """Log what predicts and publish it, latched, on ``~/model``."""
        #: What answers: the model's name and description, or the fallback and why.
        self.model_description = description
        if model is None:
            self.get_logger().warning(f'predicting with {description}')
        else:
            self.get_logger().info(f'predicting with {description}')
        # What answers, latched on ~/model (the evaluator checks it against what it asked for)
        self._model_publisher = self.create_publisher(String, MODEL_TOPIC, LATCHED)
        self._model_publisher.publish(String(data=json.dumps(
            {'model': (model or fallback).name, 'description': description})))

    def _init_batching(self) -> None:
        """The pending queue, the drop counters and what triggers a batch (guard condition,
        or the batch-window timer)."""
        #: What arrived and what was dropped (upstream, invalid, shed).
        self.inputs = InputMonitor()
        self._next_drop_log = 0.0  # monotonic time of the next allowed log line about drops
        self._process_gc = None
        self._window_timer = None
        window = self.config.batch_window_s
        if self.config.executor == 'events':
            window = max(window, EVENTS_MIN_WINDOW_S)
        #: Pending observations that are predicted at once: one per input topic (a frame),
        #: unless a batch window is configured (then the window decides).
        flush_at = (max(1, min(len(self.config.observation_topics), self.config.max_pending))
                    if self.config.batch_window_s == 0 else self.config.max_pending)
        self._pending = PendingObservations(self.config.max_pending, flush_at,
                                            window if window > 0 else float('inf'))
        if window > 0:
            self._window_timer = self._wall_timer(window, self._on_window)
            self._window_timer.cancel()
        else:
            self._process_gc = self.create_guard_condition(self._process)

    def _wall_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        """A timer on the steady clock: the batch window, idle eviction and diagnostics are
        about wall time (latency, silence, rates), and on simulated time with no ``/clock``
        (a bag played without ``--clock``) a ROS-time timer would never fire."""
        return self.create_timer(period_s, callback, clock=self._steady_clock)

    def _init_topics(self) -> None:
        """The subscriptions and prediction publishers of every input topic, and the RViz
        output budget."""
        reliability = (ReliabilityPolicy.RELIABLE if self.config.reliability == 'reliable'
                       else ReliabilityPolicy.BEST_EFFORT)
        qos_in = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.config.depth,
                            reliability=reliability, durability=DurabilityPolicy.VOLATILE)
        topics = self.config.observation_topics
        self._predictions = dict.fromkeys(topics, 0)  # predictions published per topic
        #: Every input topic's prediction publishers, and the RViz budget (:attr:`rviz`).
        self.outputs = PredictionOutputs(self, self.config)
        self.rviz = self.outputs.rviz
        for topic in self.config.observation_topics:
            self.outputs.add_observation_topic(topic)
            self._subscribe(PointStamped, topic, partial(self._on_observation, topic), qos_in)
        for topic in self.config.detection_topics:
            self.outputs.add_detection_topic(topic)
            self._predictions[topic] = 0
            self._subscribe(PointCloud2, topic, partial(self._on_detections, topic), qos_in)

    def _init_diagnostics(self) -> None:
        """The diagnostics counters and publisher, and the idle-eviction timer."""
        # Diagnostics: counters since the last report (totals are in inputs / tracker.stats)
        self._frames = 0  # input messages (observations and detection clouds) so far
        self._observations = 0  # targets in them (an observation, or each detection)
        self._period = DiagnosticsPeriod(self._totals())
        #: Monotonic time of each input topic's last message (for idle eviction).
        self._last_input_s: dict[str, float] = {}
        #: Input topics not yet found with more than one publisher (see _check_publishers).
        self._unshared_inputs = list(self.config.observation_topics
                                     + self.config.detection_topics)
        #: Graph checks for shared input topics done so far.
        self.graph_checks = 0
        idle = self.config.idle_timeout_s
        self._wall_timer(min(GRAPH_CHECK_PERIOD_S, idle / 2.0) if idle > 0
                         else GRAPH_CHECK_PERIOD_S, self._housekeeping)
        self._diagnostics_publishers = []
        if self.config.diagnostics_period_s > 0:
            self._diagnostics_publishers = [
                self.create_publisher(DiagnosticArray, topic, 10)
                for topic in (DIAGNOSTICS_TOPIC, OWN_DIAGNOSTICS_TOPIC)]
            self._wall_timer(self.config.diagnostics_period_s, self._publish_diagnostics)

    def _init_image_frames(self, model: Predictor | None) -> None:
        """The default image frame, and the camera-info subscriptions of a model that uses
        the image position."""
        if self.config.image_width_px > 0:
            width, height = self.config.image_width_px, self.config.image_height_px
            self.tracker.set_image_frame(None, (width / 2.0, height / 2.0), width)
        if uses_image_position(model):
            for topic in self.config.camera_info_topics:
                self.create_subscription(CameraInfo, topic, self._on_camera_info, LATCHED)
            self.get_logger().info(
                'the model uses the image position: reading camera info from '
                f'{", ".join(self.config.camera_info_topics) or "nowhere"}')

    def _values(self) -> dict[str, object]:
        values = current_values(self, self._specs)
        for name in TOPIC_LISTS:
            if values[name] is None:  # ':=[]' on the command line
                values[name] = []
        return values

    def _subscribe(self, kind: type, topic: str, callback: Callable[[Any], None],
                   qos: QoSProfile) -> None:
        """An input subscription, with no QoS ``message_lost`` event handler.

        rmw_fastrtps_cpp 8.4.3 (Jazzy) deadlocks when the event is taken while Fast DDS
        reports a lost sample: ``take_event`` holds the event's mutex and waits for the
        reader's, and the receive thread holds the reader's while it waits for the event's
        (lock-order inversion, fixed upstream by ros2/rmw_fastrtps#890). The node then stops
        for good, in a callback or when it is destroyed. Lost frames show as stamp gaps
        (``lost upstream``) instead.
        """
        self.create_subscription(kind, topic, callback, qos)

    # --- parameters ----------------------------------------------------------------------

    def _on_set_parameters(self, parameters: Sequence[Parameter]) -> SetParametersResult:
        values = self._values()
        known = {spec.name for spec in self._specs}
        for parameter in parameters:
            if parameter.name not in known:
                reason = f'unknown parameter {parameter.name!r}'
                self.get_logger().warning(f'rejected parameter change: {reason}')
                return SetParametersResult(successful=False, reason=reason)
            values[parameter.name] = parameter.value
        try:
            config = config_from_values(PredictorNodeConfig, self._specs, values)
        except ConfigError as exc:
            self.get_logger().warning(f'rejected parameter change: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if config.tracker != self.config.tracker:
            self.tracker.reconfigure(config.tracker)
        self.config = config
        self.outputs.config = config
        return SetParametersResult(successful=True)

    # --- observations --------------------------------------------------------------------

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            frame_id, centre, width = camera_info_to_frame(msg)
            if self.tracker.image_frame(frame_id) != (centre, width):
                self.tracker.set_image_frame(frame_id, centre, width)
                self.get_logger().info(f'image frame of {frame_id!r}: centre '
                                       f'({centre[0]:g}, {centre[1]:g}) px, width {width:g} px')
        except (MessageError, UavPredictError) as exc:
            self.get_logger().warning(f'ignored camera info: {exc}')

    def _drop_invalid(self, topic: str, what: str, exc: MessageError) -> None:
        """Count and log (rate-limited) an input message that cannot be used."""
        self.inputs.rejected(topic)
        self.get_logger().warning(
            f'dropped {what} on {topic}: {exc} ({self.inputs.invalid} invalid so far)',
            throttle_duration_sec=DROP_LOG_PERIOD_S)

    def _log_inputs(self) -> None:
        """Log what arrived and was dropped, at most once per ``DROP_LOG_PERIOD_S``."""
        if time.monotonic() >= self._next_drop_log:
            self._next_drop_log = time.monotonic() + DROP_LOG_PERIOD_S
            self.get_logger().warning(f'inputs: {self.inputs.summary()}')

    def _on_observation(self, topic: str, msg: PointStamped) -> None:
        arrival = time.perf_counter()
        self._last_input_s[topic] = time.monotonic()
        self._frames += 1
        self._observations += 1
        try:
            observation = msg_to_observation(msg, topic)
        except MessageError as exc:  # no input message may end the node: drop it
            self._drop_invalid(topic, 'an observation', exc)
            return
        lost = self.inputs.arrived(topic, observation.stamp_ns,
                                   seen=bool(np.isfinite(observation.uv_px).all()))
        shed = self._pending.is_full()
        if shed:
            self.inputs.shed += 1  # the deque drops its oldest entry on append
        if lost or shed:
            self._log_inputs()
        self._pending.add(observation, arrival)
        if self._pending.is_due():
            # A frame's worth is waiting, or the oldest has waited the batch window: predict
            # now. Under load the batching timer's event queues behind every message event,
            # so waiting for it would let the backlog (and the latency) grow without bound.
            if self._window_timer is not None:
                self._window_timer.cancel()
            self._process()
        elif self._process_gc is not None:
            self._process_gc.trigger()
        elif self._window_timer is not None and self._window_timer.is_canceled():
            self._window_timer.reset()

    def _on_window(self) -> None:
        assert self._window_timer is not None
        self._window_timer.cancel()
        self._process()

    def _process(self) -> None:
        if not self._pending:
            return
        pending, arrivals = self._pending.take()
        results = self.tracker.step(pending)
        # Every track's PointCloud2 first: the RViz output of a batch costs far more, and no
        # consumer of predictions should wait for another track's pictures.
        indexed = []
        for result in results:
            key = result.observation.key
            if not self.outputs.publish_cloud(result):
                continue
            indexed.append((self._predictions[key], key, result))
            self._predictions[key] += 1
        done = time.perf_counter()
        self._period.latencies.extend(done - t for t in arrivals)
        if self.config.publish_markers or self.config.publish_path:
            self.outputs.publish_rviz_in_turn(indexed)

    @property
    def publish_failures(self) -> int:
        """Predictions that could not be published (e.g. an output that failed to convert)."""
        return self.outputs.failures

    @property
    def rviz_published(self) -> int:
        """RViz outputs (markers and/or path of one prediction) published so far."""
        return self.rviz.published

    @property
    def rviz_deferred(self) -> int:
        """RViz outputs that were due but not published because of ``rviz_max_load``."""
        return self.rviz.deferred

    # --- multi-target detections ---------------------------------------------------------

    def _on_detections(self, topic: str, msg: PointCloud2) -> None:
        arrival = time.perf_counter()
        self._last_input_s[topic] = time.monotonic()
        self._frames += 1
        try:
            frame = cloud_to_detections(msg)
        except MessageError as exc:  # no input message may end the node: drop it
            self._drop_invalid(topic, 'a detection cloud', exc)
            return
        # a frame with no target in sight (empty, or only NaN points: every track ended) may
        # be followed by a pause, as between the sequences of a bag: not a loss
        seen = bool(np.isfinite(frame.uv_px).all(axis=1).any())
        lost = self.inputs.arrived(topic, frame.stamp_ns, seen=seen)
        if lost:
            self._log_inputs()
        ids = frame.ids
        self._observations += int(ids.size)
        keys = [target_key(topic, i) for i in ids.tolist()]
        batches = self.tracker.step_frame(topic, frame.stamp_ns, frame.frame_id, keys,
                                          frame.uv_px, ids)
        if not self.outputs.publish_frame_cloud(topic, batches, msg.header.stamp,
                                                frame.frame_id):
            return
        self._period.latencies.append(time.perf_counter() - arrival)
        index = self._predictions[topic]
        self._predictions[topic] += 1
        if self.config.publish_markers and self.rviz.is_due(topic, index):
            self.outputs.publish_track_markers(topic, batches, msg.header.stamp,
                                               frame.frame_id, index)

    # --- eviction and diagnostics ----------------------------------------------------------

    def _housekeeping(self) -> None:
        """The steady-clock chores: idle eviction (if on) and the shared-topic check."""
        if self.config.idle_timeout_s > 0:
            self._evict_idle()
        self._check_publishers()

    def _check_publishers(self) -> None:
        """Warn once per input topic that has more than one publisher.

        Each input topic is one stream (one target, or one camera's frames): the stamps of
        two senders interleave and their observations merge into one zig-zagging track with
        no other sign. The graph tells: a periodic count (no QoS event handler; see
        :meth:`_subscribe`).
        """
        self.graph_checks += 1
        for topic in list(self._unshared_inputs):
            count = self.count_publishers(topic)
            if count < 2:
                continue
            self._unshared_inputs.remove(topic)
            self.get_logger().warning(shared_input_warning(
                topic, count, self.get_publishers_info_by_topic(topic)))

    def _evict_idle(self) -> None:
        """Free the tracks of input topics silent for ``idle_timeout_s`` of wall time."""
        limit = time.monotonic() - self.config.idle_timeout_s
        for topic, last in list(self._last_input_s.items()):
            if last > limit:
                continue
            del self._last_input_s[topic]  # evicted once; the next message starts afresh
            if self.outputs.is_detection_topic(topic):
                count = self.tracker.evict_group(topic)
            else:
                count = self.tracker.evict_keys([topic])
            if count:
                self.get_logger().info(f'{topic} silent for {self.config.idle_timeout_s:g} s: '
                                       f'{count} track(s) evicted')

    def _totals(self) -> dict[str, int]:
        """Cumulative counters that diagnostics report per period."""
        inputs = self.inputs
        return {'frames': self._frames, 'observations': self._observations,
                'upstream': inputs.upstream, 'invalid': inputs.invalid, 'shed': inputs.shed}

    def diagnostics(self) -> tuple[bytes, list[tuple[str, str]]]:
        """``(level, [(key, value)])`` of the period since the last call (or start)."""
        return self._period.close(self._totals(), self.tracker, self.model_description)

    def _publish_diagnostics(self) -> None:
        level, values = self.diagnostics()
        report = diagnostic_array(
            self.get_fully_qualified_name(), level, values, self.get_clock().now().to_msg(),
            model_loaded=self.tracker.model is not None,
            model_description=self.model_description)
        for publisher in self._diagnostics_publishers:
            publisher.publish(report)

    def destroy_node(self) -> None:
        stats = self.tracker.stats
        _, values = self.diagnostics()
        summary = ', '.join(f'{k} {v}' for k, v in values if k != 'model')
        self.get_logger().info(
            f'{stats.observations} observations, {stats.predictions} predictions, '
            f'{stats.tracks_started} tracks, calls {dict(stats.calls)}, '
            f'model failures {stats.model_failures}, RViz outputs deferred by '
            f'rviz_max_load {self.rviz_deferred} (published {self.rviz_published}); inputs: '
            f'{self.inputs.summary()}; {self.publish_failures} outputs not published; '
            f'last period: {summary}')
        super().destroy_node()


def _spin(node: PredictorNode) -> None:
    # Everything loaded so far (torch, the model, rclpy) lives for the whole run: moving it
    # out of the collector's generations keeps full collections, which the many small
    # message objects trigger, from scanning it (tens of ms each otherwise).
    gc.freeze()
    if node.config.executor == 'events':
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
        executor.add_node(node)
        # spin() would block in C++ and never let Python's SIGINT handler run; short
        # spin_once calls hand control back to Python between events. A signal only ends the
        # loop (no KeyboardInterrupt inside a callback, which would be logged as FATAL).
        spin_until_stopped(node, executor)
    else:
        spin_until_stopped(node)  # as rclpy.spin(node) does, but a signal only ends the loop


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run uav_predict predictor`` (Jazzy idiom: docs/ARCHITECTURE.md)."""
    return run_node(PredictorNode, _spin, args, errors=(ConfigError,),
                    report=print_invalid_parameters(NODE_NAME))


if __name__ == '__main__':
    sys.exit(main())
