"""The multi-target bag form (``--multi-target``): detection clouds instead of PointStamped.

Both writers (``uav-predict convert-anti-uav``, ``uav-synth export-bag``) are checked against
their own per-topic output: same stamps, sequence table, camera info and sequence names, and
the replay reader rebuilds the same tracks from either form.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from uav_common.bag_reader import read_observation_bag
from uav_common.bags import DETECTIONS_TOPIC, OBSERVATION_TOPIC, SEQUENCES_KEY, TYPESTORE
from uav_common.cloud_layout import Field, unpack_detections
from uav_common.configuration import from_mapping
from uav_common.errors import BagError, ConfigError
from uav_predict import cli
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.bag_replay import prediction_key, replayed_sequences, score_replay
from uav_predict.predictors.base import Prediction
from uav_synth.bag_export import ExportConfig, export_bag
from uav_synth.dataset import load_dataset, write_dataset
from uav_synth.pipeline import SynthConfig, generate


def _write_txt(path: Path, frames: int, absent: tuple[int, ...] = ()) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ['0,0,0,0\n' if i in absent else f'{5 + 2 * i},{40 - i},6,4\n' for i in range(frames)]
    path.write_text(''.join(lines), encoding='utf-8')
    return path


def _by_topic(bag: Path) -> dict[str, list[tuple[int, str, bytes]]]:
    """topic -> [(log time, type, CDR)]."""
    out: dict[str, list[tuple[int, str, bytes]]] = {}
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, conn.msgtype, bytes(raw)))
    return out


def _detections(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    msg = TYPESTORE.deserialize_cdr(data, 'sensor_msgs/msg/PointCloud2')
    fields = [Field(f.name, f.offset, f.datatype) for f in msg.fields]
    ids, uv, size = unpack_detections(fields, msg.point_step, msg.width, msg.height,
                                      msg.row_step, msg.is_bigendian, bytes(msg.data))
    assert size is None and msg.header.frame_id == 'camera_optical_frame'
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, ids, uv


def _point(data: bytes) -> tuple[int, np.ndarray]:
    msg = TYPESTORE.deserialize_cdr(data, 'geometry_msgs/msg/PointStamped')
    return (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
            np.array([msg.point.x, msg.point.y]))


def _same_except_observations(single: Path, multi: Path, ids: list[int]) -> None:
    """Every topic but the observations is byte-identical; the clouds carry the points."""
    a, b = _by_topic(single), _by_topic(multi)
    assert set(a) - {OBSERVATION_TOPIC} == set(b) - {DETECTIONS_TOPIC}
    assert OBSERVATION_TOPIC not in b and DETECTIONS_TOPIC not in a
    for topic in set(a) - {OBSERVATION_TOPIC}:
        assert a[topic] == b[topic], topic
    points, clouds = a[OBSERVATION_TOPIC], b[DETECTIONS_TOPIC]
    assert len(points) == len(clouds)
    assert {t for _, t, _ in clouds} == {'sensor_msgs/msg/PointCloud2'}
    seen = []
    for (t_a, _, point), (t_b, _, cloud) in zip(points, clouds, strict=True):
        stamp_a, uv_a = _point(point)
        stamp_b, cloud_ids, uv_b = _detections(cloud)
        assert t_a == t_b and stamp_a == stamp_b
        if cloud_ids.shape == (0,):  # a missed frame: the id is absent from the cloud (the
            assert np.isnan(uv_a).all()  # end of a track is a NaN point of its id)
            continue
        assert cloud_ids.shape == (1,)  # one target per frame
        # the layout's float32: exact for annotation boxes (half pixels), rounded otherwise
        np.testing.assert_array_equal(uv_b[0], uv_a.astype(np.float32))
        seen.append(int(cloud_ids[0]))
    assert list(dict.fromkeys(seen)) == ids  # one fresh id per sequence


def test_convert_multi_target_equals_the_per_topic_bag(tmp_path: Path) -> None:
    _write_txt(tmp_path / 'ann' / 'a.txt', 40, absent=(3, 17))
    _write_txt(tmp_path / 'ann' / 'b.txt', 25)
    convert(tmp_path / 'ann', tmp_path / 'single', ConvertConfig())
    convert(tmp_path / 'ann', tmp_path / 'multi', ConvertConfig(multi_target=True))
    _same_except_observations(tmp_path / 'single', tmp_path / 'multi', [0, 1])
    single = read_observation_bag(tmp_path / 'single')
    multi = read_observation_bag(tmp_path / 'multi')  # the topic is found by itself
    assert (multi.topic, multi.multi_target, single.multi_target) == (
        DETECTIONS_TOPIC, True, False)
    table = json.loads(multi.custom_data[SEQUENCES_KEY])
    assert [row['target_id'] for row in table] == [0, 1]
    assert 'target_id' not in json.loads(single.custom_data[SEQUENCES_KEY])[0]
    assert [m.answer_due for m in multi.messages] == [m.answer_due for m in single.messages]
    for a, b in zip(replayed_sequences(single), replayed_sequences(multi), strict=True):
        assert (a.name, a.first_index, a.target_id) == (b.name, b.first_index, None)
        assert b.target_id == int(b.name == 'b')
        np.testing.assert_array_equal(a.centers_px, b.centers_px)
        np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)


def test_export_multi_target_equals_the_per_topic_bag(tmp_path: Path) -> None:
    config = from_mapping(SynthConfig, {'trajectory': {'fps': [20, 40]}})
    path = tmp_path / 'ds'
    write_dataset(path, generate(config, 2, 3).records, {})
    dataset = load_dataset(path)
    rows = export_bag(dataset, tmp_path / 'single')
    multi_rows = export_bag(dataset, tmp_path / 'multi', ExportConfig(multi_target=True))
    assert [r['target_id'] for r in multi_rows] == [r.index for r in dataset]
    assert [{k: v for k, v in r.items() if k != 'target_id'} for r in multi_rows] == rows
    _same_except_observations(tmp_path / 'single', tmp_path / 'multi',
                              [r.index for r in dataset])
    for a, b in zip(replayed_sequences(read_observation_bag(tmp_path / 'single')),
                    replayed_sequences(read_observation_bag(tmp_path / 'multi')), strict=True):
        assert b.target_id is not None and a.name == b.name
        np.testing.assert_array_equal(a.centers_px.astype(np.float32), b.centers_px)


def test_multi_target_score_uses_each_sequences_id(tmp_path: Path) -> None:
    """Predictions keyed by (id, stamp): a forecast for another id does not count."""
    _write_txt(tmp_path / 'ann' / 'a.txt', 30)
    convert(tmp_path / 'ann', tmp_path / 'multi', ConvertConfig(multi_target=True))
    (sequence,) = replayed_sequences(read_observation_bag(tmp_path / 'multi'))
    last = sequence.centers_px[7]
    forecast = Prediction(np.tile(last, (1, 12, 1, 1)), np.tile(np.eye(2), (1, 12, 1, 1, 1)),
                          np.ones((1, 12, 1)))
    stamp = int(sequence.stamps_ns[7])  # the first window's last observed frame
    assert prediction_key(sequence, stamp) == (0, stamp)
    score = score_replay([sequence], {(0, stamp): forecast}, 'm')
    assert score.predicted.tolist() == [True] + [False] * (len(score.windows) - 1)
    with pytest.raises(Exception, match='none of the'):
        score_replay([sequence], {(5, stamp): forecast}, 'm')


def test_cloud_bag_without_table_is_one_sequence_per_id(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from uav_common.bags import STREAM_QOS, cloud_cdr, connect, detection_cdr
    from uav_common.cloud_layout import pack_detections

    bag = tmp_path / 'plain'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = connect(writer, DETECTIONS_TOPIC, 'sensor_msgs/msg/PointCloud2', STREAM_QOS)
        writer.write(conn, 1, detection_cdr(1, 7, np.array([1.0, 2.0]), 'cam'))
        writer.write(conn, 2, cloud_cdr(2, 'cam', pack_detections(
            [7, 9], np.array([[2.0, 3.0], [50.0, 60.0]]))))
        writer.write(conn, 3, cloud_cdr(3, 'cam', pack_detections([], np.empty((0, 2)))))
        writer.write(conn, 4, detection_cdr(4, 9, np.array([51.0, 61.0]), 'cam'))
    seven, nine = replayed_sequences(read_observation_bag(bag))
    assert (seven.name, seven.target_id, seven.first_index) == ('plain#7', 7, 0)
    np.testing.assert_array_equal(seven.centers_px, [[1, 2], [2, 3]])
    assert (nine.name, nine.first_index) == ('plain#9', 1)
    np.testing.assert_array_equal(nine.centers_px, [[50, 60], [np.nan, np.nan], [51, 61]])
    np.testing.assert_array_equal(nine.stamps_ns, [2, 3, 4])


def test_a_cloud_that_breaks_the_layout_is_a_bag_error(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from uav_common.bags import STREAM_QOS, cloud_cdr, connect
    from uav_common.cloud_layout import pack_detections

    good = pack_detections([1], np.array([[1.0, 2.0]]))
    bad = type(good)(good.fields[1:], good.point_step, 1, good.data, True)  # no 'id'
    bag = tmp_path / 'bad'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = connect(writer, DETECTIONS_TOPIC, 'sensor_msgs/msg/PointCloud2', STREAM_QOS)
        writer.write(conn, 5, cloud_cdr(5, 'cam', bad))
    with pytest.raises(BagError, match=r'bad.*log time 5 ns.*lacks field\(s\) id'):
        read_observation_bag(bag)


def test_cli_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = _write_txt(tmp_path / 'ann' / 'a.txt', 12)
    assert cli.main(['convert-anti-uav', str(source), '--out', str(tmp_path / 'bag'),
                     '--multi-target']) == 0
    assert read_observation_bag(tmp_path / 'bag').multi_target
    with pytest.raises(ConfigError, match='multi_target'):
        ConvertConfig(multi_target='yes')  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match='multi_target'):
        ExportConfig(multi_target=1)  # type: ignore[arg-type]


def test_launcher_points_the_predictor_at_a_bags_detections(tmp_path: Path) -> None:
    """``uav-launch evaluate`` reads the form from the bag's connections (no message)."""
    from launch_scripts.launcher import _detection_arguments
    from uav_common.bag_reader import replay_topic

    source = _write_txt(tmp_path / 'ann' / 'a.txt', 12)
    convert(source, tmp_path / 'single', ConvertConfig())
    convert(source, tmp_path / 'multi', ConvertConfig(multi_target=True))
    assert replay_topic(tmp_path / 'single') == (OBSERVATION_TOPIC, False)
    assert replay_topic(tmp_path / 'multi') == (DETECTIONS_TOPIC, True)
    assert _detection_arguments(tmp_path / 'single', []) == []
    assert _detection_arguments(tmp_path / 'multi', []) == [
        f"predictor.detection_topics:=['{DETECTIONS_TOPIC}']"]
    assert _detection_arguments(tmp_path / 'nowhere', []) == []  # the evaluator says why
    with pytest.raises(BagError, match='no observation or detection topic'):
        replay_topic(tmp_path / 'multi', '/uav/observation')
