"""A bag holding an observation with a malformed stamp: the live replay still ends with metrics,
and they equal the offline ones with that frame absent (the predictor drops the message)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from uav_common.bag_reader import read_observation_bag
from uav_common.bags import TYPESTORE
from uav_common.mcap_crc import write_crcs
from uav_predict.bag_convert import ConvertConfig, convert

pytestmark = pytest.mark.ros

PYTHON = sys.executable
TIMEOUT_S = 90.0
BAD_FRAME = 14


def _boxes(frames: int, absent: int | None = None) -> str:
    lines = [f'{100 + 3 * i + (i % 4)},{200 + i},10,8' for i in range(frames)]
    if absent is not None:
        lines[absent] = '0,0,0,0'
    return '\n'.join(lines) + '\n'


def _with_bad_stamp(bag: Path, out: Path, frame: int) -> Path:
    """``bag`` rewritten with the header stamp of observation ``frame`` set to sec = -5."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    with Reader(bag) as reader, Writer(out, version=9,
                                       storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {c.id: writer.add_connection(
            c.topic, c.msgtype, typestore=TYPESTORE,
            offered_qos_profiles=c.ext.offered_qos_profiles) for c in reader.connections}
        for key, value in reader.storage.metadata.custom.items():
            writer.set_custom_data(key, value)
        seen = 0
        for connection, log_time, raw in reader.messages():
            if connection.msgtype == 'geometry_msgs/msg/PointStamped':
                if seen == frame:
                    msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
                    msg.header.stamp.sec = -5
                    raw = TYPESTORE.serialize_cdr(msg, connection.msgtype)
                seen += 1
            writer.write(connections[connection.id], log_time, raw)
    write_crcs(next(out.glob('*.mcap')))
    return out


def _csv(path: Path) -> list[dict[str, str]]:
    header, *lines = path.read_text(encoding='utf-8').splitlines()
    return [dict(zip(header.split(','), line.split(','), strict=True)) for line in lines]


def test_the_bad_frame_is_read_as_absent(tmp_path: Path) -> None:
    (tmp_path / 'seq.txt').write_text(_boxes(30))
    convert(tmp_path / 'seq.txt', tmp_path / 'bag', ConvertConfig())
    bad = read_observation_bag(_with_bad_stamp(tmp_path / 'bag', tmp_path / 'bad', BAD_FRAME))
    flags = [m.valid_stamp for m in bad.messages]
    assert flags.count(False) == 1 and not flags[BAD_FRAME]
    assert all(v != v for v in bad.messages[BAD_FRAME].uv_px)  # NaN: no prediction due


def test_live_replay_with_a_bad_stamp_equals_offline_with_the_frame_absent(
        tmp_path: Path, dds_env: dict[str, str]) -> None:
    frames = 60
    (tmp_path / 'seq.txt').write_text(_boxes(frames))
    convert(tmp_path / 'seq.txt', tmp_path / 'bag', ConvertConfig())
    bad = _with_bad_stamp(tmp_path / 'bag', tmp_path / 'bad', BAD_FRAME)
    predictor = subprocess.Popen(
        [PYTHON, '-m', 'uav_predict.ros.predictor_node', '--ros-args', '-p', 'use_model:=false',
         '-p', 'publish_markers:=false', '-p', 'publish_path:=false'],
        env=dds_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        evaluator = subprocess.run(
            [PYTHON, '-m', 'uav_predict.ros.evaluator_node', '--ros-args', '-p', f'bag:={bad}',
             '-p', f'output_dir:={tmp_path / "live"}', '-p', 'model:=kalman_cv'],
            env=dds_env, capture_output=True, text=True, timeout=TIMEOUT_S)
    finally:
        predictor.send_signal(signal.SIGINT)
        log, _ = predictor.communicate(timeout=TIMEOUT_S)
    assert evaluator.returncode == 0, evaluator.stderr
    assert predictor.returncode == 0 and 'Traceback' not in log, log
    assert '1 invalid' in log, log
    assert _csv(tmp_path / 'live' / 'missing.csv') == []
    # offline: the same annotations with the bad frame absent
    (tmp_path / 'ann').mkdir()
    (tmp_path / 'ann' / 'seq.txt').write_text(_boxes(frames, absent=BAD_FRAME))
    offline = subprocess.run(
        [PYTHON, '-m', 'uav_predict.cli', 'evaluate', '--annotations', str(tmp_path / 'ann'),
         '--models', 'kalman_cv', '--out', str(tmp_path / 'offline')],
        capture_output=True, text=True, timeout=TIMEOUT_S)
    assert offline.returncode == 0, offline.stderr
    live_rows = _csv(tmp_path / 'live' / 'metrics.csv')
    offline_rows = _csv(tmp_path / 'offline' / 'metrics.csv')
    assert len(live_rows) == len(offline_rows) > 0
    for got, want in zip(live_rows, offline_rows, strict=True):
        assert (got['subset'], got['horizon'], got['windows']) == (
            want['subset'], want['horizon'], want['windows'])
        assert float(got['fde_mean']) == pytest.approx(float(want['fde_mean']), rel=1e-4)
