"""Tests of reading a bag's observation topic for replay (real bags written by rosbags)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from uav_common.bag_reader import read_observation_bag
from uav_common.bags import (
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    STREAM_QOS,
    TYPESTORE,
    observation_cdr,
    string_cdr,
)
from uav_common.errors import BagError
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.bag_replay import replayed_sequences
from uav_predict.data.annotations import read_annotations
from uav_predict.data.windows import cut_windows


def _write_txt(path: Path, frames: int, absent: tuple[int, ...] = ()) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ['0,0,0,0\n' if i in absent else f'{5 + 2 * i},{40 - i},6,4\n' for i in range(frames)]
    path.write_text(''.join(lines), encoding='utf-8')
    return path


def test_round_trip_equals_annotations(tmp_path: Path) -> None:
    _write_txt(tmp_path / 'ann' / 'a.txt', 40, absent=(3, 17))
    _write_txt(tmp_path / 'ann' / 'b.txt', 25)
    bag = tmp_path / 'bag'
    convert(tmp_path / 'ann', bag, ConvertConfig(fps=25.0))
    observations = read_observation_bag(bag)
    assert observations.msgtype == OBSERVATION_TYPE
    assert observations.qos == (STREAM_QOS,)
    assert len(observations.messages) == 40 + 1 + 25 + 1
    # the recorded bytes are the CDR of the recorded message, unchanged
    first = observations.messages[0]
    msg = TYPESTORE.deserialize_cdr(first.data, OBSERVATION_TYPE)
    assert (msg.point.x, msg.point.y) == first.uv_px  # type: ignore[attr-defined]
    sequences = replayed_sequences(observations)
    annotations = read_annotations(tmp_path / 'ann')
    assert [s.name for s in sequences] == [a.name for a in annotations]
    for seq, ann in zip(sequences, annotations, strict=True):
        np.testing.assert_array_equal(seq.centers_px, ann.centers_px)
        assert seq.image_size_px == ann.image_size_px
        assert np.all(np.diff(seq.stamps_ns) == 40_000_000)
        assert observations.messages[seq.first_index].stamp_ns == seq.stamps_ns[0]


@pytest.mark.data
def test_real_annotations_give_the_same_windows(shared_data: Path, tmp_path: Path) -> None:
    source = sorted((shared_data / 'anti_uav410' / 'val').glob('*.txt'))[:3]
    folder = tmp_path / 'ann'
    folder.mkdir()
    for path in source:
        (folder / path.name).write_bytes(path.read_bytes())
    bag = tmp_path / 'bag'
    convert(folder, bag, ConvertConfig())
    offline = cut_windows(read_annotations(folder))
    live = cut_windows(replayed_sequences(read_observation_bag(bag)))
    assert len(offline) > 0
    np.testing.assert_array_equal(live.observed_px, offline.observed_px)
    np.testing.assert_array_equal(live.future_px, offline.future_px)
    np.testing.assert_array_equal(live.sequence, offline.sequence)
    np.testing.assert_array_equal(live.start_frame, offline.start_frame)
    np.testing.assert_array_equal(live.clean, offline.clean)


def _bag(path: Path, topics: dict[str, str], writes: list[tuple[str, int, bytes]]) -> Path:
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, ty, typestore=TYPESTORE) for t, ty in topics.items()}
        for topic, t_ns, data in writes:
            writer.write(conns[topic], t_ns, data)
    return path


def test_markers_split_a_bag_without_sequence_table(tmp_path: Path) -> None:
    writes = [(SEQUENCE_TOPIC, 0, string_cdr('first'))]
    writes += [(OBSERVATION_TOPIC, i, observation_cdr(i, np.array([i, 2.0 * i]), 'cam'))
               for i in range(5)]
    writes += [(SEQUENCE_TOPIC, 10, string_cdr('second'))]
    writes += [(OBSERVATION_TOPIC, i, observation_cdr(i, np.array([i, 1.0]), 'cam'))
               for i in range(10, 13)]
    bag = _bag(tmp_path / 'bag', {OBSERVATION_TOPIC: OBSERVATION_TYPE,
                                  SEQUENCE_TOPIC: SEQUENCE_TYPE}, writes)
    sequences = replayed_sequences(read_observation_bag(bag))
    assert [(s.name, s.centers_px.shape[0], s.first_index) for s in sequences] == [
        ('first', 5, 0), ('second', 3, 5)]
    np.testing.assert_array_equal(sequences[1].stamps_ns, [10, 11, 12])


def test_plain_bag_is_one_sequence_named_after_it(tmp_path: Path) -> None:
    writes = [(OBSERVATION_TOPIC, i, observation_cdr(i, np.array([1.0, 2.0]), 'cam'))
              for i in range(4)]
    bag = _bag(tmp_path / 'plain', {OBSERVATION_TOPIC: OBSERVATION_TYPE}, writes)
    (seq,) = replayed_sequences(read_observation_bag(bag))
    assert seq.name == 'plain' and seq.centers_px.shape == (4, 2)


def test_missing_topic_names_bag_and_topic(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'other', {SEQUENCE_TOPIC: SEQUENCE_TYPE},
               [(SEQUENCE_TOPIC, 0, string_cdr('x'))])
    with pytest.raises(BagError, match=r'other.*no topic .*/uav/observation'):
        read_observation_bag(bag)


def test_wrong_type_names_bag_and_type(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'wrong', {OBSERVATION_TOPIC: SEQUENCE_TYPE},
               [(OBSERVATION_TOPIC, 0, string_cdr('x'))])
    with pytest.raises(BagError, match=r'wrong.*std_msgs/msg/String.*PointStamped'):
        read_observation_bag(bag)


def test_empty_topic_is_an_error(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'empty', {OBSERVATION_TOPIC: OBSERVATION_TYPE}, [])
    with pytest.raises(BagError, match=r'empty.*no message'):
        read_observation_bag(bag)


def test_custom_topic_name(tmp_path: Path) -> None:
    writes = [('/cam2/uav', 7, observation_cdr(7, np.array([3.0, 4.0]), 'cam'))]
    bag = _bag(tmp_path / 'custom', {'/cam2/uav': OBSERVATION_TYPE}, writes)
    observations = read_observation_bag(bag, topic='/cam2/uav')
    assert observations.stamps_ns.tolist() == [7]
    np.testing.assert_array_equal(observations.uv_px, [[3.0, 4.0]])


def test_not_a_bag_and_missing_path(tmp_path: Path) -> None:
    (tmp_path / 'folder').mkdir()
    with pytest.raises(BagError, match='folder'):
        read_observation_bag(tmp_path / 'folder')
    with pytest.raises(BagError, match='does not exist'):
        read_observation_bag(tmp_path / 'nowhere')


def test_truncated_mcap_is_a_bag_error(tmp_path: Path) -> None:
    _write_txt(tmp_path / 'a.txt', 30)
    bag = tmp_path / 'bag'
    convert(tmp_path / 'a.txt', bag, ConvertConfig())
    mcap = bag / 'bag.mcap'
    mcap.write_bytes(mcap.read_bytes()[:200])
    with pytest.raises(BagError, match='bag'):
        read_observation_bag(bag)


def test_garbage_message_is_a_bag_error(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'garbage', {OBSERVATION_TOPIC: OBSERVATION_TYPE},
               [(OBSERVATION_TOPIC, 0, b'\x00\x01\x00\x00\x01')])
    with pytest.raises(BagError, match=r'garbage.*not a valid'):
        read_observation_bag(bag)


@pytest.mark.data
def test_committed_sample_bags_match_the_annotations(project_root: Path,
                                                     shared_data: Path) -> None:
    bags = sorted(p for p in (project_root / 'bags').iterdir() if p.is_dir())
    assert len(bags) >= 2
    assert sum(f.stat().st_size for b in bags for f in b.iterdir()) < 600_000
    # the annotation sets the bags were made from (flights_3d holds 3D logs, not annotations)
    by_name = {s.name: s for folder in ('anti_uav410', 'anti_uav_rgbt_sample')
               for s in read_annotations(shared_data / folder)}
    for bag in bags:
        for seq in replayed_sequences(read_observation_bag(bag)):
            np.testing.assert_array_equal(seq.centers_px, by_name[seq.name].centers_px,
                                          err_msg=f'{bag}: {seq.name}')
            assert seq.image_size_px == by_name[seq.name].image_size_px
