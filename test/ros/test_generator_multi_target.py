"""The generator with several UAVs in one camera, both outputs, and its camera pose / static
transform (loopback DDS, real subscribers)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from synth_presets import paper_parameters

pytestmark = pytest.mark.ros

# The paper preset (short flights, a static camera several UAVs can share), made faster.
FAST = [*paper_parameters(), ('trajectory.fps', [10.0, 20.0]), ('checks.max_frames', 60),
        ('count', 2),
        ('speedup', 20.0), ('seed', 4)]


class Recorder:
    """Keeps every message of the given (topic, type, latched) subscriptions."""

    def __init__(self, harness, topics):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.node = harness.node('recorder')
        self.lock = threading.Lock()
        self.got = {topic: [] for topic, _, _ in topics}
        self.subs = []
        for topic, cls, latched in topics:
            qos = (QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL) if latched
                   else QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
            self.subs.append(self.node.create_subscription(cls, topic, self._keep(topic), qos))

    def _keep(self, topic):
        def callback(msg):
            with self.lock:
                self.got[topic].append(msg)
        return callback

    def __getitem__(self, topic):
        with self.lock:
            return list(self.got[topic])


def _node(harness, wait_for, recorder, **params):
    from rclpy.parameter import Parameter

    from uav_synth.ros.generator_node import GeneratorNode

    overrides = [Parameter(k, value=v) for k, v in [*FAST, *params.items()]]
    node = GeneratorNode(context=harness.context, parameter_overrides=overrides)
    assert wait_for(lambda: all(s.get_publisher_count() > 0 for s in recorder.subs))
    harness.add(node)
    assert wait_for(node.finished.done, timeout_s=60.0)
    return node


def _expected(node):
    """Per UAV, the frames its playback would give (a fresh, identical playback)."""
    from uav_synth.ros.generator_playback import TargetPlayback

    out = []
    for t, target in enumerate(node._targets):
        played = target['playback']
        playback = TargetPlayback(node.synth, node.config.seed, t, node.config.uavs,
                                  node.config.count, 0, node.config.max_rejections)
        frames = []
        while (frame := playback.next_frame()) is not None:
            frames.append(frame)
        assert playback.played == played.played == node.config.count
        out.append(frames)
    return out


def test_three_uavs_in_one_camera_per_topic(ros_context, wait_for):
    from geometry_msgs.msg import PointStamped

    from uav_common.ros.messages import stamp_to_ns

    topics = [(f'/uav{u}/{name}', PointStamped, False) for u in range(3)
              for name in ('observation', 'ground_truth')]
    recorder = Recorder(ros_context, topics)
    node = _node(ros_context, wait_for, recorder, uavs=3)
    expected = _expected(node)
    records = [f.record for frames in expected for f in frames]
    # one camera: the same pose and frame rate in every trajectory of every UAV
    assert len({r.fps for r in records}) == 1
    assert all(np.array_equal(r.camera_position_world[0], records[0].camera_position_world[0])
               and np.array_equal(r.camera_rotation_world_from_camera[0],
                                  records[0].camera_rotation_world_from_camera[0])
               for r in records)
    starts = []
    for u, frames in enumerate(expected):
        count = len(frames)
        assert wait_for(lambda u=u, n=count: len(recorder[f'/uav{u}/observation']) == n)
        observations = recorder[f'/uav{u}/observation']
        assert {m.header.frame_id for m in observations} == {'camera_optical'}
        uv = np.array([[m.point.x, m.point.y] for m in observations])
        np.testing.assert_array_equal(uv, np.array([f.uv_px for f in frames]))
        stamps = np.array([stamp_to_ns(m.header.stamp) for m in observations])
        starts.append(stamps[0])
        np.testing.assert_array_equal(np.diff(stamps), round(1e9 / records[0].fps))
        assert {f.record.index % 3 for f in frames} == {u}
    assert len(set(starts)) == 1  # one timeline


def test_multi_target_output_one_cloud_per_frame(ros_context, wait_for):
    from sensor_msgs.msg import CameraInfo, PointCloud2

    from uav_predict.ros.conversions import cloud_to_detections

    recorder = Recorder(ros_context, [('/camera/detections', PointCloud2, False),
                                      ('/camera/camera_info', CameraInfo, False)])
    node = _node(ros_context, wait_for, recorder, uavs=2, output='multi_target')
    assert node._targets[0]['observation'] is None
    expected = _expected(node)
    frames_per_tick = max(len(f) for f in expected)
    assert wait_for(lambda: len(recorder['/camera/detections']) == frames_per_tick)
    clouds = [cloud_to_detections(m) for m in recorder['/camera/detections']]
    infos = recorder['/camera/camera_info']
    assert wait_for(lambda: len(recorder['/camera/camera_info']) == frames_per_tick)
    for k, cloud in enumerate(clouds):
        flying = [frames[k] for frames in expected if k < len(frames)]
        assert cloud.frame_id == 'camera_optical'
        assert cloud.ids.tolist() == [f.record.index for f in flying]
        np.testing.assert_array_equal(cloud.uv_px, np.array(
            [f.uv_px for f in flying]).astype(np.float32))
        assert {f.stamp_ns for f in flying} == {cloud.stamp_ns - clouds[0].stamp_ns}
    # a new trajectory is a new id; its closing frame is a NaN point of the old one
    ids = [i for c in clouds for i in c.ids.tolist()]
    assert len(set(ids)) == 2 * node.config.count
    assert sum(np.isnan(c.uv_px).any(axis=1).sum() for c in clouds) == 2 * node.config.count
    assert infos[0].header.frame_id == 'camera_optical' and infos[0].width > 0


def test_camera_pose_and_static_transform(ros_context, wait_for):
    from geometry_msgs.msg import PoseStamped
    from scipy.spatial.transform import Rotation

    from uav_synth.ros.generator_playback import TargetPlayback

    recorder = Recorder(ros_context, [('/camera/pose', PoseStamped, True)])
    node = _node(ros_context, wait_for, recorder, count=1)
    assert wait_for(lambda: len(recorder['/camera/pose']) == 1)
    (pose,) = recorder['/camera/pose']
    record = TargetPlayback(node.synth, 4, 0, 1, 1, 0).next_frame().record
    assert pose.header.frame_id == 'world'
    p, q = pose.pose.position, pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], record.camera_position_world[0])
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    # the record's rotation is float32 (a few 1e-8 from orthonormal): the quaternion is of
    # the nearest rotation
    np.testing.assert_allclose(R, record.camera_rotation_world_from_camera[0], atol=1e-6)
    # optical frame: z (forward) points from the camera towards the UAV, y (down) downwards
    towards = record.points_world[0] - record.camera_position_world[0]
    assert R[:, 2] @ towards > 0 and R[2, 1] < 0
    # a late subscriber still gets it (latched)
    late = Recorder(ros_context, [('/camera/pose', PoseStamped, True)])
    assert wait_for(lambda: len(late['/camera/pose']) == 1)


def test_static_transform_on_tf_static(ros_context, wait_for):
    """``/tf_static`` (needs tf2_msgs, which the PyPI wheels lack: then the node says so)."""
    pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs is not installed (not on PyPI)')
    from tf2_msgs.msg import TFMessage

    recorder = Recorder(ros_context, [('/tf_static', TFMessage, True)])
    node = _node(ros_context, wait_for, recorder, count=1)
    assert wait_for(lambda: len(recorder['/tf_static']) >= 1)
    (transform,) = recorder['/tf_static'][-1].transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ('world', 'camera_optical')
    assert node is not None


def test_camera_transform_conversion():
    from scipy.spatial.transform import Rotation

    from uav_synth.camera import rotation_from_heading_inclination
    from uav_synth.ros.conversions import camera_transform, transform_to_pose

    R = rotation_from_heading_inclination(0.3, 0.2)
    msg = camera_transform(5, 'world', 'cam', np.array([0.0, 0.0, 1.5]), R)
    assert (msg.header.frame_id, msg.child_frame_id) == ('world', 'cam')
    q = msg.transform.rotation
    np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), R,
                               atol=1e-12)
    pose = transform_to_pose(msg)
    assert pose.pose.position.z == 1.5 and pose.header.frame_id == 'world'


def test_invalid_combinations_name_the_field(ros_context):
    from rclpy.parameter import Parameter

    from uav_common.errors import ConfigError
    from uav_synth.ros.generator_config import GeneratorNodeConfig
    from uav_synth.ros.generator_node import GeneratorNode

    with pytest.raises(ConfigError, match=r'^targets='):
        GeneratorNodeConfig(targets=2, uavs=2)
    with pytest.raises(ConfigError, match=r'^targets='):
        GeneratorNodeConfig(targets=2, output='multi_target')
    with pytest.raises(ConfigError, match=r'^output='):
        GeneratorNodeConfig(output='clouds')
    with pytest.raises(ConfigError, match=r'^camera\.motion\.mode='):
        GeneratorNode(context=ros_context.context, parameter_overrides=[
            Parameter('uavs', value=2), Parameter('camera.motion.mode', value='tracking')])
    node = ros_context.add(GeneratorNode(context=ros_context.context, parameter_overrides=[
        Parameter('uavs', value=2), Parameter('count', value=1),
        Parameter('camera.motion.mode', value='static')]))
    (moving,) = node.set_parameters([Parameter('camera.motion.mode', value='sinusoid')])
    assert not moving.successful and 'camera.motion.mode' in moving.reason
    camera = node.synth.camera
    (ok,) = node.set_parameters([Parameter('camera.height_m', value=[5.0, 6.0])])
    assert ok.successful and node.synth.camera.height_m == camera.height_m  # camera stays


def test_one_uav_is_todays_generator():
    """uavs 1 / per_topic: the node's streams are today's (same playback, no pinning)."""
    from uav_synth.ros.generator_config import GeneratorNodeConfig

    config = GeneratorNodeConfig()
    assert (config.uavs, config.output, config.streams, config.one_camera) == (
        1, 'per_topic', 1, False)


def test_one_uav_multi_target_keeps_its_own_cameras(ros_context, wait_for):
    """uavs 1 with output multi_target: today's playback (a camera per trajectory), each
    frame a one-point cloud on /camera/detections."""
    from sensor_msgs.msg import PointCloud2

    from uav_predict.ros.conversions import cloud_to_detections
    from uav_synth.ros.generator_playback import TargetPlayback

    recorder = Recorder(ros_context, [('/camera/detections', PointCloud2, False)])
    node = _node(ros_context, wait_for, recorder, output='multi_target')
    assert node.camera is None
    playback = TargetPlayback(node.synth, 4, 0, 1, 2, 0)
    frames = []
    while (frame := playback.next_frame()) is not None:
        frames.append(frame)
    assert wait_for(lambda: len(recorder['/camera/detections']) == len(frames))
    clouds = [cloud_to_detections(m) for m in recorder['/camera/detections']]
    assert [c.ids.tolist() for c in clouds] == [[f.record.index] for f in frames]
    np.testing.assert_array_equal(np.concatenate([c.uv_px for c in clouds]),
                                  np.array([f.uv_px for f in frames]).astype(np.float32))
