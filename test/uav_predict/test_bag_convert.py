"""Tests of the Anti-UAV -> rosbag2 converter: real annotation files in, real mcap bags out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader

from uav_common.bags import (
    CAMERA_INFO_TOPIC,
    OBSERVATION_TOPIC,
    SEQUENCE_TOPIC,
    SEQUENCES_KEY,
    TYPESTORE,
)
from uav_common.errors import ConfigError
from uav_common.output_checks import OutputError
from uav_predict import cli
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.data.annotations import read_annotations, read_sequence
from uav_predict.errors import AnnotationError


def _write_txt(path: Path, boxes: list[tuple[int, int, int, int]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(''.join(f'{x},{y},{w},{h}\n' for x, y, w, h in boxes), encoding='utf-8')
    return path


def _boxes(frames: int, absent: tuple[int, ...] = ()) -> list[tuple[int, int, int, int]]:
    return [(0, 0, 0, 0) if i in absent else (10 + 3 * i, 20 + i, 8, 6) for i in range(frames)]


def _messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time ns, deserialised message)] of a bag."""
    out: dict[str, list[tuple[int, object]]] = {}
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append(
                (t, TYPESTORE.deserialize_cdr(raw, conn.msgtype)))
    return out


def _stamp(msg: object) -> int:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def test_single_file_stamps_values_and_topics(tmp_path: Path) -> None:
    source = _write_txt(tmp_path / 'ann' / 'seq_a.txt', _boxes(30, absent=(4, 5)))
    config = ConvertConfig(fps=20.0, start_time_s=100.0)
    bag = tmp_path / 'bag'
    assert convert(source, bag, config) == [bag]
    assert (bag / 'metadata.yaml').is_file() and (bag / 'bag.mcap').is_file()
    expected = read_sequence(source).centers_px  # [30, 2] px
    msgs = _messages(bag)
    obs = msgs[OBSERVATION_TOPIC]
    assert len(obs) == 31  # 30 frames + the closing NaN
    for i, (log_ns, msg) in enumerate(obs):
        # frame i at t0 + i / fps, exactly, in the header and as the bag time
        assert _stamp(msg) == log_ns == 100 * 10**9 + i * 50_000_000
        uv = np.array([msg.point.x, msg.point.y])  # type: ignore[attr-defined]
        if i < 30:
            np.testing.assert_array_equal(uv, expected[i])
        else:
            assert np.all(np.isnan(uv))
        assert msg.header.frame_id == config.frame_id  # type: ignore[attr-defined]
    assert np.all(np.isnan([obs[4][1].point.x, obs[5][1].point.y]))  # type: ignore[attr-defined]
    (_, info), = msgs[CAMERA_INFO_TOPIC]
    assert (info.width, info.height) == (640, 512)  # type: ignore[attr-defined]
    assert [m.data for _, m in msgs[SEQUENCE_TOPIC]] == ['seq_a']  # type: ignore[attr-defined]


def test_recorded_qos_and_sequence_table(tmp_path: Path) -> None:
    source = _write_txt(tmp_path / 'seq_b.txt', _boxes(12))
    bag = tmp_path / 'bag'
    convert(source, bag, ConvertConfig())
    with Reader(bag) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        table = json.loads(reader.storage.metadata.custom[SEQUENCES_KEY])
    obs_qos, = by_topic[OBSERVATION_TOPIC].ext.offered_qos_profiles
    assert obs_qos.reliability == QosReliability.RELIABLE
    info_qos, = by_topic[CAMERA_INFO_TOPIC].ext.offered_qos_profiles
    assert info_qos.durability == QosDurability.TRANSIENT_LOCAL
    # the source is recorded relative to the input (here a file: its name), never absolute
    assert table == [{'name': 'seq_b', 'source': source.name, 'start_ns': 1_600_000_000 * 10**9,
                      'frames': 12, 'fps': 25.0, 'sensor': 'ir', 'width_px': 640,
                      'height_px': 512}]


def test_directory_sequences_follow_each_other_with_nan_and_gap(tmp_path: Path) -> None:
    _write_txt(tmp_path / 'ann' / 'a.txt', _boxes(10))
    _write_txt(tmp_path / 'ann' / 'b.txt', _boxes(7))
    config = ConvertConfig(fps=25.0, gap_s=3.0)
    bag = tmp_path / 'all'
    convert(tmp_path / 'ann', bag, config)
    msgs = _messages(bag)
    obs = msgs[OBSERVATION_TOPIC]
    assert len(obs) == 10 + 1 + 7 + 1
    stamps = np.array([_stamp(m) for _, m in obs])
    assert np.all(np.diff(stamps) > 0)
    closing = obs[10][1]
    assert np.isnan(closing.point.x)  # type: ignore[attr-defined]
    # the next sequence starts gap_s after the closing NaN: longer than any frame period
    assert stamps[11] - stamps[10] == 3 * 10**9
    markers = [(t, m.data) for t, m in msgs[SEQUENCE_TOPIC]]  # type: ignore[attr-defined]
    assert markers == [(int(stamps[0]), 'a'), (int(stamps[11]), 'b')]
    assert len(msgs[CAMERA_INFO_TOPIC]) == 2


def test_per_sequence_writes_one_bag_each(tmp_path: Path) -> None:
    _write_txt(tmp_path / 'ann' / 'a.txt', _boxes(10))
    _write_txt(tmp_path / 'ann' / 'b.txt', _boxes(9))
    bags = convert(tmp_path / 'ann', tmp_path / 'out', ConvertConfig(), per_sequence=True)
    assert [b.name for b in bags] == ['a', 'b']
    assert [len(_messages(b)[OBSERVATION_TOPIC]) for b in bags] == [11, 10]


@pytest.mark.data
def test_rgbt_sensor_selection(shared_data: Path, tmp_path: Path) -> None:
    source = shared_data / 'anti_uav_rgbt_sample'
    eo, = convert(source, tmp_path / 'eo', ConvertConfig(sensor='eo'), per_sequence=True)
    assert eo.name.endswith('RGB_label')
    (_, info), = _messages(eo)[CAMERA_INFO_TOPIC]
    assert (info.width, info.height) == (1920, 1080)  # type: ignore[attr-defined]
    ir, = convert(source, tmp_path / 'ir', ConvertConfig(sensor='ir'), per_sequence=True)
    assert ir.name.endswith('IR_label')
    both = convert(source, tmp_path / 'both', ConvertConfig(), per_sequence=True)
    assert len(both) == 2
    expected = {s.name: s.frames for s in read_annotations(source)}
    assert {b.name for b in both} == {n.replace('/', '_') for n in expected}


def test_no_sequence_for_sensor_names_source(tmp_path: Path) -> None:
    source = _write_txt(tmp_path / 'ir_only.txt', _boxes(5))
    with pytest.raises(AnnotationError, match='ir_only'):
        convert(source, tmp_path / 'bag', ConvertConfig(sensor='eo'))
    assert not (tmp_path / 'bag').exists()


def test_malformed_annotation_names_file_and_writes_nothing(tmp_path: Path) -> None:
    source = tmp_path / 'broken.txt'
    source.write_text('1,2,3,4\n1,2,three,4\n', encoding='utf-8')
    with pytest.raises(AnnotationError, match=r'broken\.txt'):
        convert(source, tmp_path / 'bag', ConvertConfig())
    assert not (tmp_path / 'bag').exists()


def test_existing_output_is_kept_without_overwrite(tmp_path: Path) -> None:
    source = _write_txt(tmp_path / 'a.txt', _boxes(5))
    bag = tmp_path / 'bag'
    convert(source, bag, ConvertConfig())
    before = (bag / 'bag.mcap').read_bytes()
    with pytest.raises(OutputError, match='already exists'):
        convert(source, bag, ConvertConfig(fps=10.0))
    assert (bag / 'bag.mcap').read_bytes() == before
    convert(source, bag, ConvertConfig(fps=10.0), overwrite=True)
    assert (bag / 'bag.mcap').read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['a.txt', 'bag']  # no leftovers


def test_conversion_is_reproducible(tmp_path: Path) -> None:
    source = _write_txt(tmp_path / 'a.txt', _boxes(8))
    convert(source, tmp_path / 'one' / 'bag', ConvertConfig())
    convert(source, tmp_path / 'two' / 'bag', ConvertConfig())
    assert ((tmp_path / 'one' / 'bag' / 'bag.mcap').read_bytes()
            == (tmp_path / 'two' / 'bag' / 'bag.mcap').read_bytes())


@pytest.mark.parametrize(('field', 'value'), [('fps', 0.0), ('fps', float('nan')),
                                              ('sensor', 'uv'), ('gap_s', -1.0),
                                              ('frame_id', '')])
def test_invalid_config_names_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        ConvertConfig(**{field: value})


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = _write_txt(tmp_path / 'a.txt', _boxes(6))
    bag = tmp_path / 'cli_bag'
    assert cli.main(['convert-anti-uav', str(source), '--out', str(bag), '--fps', '30']) == 0
    assert str(bag) in capsys.readouterr().out
    obs = _messages(bag)[OBSERVATION_TOPIC]
    assert _stamp(obs[1][1]) - _stamp(obs[0][1]) == round(1e9 / 30)
    assert cli.main(['convert-anti-uav', str(tmp_path / 'missing.txt'), '--out',
                     str(tmp_path / 'x')]) == 2
    assert 'missing.txt' in capsys.readouterr().err


def test_several_sources_keep_their_order(tmp_path: Path) -> None:
    a = _write_txt(tmp_path / 'a.txt', _boxes(6))
    b = _write_txt(tmp_path / 'b.txt', _boxes(4))
    bag = tmp_path / 'bag'
    convert([b, a], bag, ConvertConfig())
    names = [m.data for _, m in _messages(bag)[SEQUENCE_TOPIC]]  # type: ignore[attr-defined]
    assert names == ['b', 'a']
