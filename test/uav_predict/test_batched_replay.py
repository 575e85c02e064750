"""The batched offline replay of self-scoring (``uav-predict evaluate``'s ``rnn_mdn`` row): the
experts' forecasts of consecutive tracks are computed in chunks before the scoring recursion,
and the result is the online tracker's, frame by frame, whatever the chunking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uav_predict.data.annotations import AnnotatedSequence
from uav_predict.data.misses import Misses
from uav_predict.data.windows import cut_windows, track_and_frame
from uav_predict.predictors.base import Prediction, stack_predictions
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.self_scoring import offline
from uav_predict.self_scoring.offline import SelfScoredModel, self_scored_forecasts
from uav_predict.tracker import Observation, Tracker, TrackerConfig

HORIZON = 12
CAMERA = offline.OFFLINE_CAMERA


class TwoExperts:
    """Two experts of two components each around the Kalman filter's forecast, moved by
    fixed offsets; with ``position_input``, moved by a hundredth of the image centre too (so
    a forecast given another track's image frame differs)."""

    name = 'two_experts'
    min_observations = 8
    horizon = HORIZON
    reads_gaps = True
    component_expert = np.array([0, 0, 1, 1])

    def __init__(self, position_input: bool = False) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
        self.position_input = position_input

    def predict(self, observed_px, frames=None):
        base = self.kalman.predict(observed_px)
        steps = np.arange(1, HORIZON + 1)[None, :, None, None]
        offsets = np.array([[0.4, 0.0], [0.2, 0.1], [-0.3, 0.0], [0.0, -0.2]])  # [K, 2]
        mean = base.mean_px + steps * offsets
        if self.position_input:
            assert frames is not None and len(frames) == len(observed_px)
            mean = mean + 0.01 * frames.centre_px[:, None, None, :]
        B = mean.shape[0]
        cov = np.repeat(base.cov_px2, 4, axis=2) * np.array([1.0, 3.0, 1.0, 3.0])[
            None, None, :, None, None]
        weight = np.broadcast_to(np.array([0.4, 0.1, 0.4, 0.1]), (B, HORIZON, 4)).copy()
        return Prediction(mean, cov, weight)


def _tracks(rng: np.random.Generator) -> list[np.ndarray]:
    """Tracks of several lengths: one too short for the model, one with a gap that ends its
    track, one with a short gap that is coasted through."""
    out = []
    for frames in (70, 5, 90, 40, 60):
        t = np.arange(frames, dtype=float)
        start, velocity = rng.uniform(100, 500, 2), rng.uniform(-3, 3, 2)
        out.append(start + t[:, None] * velocity + rng.standard_normal((frames, 2)))
    out[2][40:54] = np.nan
    out[3][20:23] = np.nan
    return out


def _tracker_forecasts(tracks, model, kalman, misses: Misses | None) -> dict:
    """``{(sequence, frame): forecast}`` of the online tracker fed the tracks frame by frame."""
    tracker = Tracker(TrackerConfig(), model, kalman)
    made, stamp = {}, 0
    for position, item in enumerate(tracks):
        name, track, _ = track_and_frame(item, position)
        stamp += 10**10  # a new sequence: a new track
        fed = track if misses is None else misses.apply(name, track)
        for frame, uv in enumerate(fed):
            stamp += 40_000_000
            for result in tracker.step([Observation('k', stamp, uv, CAMERA)]):
                made[(name, frame)] = result
    return made


@pytest.mark.parametrize('misses', [None, Misses(0.3, 3.0), Misses(0.2)])
@pytest.mark.parametrize('chunk', [1, 60, offline.CHUNK_FORECASTS])
def test_the_batched_replay_equals_the_tracker_frame_by_frame(
        monkeypatch: pytest.MonkeyPatch, chunk: int, misses: Misses | None) -> None:
    """A chunk of one track (no batching across tracks), chunks that split the tracks, and
    one chunk of them all give the tracker's forecasts, with and without misses (windows of
    several widths batched together)."""
    monkeypatch.setattr(offline, 'CHUNK_FORECASTS', chunk)
    model, kalman = TwoExperts(), KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(np.random.default_rng(7))
    windows = cut_windows(tracks)
    made = SelfScoredModel(model, kalman).predict_windows(tracks, windows, None, misses)
    online = _tracker_forecasts(tracks, model, kalman, misses)
    wanted = [online[(str(n), int(s) + 7)] for n, s in zip(windows.sequence,
                                                           windows.start_frame, strict=True)]
    if misses is not None:
        assert 0 < sum(r.coast > 0 for r in wanted) < len(wanted)
    assert [r.source == model.name for r in wanted] == made.from_model.tolist()
    expected = stack_predictions([r.prediction for r in wanted])
    for field in ('mean_px', 'cov_px2', 'weight'):
        np.testing.assert_allclose(getattr(made.prediction, field), getattr(expected, field),
                                   rtol=1e-9, atol=1e-9)


def test_each_track_is_forecast_with_its_own_image_frame(monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """Tracks of different image sizes batched together: each window's forecast is the one
    made with its own track's frame (as one track at a time)."""
    rng = np.random.default_rng(8)
    tracks = [AnnotatedSequence(f'seq{i}', track, size, Path(f'seq{i}.txt'))
              for i, (track, size) in enumerate(zip(
                  _tracks(rng), [(640, 512), (1920, 1080), (640, 512), (1280, 720),
                                 (320, 240)], strict=True))]
    windows = cut_windows(tracks)
    model, kalman = TwoExperts(position_input=True), KalmanCV(KalmanConfig(horizon=HORIZON))
    batched = self_scored_forecasts(tracks, windows, model, kalman).prediction
    monkeypatch.setattr(offline, 'CHUNK_FORECASTS', 1)  # one track per model call
    alone = self_scored_forecasts(tracks, windows, model, kalman).prediction
    np.testing.assert_allclose(batched.mean_px, alone.mean_px, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batched.cov_px2, alone.cov_px2, rtol=1e-9)
    # and the frames matter: the same tracks at another image size forecast elsewhere
    moved = [AnnotatedSequence(t.name, t.centers_px, (4000, 4000), t.source) for t in tracks]
    other = self_scored_forecasts(moved, windows, model, kalman).prediction
    assert np.abs(other.mean_px - alone.mean_px).max() > 1.0


def test_the_progress_bar_stays_off_without_a_terminal(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """``progress=True`` draws nothing where stderr is not a terminal (tests, CI logs) and
    changes no forecast."""
    model, kalman = TwoExperts(), KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(np.random.default_rng(9))
    windows = cut_windows(tracks)
    quiet = self_scored_forecasts(tracks, windows, model, kalman)
    shown = self_scored_forecasts(tracks, windows, model, kalman, progress=True)
    captured = capsys.readouterr()
    assert captured.err == '' and captured.out == ''
    np.testing.assert_array_equal(shown.prediction.mean_px, quiet.prediction.mean_px)
    np.testing.assert_array_equal(shown.from_model, quiet.from_model)
