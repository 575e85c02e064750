"""The evaluator trusts only its own predictor, and only the model it asked for (issue #16.7).

Real processes on loopback DDS (the ``dds_env`` fixture): a predictor, the evaluator, and a
rogue node in the test's own rclpy context that publishes predictions on the same topic.
"""

from __future__ import annotations

import fcntl
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from uav_predict.bag_convert import ConvertConfig, convert

pytestmark = pytest.mark.ros

PYTHON = sys.executable
PROCESS_TIMEOUT_S = 90.0
PREDICTIONS = '/uav/observation/prediction'


def _bag(tmp_path: Path, frames: int = 80) -> Path:
    lines = [f'{100 + 2 * i + (i % 3)},{200 + (i % 7)},10,8' for i in range(frames)]
    source = tmp_path / 'seq.txt'
    source.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    bag = tmp_path / 'bag'
    convert(source, bag, ConvertConfig())
    return bag


def _predictor(env: dict[str, str], *params: str) -> subprocess.Popen[str]:
    argv = [PYTHON, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
            '-p', 'publish_markers:=false', '-p', 'publish_path:=false']
    for param in params or ('use_model:=false',):
        argv += ['-p', param]
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _stop(process: subprocess.Popen[str]) -> tuple[int, str]:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    out, _ = process.communicate(timeout=PROCESS_TIMEOUT_S)
    return process.returncode, out


def _evaluate(env: dict[str, str], bag: Path, out: Path, *params: str
              ) -> subprocess.CompletedProcess[str]:
    argv = [PYTHON, '-m', 'uav_predict.ros.evaluator_node', '--ros-args', '-p', f'bag:={bag}',
            '-p', f'output_dir:={out}', '-p', 'model:=kalman_cv', '-p', 'timeout_s:=2.0']
    for param in params:
        argv += ['-p', param]
    return subprocess.run(argv, env=env, capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT_S)


def _evaluate_with_predictor(env: dict[str, str], bag: Path, out: Path,
                             *params: str) -> str:
    predictor = _predictor(env)
    try:
        result = _evaluate(env, bag, out, *params)
    finally:
        code, log = _stop(predictor)
    assert code == 0 and 'Traceback' not in log, log
    text = result.stdout + result.stderr
    assert result.returncode == 0, text
    assert 'Traceback' not in text
    return text


def _rogue(harness: object, *, answer: bool = False) -> dict[str, int]:
    """A foreign node publishing PointCloud2 predictions on the evaluator's topic: one for a
    stamp never sent every 10 ms, and a shifted copy of every prediction it sees; with
    ``answer`` also a fixed Gaussian for every observation (a stand-in predictor)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_predict.predictors.base import Prediction
    from uav_predict.ros.conversions import cloud_to_prediction, prediction_to_cloud, stamp_to_ns

    node = harness.node('rogue')  # type: ignore[attr-defined]
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    publisher = node.create_publisher(PointCloud2, PREDICTIONS, qos)
    sent = {'unsent': 0, 'copies': 0}
    fixed = Prediction(np.full((1, 12, 1, 2), 5.0), np.tile(np.eye(2), (1, 12, 1, 1, 1)),
                       np.ones((1, 12, 1)))

    import time

    delayed: list[tuple[float, object]] = []

    def unsent() -> None:
        publisher.publish(prediction_to_cloud(fixed, 1_000 + sent['unsent'], 'rogue'))
        sent['unsent'] += 1
        # second answers go out 0.2 s late, so that they arrive after the predictor's own
        # (a foreign answer that comes first cannot be told apart: documented limitation)
        while delayed and time.monotonic() - delayed[0][0] > 0.2:
            publisher.publish(delayed.pop(0)[1])
            sent['copies'] += 1

    def copy(msg: PointCloud2) -> None:
        if msg.header.frame_id == 'rogue':
            return  # its own
        prediction = cloud_to_prediction(msg)
        shifted = Prediction(prediction.mean_px + 50.0, prediction.cov_px2, prediction.weight)
        delayed.append((time.monotonic(),
                        prediction_to_cloud(shifted, stamp_to_ns(msg.header.stamp), 'rogue')))

    def respond(msg: PointStamped) -> None:
        if np.isfinite([msg.point.x, msg.point.y]).all():
            publisher.publish(prediction_to_cloud(fixed, stamp_to_ns(msg.header.stamp),
                                                  'rogue'))

    node.create_timer(0.01, unsent)
    node.create_subscription(PointCloud2, PREDICTIONS, copy, qos)
    if answer:
        node.create_subscription(PointStamped, '/uav/observation', respond, qos)
    return sent


def test_rogue_publisher_does_not_change_the_metrics(
        tmp_path: Path, dds_env: dict[str, str], ros_context: object,
        wait_for: Callable[..., bool]) -> None:
    """A clean run, then the same with a rogue publisher on the predictions topic: equal
    metrics; the rogue's predictions (unsent stamps, second answers) ignored and counted."""
    bag = _bag(tmp_path)
    clean_log = _evaluate_with_predictor(dds_env, bag, tmp_path / 'clean')
    assert 'ignored predictions' not in clean_log
    clean_md = (tmp_path / 'clean' / 'metrics.md').read_text(encoding='utf-8')
    assert ('- ignored predictions: 0 for stamps never sent, 0 duplicate(s) (0 differing from '
            'the first), 0 malformed') in clean_md
    assert '- predictions scored from: /predictor' in clean_md

    sent = _rogue(ros_context)
    assert wait_for(lambda: sent['unsent'] > 5, 10.0)
    # at half the bag's pace (6.4 s): time for the new processes to discover the rogue (on a
    # fast host the evaluator sometimes matched it only about 3 s in, a periodic discovery
    # announcement later, and at the bag's pace then saw no second answer)
    log = _evaluate_with_predictor(dds_env, bag, tmp_path / 'rogue', 'rate:=0.5')
    assert sent['copies'] > 0, log
    clean = (tmp_path / 'clean' / 'metrics.csv').read_text(encoding='utf-8')
    assert (tmp_path / 'rogue' / 'metrics.csv').read_text(encoding='utf-8') == clean
    assert (tmp_path / 'rogue' / 'calibration.csv').read_text(encoding='utf-8') == (
        tmp_path / 'clean' / 'calibration.csv').read_text(encoding='utf-8')
    assert 'foreign publisher on /uav/observation/prediction: node /rogue' in log
    summary = [line for line in log.splitlines() if 'ignored predictions:' in line]
    assert len(summary) == 1, log
    unsent = int(summary[0].split('ignored predictions: ')[1].split()[0])
    duplicates = int(summary[0].split('stamps never sent, ')[1].split()[0])
    assert unsent > 0 and duplicates > 0, summary
    assert 'foreign publishers on /uav/observation/prediction: /rogue (gid ' in summary[0]
    md = (tmp_path / 'rogue' / 'metrics.md').read_text(encoding='utf-8')
    assert f'- ignored predictions: {unsent} for stamps never sent, {duplicates} dup' in md
    assert '/rogue (gid ' in md


def test_only_the_named_predictor_starts_the_replay(tmp_path: Path, dds_env: dict[str, str],
                                                    ros_context: object) -> None:
    """With only a rogue that answers every observation, the evaluator does not take it for
    its predictor: it reports the predictor as not connected, ignores and counts every
    answer, and writes no metrics (before, it scored the rogue's answers)."""
    _rogue(ros_context, answer=True)
    # The whole wait passes (no /predictor ever comes); it is also the time the rogue and
    # the evaluator have to discover each other: at 2 s, once in CI no answer arrived at all.
    result = _evaluate(dds_env, _bag(tmp_path, 40), tmp_path / 'out',
                       'startup_timeout_s:=5.0', 'timeout_s:=1.0')
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    assert 'predictor not connected' in log and '/predictor does not publish' in log
    assert 'ignored a prediction: /predictor does not publish' in log
    summary = [line for line in log.splitlines() if 'ignored predictions:' in line]
    assert len(summary) == 1, log
    untrusted = int(summary[0].split('malformed, ')[1].split()[0])
    assert untrusted >= 30, summary  # 40 frames, all answered (plus the unsent ones)
    assert not (tmp_path / 'out' / 'metrics.csv').exists()
    assert 'Traceback' not in log


def test_wrong_model_is_an_error_with_honest_rows(tmp_path: Path,
                                                  dds_env: dict[str, str]) -> None:
    """The predictor could not load its model and runs the Kalman filter: the evaluator that
    expected rnn_mdn labels the rows kalman_cv, says why and exits 1."""
    bag = _bag(tmp_path, 40)
    out = tmp_path / 'out'
    predictor = _predictor(dds_env, f'model_dir:={tmp_path / "nonexistent"}')
    try:
        result = _evaluate(dds_env, bag, out, 'model:=rnn_mdn', 'expected_model:=rnn_mdn')
    finally:
        code, predictor_log = _stop(predictor)
    log = result.stdout + result.stderr
    assert code == 0, predictor_log
    assert result.returncode == 1, log
    assert 'requested model rnn_mdn, but the predictor runs kalman_cv only (cannot load' in log
    rows = (out / 'metrics.csv').read_text(encoding='utf-8').splitlines()[1:]
    assert rows and all(row.startswith('kalman_cv,') for row in rows)
    assert '# Live evaluation: kalman_cv' in (out / 'metrics.md').read_text(encoding='utf-8')
    assert 'Traceback' not in log


def test_launcher_refuses_a_model_it_cannot_load(tmp_path: Path,
                                                 dds_env: dict[str, str]) -> None:
    """``uav-launch evaluate --model /nonexistent``: one error line, exit 2, no node started
    and no rnn_mdn rows (before, the fallback's figures were written as rnn_mdn, exit 0)."""
    out = tmp_path / 'out'
    result = subprocess.run(
        [str(Path(sys.prefix) / 'bin' / 'uav-launch'), 'evaluate', '--bag',
         str(_bag(tmp_path, 40)), '--out', str(out), '--model', '/nonexistent'],
        env=dds_env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith('uav-launch evaluate: error: cannot load model /nonexistent')
    assert 'starting' not in result.stdout + result.stderr
    assert not out.exists()


def test_progress_bar_only_on_a_terminal(tmp_path: Path, dds_env: dict[str, str]) -> None:
    """A tqdm bar over the observations sent when stderr is a TTY; none with progress:=false,
    and none when stderr is a pipe (the other tests)."""
    bag = _bag(tmp_path, 40)  # 41 messages: the converter ends the track with a NaN
    outputs = {}
    for progress in ('true', 'false'):
        predictor = _predictor(dds_env)
        master, slave = pty.openpty()
        # a fresh pty is 0 x 0; tqdm draws nothing in 0 columns
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))
        try:
            evaluator = subprocess.Popen(
                [PYTHON, '-m', 'uav_predict.ros.evaluator_node', '--ros-args',
                 '-p', f'bag:={bag}', '-p', f'output_dir:={tmp_path / progress}',
                 '-p', 'model:=kalman_cv', '-p', f'progress:={progress}'],
                env=dds_env, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave)
            os.close(slave)
            chunks = []
            while True:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not chunk:
                    break
                chunks.append(chunk)
            assert evaluator.wait(timeout=PROCESS_TIMEOUT_S) == 0
        finally:
            os.close(master)
            _stop(predictor)
        outputs[progress] = b''.join(chunks).decode('utf-8', 'replace')
    assert 'replay:' in outputs['true'] and '/41 [' in outputs['true'], outputs['true']
    assert 'replay:' not in outputs['false'], outputs['false']


def test_the_self_scoring_report_is_read_bounded_from_the_named_predictor_only(
        ros_context: object, wait_for: Callable[..., bool]) -> None:
    """/diagnostics is anyone's topic: the evaluator's watch keeps only the status of its
    predictor (name and fully qualified name: not a namesake in another namespace), at most
    MAX_CAMERA_SCORES cameras, each a single bounded line."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from uav_predict.ros.predictor_diagnostics import MAX_CAMERA_SCORES
    from uav_predict.ros.self_score_watch import MAX_TEXT, SelfScoreWatch

    watch = SelfScoreWatch(ros_context.node('evaluator_watch'),  # type: ignore[attr-defined]
                           '/predictor')
    publisher = ros_context.node('forger').create_publisher(  # type: ignore[attr-defined]
        DiagnosticArray, '/diagnostics', 10)

    def array(name: str, stamp_s: int, values: list[tuple[str, str]],
              hardware_id: str = '/predictor') -> DiagnosticArray:
        status = DiagnosticStatus(name=name, hardware_id=hardware_id,
                                  values=[KeyValue(key=k, value=v) for k, v in values])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec = stamp_s
        return msg

    forged = [(f'self-scoring cam{i}', 'line one\n- injected bullet' + 'x' * 5000)
              for i in range(10)]
    assert wait_for(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(array('predictor: other', 5, forged, '/other'))
    publisher.publish(array('predictor: predictor', 6, forged, '/cam2/predictor'))
    publisher.publish(array('predictor: predictor', 7, [('live tracks', '3'), *forged]))
    assert wait_for(lambda: watch.reports == 1)
    assert watch.stamp_ns == 7_000_000_000 and watch.current_after(7_000_000_000)
    assert not watch.current_after(7_000_000_001)
    assert len(watch.values) == MAX_CAMERA_SCORES
    assert [camera for camera, _ in watch.values] == ['cam0', 'cam1', 'cam2', 'cam3']
    for line in watch.lines('rnn_mdn', '(scope)')[:-1]:
        assert '\n' not in line and len(line) < 2 * MAX_TEXT + 100
        assert line.startswith('rnn_mdn scored itself online') and 'line one - injected' in line
