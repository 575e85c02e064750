"""The predictor node's ``/diagnostics`` report: what one period of inputs, tracks and
latencies adds up to, and the ``diagnostic_msgs/DiagnosticArray`` that carries it.

:class:`DiagnosticsPeriod` holds the period's latency samples and the cumulative counters at
its start; :meth:`DiagnosticsPeriod.close` turns the counters now into the period's key/value
list (rates, drops by kind, latency percentiles, tracks, predictions by source, and
self-scoring's own score of its busiest cameras: :func:`camera_score_values`) and starts
the next period. The node publishes it every ``diagnostics_period_s`` and logs the last one
at shutdown; :func:`shared_input_warning` is its one warning about the graph.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.topic_endpoint_info import TopicEndpointInfo

from uav_predict.tracker import Tracker

#: Latencies kept per period (a sample per answered input; older ones dropped).
MAX_LATENCY_SAMPLES = 100_000
#: Cameras whose self-scoring is reported (those with the most scored forecasts).
MAX_CAMERA_SCORES = 4
#: The key prefix of a camera's self-scoring report (``self-scoring <camera>``).
SELF_SCORE_KEY = 'self-scoring '
#: The cumulative counters a period reports the change of.
DROP_KINDS = ('upstream', 'invalid', 'shed')
COUNTERS = ('frames', 'observations', *DROP_KINDS)


def shared_input_warning(topic: str, count: int,
                         publishers: Iterable[TopicEndpointInfo]) -> str:
    """The warning about an input topic with ``count`` (> 1) ``publishers``: their streams
    merge into the same tracks."""
    names = sorted({f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                    for info in publishers})
    return (f'{topic} has {count} publishers ({", ".join(names)}): an input topic carries '
            'one stream (one target, or the frames of one camera), so theirs are merged '
            'into the same tracks; give each sender its own topic (warned once per topic)')


def percentile_ms(samples: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of latencies in seconds, as milliseconds (NaN if none)."""
    return float(np.percentile(samples, q)) * 1e3 if len(samples) else math.nan


class DiagnosticsPeriod:
    """One diagnostics period: started with the cumulative ``totals`` (see :data:`COUNTERS`)."""

    def __init__(self, totals: Mapping[str, int]) -> None:
        self._start_s = time.monotonic()
        self._totals = dict(totals)
        self.latencies: deque[float] = deque(maxlen=MAX_LATENCY_SAMPLES)  # s

    def close(self, totals: Mapping[str, int], tracker: Tracker,
              model_description: str) -> tuple[bytes, list[tuple[str, str]]]:
        """``(level, [(key, value)])`` of the period up to now; a new period starts."""
        now = time.monotonic()
        seconds = max(now - self._start_s, 1e-9)
        delta = {name: totals[name] - self._totals[name] for name in COUNTERS}
        latencies = list(self.latencies)
        self.latencies.clear()
        self._start_s, self._totals = now, dict(totals)
        stats = tracker.stats
        drops = sum(delta[kind] for kind in DROP_KINDS)
        ended = sum(stats.tracks_ended.values()) - stats.tracks_evicted
        by_source = Counter(stats.predictions_by_source)
        model = tracker.model
        values = [
            ('live tracks', str(tracker.live_count)),
            ('tracks started', str(stats.tracks_started)),
            ('tracks ended', str(ended)),
            ('tracks evicted', str(stats.tracks_evicted)),
            ('tracks refused', str(stats.refused_tracks)),
            ('input frames/s', f'{delta["frames"] / seconds:.1f}'),
            ('input observations/s', f'{delta["observations"] / seconds:.1f}'),
            ('dropped', str(drops)),
            *((f'dropped {kind.replace("_", " ")}', str(delta[kind])) for kind in DROP_KINDS),
            ('latency p50 ms', f'{percentile_ms(latencies, 50):.3f}'),
            ('latency p99 ms', f'{percentile_ms(latencies, 99):.3f}'),
            ('latency samples', str(len(latencies))),
            ('predictions model', str(by_source[model.name] if model is not None else 0)),
            ('predictions fallback', str(by_source[tracker.fallback.name])),
            ('predictions coasting', str(tracker.stats.coasted)),
            ('model', model_description),
            ('period s', f'{seconds:.3f}'),
            *camera_score_values(tracker),
        ]
        level = DiagnosticStatus.WARN if drops or model is None else DiagnosticStatus.OK
        return level, values


def camera_score_values(tracker: Tracker) -> list[tuple[str, str]]:
    """``('self-scoring <camera>', summary)`` of the :data:`MAX_CAMERA_SCORES` cameras with
    the most scored forecasts (none while self-scoring is off or nothing has been scored)."""
    scores = [s for s in tracker.camera_scores() if s.forecasts > 0]
    scores.sort(key=lambda s: -s.forecasts)
    return [(SELF_SCORE_KEY + s.camera, s.summary()) for s in scores[:MAX_CAMERA_SCORES]]


def status_name(node: str) -> str:
    """The status name of the predictor ``node`` (fully qualified): ``predictor: <name>``."""
    return f'predictor: {node.rsplit("/", 1)[-1]}'


def diagnostic_array(node: str, level: bytes, values: Sequence[tuple[str, str]],
                     stamp: Time, *, model_loaded: bool, model_description: str
                     ) -> DiagnosticArray:
    """The DiagnosticArray of one period: one status named ``predictor: <node name>``, its
    ``hardware_id`` the fully qualified name ``node`` (which tells predictors of one name in
    different namespaces apart)."""
    status = DiagnosticStatus()
    status.level = level
    status.name = status_name(node)
    status.hardware_id = node
    if not model_loaded:
        status.message = f'no model: {model_description}'
    else:
        status.message = 'inputs dropped' if level != DiagnosticStatus.OK else 'ok'
    status.values = [KeyValue(key=k, value=v) for k, v in values]
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [status]
    return array
