"""What the ``predictor`` node publishes for each prediction, and how it rations RViz output.

Per observation topic: one ``PointCloud2`` per prediction (``<topic>/prediction``) and,
switchable, its ``MarkerArray`` ellipses and ``nav_msgs/Path`` of the mean. Per detection topic:
one cloud of every track's forecast per input frame (``<topic>/predictions``) and one
MarkerArray (with the ended tracks' markers deleted). A prediction that fails to convert is
counted and logged (rate-limited), never raised: no output may end the node. RViz output is
drawn only while the :class:`~uav_predict.ros.rviz_budget.RvizBudget` has tokens left, so the
pictures never cost the predictions their latency. Layouts: :mod:`uav_predict.ros.conversions`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from uav_predict.errors import UavPredictError
from uav_predict.ros.conversions import prediction_batches_to_cloud, prediction_to_cloud
from uav_predict.ros.predictor_config import (
    PredictorNodeConfig,
    prediction_topics,
    track_prediction_topics,
)
from uav_predict.ros.rviz_budget import RvizBudget
from uav_predict.ros.rviz_conversions import (
    prediction_batches_to_markers,
    prediction_to_markers,
    prediction_to_path,
)
from uav_predict.tracker import PredictionBatch, TrackPrediction

#: The token bucket holds what this much wall time accrues at ``rviz_max_load`` (the longest
#: burst of RViz output after an idle spell: 30 ms of work at the default 0.15).
RVIZ_BURST_S = 0.2
#: Seconds between two log lines about outputs that could not be published.
FAILURE_LOG_PERIOD_S = 5.0
#: What a conversion to a message may raise on a prediction it cannot encode.
CONVERSION_ERRORS = (UavPredictError, ValueError, TypeError, OverflowError)


class PredictionOutputs:
    """The prediction publishers of every input topic of ``node``.

    Args:
        node: The node that owns the publishers (and logs the failures).
        config: The node's configuration; replace :attr:`config` when it changes.
    """

    def __init__(self, node: Node, config: PredictorNodeConfig) -> None:
        self._node = node
        self.config = config
        self._qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=config.depth,
                               reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
        #: Which predictions get RViz output (its counters: published, deferred).
        self.rviz = RvizBudget(config.rviz_max_load, RVIZ_BURST_S)
        #: Predictions that could not be published (e.g. an output that failed to convert).
        self.failures = 0
        self._by_topic: dict[str, tuple[Publisher, Publisher, Publisher]] = {}
        #: Per detection topic: (cloud, markers) publishers, and the ids drawn last time.
        self._by_detection_topic: dict[str, tuple[Publisher, Publisher]] = {}
        self._drawn: dict[str, np.ndarray] = {}

    def add_observation_topic(self, topic: str) -> None:
        """The cloud, markers and path publishers of one single-target input topic."""
        self.rviz.add_topic(topic)
        cloud, markers, path = prediction_topics(topic)
        self._by_topic[topic] = (
            self._node.create_publisher(PointCloud2, cloud, self._qos),
            self._node.create_publisher(MarkerArray, markers, self._qos),
            self._node.create_publisher(PathMsg, path, self._qos))

    def add_detection_topic(self, topic: str) -> None:
        """The cloud and markers publishers of one multi-target input topic."""
        cloud, markers = track_prediction_topics(topic)
        self._by_detection_topic[topic] = (
            self._node.create_publisher(PointCloud2, cloud, self._qos),
            self._node.create_publisher(MarkerArray, markers, self._qos))
        self.rviz.add_topic(topic)
        self._drawn[topic] = np.zeros(0, dtype=np.int64)

    def is_detection_topic(self, topic: str) -> bool:
        """Whether ``topic`` is a multi-target input topic."""
        return topic in self._by_detection_topic

    def _failed(self, what: str, exc: Exception, *, count: bool = True) -> None:
        self.failures += 1
        so_far = f' ({self.failures} so far)' if count else ''
        self._node.get_logger().error(f'{what} not published: {exc}{so_far}',
                                      throttle_duration_sec=FAILURE_LOG_PERIOD_S)

    # --- single-target topics --------------------------------------------------------------

    def publish_cloud(self, result: TrackPrediction) -> bool:
        """Publish one prediction's cloud; False if it could not be converted."""
        observation = result.observation
        cloud_pub = self._by_topic[observation.key][0]
        try:
            cloud = prediction_to_cloud(result.prediction, observation.stamp_ns,
                                        observation.frame_id, coast=result.coast,
                                        fallback=result.fallback)
        except CONVERSION_ERRORS as exc:
            self._failed(f'prediction for {observation.key}', exc)
            return False
        cloud_pub.publish(cloud)
        return True

    def publish_rviz_in_turn(self, indexed: Iterable[tuple[int, str, TrackPrediction]]) -> None:
        """The RViz output of a batch's ``(index, topic, prediction)``s that are due, while
        the budget lasts (a topic deferred is counted once per batch)."""
        config = self.config
        deferred: set[str] = set()
        for index, key, result in self.rviz.in_turn(indexed):
            if not self.rviz.is_due(key, index):  # a second prediction of a topic in one batch
                continue
            now = self.rviz.tokens_left(config.rviz_max_load)
            if now is None:
                self.rviz.deferred += key not in deferred  # once per topic and batch
                deferred.add(key)
                continue
            self._publish_rviz(result)
            self.rviz.spent(key, index, now, config.rviz_every_n)

    def _publish_rviz(self, result: TrackPrediction) -> None:
        observation = result.observation
        _, marker_pub, path_pub = self._by_topic[observation.key]
        try:
            self._publish_rviz_messages(result, marker_pub, path_pub)
        except CONVERSION_ERRORS as exc:
            self._failed(f'RViz output for {observation.key}', exc, count=False)

    def _publish_rviz_messages(self, result: TrackPrediction, marker_pub: Publisher,
                               path_pub: Publisher) -> None:
        observation = result.observation
        stamp, frame = observation.stamp_ns, observation.frame_id
        config = self.config
        if config.publish_markers:
            marker_pub.publish(prediction_to_markers(
                result.prediction, stamp, frame, namespace=observation.key,
                m_per_px=config.m_per_px, segments=config.ellipse_segments,
                lifetime_s=config.marker_lifetime_s, components=config.marker_components))
        if config.publish_path:
            path_pub.publish(prediction_to_path(result.prediction, stamp, frame,
                                                m_per_px=config.m_per_px))

    # --- multi-target topics ---------------------------------------------------------------

    def publish_frame_cloud(self, topic: str, batches: list[PredictionBatch], stamp: Time,
                            frame_id: str) -> bool:
        """Publish one frame's cloud of every track's forecast (the batches' labels are the
        target ids), coasting ones included; False if it failed."""
        by_id = [(b.labels, b.prediction, b.coast, b.fallback) for b in batches]
        try:
            cloud = prediction_batches_to_cloud(by_id, stamp, frame_id)
        except CONVERSION_ERRORS as exc:
            self._failed(f'predictions for {topic}', exc)
            return False
        self._by_detection_topic[topic][0].publish(cloud)
        return True

    def publish_track_markers(self, topic: str, batches: list[PredictionBatch],
                              stamp: Time, frame_id: str, index: int) -> None:
        """One frame's MarkerArray (deleting the tracks drawn last time and ended since), if
        the budget allows."""
        now = self.rviz.tokens_left(self.config.rviz_max_load)
        if now is None:
            self.rviz.deferred += 1
            return
        config = self.config
        drawn = (np.concatenate([b.labels for b in batches]) if batches
                 else np.zeros(0, dtype=np.int64))
        ended = np.setdiff1d(self._drawn[topic], drawn)
        try:
            self._by_detection_topic[topic][1].publish(prediction_batches_to_markers(
                [(b.labels, b.prediction) for b in batches], stamp,
                frame_id, topic=topic, ended=ended.tolist(), m_per_px=config.m_per_px,
                segments=config.ellipse_segments, lifetime_s=config.marker_lifetime_s,
                path=config.publish_path))
            self._drawn[topic] = drawn
        except CONVERSION_ERRORS as exc:
            self._failed(f'RViz output for {topic}', exc, count=False)
        self.rviz.spent(topic, index, now, config.rviz_every_n)
