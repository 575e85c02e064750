"""Tests of the rosbag2 export: read the bag back with rosbags' AnyReader and compare values."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from uav_common.bags import (
    CAMERA_INFO_TOPIC,
    CAMERA_POSE_TOPIC,
    GROUND_TRUTH_TOPIC,
    OBSERVATION_TOPIC,
    SEQUENCE_TOPIC,
    SEQUENCES_KEY,
)
from uav_common.configuration import from_mapping
from uav_common.errors import ConfigError
from uav_common.mcap_crc import verify_crcs
from uav_common.output_checks import OutputError
from uav_synth.bag_export import ExportConfig, export_bag
from uav_synth.dataset import load_dataset, write_dataset
from uav_synth.pipeline import SynthConfig, generate

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    # A tracking camera, so the per-frame camera pose really changes.
    config = from_mapping(SynthConfig, {'camera': {'motion': {'mode': 'tracking'}},
                                        'trajectory': {'fps': [20, 40]}})
    result = generate(config, 3, 9)
    path = tmp_path_factory.mktemp('bag') / 'ds'
    write_dataset(path, result.records, {'camera': {'near_m': 10.0, 'far_m': 30.0}})
    return load_dataset(path)


def _read(bag: Path) -> tuple[dict[str, list], dict]:
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = {c.topic: c for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out, conns


def test_bag_holds_the_dataset_values(tmp_path, dataset):
    bag = tmp_path / 'synth_bag'
    config = ExportConfig(start_time_s=100.0, gap_s=1.5)
    rows = export_bag(dataset, bag, config)
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'synth_bag.mcap']
    assert verify_crcs(bag / 'synth_bag.mcap').complete  # every chunk, data and summary CRC
    messages, conns = _read(bag)
    assert conns[OBSERVATION_TOPIC].msgtype == 'geometry_msgs/msg/PointStamped'
    assert conns[CAMERA_INFO_TOPIC].msgtype == 'sensor_msgs/msg/CameraInfo'
    assert conns[CAMERA_POSE_TOPIC].msgtype == 'geometry_msgs/msg/PoseStamped'

    obs = messages[OBSERVATION_TOPIC]
    truth = messages[GROUND_TRUTH_TOPIC]
    poses = messages[CAMERA_POSE_TOPIC]
    assert len(obs) == sum(r.frames + 1 for r in dataset)
    assert len(truth) == len(poses) == sum(r.frames for r in dataset)
    i = j = 0
    previous_end = None
    for record, row in zip(dataset, rows, strict=True):
        t0 = row['start_ns']
        if previous_end is not None:
            assert t0 - previous_end == round(1.5e9)  # the gap after the closing NaN
        for k in range(record.frames):
            t_ns, msg = obs[i + k]
            assert t_ns == t0 + round(k * 1e9 / record.fps)
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t_ns
            assert msg.header.frame_id == 'camera_optical_frame'
            assert (msg.point.x, msg.point.y, msg.point.z) == (*record.track_uv[k], 0.0)
            _, gt = truth[j + k]
            assert gt.header.frame_id == 'world'
            np.testing.assert_array_equal([gt.point.x, gt.point.y, gt.point.z],
                                          record.points_world[k])
            _, pose = poses[j + k]
            q = pose.pose.orientation
            R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            # The dataset stores the rotation in float32, a few 1e-8 from orthonormal; the
            # quaternion is of the nearest rotation.
            np.testing.assert_allclose(R, record.camera_rotation_world_from_camera[k],
                                       atol=1e-6)
        end_ns, closing = obs[i + record.frames]
        assert np.isnan(closing.point.x) and np.isnan(closing.point.y)
        assert end_ns == t0 + round(record.frames * 1e9 / record.fps)
        previous_end = end_ns
        i += record.frames + 1
        j += record.frames
    assert rows[0]['start_ns'] == 100 * 10**9

    infos = messages[CAMERA_INFO_TOPIC]
    assert len(infos) == len(dataset)
    for (t_ns, info), record, row in zip(infos, dataset, rows, strict=True):
        intr = record.intrinsics
        assert t_ns == row['start_ns']
        assert (info.width, info.height) == (intr.width_px, intr.height_px)
        np.testing.assert_array_equal(info.k.reshape(3, 3), intr.matrix)
        assert info.distortion_model == 'plumb_bob'
        np.testing.assert_array_equal(info.d, intr.distortion)
    names = [m.data for _, m in messages[SEQUENCE_TOPIC]]
    assert names == [f'synth_{r.index:06d}' for r in dataset]


def test_bag_records_real_qos_profiles_and_sequence_table(tmp_path, dataset):
    bag = tmp_path / 'b'
    export_bag(dataset, bag)
    _, conns = _read(bag)
    obs_qos, = conns[OBSERVATION_TOPIC].ext.offered_qos_profiles
    assert obs_qos.reliability == QosReliability.RELIABLE
    assert obs_qos.durability == QosDurability.VOLATILE and obs_qos.depth == 10
    info_qos, = conns[CAMERA_INFO_TOPIC].ext.offered_qos_profiles
    assert info_qos.durability == QosDurability.TRANSIENT_LOCAL
    metadata = (bag / 'metadata.yaml').read_text()
    assert 'offered_qos_profiles' in metadata and 'mcap' in metadata
    info = yaml.safe_load(metadata)['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    table = json.loads(info['custom_data'][SEQUENCES_KEY])
    assert [row['index'] for row in table] == [r.index for r in dataset]


def test_existing_bag_is_not_clobbered(tmp_path, dataset):
    bag = tmp_path / 'b'
    export_bag(dataset, bag)
    before = (bag / 'b.mcap').read_bytes()
    with pytest.raises(OutputError, match='already exists'):
        export_bag(dataset, bag)
    assert (bag / 'b.mcap').read_bytes() == before
    export_bag(dataset, bag, overwrite=True)
    assert not any(p.name.endswith('.partial') for p in tmp_path.iterdir())


def test_invalid_export_config():
    with pytest.raises(ConfigError, match='gap_s'):
        ExportConfig(gap_s=0.0)
