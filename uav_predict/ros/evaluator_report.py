"""What the evaluator writes: the replay's metrics and the notes ``metrics.md`` ends with.

:func:`write_report` writes the same files as ``uav-predict evaluate`` (one folder, appearing
only when complete) and appends the replay notes to ``metrics.md``: the answers ignored, who
the predictions were scored from, the model the predictor reported, and what its own
self-scoring measured of itself (:func:`self_score_report`: its first ``/diagnostics`` after
the last prediction), and the model check's error, if any.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from rclpy.executors import SingleThreadedExecutor

from uav_common.files import atomic_directory
from uav_predict.bag_replay import ReplayScore, write_replay_report
from uav_predict.ros.evaluator_replay import spin_until

if TYPE_CHECKING:
    from uav_predict.ros.evaluator_node import EvaluatorNode


def write_report(node: EvaluatorNode, score: ReplayScore, label: str, model_error: str | None,
                 self_scores: list[str]) -> list[Path]:
    """Write the metrics of ``score`` (rows labelled ``label``) and the replay notes into
    ``output_dir``; the paths written."""
    from uav_predict.evaluation import EVALUATION_OUTPUT

    config = node.config
    out = Path(config.output_dir)
    with atomic_directory(out, EVALUATION_OUTPUT, overwrite=config.overwrite) as tmp:
        written = [out / p.name for p in write_replay_report(tmp, score, model=label,
                                                             bag=node.bag.path)]
        _append_notes(tmp / 'metrics.md', node, model_error, self_scores)
    return written


def self_score_report(node: EvaluatorNode, executor: SingleThreadedExecutor,
                      label: str) -> list[str]:
    """What the predictor's self-scoring measured of itself (logged, for metrics.md): its
    first ``/diagnostics`` after the last prediction, awaited up to ``timeout_s``."""
    watch, config = node.self_scores, node.config
    if watch is None:
        return []
    if not spin_until(executor, lambda: watch.current_after(node.last_answer_ns),
                       config.timeout_s):
        lines = [f'no self-scoring report: {config.predictor_node} published no /diagnostics '
                 f'after the last prediction within {config.timeout_s:g} s '
                 '(diagnostics_period_s 0, or a clock other than the wall clock)']
    else:
        lines = watch.lines(label, f"(from {config.predictor_node}'s /diagnostics after the "
                                'replay: every forecast it scored since it started)')
    for line in lines:
        node.get_logger().info(line)
    return lines


def _append_notes(path: Path, node: EvaluatorNode, model_error: str | None,
                  self_scores: list[str]) -> None:
    """Add what the replay ignored, the model check and the predictor's own score to
    metrics.md."""
    lines = ['', '## Replay notes', '', f'- {node.replay_summary or node.ignored_summary()}']
    if node.trust.trusted:
        lines.append('- predictions scored from: '
                     + ', '.join(sorted(set(node.trust.trusted.values())))
                     + ' (no other publisher seen on the topics read or replayed)')
    if node.reported_model is not None:
        lines.append(f'- the predictor reported: {node.reported_model["description"]}')
    lines += [f'- {line}' for line in self_scores]
    if model_error:
        lines.append(f'- error: {model_error}')
    text = path.read_text(encoding='utf-8').rstrip('\n') + '\n' + '\n'.join(lines) + '\n'
    path.write_text(text, encoding='utf-8')
