"""The predictor node's parameters (``config/predictor.yaml``), its output topic names and
model loading: what :mod:`uav_predict.ros.predictor_node` is configured with, ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uav_common.configuration import ranged, require, require_ranges
from uav_common.topic_names import require_topic_names
from uav_predict.predictors.base import Predictor
from uav_predict.tracker import TrackerConfig

RELIABILITIES = ('reliable', 'best_effort')
#: Parameters fixed at start-up (topics, QoS and the model cannot change while running).
READ_ONLY = ('observation_topics', 'detection_topics', 'reliability', 'depth', 'model_dir',
             'use_model', 'horizon', 'torch_threads', 'batch_window_s', 'executor',
             'camera_info_topics', 'image_width_px', 'image_height_px', 'max_pending',
             'idle_timeout_s', 'diagnostics_period_s')
#: Topic-list parameters: ``:=[]`` on the command line leaves a parameter unset (rclpy cannot
#: tell the element type of an empty list), which the node reads as the empty list.
TOPIC_LISTS = ('observation_topics', 'detection_topics', 'camera_info_topics')
EXECUTORS = ('single_threaded', 'events')


@dataclass(frozen=True)
class PredictorNodeConfig:
    """ROS parameters of the predictor node (``config/predictor.yaml``).

    Attributes:
        observation_topics: Input topics, one target each (``[]``: none; the default stays
            subscribed when only ``detection_topics`` are given, at no cost while nothing
            publishes there).
        detection_topics: Multi-target input topics (PointCloud2 per camera frame, fields
            id, u, v); answers on ``<topic>/predictions``.
        reliability: QoS reliability of the inputs, reliable or best_effort (best effort
            drops messages under load, which would corrupt a bag-replay evaluation).
        depth: Keep-last depth of inputs and outputs.
        model_dir: Model folder or checkpoint file; empty = the shipped default model.
        use_model: False = the Kalman filter for every track.
        horizon: Steps predicted when no model is loaded (a model fixes its own).
        torch_threads: Torch intra-op threads for the model (1 is fastest for small batches).
        batch_window_s: Extra wait to collect observations into one model call, seconds.
        executor: ``events`` (``rclpy.experimental.EventsExecutor``, C++: at 100 tracks x
            30 Hz about 20x lower latency than the Python executor; it has no guard
            conditions, so batching uses a window of at least 0.5 ms) or
            ``single_threaded`` (rclpy's Python executor; batching by guard condition).
            Only used by :func:`main`; an embedding process brings its own executor.
        publish_markers: Publish the MarkerArray of covariance ellipses.
        marker_components: Draw an ellipse per mixture component and step instead of one
            per step (the moment-matched Gaussian); K times the marker points and cost.
        publish_path: Publish the Path of the predicted mean.
        m_per_px: RViz scale of the image plane, metres per pixel.
        ellipse_segments: Line segments per covariance ellipse.
        marker_lifetime_s: Lifetime of the ellipse markers, seconds.
        rviz_every_n: Publish markers and path for every n-th prediction of a topic only
            (they cost far more than the PointCloud2; 1 = every prediction).
        rviz_max_load: Share of wall time that markers and path may take (0 < share <= 1;
            1 = no limit). They are published after every cloud of a batch, the topic that
            waited longest first; when the share is used up, the rest wait for their
            topic's next prediction. So RViz output thins out under load instead of
            delaying the predictions.
        camera_info_topics: CameraInfo topics read when the model uses the image position
            (``position_input``); ignored otherwise.
        image_width_px: Default image width for cameras without a CameraInfo (0 = none; a
            ``position_input`` model then waits for the CameraInfo).
        image_height_px: Default image height (0 = none; set both or neither).
        max_pending: Observations that may wait for their prediction; when the node falls
            behind, the oldest are shed (counted and logged) so that what is predicted stays
            recent and memory stays bounded.
        idle_timeout_s: Wall time without a message after which an input topic's tracks
            are evicted (frees memory when a topic goes silent; 0 = never). Longer than
            ``tracker.track_timeout_s`` so that a replay that stalls briefly keeps its tracks.
        diagnostics_period_s: Period of the ``/diagnostics`` message, seconds (0 = none).
        tracker: Track handling (gap, history, timeout, bound).

    Every number has a range (:func:`uav_common.configuration.ranged`; the parameter
    descriptors carry it, docs/ROS_INTERFACE.md lists them): the upper bounds keep what a
    value sizes bounded (DDS histories, the pending queue, marker points, timer periods), so
    a configuration that validates never allocates without limit. ``idle_timeout_s`` and
    ``diagnostics_period_s`` take 0 (off) besides their range.
    """

    observation_topics: tuple[str, ...] = ('/uav/observation',)
    detection_topics: tuple[str, ...] = ()
    reliability: str = 'reliable'
    depth: int = ranged(50, 1, 10_000)
    model_dir: str = ''
    use_model: bool = True
    horizon: int = ranged(12, 1, 300)
    torch_threads: int = ranged(1, 1, 256)
    batch_window_s: float = ranged(0.0, 0.0, 1.0, unit='seconds')
    executor: str = 'events'
    publish_markers: bool = True
    marker_components: bool = False
    publish_path: bool = True
    m_per_px: float = ranged(0.001, 0.0, 1000.0, low_open=True, unit='metres per pixel')
    ellipse_segments: int = ranged(24, 3, 128)
    marker_lifetime_s: float = ranged(0.5, 0.0, 3600.0, low_open=True, unit='seconds')
    rviz_every_n: int = ranged(1, 1, 1_000_000)
    rviz_max_load: float = ranged(0.15, 0.0, 1.0, low_open=True)
    camera_info_topics: tuple[str, ...] = ('/camera/camera_info',)
    image_width_px: int = ranged(0, 0, 100_000)
    image_height_px: int = ranged(0, 0, 100_000)
    max_pending: int = ranged(1000, 1, 100_000)
    idle_timeout_s: float = ranged(5.0, 0.1, 86_400.0, zero_off=True, unit='seconds')
    diagnostics_period_s: float = ranged(1.0, 0.01, 3600.0, zero_off=True,
                                         unit='seconds')
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        topics = self.observation_topics
        detections = self.detection_topics
        for name, value in (('observation_topics', topics), ('detection_topics', detections)):
            require(isinstance(value, tuple) and all(isinstance(t, str) and t for t in value)
                    and len(set(value)) == len(value), name, value,
                    'a list of distinct topic names')
        require(len(topics) + len(detections) > 0, 'observation_topics', topics,
                'a non-empty list when detection_topics is empty (at least one input)')
        require(not set(topics) & set(detections), 'detection_topics', detections,
                'topics that are not also in observation_topics')
        require_topic_names(detections, 'detection_topics')
        require(self.executor in EXECUTORS, 'executor', self.executor,
                f'one of {", ".join(EXECUTORS)}')
        require(self.reliability in RELIABILITIES, 'reliability', self.reliability,
                f'one of {", ".join(RELIABILITIES)}')
        require(isinstance(self.camera_info_topics, tuple)
                and all(isinstance(t, str) and t for t in self.camera_info_topics),
                'camera_info_topics', self.camera_info_topics, 'a list of topic names')
        require_topic_names(topics, 'observation_topics')
        require_topic_names(self.camera_info_topics, 'camera_info_topics')
        require_ranges(self)
        require((self.image_width_px > 0) == (self.image_height_px > 0), 'image_width_px',
                (self.image_width_px, self.image_height_px),
                'set together with image_height_px (both > 0) or both 0')
        for name in ('use_model', 'publish_markers', 'marker_components', 'publish_path'):
            require(isinstance(getattr(self, name), bool), name, getattr(self, name),
                    'true or false')


def prediction_topics(topic: str) -> tuple[str, str, str]:
    """The (cloud, markers, path) output topics of input ``topic``."""
    base = topic.rstrip('/')
    return f'{base}/prediction', f'{base}/prediction/markers', f'{base}/prediction/path'


def track_prediction_topics(topic: str) -> tuple[str, str]:
    """The (track-prediction cloud, markers) output topics of detection topic ``topic``."""
    base = topic.rstrip('/')
    return f'{base}/predictions', f'{base}/predictions/markers'


def load_models(config: PredictorNodeConfig) -> tuple[Predictor | None, Predictor, str]:
    """``(model or None, fallback, description)`` as configured; never raises for a bad model
    (:func:`uav_predict.predictors.registry.load_online_models`)."""
    from uav_predict.predictors.registry import load_online_models

    return load_online_models(config.model_dir or None, use_model=config.use_model,
                              horizon=config.horizon, torch_threads=config.torch_threads)
