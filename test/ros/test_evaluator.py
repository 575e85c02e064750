"""Tests of the evaluator node: a real predictor process, real bags, loopback DDS only.

Every process gets the loopback environment of the ``dds_env`` fixture (test/ros/conftest.py).
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uav_common.bags import observation_cdr
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.data.windows import cut_windows
from uav_predict.metrics import score_predictions
from uav_predict.predictors.fallback import FallbackPredictor
from uav_predict.self_scoring.report import self_score_line

pytestmark = pytest.mark.ros

PYTHON = sys.executable
#: Upper bound on any one process in these tests: a hang fails the test instead of the run.
PROCESS_TIMEOUT_S = 90.0
NUMBER = r'-?\d+(?:\.\d+)?'


def _predictor(env: dict[str, str], model_dir: Path | None = None,
               *params: str, namespace: str | None = None) -> subprocess.Popen[str]:
    model = ['-p', f'model_dir:={model_dir}'] if model_dir else ['-p', 'use_model:=false']
    remap = ['-r', f'__ns:={namespace}'] if namespace else []
    return subprocess.Popen(
        [PYTHON, '-m', 'uav_predict.ros.predictor_node', '--ros-args', *remap, *model,
         '-p', 'publish_markers:=false', '-p', 'publish_path:=false',
         *[word for param in params for word in ('-p', param)]],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _evaluator_argv(bag: Path, out: Path, *params: str) -> list[str]:
    argv = [PYTHON, '-m', 'uav_predict.ros.evaluator_node', '--ros-args',
            '-p', f'bag:={bag}', '-p', f'output_dir:={out}', '-p', 'model:=kalman_cv']
    for param in params:
        argv += ['-p', param]
    return argv


def _stop(process: subprocess.Popen[str]) -> tuple[int, str]:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    out, _ = process.communicate(timeout=PROCESS_TIMEOUT_S)
    return process.returncode, out


def _csv(path: Path) -> list[dict[str, str]]:
    header, *lines = path.read_text(encoding='utf-8').splitlines()
    return [dict(zip(header.split(','), line.split(','), strict=True)) for line in lines]


@pytest.fixture
def real_sequences(shared_data: Path, tmp_path: Path) -> Path:
    """Two real Anti-UAV410 val sequences cut to 160 frames (keeps the replay short)."""
    folder = tmp_path / 'ann'
    folder.mkdir()
    for path in sorted((shared_data / 'anti_uav410' / 'val').glob('*.txt'))[:2]:
        lines = path.read_text(encoding='utf-8').splitlines()[:160]
        (folder / path.name).write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return folder


def _small_model(folder: Path, *, position_input: bool) -> Path:
    """A small, untrained LSTM-MDN; with ``position_input`` it needs the bag's camera info."""
    import torch

    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig

    torch.manual_seed(0)
    folder.mkdir()
    model = MdnLstm(ModelConfig(embedding_size=8, hidden_size=8, head_size=8, components=2,
                                position_input=position_input))
    with torch.no_grad():  # make the network (and the image position) matter
        model.head[-1].weight.mul_(300.0)
        if position_input:
            model.embedding[0].weight[:, 4:].mul_(50.0)
    save_checkpoint(folder / 'model.pt', model)
    return folder


@pytest.mark.data
@pytest.mark.parametrize('model', ['kalman_cv', 'rnn_mdn_position', 'rnn_mdn_self_scored'])
def test_live_metrics_equal_offline(real_sequences: Path, tmp_path: Path,
                                    dds_env: dict[str, str], model: str) -> None:
    """Live metrics equal offline ones: the node's Kalman filter; a model that reads the
    image position from the camera info the evaluator republishes from the bag (as it is,
    self-scoring off); and a model self-scored against the filter, as the node runs it by
    default (offline, the same tracks are replayed frame by frame in the same order), full
    mixtures answered (``tracker.answer_components`` 0, the default). (Reduced answers are
    not compared here: which pair Runnalls' merge takes can flip between near-equal costs on
    the float32 noise of a batch of one against a batch of many, and with it a window at the
    edge of a calibration bin; test_tracker_answers.py checks the reduction itself.)"""
    bag = tmp_path / 'bag'
    convert(real_sequences, bag, ConvertConfig())
    out = tmp_path / 'live'
    model_dir = (None if model == 'kalman_cv' else
                 _small_model(tmp_path / 'model', position_input=model == 'rnn_mdn_position'))
    self_scored = model == 'rnn_mdn_self_scored'
    name = 'rnn_mdn' if model_dir else 'kalman_cv'
    answer = ['tracker.answer_components:=0'] if self_scored else []  # (the default)
    predictor = _predictor(dds_env, model_dir,
                           f'tracker.self_scoring:={"true" if self_scored else "false"}',
                           *answer)
    try:
        evaluator = subprocess.run(_evaluator_argv(bag, out, f'model:={name}'), env=dds_env,
                                   capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    finally:
        code, log = _stop(predictor)
    assert evaluator.returncode == 0, evaluator.stderr
    assert code == 0 and 'Traceback' not in log, log
    live = _csv(out / 'metrics.csv')
    assert _csv(out / 'missing.csv') == []

    # offline: the same windows through the same predictor
    from uav_predict.data.annotations import read_annotations
    from uav_predict.predictors.rnn_mdn import load_predictor

    sequences = read_annotations(real_sequences)
    windows = cut_windows(sequences)
    offline = (load_predictor(model_dir) if model_dir
               else FallbackPredictor(None, horizon=12).fallback)
    if self_scored:  # the node self-scores its model against the filter, in track order
        from uav_predict.self_scoring.offline import SelfScoredModel

        kalman = FallbackPredictor(None, horizon=offline.horizon).fallback
        self_scored_model = SelfScoredModel(offline, kalman, answer_components=0)
        scoring = self_scored_model.new_scoring()
        prediction = self_scored_model.predict_windows(sequences, windows, scoring).prediction
        own = [self_score_line(name, score.camera, score.summary())
               for score in scoring.camera_scores()]
        raw = score_predictions(name, offline.predict(windows.observed_px), windows.future_px,
                                windows.clean)
        gated = score_predictions(name, prediction, windows.future_px, windows.clean)
        assert max(abs(r.fde_mean - g.fde_mean) for r, g in zip(raw, gated, strict=True)) > 0.1
    else:
        prediction = offline.predict(windows.observed_px, windows.frames())
    rows = score_predictions(name, prediction, windows.future_px, windows.clean,
                             keys=windows.keys())
    if model == 'rnn_mdn_position':
        assert "image frame of 'camera_optical_frame': centre (320, 256) px" in log, log
        # Equal live and offline figures prove that the model answered with the bag's image
        # frame: the fallback's figures, and the model's in another frame, differ.
        from uav_predict.predictors.base import ImageFrames

        frames = windows.frames()
        shifted = ImageFrames(frames.centre_px + 100.0, frames.width_px)
        for other in (FallbackPredictor(None, horizon=12).fallback.predict(windows.observed_px),
                      offline.predict(windows.observed_px, shifted)):
            other_rows = score_predictions(name, other, windows.future_px, windows.clean)
            assert max(abs(o.fde_mean - r.fde_mean) for o, r in zip(other_rows, rows,
                                                                    strict=True)) > 0.1
    assert len(live) == len(rows) > 0
    for got, want in zip(live, rows, strict=True):
        assert (got['model'], got['subset'], int(got['horizon']), int(got['windows'])) == (
            want.model, want.subset, want.horizon, want.windows)
        # the HDR columns too: a mixture's Monte-Carlo samples are keyed by window, so the
        # live subset in stamp order draws the same ones
        columns = ['fde_mean', 'fde_std', 'fde_median', 'ade_mean', 'nll_mean',
                   'coverage_1sigma', 'coverage_2sigma', 'hdr_coverage_1sigma',
                   'hdr_coverage_2sigma']
        for column in columns:
            # the PointCloud2 carries float32: equal up to single precision
            assert float(got[column]) == pytest.approx(getattr(want, column), rel=1e-4,
                                                       abs=1e-4), column
    report = (out / 'metrics.md').read_text(encoding='utf-8')
    assert f'# Live evaluation: {name}' in report
    # The predictor's own score, from its /diagnostics after the replay, is what the offline
    # replay measures of itself (numbers to the last printed digit: float32 clouds aside, the
    # predictor's forecasts equal the offline ones to about 1e-9)
    live_own = [line.removeprefix('- ') for line in report.splitlines()
                if 'scored itself online' in line]
    if not self_scored:  # the filter, or a model without self-scoring: nothing to report
        assert live_own == [] and 'self-scoring report' not in report
    else:
        assert len(own) == 1 and 'camera_optical_frame' in own[0], own
        assert len(live_own) == 1, report
        assert re.sub(NUMBER, '#', live_own[0]) == re.sub(NUMBER, '#', own[0])
        assert [float(x) for x in re.findall(NUMBER, live_own[0])] == pytest.approx(
            [float(x) for x in re.findall(NUMBER, own[0])], abs=0.011)
        assert "/predictor's /diagnostics after the replay" in report
    # The calibration curves too, value by value (the mixture's as well: keyed samples).
    curve: list = []
    score_predictions(name, prediction, windows.future_px, windows.clean, calibration=curve,
                      keys=windows.keys())
    live_curve = _csv(out / 'calibration.csv')
    assert len(live_curve) == len(curve) > 0
    for got, want in zip(live_curve, curve, strict=True):
        assert float(got['coverage']) == pytest.approx(want.coverage, abs=1e-4)


@pytest.mark.data
@pytest.mark.parametrize('multi_target', [False, True])
def test_live_metrics_under_misses_equal_uav_predict_evaluate(
        real_sequences: Path, tmp_path: Path, dds_env: dict[str, str],
        multi_target: bool) -> None:
    """A bag written with missed detections (NaN observations, or ids absent from their
    clouds) replays into the self-scored model with coasting tracks; the live metrics,
    model_share included, equal ``uav-predict evaluate --misses`` on the annotations."""
    from uav_common.bags import DETECTIONS_TOPIC
    from uav_predict.data.annotations import read_annotations
    from uav_predict.data.misses import Misses
    from uav_predict.evaluation import evaluate_predictors
    from uav_predict.predictors.rnn_mdn import load_predictor
    from uav_predict.self_scoring.offline import SelfScoredModel

    misses = Misses(0.25, 3.0, seed=7)
    bag = tmp_path / 'bag'
    convert(real_sequences, bag, ConvertConfig(multi_target=multi_target, misses=misses))
    model_dir = _small_model(tmp_path / 'model', position_input=False)
    extra = [f"detection_topics:=['{DETECTIONS_TOPIC}']", 'observation_topics:=[]'] \
        if multi_target else []
    predictor = _predictor(dds_env, model_dir, *extra)
    out = tmp_path / 'live'
    try:
        evaluator = subprocess.run(_evaluator_argv(bag, out, 'model:=rnn_mdn'), env=dds_env,
                                   capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    finally:
        code, log = _stop(predictor)
    assert evaluator.returncode == 0, evaluator.stderr
    assert code == 0 and 'Traceback' not in log, log
    assert _csv(out / 'missing.csv') == []
    live = _csv(out / 'metrics.csv')
    sequences = read_annotations(real_sequences)
    windows = cut_windows(sequences)
    model = load_predictor(model_dir)
    kalman = FallbackPredictor(None, horizon=model.horizon).fallback
    rows = evaluate_predictors([SelfScoredModel(model, kalman)], windows, tracks=sequences,
                               misses=misses)
    assert len(live) == len(rows) > 0
    for got, want in zip(live, rows, strict=True):
        assert (got['model'], got['subset'], int(got['windows'])) == (
            want.model, want.subset, want.windows)
        for column in ('fde_mean', 'ade_mean', 'nll_mean', 'hdr_coverage_2sigma',
                       'model_share'):
            assert float(got[column]) == pytest.approx(getattr(want, column), rel=1e-4,
                                                       abs=1e-4), column
    assert 0.9 <= rows[0].model_share <= 1.0
    # the windows whose last frame was missed were scored on coasting forecasts
    hidden = sum(len(misses.hidden(s.name, np.isfinite(s.centers_px).all(axis=1))
                     .nonzero()[0]) for s in sequences)
    assert hidden > 0


def _synthetic_bag(tmp_path: Path, frames: int) -> Path:
    lines = [f'{100 + 2 * i},{200 + (i % 7)},10,8' for i in range(frames)]
    source = tmp_path / 'synthetic_seq.txt'
    source.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    bag = tmp_path / 'bag'
    convert(source, bag, ConvertConfig())
    return bag


def test_failures_end_with_a_clear_error(tmp_path: Path, dds_env: dict[str, str]) -> None:
    """No predictor: an error after the bounded waits, no metrics. A bag without the topic:
    an error naming it. (Both processes run at once to keep the test short.)"""
    bag = _synthetic_bag(tmp_path, 40)
    lonely = subprocess.Popen(
        _evaluator_argv(bag, tmp_path / 'lonely', 'startup_timeout_s:=1.0', 'timeout_s:=1.0'),
        env=dds_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wrong_topic = subprocess.Popen(
        _evaluator_argv(bag, tmp_path / 'wrong', 'topic:=/other/topic'),
        env=dds_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lonely_log, _ = lonely.communicate(timeout=PROCESS_TIMEOUT_S)
    wrong_log, _ = wrong_topic.communicate(timeout=PROCESS_TIMEOUT_S)
    assert lonely.returncode == 1, lonely_log
    assert 'predictor not connected' in lonely_log
    assert 'none of the' in lonely_log and 'received a prediction' in lonely_log
    assert not (tmp_path / 'lonely' / 'metrics.csv').exists()  # never metrics over 0 windows
    assert wrong_topic.returncode == 2, wrong_log
    assert str(bag) in wrong_log and '/other/topic' in wrong_log
    assert 'Traceback' not in lonely_log + wrong_log


def test_a_predictor_without_diagnostics_gets_a_note_not_a_report(
        tmp_path: Path, dds_env: dict[str, str]) -> None:
    """With the predictor's /diagnostics off there is nothing to copy: metrics.md says so in
    one line after the bounded wait, and the run still succeeds."""
    bag = _synthetic_bag(tmp_path, 40)
    predictor = _predictor(dds_env, None, 'diagnostics_period_s:=0.0')
    try:
        evaluator = subprocess.run(_evaluator_argv(bag, tmp_path / 'out', 'timeout_s:=1.0'),
                                   env=dds_env, capture_output=True, text=True,
                                   timeout=PROCESS_TIMEOUT_S)
    finally:
        code, log = _stop(predictor)
    assert evaluator.returncode == 0 and code == 0, evaluator.stderr + log
    report = (tmp_path / 'out' / 'metrics.md').read_text(encoding='utf-8')
    assert ('- no self-scoring report: /predictor published no /diagnostics after the last '
            'prediction within 1 s') in report
    assert 'scored itself online' not in report


def test_a_namespaced_predictor_reports_to_its_evaluator_only(
        tmp_path: Path, dds_env: dict[str, str]) -> None:
    """Two self-scoring predictors named ``predictor``, in /cam1 and /cam2: the evaluator
    of /cam1/predictor scores its predictions and copies its report, not the namesake's (it
    has forecast nothing and reports 20 times as often: its report, if taken, would have no
    camera line)."""
    bag = _synthetic_bag(tmp_path, 60)
    model_dir = _small_model(tmp_path / 'model', position_input=False)
    ours = _predictor(dds_env, model_dir, namespace='/cam1')
    namesake = _predictor(dds_env, model_dir, 'observation_topics:=[/elsewhere]',
                          'diagnostics_period_s:=0.05', namespace='/cam2')  # reports often
    try:
        evaluator = subprocess.run(
            _evaluator_argv(bag, tmp_path / 'out', 'model:=rnn_mdn',
                            'predictor_node:=/cam1/predictor'),
            env=dds_env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    finally:
        code, log = _stop(ours)
        other_code, other_log = _stop(namesake)
    assert evaluator.returncode == 0 and code == 0 and other_code == 0, (
        evaluator.stderr + log + other_log)
    report = (tmp_path / 'out' / 'metrics.md').read_text(encoding='utf-8')
    own = [line for line in report.splitlines() if 'scored itself online' in line]
    assert len(own) == 1 and 'camera_optical_frame' in own[0], report
    assert "(from /cam1/predictor's /diagnostics after the replay" in report


def test_predictor_dying_mid_replay_is_reported(tmp_path: Path,
                                                dds_env: dict[str, str]) -> None:
    bag = _synthetic_bag(tmp_path, 150)  # 6 s at 25 fps, replayed at twice the bag's speed
    out = tmp_path / 'live'
    predictor = _predictor(dds_env)
    evaluator = subprocess.Popen(_evaluator_argv(bag, out, 'rate:=2.0', 'timeout_s:=1.0'),
                                 env=dds_env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True)
    try:
        assert evaluator.stdout is not None
        seen = []
        for line in evaluator.stdout:
            seen.append(line)
            if 'replaying' in line:
                break
        # let some predictions through, then kill the predictor without a goodbye
        time.sleep(1.0)  # not a timing assertion: only lets part of the replay through
        predictor.kill()
        rest, _ = evaluator.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        _stop(predictor)
        if evaluator.poll() is None:
            evaluator.kill()
    log = ''.join(seen) + rest
    assert evaluator.returncode == 0, log
    missing = _csv(out / 'missing.csv')
    rows = _csv(out / 'metrics.csv')
    assert missing, log
    assert rows, log
    total = len(cut_windows([np.array([[100 + 2 * i, 200 + (i % 7)] for i in range(150)],
                                      dtype=float) + np.array([5.0, 4.0])]))
    predicted = int(rows[0]['windows'])
    assert predicted + len(missing) == total
    assert 'got no prediction' in log
    assert 'Traceback' not in log


def test_recorded_bytes_are_what_rclpy_serialises() -> None:
    """The replay publishes rosbags' CDR unchanged: it must equal rclpy's own encoding."""
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message, serialize_message

    data = observation_cdr(1_600_000_000_123_456_789, np.array([12.5, float('nan')]), 'cam')
    msg = deserialize_message(data, PointStamped)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_600_000_000, 123_456_789)
    assert msg.header.frame_id == 'cam' and msg.point.x == 12.5 and np.isnan(msg.point.y)
    assert serialize_message(msg) == data


def _answer_all_but(harness: object, skip: set[int]) -> object:
    """A stand-in predictor in the test's own rclpy context: it answers every finite
    observation with a fixed Gaussian at the last point, except those stamped in ``skip``."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_predict.predictors.base import Prediction
    from uav_predict.ros.conversions import prediction_to_cloud

    node = harness.node('answer_all_but')  # type: ignore[attr-defined]
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    publisher = node.create_publisher(PointCloud2, '/uav/observation/prediction', qos)

    def answer(msg: PointStamped) -> None:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if not np.isfinite([msg.point.x, msg.point.y]).all() or stamp_ns in skip:
            return
        mean = np.tile([msg.point.x, msg.point.y], (1, 12, 1, 1))
        prediction = Prediction(mean, np.tile(np.eye(2) * 25.0, (1, 12, 1, 1, 1)),
                                np.ones((1, 12, 1)))
        publisher.publish(prediction_to_cloud(prediction, stamp_ns, msg.header.frame_id))

    node.create_subscription(PointStamped, '/uav/observation', answer, qos)
    return node


def test_missing_count_agrees_with_missing_csv(tmp_path: Path, dds_env: dict[str, str],
                                               ros_context: object) -> None:
    """Observations without a prediction cost a window only if they end its observed part:
    the warning counts both, and missing.csv lists exactly the windows it names. The run
    also replaces (overwrite:=true) an earlier evaluation in output_dir, stale example too."""
    from uav_common.bag_reader import read_observation_bag
    from uav_predict.bag_replay import replayed_sequences

    bag = _synthetic_bag(tmp_path, 40)  # windows start at 0, 5, .., 20: observed ends 7, .., 27
    (sequence,) = replayed_sequences(read_observation_bag(bag))
    skip = {int(sequence.stamps_ns[i]) for i in (12, 30, 35, 39)}  # 12 ends window 5
    _answer_all_but(ros_context, skip)
    out = tmp_path / 'live'
    (out / 'examples').mkdir(parents=True)  # an offline evaluation's output
    (out / 'metrics.csv').write_text('model,subset,horizon\n', encoding='utf-8')
    (out / 'examples' / 'example_00.png').write_bytes(b'stale')
    result = subprocess.run(_evaluator_argv(bag, out, 'timeout_s:=1.0', 'overwrite:=true',
                                            'predictor_node:=/answer_all_but'),
                            env=dds_env, capture_output=True, text=True,
                            timeout=PROCESS_TIMEOUT_S)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    assert ('4 observation(s) got no prediction; 1 of the 5 windows end on one: they are '
            'listed in missing.csv and left out of the metrics') in log
    assert _csv(out / 'missing.csv') == [
        {'sequence': sequence.name, 'start_frame': '5',
         'stamp_ns': str(int(sequence.stamps_ns[12]))}]
    assert {int(r['windows']) for r in _csv(out / 'metrics.csv') if r['subset'] == 'all'} == {4}
    assert sorted(p.name for p in out.iterdir()) == [
        'calibration.csv', 'metrics.csv', 'metrics.md', 'missing.csv']
    assert 'Traceback' not in log and 'Failed to publish' not in log


def test_output_dir_is_checked_before_the_bag(tmp_path: Path, dds_env: dict[str, str]) -> None:
    """A non-empty output_dir without overwrite, or one that is not an evaluation's output:
    one error line naming it (the bag does not even exist), nothing touched."""
    out = tmp_path / 'results'
    out.mkdir()
    (out / 'notes.txt').write_text('mine', encoding='utf-8')
    missing_bag = tmp_path / 'no_such_bag'
    cases = [((), f'output {out} already exists (set overwrite:=true to replace it)'),
             (('overwrite:=true',), f'refusing to overwrite {out}: it holds no metrics.csv')]
    for params, expected in cases:
        result = subprocess.run(_evaluator_argv(missing_bag, out, *params), env=dds_env,
                                capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
        log = result.stdout + result.stderr
        assert result.returncode == 2, log
        assert expected in log and str(missing_bag) not in log, log
        assert 'Traceback' not in log
    assert [p.name for p in out.iterdir()] == ['notes.txt']
