"""Build predictors by name: the names used in metrics tables and on the command line.

``rnn_mdn`` is the trained LSTM-MDN, loaded from a model folder: the one given, else the
default model shipped in ``uav_predict/models/default/`` when it exists; ``rnn_mdn_raw`` is
the same network under the name the evaluations give its forecasts as they are, next to the
self-scored ``rnn_mdn`` (:mod:`uav_predict.self_scoring`). The classic baselines need no
files; ``kalman_cv_tuned`` is an oracle that predicts only once tuned on the windows it is
scored on (:mod:`uav_predict.predictors.kalman_tuned`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from uav_predict.errors import EvaluationError
from uav_predict.predictors.base import Predictor
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.kalman_tuned import ORACLE_NAME, HindsightKalmanCV
from uav_predict.predictors.last_point import LastPoint, LastPointConfig
from uav_predict.predictors.linear import LinearConfig, LinearLastTwo, LinearLeastSquares

DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[1] / 'models' / 'default'
"""Where a model shipped with the package lives (may not exist)."""

CLASSIC: dict[str, Callable[[int], Predictor]] = {
    'kalman_cv': lambda horizon: KalmanCV(KalmanConfig(horizon=horizon)),
    'linear': lambda horizon: LinearLeastSquares(LinearConfig(horizon=horizon)),
    'linear_last2': lambda horizon: LinearLastTwo(LinearConfig(horizon=horizon)),
    'last_point': lambda horizon: LastPoint(LastPointConfig(horizon=horizon)),
}
#: The model's forecasts without self-scoring, in tables beside the self-scored ``rnn_mdn``.
RAW_MODEL_NAME = 'rnn_mdn_raw'
#: The CV filter tuned in hindsight on the evaluated windows (an oracle: evaluation only).
PREDICTOR_NAMES = ('rnn_mdn', RAW_MODEL_NAME, *CLASSIC, ORACLE_NAME)
"""Every name :func:`build_predictor` knows."""


def default_model_dir() -> Path | None:
    """The shipped default model folder, or None if the package carries none."""
    return DEFAULT_MODEL_DIR if DEFAULT_MODEL_DIR.is_dir() else None


def build_predictor(name: str, *, model_dir: str | Path | None = None,
                    horizon: int = 12) -> Predictor:
    """The predictor called ``name``.

    Args:
        name: One of :data:`PREDICTOR_NAMES`.
        model_dir: Model folder for ``rnn_mdn`` (default: :func:`default_model_dir`).
        horizon: Future steps for the classic predictors (the RNN's is fixed by training).

    Raises:
        EvaluationError: On an unknown name, or ``rnn_mdn`` without any model folder.
        CheckpointError: If the ``rnn_mdn`` checkpoint cannot be loaded.
    """
    if name in CLASSIC:
        return CLASSIC[name](horizon)
    if name == ORACLE_NAME:
        return HindsightKalmanCV(horizon)
    if name not in ('rnn_mdn', RAW_MODEL_NAME):
        msg = f'unknown predictor {name!r} (known: {", ".join(PREDICTOR_NAMES)})'
        raise EvaluationError(msg)
    folder = Path(model_dir) if model_dir is not None else default_model_dir()
    if folder is None:
        msg = ('rnn_mdn needs a trained model: pass a model folder (--model); no default '
               f'model is shipped in {DEFAULT_MODEL_DIR}')
        raise EvaluationError(msg)
    from uav_predict.predictors.rnn_mdn import load_predictor

    model = load_predictor(folder)
    if name == RAW_MODEL_NAME:
        model.name = RAW_MODEL_NAME
    return model


def load_online_models(model_dir: str | Path | None = None, *, use_model: bool = True,
                       horizon: int = 12, torch_threads: int | None = None
                       ) -> tuple[Predictor | None, Predictor, str]:
    """``(model or None, fallback, description)`` for online prediction; never raises for a
    bad model.

    The model is loaded from ``model_dir`` (default: the shipped default model); a missing,
    corrupt or incompatible one is replaced by the Kalman filter (``horizon`` steps) and the
    description says why. Nothing is logged here: the caller reports it in one line.
    """
    from uav_predict.predictors.fallback import FallbackPredictor

    primary: Predictor | None = None
    reason = None
    if not use_model:
        reason = 'use_model is false'
    else:
        folder = Path(model_dir) if model_dir else default_model_dir()
        if folder is None:
            reason = 'no model_dir given and no default model is shipped'
        else:
            try:
                from uav_predict.predictors.rnn_mdn import load_predictor

                primary = load_predictor(folder, num_threads=torch_threads)
            except Exception as exc:  # a broken model must not stop the caller: fall back
                reason = f'cannot load model {folder}: {type(exc).__name__}: {exc}'
    if primary is None:
        # not FallbackPredictor(None): it would log the missing model once more
        fallback: Predictor = KalmanCV(KalmanConfig(horizon=horizon))
        return None, fallback, f'{fallback.name} only ({reason})'
    fallback = FallbackPredictor(primary).fallback
    text = (f'{primary.name} (needs {primary.min_observations} points; shorter tracks '
            f'use {fallback.name})')
    return primary, fallback, text


def parse_names(text: str) -> list[str]:
    """Comma-separated predictor names, validated, duplicates removed, order kept.

    Raises:
        EvaluationError: On an empty list or an unknown name.
    """
    names = list(dict.fromkeys(n.strip() for n in text.split(',') if n.strip()))
    if not names:
        msg = 'no predictor names given'
        raise EvaluationError(msg)
    unknown = [n for n in names if n not in PREDICTOR_NAMES]
    if unknown:
        msg = f'unknown predictor(s) {", ".join(unknown)} (known: {", ".join(PREDICTOR_NAMES)})'
        raise EvaluationError(msg)
    return names
