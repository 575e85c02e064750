"""The RViz output of predictions: ``visualization_msgs/MarkerArray`` covariance ellipses and
``nav_msgs/Path`` of the mixture mean, drawn in the observation's optical frame at ``z = 0``
scaled by ``m_per_px`` (x right, y down, like u and v: the image seen from the camera). The
predictions' own messages are :mod:`uav_predict.ros.conversions`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from uav_predict.predictors.base import Prediction
from uav_predict.ros.conversions import header_of, target_key


def track_markers_namespace(topic: str, target_id: int) -> str:
    """The MarkerArray ``ns`` of target ``target_id`` of detection topic ``topic``."""
    return target_key(topic, target_id)


def prediction_batches_to_markers(batches: Sequence[tuple[np.ndarray, Prediction]],
                                  stamp: Time | int, frame_id: str, *, topic: str,
                                  ended: Sequence[int] = (), m_per_px: float = 0.001,
                                  sigmas: tuple[float, ...] = (1.0, 2.0),
                                  steps: Sequence[int] | None = None, segments: int = 24,
                                  lifetime_s: float = 0.5, path: bool = True) -> MarkerArray:
    """One MarkerArray for every track of a multi-target frame.

    Per track (``ns`` = :func:`track_markers_namespace`): marker ``id`` 0 is a LINE_LIST of
    the ``sigmas`` ellipses of the moment-matched Gaussian at the 1-based ``steps`` (None:
    the last step only; a few hundred points per track instead of the single-target
    picture's ~1200, whose cost at 100 tracks would be hundreds of ms), and with ``path``
    marker 1 the LINE_STRIP through the mean of steps 1..N. Tracks in ``ended`` (drawn
    before, not in this frame) get a DELETE of both; ``lifetime_s`` clears the rest when
    predictions stop. The geometry of a batch is computed in one go.
    """
    header = header_of(stamp, frame_id)
    lifetime = Duration(sec=int(lifetime_s), nanosec=int((lifetime_s % 1.0) * 1e9))
    markers = MarkerArray()
    out = markers.markers
    for ids, prediction in batches:
        B, N = prediction.batch, prediction.horizon
        if B == 0:
            continue
        chosen = np.array([N - 1] if steps is None else [s - 1 for s in steps if 1 <= s <= N],
                          dtype=np.int64)
        mean = prediction.point_px()  # [B, N, 2] px
        cov = prediction.moment_matched_cov_px2()  # [B, N, 2, 2] px^2
        outlines = np.stack([ellipse_points_px(mean[:, chosen], cov[:, chosen], sigma, segments)
                             for sigma in sigmas], axis=1) * m_per_px  # [B, S, n, s+1, 2] m
        pairs = np.stack([outlines[..., :-1, :], outlines[..., 1:, :]], axis=-2)
        pairs = pairs.reshape(B, -1, 2)  # [B, S*n*s*2, 2] m
        strip = mean * m_per_px
        for b, target_id in enumerate(np.asarray(ids).tolist()):
            ns = track_markers_namespace(topic, int(target_id))
            out.append(_line_marker(header, ns, 0, Marker.LINE_LIST, pairs[b], m_per_px, 0.8,
                                    lifetime))
            if path:
                out.append(_line_marker(header, ns, 1, Marker.LINE_STRIP, strip[b], m_per_px,
                                        1.0, lifetime))
    for target_id in ended:
        ns = track_markers_namespace(topic, int(target_id))
        for i in (0, 1):
            marker = Marker()
            marker.header = header
            marker.ns = ns
            marker.id = i
            marker.action = Marker.DELETE
            out.append(marker)
    return markers


def _line_marker(header: Header, ns: str, marker_id: int, kind: int, xy_m: np.ndarray,
                 m_per_px: float, alpha: float, lifetime: Duration) -> Marker:
    marker = Marker()
    marker.header = header
    marker.ns = ns
    marker.id = marker_id
    marker.type = kind
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = 2.0 * m_per_px  # line width: two pixels
    marker.color = ColorRGBA(r=0.1, g=0.3, b=1.0, a=float(alpha))
    marker.lifetime = lifetime
    marker.points = _points(xy_m)
    return marker


def ellipse_points_px(mean_px: np.ndarray, cov_px2: np.ndarray, sigma: float,
                      segments: int = 24) -> np.ndarray:
    """``[..., segments + 1, 2]`` closed outlines of the ``sigma`` ellipses of 2D Gaussians.

    Args:
        mean_px: ``[..., 2]`` centres, pixels.
        cov_px2: ``[..., 2, 2]`` covariances, pixels squared.
        sigma: Mahalanobis radius of the outline (1 = one standard deviation).
        segments: Line segments per outline.
    """
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # [S+1, 2]
    sym = 0.5 * (cov_px2 + np.swapaxes(cov_px2, -1, -2))
    values, vectors = np.linalg.eigh(sym)  # [..., 2], [..., 2, 2]
    axes = vectors * np.sqrt(np.clip(values, 0.0, None))[..., None, :]  # columns scaled
    return mean_px[..., None, :] + sigma * np.einsum('...ij,sj->...si', axes, circle)


def _points(xy_m: np.ndarray) -> list[Point]:
    # Attribute assignment of plain floats: about half the cost of Point(x=..., y=...),
    # which checks its keyword names first. z keeps its default 0.0.
    points = []
    for x, y in np.asarray(xy_m, dtype=np.float64).tolist():
        point = Point()
        point.x = x
        point.y = y
        points.append(point)
    return points


def prediction_to_markers(prediction: Prediction, stamp: Time | int, frame_id: str, *,
                          index: int = 0, namespace: str = 'prediction',
                          m_per_px: float = 0.001, sigmas: tuple[float, ...] = (1.0, 2.0),
                          segments: int = 24, lifetime_s: float = 0.5,
                          components: bool = False) -> MarkerArray:
    """Covariance ellipses (one LINE_LIST marker per sigma level) of track ``index``.

    Marker ``id`` ``i`` holds the ``sigmas[i]`` ellipses of every step, so an update replaces
    the previous picture; ``lifetime_s`` clears it when predictions stop. By default one
    ellipse per step: the moment-matched Gaussian of the whole mixture (centred on the point
    forecast). ``components=True`` draws every mixture component instead (``K`` times the
    points; an ensemble of 3 x K = 3 gives 9 per step, and the message cost grows with them).
    """
    header = header_of(stamp, frame_id)
    if components:
        mean = prediction.mean_px[index].reshape(-1, 2)  # [N*K, 2] px
        cov = prediction.cov_px2[index].reshape(-1, 2, 2)  # [N*K, 2, 2] px^2
    else:
        one = prediction.select(slice(index, index + 1))
        mean = one.point_px()[0]  # [N, 2] px
        cov = one.moment_matched_cov_px2()[0]  # [N, 2, 2] px^2
    lifetime = Duration(sec=int(lifetime_s), nanosec=int((lifetime_s % 1.0) * 1e9))
    markers = MarkerArray()
    for i, sigma in enumerate(sigmas):
        outline = ellipse_points_px(mean, cov, sigma, segments) * m_per_px  # [M, S+1, 2] m
        pairs = np.stack([outline[:, :-1], outline[:, 1:]], axis=2).reshape(-1, 2)
        marker = Marker()
        marker.header = header
        marker.ns = namespace
        marker.id = i
        marker.type = Marker.LINE_LIST
        marker.action = Marker.ADD
        marker.pose.orientation.w = 1.0
        marker.scale.x = 2.0 * m_per_px  # line width: two pixels
        fade = 1.0 / (1.0 + i)
        marker.color = ColorRGBA(r=0.1, g=0.3, b=1.0, a=float(fade))
        marker.lifetime = lifetime
        marker.points = _points(pairs)
        markers.markers.append(marker)
    return markers


def prediction_to_path(prediction: Prediction, stamp: Time | int, frame_id: str, *,
                       index: int = 0, m_per_px: float = 0.001) -> Path:
    """``nav_msgs/Path`` through the mixture means of track ``index`` (z = 0, image plane)."""
    header = header_of(stamp, frame_id)
    mean_m = prediction.point_px()[index] * m_per_px  # [N, 2] m
    path = Path()
    path.header = header
    poses = []
    for x, y in mean_m:
        pose = PoseStamped()
        pose.header = header
        pose.pose = Pose()
        pose.pose.position.x = float(x)
        pose.pose.position.y = float(y)
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    path.poses = poses
    return path


def path_to_points_px(path: Path, m_per_px: float = 0.001) -> np.ndarray:
    """``[N, 2]`` pixels of a path written by :func:`prediction_to_path`."""
    xy = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
    return np.asarray(xy, dtype=np.float64).reshape(-1, 2) / m_per_px
