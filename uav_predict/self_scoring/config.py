"""The settings of online self-scoring (:class:`SelfScoringConfig`), read by the online state
(:mod:`uav_predict.self_scoring.online`) and its covariance recalibration
(:mod:`uav_predict.self_scoring.recalibration`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from uav_common.configuration import require


@dataclass(frozen=True)
class SelfScoringConfig:
    """Settings of :class:`~uav_predict.self_scoring.online.SelfScoring`.

    Attributes:
        camera_half_life: Forecasts after which a camera's evidence has half its weight.
        track_half_life: The same for a track's own evidence.
        sharpness: Log-odds of the model per unit of evidence in the mixture's weights (one
            forecast whose error is ``e`` times the filter's adds ``log e``).
        point_sharpness: The same for the weights that blend the experts' point forecasts
            (the forecast's mean).
        prior: Log-odds of the model before any evidence (0: an even blend).
        eps_px: Added to the camera's error level, px (exact labels on exact motion make
            both errors vanish; this keeps such steps from deciding much).
        recalibrate: Scale the covariances from the realised normalised errors.
        min_calibration: Matured forecasts of a step before its scale is used.
        calibration_rate: Step size of the stochastic-approximation quantile (in log space).
        calibration_per_call: Most forecasts of one camera that one call keeps to be scored
            for the recalibration (each of their steps, as it matures); beyond it (many
            tracks on one camera), the tracks take turns. The weights score every track.
        hdr_per_call: Most matured forecast steps of one camera, over all steps, that one
            call tests against their 2σ highest-density region (the costliest part of the
            recalibration); beyond it, tracks and steps take turns.
        scale_bounds: Smallest and largest covariance scale.
        classical: The classical experts weighed beside the fallback filter
            (:data:`~uav_predict.self_scoring.classical.CLASSICAL_EXPERTS`); empty: the
            filter alone.
        context_edges: Increasing bounds on a window's irregularity (its largest second
            difference over its median step) that split each camera's evidence into
            contexts (:func:`~uav_predict.self_scoring.classical.window_contexts`); empty:
            one context per camera.
        classical_sharpness: Log-odds per unit of evidence between classical experts.
    """

    camera_half_life: float = 200.0
    track_half_life: float = 30.0
    sharpness: float = 1.0
    point_sharpness: float = 0.1
    prior: float = 0.0
    eps_px: float = 0.1
    recalibrate: bool = True
    min_calibration: int = 50
    calibration_rate: float = 0.05
    calibration_per_call: int = 16
    hdr_per_call: int = 4
    scale_bounds: tuple[float, float] = (1e-4, 1e4)
    classical: tuple[str, ...] = ('kalman_cv_q0.05', 'kalman_cv_q5', 'linear', 'last_point')
    context_edges: tuple[float, ...] = (1.0, 3.0, 8.0)
    classical_sharpness: float = 0.1

    @staticmethod
    def filter_alone(**fields: object) -> SelfScoringConfig:
        """Settings with the fallback filter alone on the classical side and one context per
        camera (the scheme of model against filter), other fields as given."""
        return SelfScoringConfig(classical=(), context_edges=(), **fields)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        for name in ('camera_half_life', 'track_half_life', 'sharpness', 'point_sharpness',
                     'eps_px', 'calibration_rate', 'classical_sharpness'):
            value = getattr(self, name)
            require(isinstance(value, int | float) and not isinstance(value, bool)
                    and math.isfinite(value) and value > 0, name, value,
                    'a finite number > 0')
        require(isinstance(self.prior, int | float) and not isinstance(self.prior, bool)
                and math.isfinite(self.prior), 'prior', self.prior, 'a finite number')
        require(isinstance(self.recalibrate, bool), 'recalibrate', self.recalibrate,
                'true or false')
        for name in ('min_calibration', 'calibration_per_call', 'hdr_per_call'):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                    name, value, 'an integer >= 1')
        low, high = self.scale_bounds
        require(0 < low <= 1 <= high and math.isfinite(high), 'scale_bounds',
                self.scale_bounds, 'two numbers with 0 < low <= 1 <= high')
        require(isinstance(self.classical, tuple) and len(set(self.classical))
                == len(self.classical) and all(isinstance(n, str) for n in self.classical),
                'classical', self.classical, 'a tuple of distinct expert names')
        edges = self.context_edges
        require(isinstance(edges, tuple) and all(
            isinstance(e, int | float) and not isinstance(e, bool) and math.isfinite(e)
            for e in edges) and all(a < b for a, b in itertools.pairwise(edges)),
            'context_edges', edges, 'a tuple of increasing finite numbers')
