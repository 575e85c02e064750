"""The ``generator`` node: synthetic UAV trajectories published live, like a camera would.

For each of ``targets`` independent targets (each with its own sampled camera), trajectories
from :func:`uav_synth.pipeline.generate_one` are played one after another. Per target
``<ns>`` (``/uav`` for one target, ``/uav0``, ``/uav1``, ... for several) and per frame:

* ``<ns>/observation`` (``geometry_msgs/PointStamped``): pixel ``(u, v)`` in x, y, in the
  camera optical frame; after each trajectory one NaN frame ends the track (track contract);
* ``<ns>/camera_info`` (``sensor_msgs/CameraInfo``) of the trajectory's camera;
* ``<ns>/ground_truth`` (``geometry_msgs/PointStamped``): the UAV position in the world frame;

and once per trajectory ``<ns>/markers`` (``visualization_msgs/MarkerArray``, transient
local): camera frustum, waypoints and the 3D path.

Several UAVs in one camera (``uavs > 1``, with ``targets`` 1): the camera's pose (height,
inclination, heading) and frame rate are drawn once from the scene ranges (stream
``SeedSequence(seed, spawn_key=(1,))``) and every trajectory is sampled in that camera, so
all UAVs share one static camera, one frame rate and one timeline (a moving camera cannot
follow several targets: ``camera.motion.mode`` must be ``static``; later changes of the pose
ranges and ``trajectory.fps`` do not move the camera). UAV ``u`` plays the candidates
``u, u + uavs, ...`` one after another, like a target. ``output`` says how the observations
go out:

* ``per_topic`` (default): each UAV on its own ``/uav<u>/observation`` and
  ``/uav<u>/camera_info`` (the same ``camera_frame`` for all: one camera);
* ``multi_target``: one detection ``sensor_msgs/PointCloud2`` per camera frame on
  ``detections_topic`` (default ``/camera/detections``; layout in docs/ROS_INTERFACE.md),
  ``id`` = the trajectory's candidate index, so every new trajectory is a new track (and the
  id reproduces it: ``generate_one(synth, seed, id)``); a UAV's closing frame is a NaN point
  of its id (target lost, ends the track); the camera info goes to ``camera_info`` beside
  the detections topic (``/camera/camera_info``, latched).

Ground truth and markers stay per UAV (``<ns>/ground_truth``, ``<ns>/markers``) in both.

The camera pose: ``<camera>/pose`` (``geometry_msgs/PoseStamped`` in ``world_frame``,
latched; ``<camera>`` is the detections topic's namespace, ``/camera``, numbered per target
when ``targets > 1``) and the static transform ``world_frame`` -> camera optical frame on
``/tf_static`` (tf2_ros' StaticTransformBroadcaster, else a transient-local ``TFMessage``
publisher) when ``tf2_msgs`` is installed; without it (the PyPI wheels have none) the node
says so once and the pose topic is the only one. Both are sent at each trajectory start when
the camera changes (the first frame's pose; a moving camera turns during the track).

Stamps follow a synthetic timeline that starts at the node clock's time at start-up and
advances by one frame period of the current trajectory per frame, so it stays exact even
when publishing faster than real time (``speedup``). Target ``t`` of ``targets`` uses the
candidate indices ``t, t + targets, t + 2 targets, ...`` of ``seed`` (rejected candidates are
skipped), so every run with the same parameters publishes the same data.

Parameters: the node's own (:class:`uav_synth.ros.generator_config.GeneratorNodeConfig`)
plus every field of :class:`uav_synth.pipeline.SynthConfig` as a dotted parameter
(``camera.near_m``, ``trajectory.fps``, ...; see ``config/generator.yaml``). What it plays is
:mod:`uav_synth.ros.generator_playback`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any, TypedDict

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rclpy.timer import Timer
from sensor_msgs.msg import CameraInfo, PointCloud2
from visualization_msgs.msg import MarkerArray

from uav_common.cloud_layout import pack_detections
from uav_common.errors import ConfigError
from uav_common.ros.messages import header
from uav_common.ros.node_main import print_invalid_parameters, run_node, spin_until_stopped
from uav_common.ros.parameters import (
    config_from_values,
    current_values,
    declare_config_parameters,
)
from uav_common.track_contract import END_OF_TRACK_Z
from uav_synth.camera import frustum_corners
from uav_synth.dataset import TrajectoryRecord
from uav_synth.pipeline import SynthConfig
from uav_synth.ros.conversions import (
    camera_transform,
    detections_message,
    intrinsics_to_camera_info,
    point_world_to_msg,
    scene_markers,
    transform_to_pose,
)
from uav_synth.ros.generator_config import (
    READ_ONLY,
    GeneratorNodeConfig,
    camera_pose_topic,
    target_camera_frame,
    target_namespace,
)
from uav_synth.ros.generator_playback import Frame, TargetPlayback, pin_camera, shared_camera
from uav_synth.ros.static_transforms import StaticTransforms

NODE_NAME = 'generator'


class _Streams(TypedDict):
    """One target's (or UAV's) playback, publishers and timer."""

    playback: TargetPlayback
    camera_frame: str
    observation: Publisher | None  # None in the multi-target output
    camera_info: Publisher | None  # None in the multi-target output
    ground_truth: Publisher
    markers: Publisher
    pose_topic: str
    timer: Timer | None
    period_s: float | None


class GeneratorNode(Node):
    """See the module docstring.

    Args:
        context: rclpy context (tests use their own).
        parameter_overrides: Initial parameter values (as from ``--ros-args -p``).
        **kwargs: Passed to ``rclpy.node.Node``.
    """

    def __init__(self, *, context: rclpy.context.Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         **kwargs)
        self._node_specs = declare_config_parameters(self, GeneratorNodeConfig,
                                                     read_only=READ_ONLY)
        self._synth_specs = declare_config_parameters(self, SynthConfig)
        self.config = config_from_values(GeneratorNodeConfig, self._node_specs,
                                         current_values(self, self._node_specs))
        self.synth = config_from_values(SynthConfig, self._synth_specs,
                                        current_values(self, self._synth_specs))
        #: The shared camera of several UAVs (None: every trajectory samples its own).
        self.camera = (shared_camera(self.synth, self.config.seed) if self.config.one_camera
                       else None)
        if self.camera is not None:
            self.synth = pin_camera(self.synth, self.camera)
        self.finished = Future()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        start_ns = self.get_clock().now().nanoseconds
        config = self.config
        multi = config.output == 'multi_target'
        self._targets: list[_Streams] = [self._target_streams(t, start_ns, qos, latched)
                                         for t in range(config.streams)]
        self._detections: Publisher | None = None
        self._camera_info: Publisher | None = None
        if multi:
            self._detections = self.create_publisher(PointCloud2, config.detections_topic, qos)
            self._camera_info = self.create_publisher(
                CameraInfo, f'{config.camera_namespace}/camera_info', latched)
        self._poses = {topic: self.create_publisher(PoseStamped, topic, latched)
                       for topic in dict.fromkeys(t['pose_topic'] for t in self._targets)}
        self._sent_transforms: dict[str, tuple] = {}
        self._tf = StaticTransforms(self, latched)
        if not self._tf.available:
            self.get_logger().info(
                'tf2_msgs is not installed: no static transform on /tf_static; the camera '
                'pose goes to ' + ', '.join(self._poses))
        self._camera_timer: Timer | None = None
        self._camera_period_s: float | None = None
        if config.one_camera:
            self._schedule_camera()
        else:
            for t in range(config.streams):
                self._schedule(t)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        where = ('in one camera' if config.one_camera else 'one camera each')
        self.get_logger().info(
            f'publishing {config.streams} target(s) {where} ({config.output}), seed '
            f'{config.seed}, count {config.count or "forever"}, speedup {config.speedup}')

    def _target_streams(self, t: int, start_ns: int, qos: QoSProfile,
                        latched: QoSProfile) -> _Streams:
        """Target ``t``'s playback and publishers (its own camera topics only with ``per_topic``
        output; the multi-target output shares the camera's)."""
        config = self.config
        multi = config.output == 'multi_target'
        ns = target_namespace(config, t)
        playback = TargetPlayback(self.synth, config.seed, t, config.streams,
                                  config.count, start_ns, config.max_rejections)
        return {
            'playback': playback,
            'camera_frame': target_camera_frame(config, t),
            'observation': (None if multi else
                            self.create_publisher(PointStamped, f'{ns}/observation', qos)),
            # Latched (depth 1): a late subscriber still gets the current camera.
            'camera_info': (None if multi else
                            self.create_publisher(CameraInfo, f'{ns}/camera_info', latched)),
            'ground_truth': self.create_publisher(PointStamped, f'{ns}/ground_truth', qos),
            'markers': self.create_publisher(MarkerArray, f'{ns}/markers', latched),
            'pose_topic': camera_pose_topic(config, t),
            'timer': None,
            'period_s': None,
        }

    def _schedule_camera(self) -> None:
        """(Re)create the shared camera's timer at its frame rate x speedup."""
        assert self.camera is not None
        period = 1.0 / self.camera[3] / self.config.speedup
        if self._camera_timer is not None and self._camera_period_s == period:
            return
        if self._camera_timer is not None:
            self.destroy_timer(self._camera_timer)
        self._camera_timer = self.create_timer(period, self._tick_camera)
        self._camera_period_s = period

    def _schedule(self, t: int) -> None:
        """(Re)create target ``t``'s timer at its current trajectory's rate x speedup."""
        target = self._targets[t]
        period = target['playback'].period_s / self.config.speedup
        if target['timer'] is not None and target['period_s'] == period:
            return
        if target['timer'] is not None:
            self.destroy_timer(target['timer'])
        target['timer'] = self.create_timer(period, lambda t=t: self._tick(t))
        target['period_s'] = period

    def _on_set_parameters(self, parameters: Sequence[Parameter]) -> SetParametersResult:
        node_values = current_values(self, self._node_specs)
        synth_values = current_values(self, self._synth_specs)
        for parameter in parameters:
            if parameter.name in node_values:
                node_values[parameter.name] = parameter.value
            elif parameter.name in synth_values:
                synth_values[parameter.name] = parameter.value
            else:
                reason = f'unknown parameter {parameter.name!r}'
                self.get_logger().warning(f'rejected parameter change: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        try:
            config = config_from_values(GeneratorNodeConfig, self._node_specs, node_values)
            synth = config_from_values(SynthConfig, self._synth_specs, synth_values)
            if self.camera is not None:  # the shared camera stays where it is
                synth = pin_camera(synth, self.camera)
        except ConfigError as exc:
            self.get_logger().warning(f'rejected parameter change: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self.config, self.synth = config, synth
        for target in self._targets:  # takes effect from each target's next trajectory
            target['playback'].synth = synth
            target['playback'].count = config.count
        if self.camera is not None:
            self._schedule_camera()  # speedup
        return SetParametersResult(successful=True)

    def _next_frame(self, t: int) -> Frame | None:
        """Target ``t``'s next frame; None when it is done (or gave up on its scene)."""
        playback: TargetPlayback = self._targets[t]['playback']
        try:
            return playback.next_frame()
        except ConfigError as exc:
            self.get_logger().error(f'target {t}: {exc}')
            playback.count = max(playback.played, 1)  # stop this target
            playback.played = playback.count
            return None

    def _finish_if_done(self) -> None:
        finished = all(tg['playback'].done or tg['timer'] is None or tg['timer'].is_canceled()
                       for tg in self._targets)
        if self._camera_timer is not None:
            finished = all(tg['playback'].done for tg in self._targets)
        if finished and not self.finished.done():
            if self._camera_timer is not None:
                self._camera_timer.cancel()
            self.get_logger().info('all trajectories published')
            self.finished.set_result(True)

    def _tick_camera(self) -> None:
        """One frame of the shared camera: every UAV that is still flying."""
        frames = [(t, frame) for t in range(len(self._targets))
                  if (frame := self._next_frame(t)) is not None]
        if not frames:
            self._finish_if_done()
            return
        stamp_ns = frames[0][1].stamp_ns  # one frame rate, one start: the stamps agree
        for t, frame in frames:
            self._publish(t, frame)
        if self._detections is not None:
            self._publish_detections(stamp_ns, frames)

    def _tick(self, t: int) -> None:
        target = self._targets[t]
        frame = self._next_frame(t)
        if frame is None:
            if target['timer'] is not None:
                target['timer'].cancel()
            self._finish_if_done()
            return
        if frame.first:
            self._schedule(t)
        self._publish(t, frame)
        if self._detections is not None:
            self._publish_detections(frame.stamp_ns, [(t, frame)])

    def _publish(self, t: int, frame: Frame) -> None:
        """Target ``t``'s own streams of ``frame`` (observation and camera info only in the
        per-topic output)."""
        target = self._targets[t]
        record = frame.record
        camera_frame = target['camera_frame']
        world = self.config.world_frame
        if frame.first:
            target['markers'].publish(self._markers(record, frame.stamp_ns, t))
            self._send_camera_pose(t, record, frame.stamp_ns)
        observation, camera_info = target['observation'], target['camera_info']
        if observation is not None and camera_info is not None:
            msg = PointStamped()
            msg.header = header(frame.stamp_ns, camera_frame)
            msg.point.x, msg.point.y = float(frame.uv_px[0]), float(frame.uv_px[1])
            if frame.point_world is None:  # the separator after a trajectory ends its track
                msg.point.z = END_OF_TRACK_Z
            observation.publish(msg)
            camera_info.publish(
                intrinsics_to_camera_info(record.intrinsics, frame.stamp_ns, camera_frame))
        if frame.point_world is not None:
            target['ground_truth'].publish(point_world_to_msg(frame.point_world,
                                                              frame.stamp_ns, world))

    def _publish_detections(self, stamp_ns: int, frames: list[tuple[int, Frame]]) -> None:
        """One detection cloud of the camera: a point per UAV, id = candidate index."""
        ids = [frame.record.index for _, frame in frames]
        uv = np.array([frame.uv_px for _, frame in frames], dtype=float).reshape(-1, 2)
        camera_frame = self._targets[frames[0][0]]['camera_frame']
        assert self._detections is not None and self._camera_info is not None  # multi_target
        self._detections.publish(detections_message(pack_detections(ids, uv), stamp_ns,
                                                    camera_frame))
        self._camera_info.publish(intrinsics_to_camera_info(frames[0][1].record.intrinsics,
                                                            stamp_ns, camera_frame))

    def _send_camera_pose(self, t: int, record: TrajectoryRecord, stamp_ns: int) -> None:
        """The pose and static transform of target ``t``'s camera, when it changed."""
        target = self._targets[t]
        position = record.camera_position_world[0]
        rotation = record.camera_rotation_world_from_camera[0]
        key = (tuple(position.tolist()), tuple(rotation.ravel().tolist()))
        if self._sent_transforms.get(target['camera_frame']) == key:
            return  # UAVs in one camera: sent once
        self._sent_transforms[target['camera_frame']] = key
        transform = camera_transform(stamp_ns, self.config.world_frame, target['camera_frame'],
                                     position, rotation)
        self._poses[target['pose_topic']].publish(transform_to_pose(transform))
        self._tf.send(transform)

    def _markers(self, record: TrajectoryRecord, stamp_ns: int, t: int) -> MarkerArray:
        corners = frustum_corners(record.intrinsics, record.camera_position_world[0],
                                  record.camera_rotation_world_from_camera[0],
                                  self.synth.camera.near_m, self.synth.camera.far_m)
        return scene_markers(corners, record.waypoints_world, record.points_world, stamp_ns,
                             self.config.world_frame,
                             namespace=target_namespace(self.config, t).strip('/'))


def _spin(node: GeneratorNode) -> None:
    # A signal only ends the loop, between callbacks: one landing in a tick's first, lazy
    # import (scipy, for the camera's heading lag) killed the process by SIGINT at exit.
    spin_until_stopped(node, done=node.finished.done)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run uav_synth generator``: spins until ``count`` is reached."""
    return run_node(GeneratorNode, _spin, args, errors=(ConfigError,),
                    report=print_invalid_parameters(NODE_NAME))


if __name__ == '__main__':
    sys.exit(main())
