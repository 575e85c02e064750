"""The ``generator`` node: synthetic UAV trajectories published live, like a camera would.

For each of ``targets`` independent targets (each with its own sampled camera), trajectories
from :func:`uav_synth.generator.generate_one` are played one after another. Per target
``<ns>`` (``/uav`` for one target, ``/uav0``, ``/uav1``, ... for several) and per frame:

* ``<ns>/observation`` (``geometry_msgs/PointStamped``): pixel ``(u, v)`` in x, y, in the
  camera optical frame; after each trajectory one NaN frame ends the track (track contract);
* ``<ns>/camera_info`` (``sensor_msgs/CameraInfo``) of the trajectory's camera;
* ``<ns>/ground_truth`` (``geometry_msgs/PointStamped``): the UAV position in the world frame;

and once per trajectory ``<ns>/markers`` (``visualization_msgs/MarkerArray``, transient
local): camera frustum, waypoints and the 3D path.

Stamps follow a synthetic timeline that starts at the node clock's time at start-up and
advances by one frame period of the current trajectory per frame, so it stays exact even
when publishing faster than real time (``speedup``). Target ``t`` of ``targets`` uses the
candidate indices ``t, t + targets, t + 2 targets, ...`` of ``seed`` (rejected candidates are
skipped), so every run with the same parameters publishes the same data.

Parameters: the node's own (:class:`GeneratorNodeConfig`) plus every field of
:class:`uav_synth.generator.SynthConfig` as a dotted parameter (``camera.near_m``,
``trajectory.fps``, ...; see ``config/generator.yaml``).
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo
from visualization_msgs.msg import Marker, MarkerArray

from uav_synth.camera import frustum_corners
from uav_synth.configuration import require, require_topic_name
from uav_synth.dataset import TrajectoryRecord
from uav_synth.errors import ConfigError
from uav_synth.generator import Rejection, SynthConfig, generate_one
from uav_synth.ros.conversions import (
    config_from_values,
    current_values,
    declare_config_parameters,
    frustum_marker,
    header,
    intrinsics_to_camera_info,
    path_marker,
    point_world_to_msg,
    waypoints_marker,
)
from uav_synth.ros.node_main import print_invalid_parameters, run_node

NODE_NAME = 'generator'
LOG = logging.getLogger(__name__)
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class GeneratorNodeConfig:
    """The generator node's own ROS parameters (scene parameters: SynthConfig).

    Attributes:
        seed: Seed of the run; candidate ``i`` draws from ``SeedSequence([seed, i])``.
        count: Trajectories per target; 0 = forever.
        targets: Targets published at once, each on its own topics and camera.
        speedup: Publish at this multiple of the trajectory's frame rate.
        namespace: Topic prefix; several targets get ``<namespace><i>``.
        world_frame: frame_id of ground truth and markers.
        camera_frame: frame_id of observations and camera info (``_<i>`` per target if
            several).
        max_rejections: Consecutive rejected candidates after which a target gives up.
    """

    seed: int = 0
    count: int = 0
    targets: int = 1
    speedup: float = 1.0
    namespace: str = '/uav'
    world_frame: str = 'world'
    camera_frame: str = 'camera_optical'
    max_rejections: int = 1000

    def __post_init__(self) -> None:
        for name, low in (('seed', 0), ('count', 0), ('targets', 1), ('max_rejections', 1)):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= low,
                    name, value, f'an integer >= {low}')
        require(isinstance(self.speedup, int | float) and math.isfinite(self.speedup)
                and self.speedup > 0, 'speedup', self.speedup, 'a finite number > 0')
        require(self.namespace.startswith('/') and not self.namespace.endswith('/'),
                'namespace', self.namespace, 'an absolute topic prefix without trailing /')
        require_topic_name(self.namespace, 'namespace', absolute=True)
        for name in ('world_frame', 'camera_frame'):
            require(bool(getattr(self, name)), name, getattr(self, name), 'non-empty')


@dataclass(frozen=True)
class Frame:
    """One frame to publish for one target.

    Attributes:
        stamp_ns: Frame time on the node's timeline.
        uv_px: ``[2]`` pixels, NaN for the separator frame after a trajectory.
        point_world: ``[3]`` m ground truth, or None for the separator frame.
        record: The trajectory the frame belongs to.
        first: True on the first frame of a trajectory (markers are published then).
    """

    stamp_ns: int
    uv_px: np.ndarray
    point_world: np.ndarray | None
    record: TrajectoryRecord
    first: bool


class TargetPlayback:
    """The frame sequence of one target (pure, no ROS): trajectories then a NaN frame each.

    Args:
        synth: Scene configuration.
        seed: The run's seed.
        target: This target's number, ``0 .. targets - 1``.
        targets: How many targets share the candidate index sequence.
        count: Trajectories to play; 0 = forever.
        start_ns: Stamp of the first frame.
        max_rejections: Consecutive rejections after which :meth:`next_frame` raises.
    """

    def __init__(self, synth: SynthConfig, seed: int, target: int, targets: int, count: int,
                 start_ns: int, max_rejections: int = 1000) -> None:
        self.synth = synth
        self.seed = seed
        self.targets = targets
        self.count = count
        self.max_rejections = max_rejections
        self.played = 0
        self.rejected = 0
        self._next_index = target
        self._stamp_ns = start_ns
        self._record: TrajectoryRecord | None = None
        self._frame = 0

    @property
    def done(self) -> bool:
        """True after ``count`` trajectories (never for ``count = 0``)."""
        return self.count > 0 and self.played >= self.count and self._record is None

    @property
    def period_s(self) -> float:
        """Frame period of the current (or next) trajectory, seconds."""
        return 1.0 / self._record.fps if self._record is not None else 0.05

    def _load(self) -> TrajectoryRecord:
        for _ in range(self.max_rejections):
            index = self._next_index
            self._next_index += self.targets
            result = generate_one(self.synth, self.seed, index)
            if not isinstance(result, Rejection):
                return result
            self.rejected += 1
            LOG.debug('candidate %d rejected: %s', index, result.reason)
        msg = (f'{self.max_rejections} consecutive candidates rejected (last index '
               f'{self._next_index - self.targets}); the scene parameters admit no trajectory')
        raise ConfigError(msg)

    def next_frame(self) -> Frame | None:
        """The next frame, or None when done."""
        if self._record is None:
            if self.done:
                return None
            self._record = self._load()
            self._frame = 0
        record = self._record
        step_ns = round(_NS_PER_S / record.fps)
        stamp = self._stamp_ns
        self._stamp_ns += step_ns
        if self._frame < record.frames:
            k = self._frame
            self._frame += 1
            return Frame(stamp, record.track_uv[k], record.points_world[k], record, k == 0)
        # One frame past the end: the target is not seen, which ends the track.
        self._record = None
        self.played += 1
        return Frame(stamp, np.array([math.nan, math.nan]), None, record, False)


def target_namespace(config: GeneratorNodeConfig, target: int) -> str:
    """Topic prefix of ``target``: the namespace itself for one target, else with ``i``."""
    return config.namespace if config.targets == 1 else f'{config.namespace}{target}'


def target_camera_frame(config: GeneratorNodeConfig, target: int) -> str:
    """Camera optical frame of ``target``."""
    return config.camera_frame if config.targets == 1 else f'{config.camera_frame}_{target}'


class GeneratorNode(Node):
    """See the module docstring.

    Args:
        context: rclpy context (tests use their own).
        parameter_overrides: Initial parameter values (as from ``--ros-args -p``).
        **kwargs: Passed to ``rclpy.node.Node``.
    """

    def __init__(self, *, context: rclpy.context.Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: object) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         **kwargs)
        self._node_specs = declare_config_parameters(
            self, GeneratorNodeConfig, read_only=('targets', 'namespace', 'seed'))
        self._synth_specs = declare_config_parameters(self, SynthConfig)
        self.config = config_from_values(GeneratorNodeConfig, self._node_specs,
                                         current_values(self, self._node_specs))
        self.synth = config_from_values(SynthConfig, self._synth_specs,
                                        current_values(self, self._synth_specs))
        self.finished = Future()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        start_ns = self.get_clock().now().nanoseconds
        self._targets = []
        for t in range(self.config.targets):
            ns = target_namespace(self.config, t)
            playback = TargetPlayback(self.synth, self.config.seed, t, self.config.targets,
                                      self.config.count, start_ns, self.config.max_rejections)
            self._targets.append({
                'playback': playback,
                'camera_frame': target_camera_frame(self.config, t),
                'observation': self.create_publisher(PointStamped, f'{ns}/observation', qos),
                # Latched (depth 1): a late subscriber still gets the current camera.
                'camera_info': self.create_publisher(CameraInfo, f'{ns}/camera_info',
                                                     latched),
                'ground_truth': self.create_publisher(PointStamped, f'{ns}/ground_truth', qos),
                'markers': self.create_publisher(MarkerArray, f'{ns}/markers', latched),
                'timer': None,
                'period_s': None,
            })
            self._schedule(t)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'publishing {self.config.targets} target(s), seed {self.config.seed}, count '
            f'{self.config.count or "forever"}, speedup {self.config.speedup}')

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
        except ConfigError as exc:
            self.get_logger().warning(f'rejected parameter change: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self.config, self.synth = config, synth
        for target in self._targets:  # takes effect from each target's next trajectory
            target['playback'].synth = synth
            target['playback'].count = config.count
        return SetParametersResult(successful=True)

    def _tick(self, t: int) -> None:
        target = self._targets[t]
        playback: TargetPlayback = target['playback']
        try:
            frame = playback.next_frame()
        except ConfigError as exc:
            self.get_logger().error(f'target {t}: {exc}')
            frame = None
            playback.count = max(playback.played, 1)  # stop this target
            playback.played = playback.count
        if frame is None:
            if target['timer'] is not None:
                target['timer'].cancel()
            finished = all(tg['playback'].done or tg['timer'].is_canceled()
                           for tg in self._targets)
            if finished and not self.finished.done():
                self.get_logger().info('all trajectories published')
                self.finished.set_result(True)
            return
        record = frame.record
        camera_frame = target['camera_frame']
        world = self.config.world_frame
        if frame.first:
            target['markers'].publish(self._markers(record, frame.stamp_ns, t))
            self._schedule(t)
        msg = PointStamped()
        msg.header = header(frame.stamp_ns, camera_frame)
        msg.point.x, msg.point.y = float(frame.uv_px[0]), float(frame.uv_px[1])
        target['observation'].publish(msg)
        target['camera_info'].publish(
            intrinsics_to_camera_info(record.intrinsics, frame.stamp_ns, camera_frame))
        if frame.point_world is not None:
            target['ground_truth'].publish(point_world_to_msg(frame.point_world,
                                                              frame.stamp_ns, world))

    def _markers(self, record: TrajectoryRecord, stamp_ns: int, t: int) -> MarkerArray:
        world = self.config.world_frame
        ns = target_namespace(self.config, t).strip('/')
        corners = frustum_corners(record.intrinsics, record.camera_position_world[0],
                                  record.camera_rotation_world_from_camera[0],
                                  self.synth.camera.near_m, self.synth.camera.far_m)
        clear = Marker()
        clear.header = header(stamp_ns, world)
        clear.action = Marker.DELETEALL
        clear.ns = ''
        markers = MarkerArray()
        markers.markers = [
            clear,
            frustum_marker(corners, stamp_ns, world, namespace=f'{ns}/frustum'),
            waypoints_marker(record.waypoints_world, stamp_ns, world,
                             namespace=f'{ns}/waypoints'),
            path_marker(record.points_world, stamp_ns, world, namespace=f'{ns}/path'),
        ]
        return markers


def _spin(node: GeneratorNode) -> None:
    rclpy.spin_until_future_complete(node, node.finished)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run uav_synth generator``: spins until ``count`` is reached."""
    return run_node(GeneratorNode, _spin, args, errors=(ConfigError,),
                    report=print_invalid_parameters(NODE_NAME))


if __name__ == '__main__':
    sys.exit(main())
