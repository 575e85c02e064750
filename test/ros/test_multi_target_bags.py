"""The bag-replay evaluator on multi-target bags (detection clouds), loopback DDS only.

Live metrics must equal offline ``uav-predict evaluate`` on the same annotations, as for the
per-topic form (test/ros/test_evaluator.py): first against a stand-in predictor in the test's
own context that answers both forms with the same forecasts (so the evaluator's side is
checked on its own), then end to end against the real predictor with ``detection_topics``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uav_common.bags import DETECTIONS_TOPIC
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.data.windows import cut_windows
from uav_predict.metrics import score_predictions

pytestmark = pytest.mark.ros

PYTHON = sys.executable
PROCESS_TIMEOUT_S = 90.0
SIGMA2_PX2 = 25.0
COLUMNS = ['fde_mean', 'fde_std', 'fde_median', 'ade_mean', 'nll_mean', 'coverage_1sigma',
           'coverage_2sigma', 'hdr_coverage_1sigma', 'hdr_coverage_2sigma']


def _annotations(folder: Path) -> Path:
    """Two sequences with lost frames, wiggly enough that the Kalman filter's figures are
    not trivial; whole pixels (exact in the clouds' float32 as in PointStamped's float64)."""
    rng = np.random.default_rng(3)
    folder.mkdir()
    for name, frames, absent in (('seq_a', 70, (9, 40)), ('seq_b', 55, ())):
        steps = rng.integers(-3, 4, size=(frames, 2)).cumsum(axis=0)
        lines = ['0,0,0,0' if i in absent else
                 f'{300 + 3 * i + steps[i, 0]},{200 + steps[i, 1]},10,8' for i in range(frames)]
        (folder / f'{name}.txt').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return folder


def _evaluator(bag: Path, out: Path, env: dict[str, str], *params: str
               ) -> subprocess.CompletedProcess[str]:
    argv = [PYTHON, '-m', 'uav_predict.ros.evaluator_node', '--ros-args', '-p', f'bag:={bag}',
            '-p', f'output_dir:={out}', '-p', 'model:=kalman_cv']
    for param in params:
        argv += ['-p', param]
    return subprocess.run(argv, env=env, capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT_S)


def _csv(path: Path) -> list[dict[str, str]]:
    header, *lines = path.read_text(encoding='utf-8').splitlines()
    return [dict(zip(header.split(','), line.split(','), strict=True)) for line in lines]


def _assert_rows_equal(live: list[dict[str, str]], rows: list) -> None:
    assert len(live) == len(rows) > 0
    for got, want in zip(live, rows, strict=True):
        assert (got['model'], got['subset'], int(got['horizon']), int(got['windows'])) == (
            want.model, want.subset, want.horizon, want.windows)
        for column in COLUMNS:  # the PointCloud2 carries float32
            assert float(got[column]) == pytest.approx(getattr(want, column), rel=1e-4,
                                                       abs=1e-4), column


def _forecast(uv: np.ndarray) -> object:
    """The stand-in's answer: a fixed Gaussian at the last point, for all 12 steps."""
    from uav_predict.predictors.base import Prediction

    return Prediction(np.tile(uv, (1, 12, 1, 1)),
                      np.tile(np.eye(2) * SIGMA2_PX2, (1, 12, 1, 1, 1)), np.ones((1, 12, 1)))


def _stand_in(harness: object) -> None:
    """A predictor in the test's context, node ``stand_in``: both forms, one answer per
    finite observation / per detection cloud (empty when no target is seen)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_predict.ros.conversions import (
        cloud_to_detections,
        prediction_to_cloud,
        track_predictions_to_cloud,
    )

    node = harness.node('stand_in')  # type: ignore[attr-defined]
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    single = node.create_publisher(PointCloud2, '/uav/observation/prediction', qos)
    multi = node.create_publisher(PointCloud2, f'{DETECTIONS_TOPIC}/predictions', qos)

    def on_point(msg: PointStamped) -> None:
        if np.isfinite([msg.point.x, msg.point.y]).all():
            single.publish(prediction_to_cloud(_forecast(np.array([msg.point.x, msg.point.y])),
                                               msg.header.stamp, msg.header.frame_id))

    def on_cloud(msg: PointCloud2) -> None:
        frame = cloud_to_detections(msg)
        seen = np.isfinite(frame.uv_px).all(axis=1)
        multi.publish(track_predictions_to_cloud(
            frame.ids[seen].tolist(), [_forecast(uv) for uv in frame.uv_px[seen]],
            msg.header.stamp, msg.header.frame_id))

    node.create_subscription(PointStamped, '/uav/observation', on_point, qos)
    node.create_subscription(PointCloud2, DETECTIONS_TOPIC, on_cloud, qos)


@pytest.mark.slow
def test_multi_target_replay_scores_like_the_per_topic_one(
        tmp_path: Path, dds_env: dict[str, str], ros_context: object) -> None:
    from uav_predict.data.annotations import read_annotations

    ann = _annotations(tmp_path / 'ann')
    convert(ann, tmp_path / 'single', ConvertConfig())
    convert(ann, tmp_path / 'multi', ConvertConfig(multi_target=True))
    _stand_in(ros_context)
    results = {form: _evaluator(tmp_path / form, tmp_path / f'live_{form}', dds_env,
                                'predictor_node:=/stand_in', 'timeout_s:=2.0')
               for form in ('single', 'multi')}
    for form, result in results.items():
        assert result.returncode == 0, (form, result.stdout + result.stderr)
    assert f'on {DETECTIONS_TOPIC}' in results['multi'].stderr + results['multi'].stdout
    live = {form: _csv(tmp_path / f'live_{form}' / 'metrics.csv') for form in results}
    assert live['multi'] == live['single']
    assert _csv(tmp_path / 'live_multi' / 'missing.csv') == []
    assert ((tmp_path / 'live_multi' / 'calibration.csv').read_text(encoding='utf-8')
            == (tmp_path / 'live_single' / 'calibration.csv').read_text(encoding='utf-8'))
    # offline: the same forecasts over the same windows
    windows = cut_windows(read_annotations(ann))
    last = windows.observed_px[:, -1]  # [W, 2] px
    from uav_predict.predictors.base import Prediction

    W = len(last)
    offline = Prediction(np.tile(last[:, None, None], (1, 12, 1, 1)),
                         np.tile(np.eye(2) * SIGMA2_PX2, (W, 12, 1, 1, 1)), np.ones((W, 12, 1)))
    _assert_rows_equal(live['multi'], score_predictions(
        'kalman_cv', offline, windows.future_px, windows.clean, keys=windows.keys()))


def test_live_multi_target_metrics_equal_offline(tmp_path: Path,
                                                 dds_env: dict[str, str]) -> None:
    """End to end: the real predictor reads the detection clouds (``detection_topics``) and
    answers on ``<topic>/predictions``; its Kalman filter's live metrics equal offline.
    Without the predictor's multi-target input nobody subscribes and the run fails."""
    from uav_predict.data.annotations import read_annotations
    from uav_predict.predictors.fallback import FallbackPredictor

    ann = _annotations(tmp_path / 'ann')
    bag = tmp_path / 'multi'
    convert(ann, bag, ConvertConfig(multi_target=True))
    predictor = subprocess.Popen(
        [PYTHON, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
         '-p', 'use_model:=false', '-p', 'publish_markers:=false', '-p', 'publish_path:=false',
         '-p', 'tracker.self_scoring:=false', '-p', f"detection_topics:=['{DETECTIONS_TOPIC}']"],
        env=dds_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = tmp_path / 'live'
    try:
        evaluator = _evaluator(bag, out, dds_env, 'startup_timeout_s:=30.0')
    finally:
        if predictor.poll() is None:
            predictor.send_signal(signal.SIGINT)
        log, _ = predictor.communicate(timeout=PROCESS_TIMEOUT_S)
    assert evaluator.returncode == 0, evaluator.stdout + evaluator.stderr + log
    assert predictor.returncode == 0 and 'Traceback' not in log, log
    assert _csv(out / 'missing.csv') == []
    sequences = read_annotations(ann)
    windows = cut_windows(sequences)
    prediction = FallbackPredictor(None, horizon=12).fallback.predict(windows.observed_px,
                                                                      windows.frames())
    _assert_rows_equal(_csv(out / 'metrics.csv'), score_predictions(
        'kalman_cv', prediction, windows.future_px, windows.clean, keys=windows.keys()))
