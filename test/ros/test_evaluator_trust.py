"""The evaluator trusts only its own predictor, and only the model it asked for.

Real processes on loopback DDS: a predictor, the evaluator, and a rogue node in the test's
own rclpy context that publishes on the topics the evaluator reads; the runs with a rogue use
a domain of their own (``private_graph``).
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


def _rogue(harness: object, *, answer: bool = False, name: str = 'rogue') -> dict[str, int]:
    """A foreign node publishing PointCloud2 predictions on the evaluator's topic: one for a
    stamp never sent every 10 ms, and a shifted copy of every prediction it sees; with
    ``answer`` also a fixed Gaussian for every observation (a stand-in predictor)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_common.ros.messages import stamp_to_ns
    from uav_predict.predictors.base import Prediction
    from uav_predict.ros.conversions import cloud_to_prediction, prediction_to_cloud

    node = harness.node(name)  # type: ignore[attr-defined]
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


def _untrusted_line(log: str) -> str:
    """The evaluator's final error line of an untrusted run (exactly one)."""
    lines = [line for line in log.splitlines()
             if 'no metrics written, exit code 1: untrusted evaluation: ' in line]
    assert len(lines) == 1, log
    return lines[0]


def test_a_rogue_answering_beside_the_predictor_fails_the_run(
        tmp_path: Path, private_graph: object, wait_for: Callable[..., bool]) -> None:
    """A clean run scores the predictor; the same run with a rogue that answers every
    observation at once (and publishes for stamps never sent, and shifted copies) ends with
    exit 1, one line naming the rogue, and no metrics at all."""
    env = private_graph.env  # type: ignore[attr-defined]
    bag = _bag(tmp_path)
    clean_log = _evaluate_with_predictor(env, bag, tmp_path / 'clean')
    assert 'untrusted' not in clean_log and 'ignored predictions' not in clean_log
    clean_md = (tmp_path / 'clean' / 'metrics.md').read_text(encoding='utf-8')
    assert ('- ignored predictions: 0 for stamps never sent, 0 duplicate(s) (0 differing from '
            'the first), 0 malformed') in clean_md
    assert '- predictions scored from: /predictor (no other publisher seen' in clean_md

    sent = _rogue(private_graph.ros, answer=True)  # type: ignore[attr-defined]
    assert wait_for(lambda: sent['unsent'] > 5, 10.0)
    predictor = _predictor(env)
    try:
        # at half the bag's pace (6.4 s): new participants can take a periodic discovery
        # announcement (about 3 s) to match the rogue; unmatched, it could send nothing
        result = _evaluate(env, bag, tmp_path / 'rogue', 'rate:=0.5')
    finally:
        code, predictor_log = _stop(predictor)
    assert code == 0, predictor_log
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    assert 'Traceback' not in log
    # the first sign wins: the rogue's node in the graph, or its sequence numbers
    line = _untrusted_line(log)
    assert ('foreign publisher on /uav/observation/prediction: node /rogue (gid ' in line
            or 'messages on /uav/observation/prediction come from more than one writer' in line
            ), line
    assert not (tmp_path / 'rogue').exists()  # no metrics.csv that looks clean


def test_a_rogue_alone_is_not_taken_for_the_predictor(tmp_path: Path,
                                                      private_graph: object) -> None:
    """With only a rogue that answers every observation, the evaluator does not take it for
    its predictor: exit 1 at once, one line naming it, no metrics."""
    _rogue(private_graph.ros, answer=True)  # type: ignore[attr-defined]
    result = _evaluate(private_graph.env, _bag(tmp_path, 40),  # type: ignore[attr-defined]
                       tmp_path / 'out', 'startup_timeout_s:=10.0', 'timeout_s:=1.0')
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    assert 'foreign publisher on /uav/observation/prediction: node /rogue' in (
        _untrusted_line(log))
    assert 'replaying' not in log  # it stopped before sending anything
    assert not (tmp_path / 'out').exists()
    assert 'Traceback' not in log


def test_a_forged_model_report_fails_the_run(tmp_path: Path, private_graph: object) -> None:
    """The predictor cannot load its model and runs the Kalman filter; a rogue publishes a
    latched ``{"model": "rnn_mdn"}`` on /predictor/model. The evaluator that expects rnn_mdn
    does not headline the filter's numbers as rnn_mdn: exit 1, the rogue named, no metrics."""
    import json

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    ros, env = private_graph.ros, private_graph.env  # type: ignore[attr-defined]
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    forger = ros.node('forger').create_publisher(String, '/predictor/model', latched)
    forger.publish(String(data=json.dumps({'model': 'rnn_mdn', 'description': 'rnn_mdn'})))
    predictor = _predictor(env, f'model_dir:={tmp_path / "nonexistent"}')
    try:
        # at a quarter of the bag's pace (6.4 s): time for the new processes to match the
        # forger (discovery can take a periodic announcement, about 2 s here)
        result = _evaluate(env, _bag(tmp_path, 40), tmp_path / 'out', 'model:=rnn_mdn',
                           'expected_model:=rnn_mdn', 'rate:=0.25')
    finally:
        code, predictor_log = _stop(predictor)
    assert code == 0, predictor_log
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    line = _untrusted_line(log)  # the first sign wins: the graph or the sequence numbers
    assert ('foreign publisher on /predictor/model: node /forger' in line
            or 'messages on /predictor/model come from more than one writer' in line), line
    assert not (tmp_path / 'out').exists()
    assert 'Traceback' not in log


def test_a_namesake_of_the_predictor_in_another_process_is_refused(
        tmp_path: Path, private_graph: object) -> None:
    """A node named ``predictor`` that answers every observation, with no real predictor
    running: told apart by ``predictor_pid`` (the process the launcher started), exit 1."""
    _rogue(private_graph.ros, answer=True, name='predictor')  # type: ignore[attr-defined]
    sleeper = subprocess.Popen(['sleep', '60'])  # a process that is not the impostor
    try:
        result = _evaluate(private_graph.env, _bag(tmp_path, 40),  # type: ignore[attr-defined]
                           tmp_path / 'out', f'predictor_pid:={sleeper.pid}',
                           'startup_timeout_s:=10.0')
    finally:
        sleeper.kill()
        sleeper.wait()
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    line = _untrusted_line(log)
    assert f'from another process than predictor_pid {sleeper.pid}' in line, line
    assert not (tmp_path / 'out').exists()


def test_the_launcher_binds_the_evaluator_to_the_predictor_it_started(
        tmp_path: Path, private_graph: object) -> None:
    """``uav-launch evaluate`` beside a namesake ``/predictor`` that answers every
    observation: the evaluator checks the process the launcher started, and the run fails
    (exit 1) instead of scoring whichever answered."""
    _rogue(private_graph.ros, answer=True, name='predictor')  # type: ignore[attr-defined]
    result = subprocess.run(
        [str(Path(sys.prefix) / 'bin' / 'uav-launch'), 'evaluate', '--bag',
         str(_bag(tmp_path, 40)), '--out', str(tmp_path / 'out'), '--kalman',
         'evaluator.rate:=0.25'],  # 6.4 s: time to match the namesake (see above)
        env=private_graph.env, capture_output=True, text=True,  # type: ignore[attr-defined]
        timeout=PROCESS_TIMEOUT_S)
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    assert '-p predictor_pid:=' in log
    assert 'untrusted evaluation' in _untrusted_line(log)
    assert not (tmp_path / 'out').exists()


def test_the_trust_checks_on_real_endpoints(ros_context: object,
                                            wait_for: Callable[..., bool]) -> None:
    """Fast DDS gids carry this process's id; one writer's sequence numbers must increase;
    a second participant publishing as the predictor is a violation."""
    from std_msgs.msg import String

    from uav_predict.ros.graph_trust import GraphTrust, gid_process

    evaluator = ros_context.node('evaluator_probe')  # type: ignore[attr-defined]
    subscription = evaluator.create_subscription(String, '/trusted', lambda _msg: None, 10)
    ros_context.node('predictor').create_publisher(  # type: ignore[attr-defined]
        String, '/trusted', 10)
    assert wait_for(lambda: subscription.get_publisher_count() == 1)
    infos = evaluator.get_publishers_info_by_topic('/trusted')
    assert [gid_process(i.endpoint_gid)[1] for i in infos] == [os.getpid() & 0xFFFF]

    trust = GraphTrust(evaluator, '/predictor', predictor_pid=os.getpid())
    trust.watch_output('/trusted', subscription)
    assert wait_for(lambda: trust.ready('/trusted'))
    assert trust.message('/trusted', {'publication_sequence_number': 3})
    assert trust.message('/trusted', {'publication_sequence_number': 7})
    assert not trust.violations
    assert not trust.message('/trusted', {'publication_sequence_number': 5})
    assert trust.violations == ['messages on /trusted come from more than one writer '
                                '(publication sequence number 5 after 7)']

    other = GraphTrust(evaluator, '/predictor', predictor_pid=os.getpid() + 1)
    other.watch_output('/trusted', subscription)
    assert not other.ready('/trusted')
    assert 'from another process than predictor_pid' in other.violations[0]


def test_a_message_held_before_discovery_is_released_once_the_predictor_is_named(
        ros_context: object, wait_for: Callable[..., bool]) -> None:
    """A latched report taken before the graph names its writer is kept, and released only
    once the predictor is identified as that topic's only publisher."""
    from std_msgs.msg import String

    from uav_predict.ros.graph_trust import GraphTrust

    evaluator = ros_context.node('evaluator_hold')  # type: ignore[attr-defined]
    subscription = evaluator.create_subscription(String, '/held', lambda _msg: None, 10)
    trust = GraphTrust(evaluator, '/predictor_hold', predictor_pid=os.getpid())
    trust.watch_output('/held', subscription)
    assert not trust.message('/held', None)  # nobody is identified yet
    assert not trust.violations
    trust.hold('/held', {'model': 'kalman_cv'})
    assert trust.released('/held') is None
    ros_context.node('predictor_hold').create_publisher(  # type: ignore[attr-defined]
        String, '/held', 10)
    assert wait_for(lambda: trust.ready('/held'))
    assert trust.released('/held') == {'model': 'kalman_cv'}
    assert trust.released('/held') is None  # released once

    foreign = GraphTrust(evaluator, '/someone_else', predictor_pid=os.getpid())
    foreign.watch_output('/held', subscription)
    foreign.hold('/held', {'model': 'rnn_mdn'})
    assert foreign.released('/held') is None
    assert 'foreign publisher on /held' in foreign.violations[0]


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
    and no rnn_mdn rows (the fallback's figures must never be written as rnn_mdn)."""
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
    """The evaluator's reader keeps only the status of its predictor (name and fully qualified
    name: not a namesake in another namespace), at most MAX_CAMERA_SCORES cameras, each a
    single bounded line (without a GraphTrust, as here, any publisher is heard)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from uav_predict.ros.predictor_diagnostics import MAX_CAMERA_SCORES
    from uav_predict.ros.self_scoring_reader import MAX_TEXT, SelfScoringReader

    watch = SelfScoringReader(ros_context.node('evaluator_watch'),  # type: ignore[attr-defined]
                              '/predictor')
    publisher = ros_context.node('forger').create_publisher(  # type: ignore[attr-defined]
        DiagnosticArray, '/predictor/diagnostics', 10)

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
