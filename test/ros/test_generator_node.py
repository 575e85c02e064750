"""The generator node on loopback DDS, and its ROS-free playback core."""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def _synth(**trajectory):
    from synth_presets import paper_config

    # Fast frame rates keep the tests short; everything else is the paper's preset.
    return paper_config(trajectory={'fps': [40.0, 40.0], **trajectory})


def _paper_parameters():
    """The paper preset as parameter overrides (its short flights keep the test fast)."""
    from rclpy.parameter import Parameter
    from synth_presets import paper_parameters

    return [Parameter(name, value=value) for name, value in paper_parameters()]


def test_playback_plays_records_then_a_nan_frame_with_exact_stamps():
    from uav_synth.pipeline import Rejection, generate_one
    from uav_synth.ros.generator_playback import TargetPlayback

    synth = _synth()
    playback = TargetPlayback(synth, seed=3, target=1, targets=2, count=2, start_ns=10**9)
    frames = []
    while (frame := playback.next_frame()) is not None:
        frames.append(frame)
    assert playback.done and playback.played == 2
    # the records are the accepted candidates among indices 1, 3, 5, ... of seed 3
    candidates = (generate_one(synth, 3, i) for i in range(1, 400, 2))
    expected = list(itertools.islice((r for r in candidates if not isinstance(r, Rejection)), 2))
    separators = [i for i, f in enumerate(frames) if f.point_world is None]
    assert separators == [expected[0].frames, expected[0].frames + expected[1].frames + 1]
    assert all(np.isnan(frames[i].uv_px).all() for i in separators)
    first = frames[:expected[0].frames]
    np.testing.assert_array_equal(np.array([f.uv_px for f in first]), expected[0].track_uv)
    assert [f.first for f in frames].count(True) == 2
    stamps = np.array([f.stamp_ns for f in frames])
    assert stamps[0] == 10**9
    np.testing.assert_array_equal(np.diff(stamps), round(1e9 / 40.0))


def test_playback_gives_up_on_impossible_scenes():
    from uav_common.errors import ConfigError
    from uav_synth.ros.generator_playback import TargetPlayback

    impossible = _synth()
    impossible = dataclasses.replace(impossible, checks=dataclasses.replace(
        impossible.checks, min_frames=1999))
    playback = TargetPlayback(impossible, 0, 0, 1, 1, 0, max_rejections=5)
    with pytest.raises(ConfigError, match='5 consecutive candidates rejected'):
        playback.next_frame()


class Listener:
    def __init__(self, harness, namespaces):
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo
        from visualization_msgs.msg import MarkerArray

        self.node = harness.node('listener')
        self.lock = threading.Lock()
        self.got = {}
        self.subs = []
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for ns in namespaces:
            for name, cls, q in (('observation', PointStamped, qos),
                                 ('camera_info', CameraInfo, qos),
                                 ('ground_truth', PointStamped, qos),
                                 ('markers', MarkerArray, latched)):
                key = f'{ns}/{name}'
                self.got[key] = []
                self.subs.append(self.node.create_subscription(cls, key, self._keep(key), q))

    def _keep(self, key):
        def callback(msg):
            with self.lock:
                self.got[key].append(msg)
        return callback

    def messages(self, key):
        with self.lock:
            return list(self.got[key])


def test_generator_node_publishes_every_stream_of_two_targets(ros_context, wait_for):
    from rclpy.parameter import Parameter

    from uav_common.ros.messages import stamp_to_ns
    from uav_predict.ros.conversions import msg_to_observation
    from uav_synth.ros.conversions import camera_info_to_intrinsics
    from uav_synth.ros.generator_node import GeneratorNode

    namespaces = ('/gen0', '/gen1')
    listener = Listener(ros_context, namespaces)  # first, so no early frame is missed
    overrides = [*_paper_parameters(), Parameter('targets', value=2),
                 Parameter('namespace', value='/gen'),
                 Parameter('count', value=1), Parameter('speedup', value=8.0),
                 Parameter('seed', value=5), Parameter('trajectory.fps', value=[40.0, 40.0]),
                 Parameter('checks.max_frames', value=120)]
    node = GeneratorNode(context=ros_context.context, parameter_overrides=overrides)
    assert wait_for(lambda: all(s.get_publisher_count() > 0 for s in listener.subs))
    ros_context.add(node)
    assert wait_for(node.finished.done, timeout_s=30.0)
    playbacks = [t['playback'] for t in node._targets]
    for t, ns in enumerate(namespaces):
        observations = listener.messages(f'{ns}/observation')
        count = len(observations)
        assert wait_for(lambda ns=ns, n=count: len(listener.messages(f'{ns}/camera_info')) == n)
        obs = [msg_to_observation(m, ns) for m in observations]
        assert all(m.header.frame_id == f'camera_optical_{t}' for m in observations)
        assert np.isnan(obs[-1].uv_px).all() and np.isfinite(obs[0].uv_px).all()
        truth = listener.messages(f'{ns}/ground_truth')
        assert len(truth) == len(obs) - 1  # no ground truth for the 'not seen' frame
        assert all(m.header.frame_id == 'world' for m in truth)
        info = listener.messages(f'{ns}/camera_info')
        assert [stamp_to_ns(m.header.stamp) for m in info] == [o.stamp_ns for o in obs]
        intrinsics = camera_info_to_intrinsics(info[0])
        assert intrinsics == node.synth.camera.resolved_intrinsics
        uv = np.array([o.uv_px for o in obs[:-1]])
        assert ((uv >= 0) & (uv <= [intrinsics.width_px, intrinsics.height_px])).all()
        assert wait_for(lambda ns=ns: len(listener.messages(f'{ns}/markers')) >= 1)
        kinds = [m.ns for m in listener.messages(f'{ns}/markers')[-1].markers]
        assert kinds == ['', f'gen{t}/frustum', f'gen{t}/waypoints', f'gen{t}/path']
        assert playbacks[t].played == 1
        assert not math.isnan(obs[0].uv_px[0])


def test_generator_rejects_ill_typed_and_invalid_scene_parameters(ros_context):
    from rclpy.parameter import Parameter

    from uav_common.errors import ConfigError
    from uav_synth.ros.generator_node import GeneratorNode

    node = ros_context.add(GeneratorNode(context=ros_context.context,
                                         parameter_overrides=[Parameter('count', value=1)]))
    (typed,) = node.set_parameters([Parameter('camera.near_m', value='near')])
    assert not typed.successful and 'camera.near_m' in typed.reason
    (invalid,) = node.set_parameters([Parameter('camera.far_m', value=5.0)])
    assert not invalid.successful and 'far_m' in invalid.reason
    (ok,) = node.set_parameters([Parameter('camera.far_m', value=40.0)])
    assert ok.successful and node.synth.camera.far_m == 40.0
    with pytest.raises(ConfigError, match='speedup'):
        GeneratorNode(context=ros_context.context,
                      parameter_overrides=[Parameter('speedup', value=0.0)])


def test_config_file_holds_known_parameters_with_default_values(project_root):
    import yaml

    from uav_common.ros.parameters import parameter_specs
    from uav_synth.pipeline import SynthConfig
    from uav_synth.ros.generator_config import GeneratorNodeConfig

    def flatten(mapping, prefix=''):
        out = {}
        for key, value in mapping.items():
            if isinstance(value, dict):
                out.update(flatten(value, f'{prefix}{key}.'))
            else:
                out[f'{prefix}{key}'] = value
        return out

    data = yaml.safe_load((project_root / 'config' / 'generator.yaml').read_text())
    values = flatten(data['generator']['ros__parameters'])
    defaults = {s.name: s.default for cls in (GeneratorNodeConfig, SynthConfig)
                for s in parameter_specs(cls)}
    assert {n for n in defaults if '.' not in n and n != 'flight'} <= set(values)
    for name, value in values.items():
        assert name in defaults, f'unknown parameter {name} in generator.yaml'
        assert value == defaults[name], name
