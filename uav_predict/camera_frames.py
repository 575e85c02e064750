"""Each camera's image frame (centre and width, px), as a ``position_input`` model needs it.

A model that reads the image position can forecast a track only once the image frame of its
camera (``frame_id``, or the default registered under None) is known: from the node's
``image_width_px`` or a ``CameraInfo``. :class:`CameraFrames` keeps them and sorts a batch's
ready tracks into those it knows the frame of and those left to the fallback, warning once
per unknown camera (and about a bounded number of them, so that a stream of ever-new
``frame_id`` values cannot grow the state). This module imports no ROS.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from uav_predict.predictors.base import ImageFrames

# The tracker's log: a camera without a frame is news about its tracks.
LOG = logging.getLogger('uav_predict.tracker')
#: Camera ``frame_id`` values remembered as already warned about (a stream of ever-new ones
#: must not grow the state).
MAX_WARNED_FRAMES = 256


class CameraFrames:
    """The known image frames, by camera ``frame_id`` (None: the default)."""

    def __init__(self) -> None:
        self._frames: dict[str | None, tuple[tuple[float, float], float]] = {}
        self._warned: set[str] = set()

    def set(self, frame_id: str | None, centre_px: Sequence[float], width_px: float) -> None:
        """Register the image centre and width of camera ``frame_id``.

        Raises:
            UavPredictError: If the centre is not two finite numbers or the width is not
                positive.
        """
        frames = ImageFrames(np.asarray(centre_px, float).reshape(1, 2),
                             np.array([width_px], float))
        self._frames[frame_id] = ((float(frames.centre_px[0, 0]),
                                   float(frames.centre_px[0, 1])),
                                  float(frames.width_px[0]))

    def get(self, frame_id: str) -> tuple[tuple[float, float], float] | None:
        """``((cx, cy), width)`` px used for tracks in camera ``frame_id``, or None."""
        return self._frames.get(frame_id, self._frames.get(None))

    def split(self, frame_ids: list[str], ready: np.ndarray, short: list[int],
              fallback: str) -> tuple[np.ndarray, ImageFrames | None]:
        """The ``ready`` tracks whose camera has a known image frame, and their frames; the
        others are moved to ``short`` (the ``fallback`` predictor)."""
        known, centres, widths = [], [], []
        for i in ready.tolist():
            frame_id = frame_ids[i]
            frame = self.get(frame_id)
            if frame is None:
                short.append(i)
                if frame_id not in self._warned and len(self._warned) < MAX_WARNED_FRAMES:
                    self._warned.add(frame_id)
                    LOG.warning('no image frame (size, centre) known for camera frame_id %r: '
                                'its tracks use %s until its CameraInfo arrives',
                                frame_id, fallback)
                continue
            known.append(i)
            centres.append(frame[0])
            widths.append(frame[1])
        if not known:
            return np.zeros(0, dtype=np.int64), None
        return np.array(known, dtype=np.int64), ImageFrames(np.array(centres),
                                                            np.array(widths))
