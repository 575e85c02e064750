"""What a predictor's self-scoring measured of itself, read from its diagnostics, for the
live evaluator's ``metrics.md`` (the same lines ``uav-predict evaluate`` writes offline).

The predictor reports, per camera, ``self-scoring <camera>`` values in its periodic
DiagnosticArray (:mod:`uav_predict.ros.predictor_diagnostics`), on ``/diagnostics`` and on its
own ``<predictor>/diagnostics``; the reader takes the latter, which only the predictor
publishes. After a replay the evaluator
waits for one that was published after the last prediction it received: its header stamp
(the predictor clock's now) at or after the evaluator's wall-clock time of that prediction,
so it holds every forecast whose truth the replay sent. Matched by the status name
``predictor: <node name>`` and its ``hardware_id``, the predictor's fully qualified name (so
``/cam1/predictor`` is not taken for ``/cam2/predictor``). With a
:class:`~uav_predict.ros.graph_trust.GraphTrust`, a report is taken only when it can have
come from that predictor alone.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from uav_common.ros.messages import stamp_to_ns
from uav_predict.ros.graph_trust import GraphTrust
from uav_predict.ros.predictor_diagnostics import MAX_CAMERA_SCORES, SELF_SCORE_KEY, status_name
from uav_predict.ros.predictor_node import OWN_DIAGNOSTICS_TOPIC
from uav_predict.self_scoring.report import self_score_line

#: Longest camera name or summary copied (characters); a summary is about 250.
MAX_TEXT = 1000


class SelfScoringReader:
    """Keeps the latest ``/diagnostics`` status of the predictor ``predictor_node`` (a fully
    qualified node name) that ``node`` hears.

    Attributes:
        reports: Diagnostics of that predictor received so far.
        stamp_ns: Header stamp of the latest one (None before any).
        values: Its ``(camera, summary)`` self-scoring reports.
    """

    def __init__(self, node: Node, predictor_node: str, trust: GraphTrust | None = None
                 ) -> None:
        self.status_name = status_name(predictor_node)
        self.hardware_id = predictor_node
        self.reports = 0
        self.stamp_ns: int | None = None
        self.values: list[tuple[str, str]] = []
        self._trust = trust
        #: The predictor's own diagnostics topic.
        self.topic = predictor_node.rstrip('/') + '/' + OWN_DIAGNOSTICS_TOPIC.removeprefix('~/')
        # a two-argument callback gets the message info (rclpy inspects the signature), which
        # create_subscription's one-argument annotation does not admit
        subscription = node.create_subscription(
            DiagnosticArray, self.topic, self._on_diagnostics,  # type: ignore[arg-type]
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE))
        if trust is not None:
            trust.watch_output(self.topic, subscription)

    def _on_diagnostics(self, msg: DiagnosticArray, info: dict[str, Any]) -> None:
        if self._trust is not None and not self._trust.message(self.topic, info):
            return
        for status in msg.status:
            if status.name != self.status_name or status.hardware_id != self.hardware_id:
                continue
            self.reports += 1
            self.stamp_ns = stamp_to_ns(msg.header.stamp)
            reports = [(kv.key.removeprefix(SELF_SCORE_KEY), kv.value) for kv in status.values
                       if kv.key.startswith(SELF_SCORE_KEY)][:MAX_CAMERA_SCORES]
            # one line each in metrics.md, bounded (anyone can publish on /diagnostics)
            self.values = [(' '.join(camera.split())[:MAX_TEXT],
                            ' '.join(summary.split())[:MAX_TEXT]) for camera, summary in reports]

    def current_after(self, wall_ns: int) -> bool:
        """True once a report published at or after ``wall_ns`` (wall clock) was received."""
        return self.stamp_ns is not None and self.stamp_ns >= wall_ns

    def lines(self, model: str, scope: str) -> list[str]:
        """The report as ``metrics.md`` lines: one per camera, then ``scope`` (whose forecasts
        they cover); none if the predictor reported no self-scoring."""
        if not self.values:
            return []
        return [*(self_score_line(model, camera, summary) for camera, summary in self.values),
                scope]
