"""The presence input (``ModelConfig.presence_input``): a model told which frames of its window
were detected. Real (small, untrained) networks, the committed default model, the tracker and
the offline replays; no mocks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from digests import digest

from uav_predict.checkpoint import read_checkpoint
from uav_predict.data.misses import Misses
from uav_predict.data.windows import cut_windows, track_and_frame
from uav_predict.evaluation import online_windows
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.base import stack_predictions
from uav_predict.predictors.gaps import fill_holes
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, RnnMdnPredictor, load_predictor
from uav_predict.self_scoring.offline import OFFLINE_CAMERA, self_scored_windows
from uav_predict.tracker import Observation, Tracker, TrackerConfig

T, N = 8, 12
FRAME_NS = 33_333_333


def probe(seed: int, *, presence: bool = True, components: int = 2) -> MdnLstm:
    """A small network whose forecast depends strongly on the presence feature (its weights
    into the embedding large, the head's last layer not damped)."""
    torch.manual_seed(seed)
    network = MdnLstm(ModelConfig(components=components, embedding_size=16, hidden_size=16,
                                  head_size=16, presence_input=presence))
    with torch.no_grad():
        if presence:
            network.embedding[0].weight[:, -1] = torch.linspace(-3.0, 3.0, 16)
        network.head[2].weight.mul_(10.0)
    return network.eval()


def lines(B: int, L: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    start = rng.uniform(100, 900, (B, 1, 2))
    velocity = rng.uniform(-6, 6, (B, 1, 2))
    return start + velocity * np.arange(L)[None, :, None] + rng.normal(0, 1.0, (B, L, 2))


def hole_and_detection(B: int = 4, L: int = T + 3) -> tuple[np.ndarray, np.ndarray]:
    """Windows with holes (missed frames, some coasting) and the same windows with those
    frames detected exactly where :func:`fill_holes` puts them (the coasting frames stay
    missed in both)."""
    holes = lines(B, L, 1)
    holes[:, [L - 4, L - 6]] = np.nan
    holes[B // 2:, -1] = np.nan  # coasting one frame
    detected = holes.copy()
    ends = np.where(np.arange(B) < B // 2, L, L - 1)
    for b in range(B):
        window = holes[b:b + 1, :ends[b]]
        detected[b, :ends[b]] = fill_holes(window, np.isfinite(window[..., 0]))[0]
    return holes, detected


def test_the_config_takes_presence_input_and_counts_its_weights() -> None:
    plain, marked = ModelConfig(presence_input=False), ModelConfig(presence_input=True)
    assert marked.input_features == plain.input_features + 1
    assert marked.parameter_count == plain.parameter_count + plain.embedding_size
    assert marked.parameter_count == sum(p.numel() for p in MdnLstm(marked).parameters())
    both = ModelConfig(presence_input=True, position_input=True)
    assert both.input_features == 7


#: Digests of the committed ``label_styles_seed0`` member's forecasts of ``_pinned_windows()``
#: (complete windows, holes and coasting) as a model without the presence input: its
#: checkpoint has no ``presence_input`` key and must keep forecasting exactly these.
_PINNED = {'label_styles_seed0': ('3c5a72ff30d9c47e', '754c50a85dc7f7e2')}


def _pinned_windows() -> np.ndarray:
    rng = np.random.default_rng(28)
    B, L = 24, 14
    start = rng.uniform(100, 900, (B, 1, 2))
    velocity = rng.uniform(-6, 6, (B, 1, 2))
    w = start + velocity * np.arange(L)[None, :, None] + rng.normal(0, 1.0, (B, L, 2))
    w[8:12, [-3, -5]] = np.nan  # holes, detected now
    w[12:16, [-2, -1]] = np.nan  # coasting two frames
    w[16:20, [-1]] = np.nan  # coasting one frame
    w[20:24, [-9, -8, -6]] = np.nan  # holes early in the window
    return w


@pytest.mark.parametrize('member', sorted(_PINNED))
def test_an_old_checkpoint_loads_unchanged_and_forecasts_bit_for_bit(project_root: Path,
                                                                     member: str) -> None:
    folder = project_root / 'uav_predict' / 'models' / 'default' / member
    saved = read_checkpoint(folder / 'model.pt')
    assert 'presence_input' not in saved['model_config']  # written before the option
    predictor = load_predictor(folder, num_threads=1)
    assert not predictor.presence_input
    windows = _pinned_windows()
    made, complete = predictor.predict(windows), predictor.predict(windows[:8, -T:])
    assert (digest(made.mean_px, made.cov_px2, made.weight),
            digest(complete.mean_px, complete.cov_px2, complete.weight)) == _PINNED[member]


def test_a_model_without_presence_reads_holes_as_their_filled_detections() -> None:
    """The previous behaviour, exactly: a hole and a detection at its filled position give
    the same forecast (bit for bit)."""
    holes, detected = hole_and_detection()
    for predictor in (RnnMdnPredictor(probe(0, presence=False)),
                      EnsemblePredictor([RnnMdnPredictor(probe(s, presence=False))
                                         for s in (0, 1)])):
        a, b = predictor.predict(holes), predictor.predict(detected)
        np.testing.assert_array_equal(a.mean_px, b.mean_px)
        np.testing.assert_array_equal(a.cov_px2, b.cov_px2)


def test_a_complete_window_is_all_ones() -> None:
    network = probe(2)
    window = lines(5, T, 3)
    made = RnnMdnPredictor(network).predict(window)
    origin = window[:, -1:, :]
    inputs = torch.from_numpy((window - origin).astype(np.float32))
    with torch.inference_mode():
        loc, _, weight = network.predict_px(inputs, presence=torch.ones(5, T))
    np.testing.assert_array_equal(made.mean_px, loc.numpy().astype(np.float64)
                                  + origin[:, :, None, :])
    np.testing.assert_array_equal(made.weight, weight.numpy().astype(np.float64))
    # earlier context (NaN before the window, as the tracker pads) changes nothing
    padded = np.concatenate([np.full((5, 3, 2), np.nan), window], axis=1)
    np.testing.assert_array_equal(RnnMdnPredictor(network).predict(padded).mean_px,
                                  made.mean_px)


def test_a_hole_is_filled_and_marked_zero() -> None:
    network = probe(3)
    holes, _ = hole_and_detection()
    detected_now = holes[:2, -T:]  # the tracks detected in the current frame
    present = np.isfinite(detected_now[..., 0])
    filled = fill_holes(detected_now, present)
    origin = filled[:, -1:, :]
    with torch.inference_mode():
        loc, _, _ = network.predict_px(torch.from_numpy((filled - origin).astype(np.float32)),
                                       presence=torch.from_numpy(present.astype(np.float32)))
    made = RnnMdnPredictor(network).predict(detected_now)
    np.testing.assert_array_equal(made.mean_px, loc.numpy().astype(np.float64)
                                  + origin[:, :, None, :])


def _ensembles() -> dict[str, EnsemblePredictor]:
    members = [RnnMdnPredictor(probe(s)) for s in (4, 5)]
    return {'stacked': EnsemblePredictor(members),
            'fused': EnsemblePredictor(members, lean=False),
            'one_by_one': EnsemblePredictor(members, lean=False, fuse_max_tracks=0),
            'mixed': EnsemblePredictor([members[0], RnnMdnPredictor(probe(6, presence=False))])}


@pytest.mark.parametrize('kind', ['single', 'stacked', 'fused', 'one_by_one', 'mixed'])
def test_the_mask_reaches_the_network_on_the_gap_path(kind: str) -> None:
    """A hole and a detection at its filled position forecast differently, for detected and
    coasting tracks; an ensemble's members see the same masks as alone."""
    predictor = RnnMdnPredictor(probe(4)) if kind == 'single' else _ensembles()[kind]
    holes, detected = hole_and_detection()
    a, b = predictor.predict(holes), predictor.predict(detected)
    assert (np.abs(a.mean_px - b.mean_px).max(axis=(1, 2, 3)) > 1e-2).all()
    if kind == 'single':
        return
    assert isinstance(predictor, EnsemblePredictor)
    # the tracks detected now (a coasting track's forecast is the whole mixture's)
    now = slice(0, len(holes) // 2)
    alone = [m.predict(holes[now]) for m in predictor.members]
    K = alone[0].components
    for m, made in enumerate(alone):
        np.testing.assert_allclose(a.mean_px[now, :, m * K:(m + 1) * K], made.mean_px,
                                   rtol=0, atol=1e-3)
    if kind == 'mixed':  # the member without presence reads the holes as before
        blind = predictor.members[1].predict(detected[now])
        np.testing.assert_allclose(a.mean_px[now, :, K:], blind.mean_px, rtol=0, atol=1e-3)


def _tracker_forecasts(predictor: RnnMdnPredictor, track: np.ndarray) -> list:
    """The tracker's answers frame by frame: the model's own forecasts (no self-scoring,
    full mixtures)."""
    tracker = Tracker(TrackerConfig(self_scoring=False, answer_components=0), predictor,
                      KalmanCV(KalmanConfig(horizon=N)))
    made = []
    for f, uv in enumerate(track):
        out = tracker.step([Observation('k', (f + 1) * FRAME_NS, uv, 'cam')])
        made.append(out[0] if out else None)
    return made


def test_the_mask_reaches_the_network_online() -> None:
    """The tracker: a track with a missed frame against the same track detected there at
    the filled position; the forecasts whose window holds that frame between detections
    differ for a presence model only, and no other forecast differs."""
    track = lines(1, 30, 7)[0]
    hole = 15
    missed = track.copy()
    missed[hole] = np.nan
    detected = track.copy()
    detected[hole] = fill_holes(missed[None, hole - 1:hole + 2],
                                np.array([[True, False, True]]))[0, 1]
    inside = range(hole + 1, hole + T - 1)  # detected frames whose window holds the hole
    # (at hole + T - 1 it is the window's first frame, extrapolated, not interpolated: the
    # two windows differ there, and at the hole the missed track coasts)
    for presence in (True, False):
        predictor = RnnMdnPredictor(probe(8, presence=presence))
        a, b = _tracker_forecasts(predictor, missed), _tracker_forecasts(predictor, detected)
        for f in range(T, len(track)):
            if f in (hole, hole + T - 1):
                continue
            assert a[f].source == predictor.name
            gap = np.abs(a[f].prediction.mean_px - b[f].prediction.mean_px).max()
            assert gap > 1e-3 if presence and f in inside else gap == 0.0, (presence, f)


def test_the_offline_replays_give_the_model_its_holes() -> None:
    """``uav-predict evaluate --misses``: the raw model's inputs are the tracker's windows
    with their holes, and the self-scored replay forecasts as the tracker does."""
    tracks = [lines(1, 60, s)[0] for s in (10, 11, 12)]
    windows = cut_windows(tracks)
    misses = Misses(0.3, 3.0, seed=2)
    online = online_windows(tracks, windows.sequence, windows.start_frame + T - 1, misses, T)
    predictor = RnnMdnPredictor(probe(9))
    ready = np.flatnonzero(online.ready)
    inputs = online.observed_px[ready]
    made = predictor.predict(inputs)
    holes = ~np.isfinite(inputs[:, -T:, 0]).all(axis=1) & np.isfinite(inputs[:, -1, 0])
    assert holes.sum() >= 3
    # pre-filled windows (what a presence model must not get) forecast otherwise
    prefilled = fill_holes(inputs[holes, -T:], np.isfinite(inputs[holes, -T:, 0]))
    assert (np.abs(predictor.predict(prefilled).mean_px - made.mean_px[holes]).max(
        axis=(1, 2, 3)) > 1e-2).all()
    kalman = KalmanCV(KalmanConfig(horizon=N))
    settings = TrackerConfig(answer_components=0)
    scored = self_scored_windows(tracks, windows, predictor, kalman, misses=misses,
                                 tracker=settings)
    tracker = Tracker(settings, predictor, kalman)
    replayed, stamp = {}, 0
    for position, item in enumerate(tracks):
        name, track, _ = track_and_frame(item, position)
        stamp += 10**10  # a new sequence: a new track
        for f, uv in enumerate(misses.apply(name, track)):
            stamp += 40_000_000
            for result in tracker.step([Observation('k', stamp, uv, OFFLINE_CAMERA)]):
                replayed[(name, f)] = result.prediction
    wanted = stack_predictions([replayed[(str(n), int(s) + T - 1)] for n, s in
                                zip(windows.sequence, windows.start_frame, strict=True)])
    # (float32 rounds a batch of one track differently, about 1e-7 relative)
    np.testing.assert_allclose(scored.mean_px, wanted.mean_px, rtol=0, atol=1e-3)
    np.testing.assert_allclose(scored.weight, wanted.weight, rtol=0, atol=1e-5)
