"""Bag integrity: the project's bags carry CRC-32s and corrupt bags are refused.

Real bags written by ``uav-predict convert-anti-uav`` (and by rosbags directly for a bag
without CRCs), real bit flips in the files, the real reader, the real evaluator process.
"""

from __future__ import annotations

import logging
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from uav_common.bag_reader import read_observation_bag, verify_bag
from uav_common.bags import (
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    STREAM_QOS,
    TYPESTORE,
    observation_cdr,
)
from uav_common.errors import BagError
from uav_common.mcap_crc import McapCrcError, verify_crcs, write_crcs
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.bag_replay import replayed_sequences

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def _converted_bag(tmp_path: Path, name: str = 'bag') -> Path:
    """30 frames; frame 7 has its box centre at u = 279.0 px."""
    lines = [f'{5 + 2 * i},{40 - i},6,4' for i in range(30)]
    lines[7] = '277,33,4,4'  # centre (279, 35)
    source = tmp_path / 'seq.txt'
    source.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    bag = tmp_path / name
    result = subprocess.run([sys.executable, '-m', 'uav_predict.cli', 'convert-anti-uav',
                             str(source), '--out', str(bag)], capture_output=True, text=True,
                            check=False, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return bag


def _flip(path: Path, offset: int, mask: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= mask
    path.write_bytes(bytes(data))


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    message = str(exc.value)
    assert '\n' not in message
    return message


def test_converted_bag_carries_every_crc_and_rosbags_still_reads_it(tmp_path: Path) -> None:
    bag = _converted_bag(tmp_path)
    (report,) = verify_bag(bag)
    assert report.complete and report.chunks == 1
    with Reader(bag) as reader:  # rosbags checks non-zero chunk CRCs itself
        assert sum(1 for _ in reader.messages()) == 33
    (seq,) = replayed_sequences(read_observation_bag(bag))
    assert seq.centers_px[7].tolist() == [279.0, 35.0]


def test_a_flipped_payload_bit_is_refused_naming_bag_and_chunk(tmp_path: Path) -> None:
    bag = _converted_bag(tmp_path)
    mcap = bag / 'bag.mcap'
    at = mcap.read_bytes().index(struct.pack('<d', 279.0))
    _flip(mcap, at + 6, 0x40)  # exponent bit: 279.0 -> 17.4375, a plausible pixel value
    assert struct.unpack('<d', mcap.read_bytes()[at:at + 8])[0] == 17.4375
    with pytest.raises(BagError) as info:
        read_observation_bag(bag)
    message = _one_line(info)
    assert message.startswith(f'bag {bag} is corrupt: {mcap}: chunk 0 ')
    assert 'fails its CRC check' in message


def test_a_flipped_bit_outside_the_chunks_fails_the_section_crcs(tmp_path: Path) -> None:
    bag = _converted_bag(tmp_path)
    mcap = bag / 'bag.mcap'
    data = mcap.read_bytes()
    _flip(mcap, data.index(b'serialized_metadata') + 40, 0x01)  # in the data section
    with pytest.raises(BagError, match='data section fails its CRC check') as info:
        read_observation_bag(bag)
    _one_line(info)
    mcap.write_bytes(data)
    summary_start = struct.unpack_from('<Q', data, len(data) - 8 - 20)[0]
    _flip(mcap, summary_start + 12, 0x01)  # a schema name in the summary
    with pytest.raises(BagError, match='summary section fails its CRC check'):
        read_observation_bag(bag)


def test_an_edited_sequence_table_is_refused(tmp_path: Path) -> None:
    bag = _converted_bag(tmp_path)
    meta = bag / 'metadata.yaml'
    text = meta.read_text(encoding='utf-8')
    assert '"frames": 30' in text
    meta.write_text(text.replace('"frames": 30', '"frames": 20'), encoding='utf-8')
    with pytest.raises(BagError, match='differs from the CRC-checked copy') as info:
        read_observation_bag(bag)
    _one_line(info)


def test_truncated_or_garbled_mcap_is_one_line(tmp_path: Path) -> None:
    bag = _converted_bag(tmp_path)
    mcap = bag / 'bag.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError, match='truncated') as info:
        read_observation_bag(bag)
    _one_line(info)
    garbled = bytearray(data)
    garbled[9:17] = (2 ** 62).to_bytes(8, 'little')  # the header record's length
    mcap.write_bytes(bytes(garbled))
    with pytest.raises(McapCrcError, match='runs past the end'):
        verify_crcs(mcap)
    mcap.write_bytes(b'not an mcap file at all')
    with pytest.raises(McapCrcError, match='not an mcap file'):
        write_crcs(mcap)


def test_a_bag_without_crcs_is_read_with_a_warning(tmp_path: Path,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    bag = tmp_path / 'foreign'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(OBSERVATION_TOPIC, OBSERVATION_TYPE, typestore=TYPESTORE,
                                     offered_qos_profiles=[STREAM_QOS])
        for i in range(3):
            writer.write(conn, i, observation_cdr(i, np.array([1.0, 2.0]), 'cam'))
    caplog.set_level(logging.WARNING, logger='uav_predict.bag_replay')
    observations = read_observation_bag(bag)
    assert len(observations.messages) == 3
    assert 'no CRC to check' in caplog.text and 'foreign.mcap' in caplog.text


def test_write_crcs_is_idempotent_and_a_convert_is_reproducible(tmp_path: Path) -> None:
    (tmp_path / 'x').mkdir()
    (tmp_path / 'y').mkdir()
    first = _converted_bag(tmp_path / 'x')
    second = _converted_bag(tmp_path / 'y')
    data = (first / 'bag.mcap').read_bytes()
    assert data == (second / 'bag.mcap').read_bytes()  # byte for byte, CRCs included
    write_crcs(first / 'bag.mcap')
    assert (first / 'bag.mcap').read_bytes() == data


def test_convert_in_process_writes_crcs(tmp_path: Path) -> None:
    source = tmp_path / 'a.txt'
    source.write_text('1,2,3,4\n5,6,7,8\n', encoding='utf-8')
    convert(source, tmp_path / 'b', ConvertConfig())
    assert verify_crcs(tmp_path / 'b' / 'b.mcap').complete


def test_committed_sample_bags_carry_crcs() -> None:
    bags = sorted(p for p in (PROJECT_ROOT / 'bags').iterdir() if p.is_dir())
    assert bags
    for bag in bags:
        assert all(r.complete for r in verify_bag(bag)), bag


@pytest.mark.ros
def test_the_evaluator_refuses_a_corrupt_bag_with_one_line(tmp_path: Path) -> None:
    from uav_common.dds_env import loopback_dds_env

    bag = _converted_bag(tmp_path)
    mcap = bag / 'bag.mcap'
    _flip(mcap, mcap.read_bytes().index(struct.pack('<d', 279.0)) + 6, 0x40)
    result = subprocess.run(
        [sys.executable, '-m', 'uav_predict.ros.evaluator_node', '--ros-args',
         '-p', f'bag:={bag}', '-p', f'output_dir:={tmp_path / "out"}', '-p', 'model:=kalman_cv'],
        env=loopback_dds_env(), capture_output=True, text=True, timeout=90, check=False)
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert f'bag {bag} is corrupt' in output and 'chunk 0' in output
    assert 'Traceback' not in output
    assert not (tmp_path / 'out' / 'metrics.csv').exists()


@pytest.fixture(scope='module')
def pristine(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes, np.ndarray]:
    """A converted bag, its mcap bytes and its replayed observations."""
    bag = _converted_bag(tmp_path_factory.mktemp('pristine'))
    (seq,) = replayed_sequences(read_observation_bag(bag))
    return bag, (bag / 'bag.mcap').read_bytes(), seq.centers_px


@given(where=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
@settings(max_examples=200, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_no_flipped_bit_anywhere_changes_the_replay_silently(
        pristine: tuple[Path, bytes, np.ndarray], where: float, bit: int) -> None:
    bag, data, centres = pristine
    flipped = bytearray(data)
    flipped[int(where * len(data))] ^= 1 << bit
    (bag / 'bag.mcap').write_bytes(bytes(flipped))
    try:
        (seq,) = replayed_sequences(read_observation_bag(bag))
    except BagError as exc:
        assert '\n' not in str(exc)
    else:  # read without error: then not one observation may differ
        np.testing.assert_array_equal(seq.centers_px, centres)
    finally:
        (bag / 'bag.mcap').write_bytes(data)
