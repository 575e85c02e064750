"""What self-scoring measured of itself, per camera: :class:`CameraScore` (from
:meth:`uav_predict.self_scoring.online.SelfScoring.camera_scores`; its summary is what the
predictor's ``/diagnostics`` carry) and the line (:func:`self_score_line`) that
``uav-predict evaluate`` and the live evaluator's ``metrics.md`` both write of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraScore:
    """How the forecasts of one camera have done
    (:meth:`~uav_predict.self_scoring.online.SelfScoring.camera_scores`).

    Attributes:
        camera: The camera name (``frame_id``).
        forecasts: Forecasts scored so far (each once its last step's truth arrived).
        fde_px: Final displacement error, px, of the point forecasts ``self_scored`` (what
            the predictor gives), ``model`` (the experts' mixture) and ``filter``: a
            discounted mean over the camera's recent forecasts (half-life
            ``camera_half_life`` forecasts, as its evidence), NaN before any.
        expert_fde_px: The same for each model expert, by name.
        model_weight: The model's weight for a new track on the camera (the filter has the
            rest).
        expert_shares: Each expert's part of ``model_weight``, by name.
        half_life: The discount's half-life, forecasts.
    """

    camera: str
    forecasts: int
    fde_px: dict[str, float]
    expert_fde_px: dict[str, float]
    model_weight: float
    expert_shares: dict[str, float]
    half_life: float

    def ratio(self, name: str = 'self_scored') -> float:
        """The final error of ``name`` (a key of ``fde_px`` or an expert's name) over the
        filter's: below 1, better than the filter; NaN before any forecast was scored."""
        error = self.fde_px[name] if name in self.fde_px else self.expert_fde_px[name]
        filtered = self.fde_px['filter']
        return error / filtered if filtered > 0 else math.nan

    def summary(self) -> str:
        """One line: forecasts scored, final errors and ratios, the weights (the camera's
        name is not in it: see :func:`self_score_line`)."""
        shares = ', '.join(f'{name} {share:.2f}' for name, share in self.expert_shares.items())
        fde = self.fde_px
        return (f'{self.forecasts} forecasts scored; final error (mean of the '
                f'recent ones, half-life {self.half_life:g}) self-scored '
                f'{fde["self_scored"]:.2f} px, model {fde["model"]:.2f}, filter '
                f'{fde["filter"]:.2f} (ratio to the filter {self.ratio():.3f}, the model alone '
                f'{self.ratio("model"):.3f}); model weight {self.model_weight:.2f}'
                + (f' ({shares})' if len(self.expert_shares) > 1 else ''))


def self_score_line(model: str, camera: str, summary: str) -> str:
    """The line ``uav-predict evaluate`` and the live evaluator write of what the
    self-scored ``model`` measured of itself on ``camera`` (``summary``:
    :meth:`CameraScore.summary`, as in the predictor's ``/diagnostics``)."""
    return (f'{model} scored itself online (each forecast when its truth arrived) on '
            f'{camera}: {summary}')


def camera_scores(cameras: Mapping[str, int], final: np.ndarray, forecasts: np.ndarray,
                  weights: np.ndarray, expert_names: Sequence[str], bank: bool,
                  half_life: float) -> list[CameraScore]:
    """The :class:`CameraScore` of each camera (``cameras``: name to index, in order of first
    appearance) from ``final [C, 3 + E + J + 1]`` (the discounted sums of the final-step
    errors of each point forecast: model, classical, the experts, self-scored, the classical
    experts with a ``bank``; and their count), ``forecasts [C]`` scored and the experts'
    ``weights [C, E]`` for a new track; with a bank, ``filter`` is the fallback filter's and
    ``classical`` the classical forecast's error."""
    E = len(expert_names)
    count = final[:, -1:]
    fde = np.divide(final[:, :-1], count, out=np.full((count.shape[0], final.shape[1] - 1),
                                                      np.nan),
                    where=count > 0)  # [C, 3 + E + J] as the point columns
    out = []
    for name, c in cameras.items():
        errors = {'self_scored': float(fde[c, 2 + E]), 'model': float(fde[c, 0]),
                  'filter': float(fde[c, 3 + E] if bank else fde[c, 1])}
        if bank:
            errors['classical'] = float(fde[c, 1])
        out.append(CameraScore(
            name, int(forecasts[c]), errors,
            dict(zip(expert_names, map(float, fde[c, 2:2 + E]), strict=True)),
            float(weights[c].sum()), dict(zip(expert_names, map(float, weights[c]),
                                              strict=True)), half_life))
    return out
