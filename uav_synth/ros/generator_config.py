"""The generator node's own parameters (``config/generator.yaml``; the scene's are
:class:`uav_synth.pipeline.SynthConfig`) and the topic and frame names they give each
target: what :mod:`uav_synth.ros.generator_node` is configured with, ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass

from uav_common.configuration import ranged, require, require_ranges
from uav_common.topic_names import require_topic_name

OUTPUTS = ('per_topic', 'multi_target')
#: Most trajectory streams at once (``targets``, or ``uavs`` in one camera).
MAX_STREAMS = 1000
#: Parameters fixed at start-up (the streams, their topics and the seed they play).
READ_ONLY = ('targets', 'namespace', 'seed', 'uavs', 'output', 'detections_topic')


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
        uavs: UAVs flying at once in one camera (needs ``targets`` 1).
        output: ``per_topic`` (``<ns>/observation`` per UAV) or ``multi_target`` (one
            detection PointCloud2 per frame on ``detections_topic``; needs ``targets`` 1).
        detections_topic: Topic of the multi-target detections; its namespace carries
            ``camera_info`` (multi_target) and the camera ``pose``.

    Every number has a range (``ros2 param describe`` shows it): ``targets`` and ``uavs``
    size the publishers and per-stream state (at most :data:`MAX_STREAMS`), ``speedup``
    the timer period ((0, 1000]).
    """

    seed: int = ranged(0, 0, 2**63 - 1)
    count: int = ranged(0, 0, 10**9)
    targets: int = ranged(1, 1, MAX_STREAMS)
    speedup: float = ranged(1.0, 0.0, 1000.0, low_open=True)
    namespace: str = '/uav'
    world_frame: str = 'world'
    camera_frame: str = 'camera_optical'
    max_rejections: int = ranged(1000, 1, 10**9)
    uavs: int = ranged(1, 1, MAX_STREAMS)
    output: str = 'per_topic'
    detections_topic: str = '/camera/detections'

    def __post_init__(self) -> None:
        require_ranges(self)
        require(self.namespace.startswith('/') and not self.namespace.endswith('/'),
                'namespace', self.namespace, 'an absolute topic prefix without trailing /')
        require_topic_name(self.namespace, 'namespace', absolute=True)
        for name in ('world_frame', 'camera_frame'):
            require(bool(getattr(self, name)), name, getattr(self, name), 'non-empty')
        require(self.output in OUTPUTS, 'output', self.output, f'one of {", ".join(OUTPUTS)}')
        require_topic_name(self.detections_topic, 'detections_topic', absolute=True)
        require(self.detections_topic.count('/') >= 2, 'detections_topic',
                self.detections_topic, 'a topic in a namespace (/camera/detections)')
        require(self.targets == 1 or (self.uavs == 1 and self.output == 'per_topic'),
                'targets', self.targets, '1 with uavs > 1 or output multi_target (several '
                'UAVs share one camera; targets gives each its own)')

    @property
    def one_camera(self) -> bool:
        """True when several UAVs share one camera."""
        return self.uavs > 1

    @property
    def streams(self) -> int:
        """How many trajectory streams play at once (targets, or UAVs in one camera)."""
        return max(self.targets, self.uavs)

    @property
    def camera_namespace(self) -> str:
        """The namespace of the detections topic (``/camera``)."""
        return self.detections_topic.rsplit('/', 1)[0]


def target_namespace(config: GeneratorNodeConfig, target: int) -> str:
    """Topic prefix of ``target`` (or UAV): the namespace itself for one, else with ``i``."""
    return config.namespace if config.streams == 1 else f'{config.namespace}{target}'


def target_camera_frame(config: GeneratorNodeConfig, target: int) -> str:
    """Camera optical frame of ``target`` (UAVs in one camera share it)."""
    return config.camera_frame if config.targets == 1 else f'{config.camera_frame}_{target}'


def camera_pose_topic(config: GeneratorNodeConfig, target: int) -> str:
    """Where the pose of ``target``'s camera goes (``/camera/pose``; numbered per target)."""
    suffix = '' if config.targets == 1 else str(target)
    return f'{config.camera_namespace}{suffix}/pose'
