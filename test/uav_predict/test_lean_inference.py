"""The stacked (lean) ensemble path: the same predictions as the fused dispatch
(``lean=False``), and when it is taken."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from member_helpers import perturbed_member

from uav_predict.ensemble_network import StackedMdnLstm
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, load_predictor

MODELS = Path(__file__).resolve().parents[2] / 'uav_predict' / 'models'
# Float tolerance of the comparison. The two paths sum in different orders (and the stacked
# one computes tanh as 2 sigmoid(2x) - 1), so they differ in the last float32 bits; both
# are about 1e-4 px from a float64 evaluation of the same networks on these tracks.
MEAN_RTOL, MEAN_ATOL_PX = 1e-5, 1e-4
COV_RTOL, COV_ATOL_PX2 = 1e-5, 1e-4  # relative to sqrt(cov_ii cov_jj), see _assert_same
WEIGHT_ATOL = 1e-6


def _tracks(count: int, seed: int = 0) -> np.ndarray:
    """``[count, 8, 2]`` px: smooth flights of 0.1-20 px/frame at 0-2000 px, some hovering
    (below the 0.5 px scale floor), some with a label jump, some at constant velocity."""
    rng = np.random.default_rng(seed)
    speed = np.exp(rng.uniform(np.log(0.1), np.log(20.0), (count, 1, 1)))
    direction = rng.normal(0.0, 1.0, (count, 1, 2))
    velocity = speed * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    steps = velocity + rng.normal(0.0, 0.3, (count, 8, 2)) * speed
    steps[::5] = velocity[::5]  # exactly constant velocity
    steps[1::7, 4] += rng.uniform(-80.0, 80.0, (len(steps[1::7]), 2))  # a label jump
    return rng.uniform(0.0, 2000.0, (count, 1, 2)) + np.cumsum(steps, axis=1)


def _frames(count: int) -> ImageFrames:
    return ImageFrames(np.tile([[960.0, 540.0]], (count, 1)), np.full(count, 1920.0))


def _assert_same(lean: Prediction, old: Prediction, observed: np.ndarray) -> None:
    """Equal to float tolerance: means (also as displacements from the last point, which the
    absolute positions' rtol would hide), covariances with the off-diagonal measured
    against ``sqrt(cov_uu cov_vv)`` (it is near zero for round ellipses, so a relative
    tolerance of its own would be meaningless), weights."""
    assert lean.mean_px.shape == old.mean_px.shape
    assert lean.mean_px.flags.c_contiguous and lean.cov_px2.flags.c_contiguous
    assert lean.weight.flags.c_contiguous and lean.mean_px.dtype == np.float64
    np.testing.assert_allclose(lean.mean_px, old.mean_px, rtol=MEAN_RTOL, atol=MEAN_ATOL_PX)
    last = observed[:, -1, None, None, :]
    np.testing.assert_allclose(lean.mean_px - last, old.mean_px - last, rtol=MEAN_RTOL,
                               atol=MEAN_ATOL_PX)
    np.testing.assert_allclose(lean.cov_px2.diagonal(axis1=-2, axis2=-1),
                               old.cov_px2.diagonal(axis1=-2, axis2=-1), rtol=COV_RTOL,
                               atol=COV_ATOL_PX2)
    sigma = np.sqrt(old.cov_px2.diagonal(axis1=-2, axis2=-1))
    bound = COV_RTOL * sigma[..., :, None] * sigma[..., None, :] + COV_ATOL_PX2
    assert (np.abs(lean.cov_px2 - old.cov_px2) <= bound).all()
    np.testing.assert_array_equal(lean.cov_px2, lean.cov_px2.swapaxes(-1, -2))
    np.testing.assert_allclose(lean.weight, old.weight, rtol=0, atol=WEIGHT_ATOL)
    np.testing.assert_allclose(lean.weight.sum(axis=2), 1.0, rtol=0, atol=1e-6)


@pytest.fixture(scope='module', params=['default', 'lean'])
def default_model(request: pytest.FixtureRequest) -> EnsemblePredictor:
    """Each shipped model: the default and the lean one (its ``anti_uav`` expert distilled
    into one network)."""
    predictor = load_predictor(MODELS / request.param)
    assert isinstance(predictor, EnsemblePredictor)
    assert predictor.expert_names == ('anti_uav', 'label_styles')
    return predictor


def test_the_lean_model_shares_the_default_models_label_styles_member() -> None:
    default, lean = load_predictor(MODELS / 'default'), load_predictor(MODELS / 'lean')
    assert isinstance(default, EnsemblePredictor) and isinstance(lean, EnsemblePredictor)
    assert len(default.members) == 4 and len(lean.members) == 2
    ours, theirs = lean.members[1].model.state_dict(), default.members[3].model.state_dict()
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)


@pytest.mark.parametrize('batch', [1, 7, 32, 100, 400])
def test_default_model_lean_path_equals_the_members_one_by_one(
        default_model: EnsemblePredictor, batch: int) -> None:
    """A shipped model's members differ in ``presence_input`` (its label-styles member
    does not read it): they still run stacked, and agree with one call per member, on
    complete windows and on windows with holes."""
    assert default_model.stacked is not None and default_model.fused is None
    assert len({m.presence_input for m in default_model.members}) == 2
    groups, names = default_model.expert_groups, default_model.expert_names
    one_by_one = EnsemblePredictor(default_model.members, fuse_max_tracks=0, lean=False,
                                   experts=groups, expert_names=names)
    assert one_by_one.stacked is None and one_by_one.fused is None
    observed = _tracks(batch, seed=batch)
    lean = default_model.predict(observed)
    assert lean.components == 3 * len(default_model.members)
    _assert_same(lean, one_by_one.predict(observed), observed)
    holes = observed.copy()
    holes[::2, 3] = holes[1::3, 5:7] = np.nan
    _assert_same(default_model.predict(holes), one_by_one.predict(holes), observed)


def test_a_member_without_presence_is_stacked_with_a_zero_weight_for_it() -> None:
    """Members that differ only in ``presence_input`` run stacked; the member that does not
    read presence forecasts what it forecasts alone, to the bit."""
    members = [perturbed_member(0, presence_input=True), perturbed_member(1),
               perturbed_member(2, presence_input=False)]
    lean = EnsemblePredictor(members)
    assert lean.stacked is not None and lean.stacked.config.presence_input
    observed = _tracks(20)
    observed[::3, 2] = observed[1::4, 4:6] = np.nan
    prediction = lean.predict(observed)
    _assert_same(prediction, EnsemblePredictor(members, fuse_max_tracks=0, lean=False)
                 .predict(observed), np.nan_to_num(observed))
    alone = EnsemblePredictor([perturbed_member(3, presence_input=False),
                               members[2]]).predict(observed)  # stacked without presence
    np.testing.assert_array_equal(prediction.mean_px[:, :, 6:], alone.mean_px[:, :, 3:])
    np.testing.assert_array_equal(prediction.cov_px2[:, :, 6:], alone.cov_px2[:, :, 3:])


def test_lean_path_accepts_longer_tracks_and_rejects_bad_input(
        default_model: EnsemblePredictor) -> None:
    observed = _tracks(9)
    longer = np.concatenate([np.zeros((9, 4, 2)), observed], axis=1)  # only the last 8 used
    np.testing.assert_array_equal(default_model.predict(longer).mean_px,
                                  default_model.predict(observed).mean_px)
    for bad, match in ((observed[:, :7], 'at least 8'), (observed[0], r'\[B, T, 2\]')):
        with pytest.raises(UavPredictError, match=match):
            default_model.predict(bad)
    observed[3, 2, 0] = np.nan
    with pytest.raises(UavPredictError, match=r'non-finite values in track\(s\) \[3\]'):
        default_model.predict(observed)


@pytest.mark.parametrize('config', [
    {'components': 2, 'position_input': True},
    {'components': 1, 'residual': False},
    {'components': 4, 'baseline': 'least_squares', 'hidden_size': 24, 'embedding_size': 40,
     'head_size': 16, 'horizon': 5, 'observed': 6},
])
@pytest.mark.parametrize('batch', [1, 7, 32, 100])
def test_other_configs_lean_path_equals_the_previous_dispatch(config: dict[str, object],
                                                              batch: int) -> None:
    members = [perturbed_member(seed, **config) for seed in range(3)]
    lean, previous = EnsemblePredictor(members), EnsemblePredictor(members, lean=False)
    assert lean.stacked is not None
    observed = _tracks(batch, seed=batch)[:, -members[0].min_observations:]
    frames = _frames(batch)
    _assert_same(lean.predict(observed, frames), previous.predict(observed, frames), observed)
    assert np.abs(lean.predict(observed, frames).weight).max() < 1.0  # members differ


def test_position_input_lean_path_needs_matching_frames() -> None:
    members = [perturbed_member(seed, components=2, position_input=True) for seed in range(2)]
    ensemble = EnsemblePredictor(members)
    assert ensemble.stacked is not None and ensemble.position_input
    observed = _tracks(4)
    with pytest.raises(UavPredictError, match='image frame'):
        ensemble.predict(observed)
    with pytest.raises(UavPredictError, match='3 image frames for 4 tracks'):
        ensemble.predict(observed, _frames(3))
    # The position really is an input: another image centre moves the prediction.
    moved = ImageFrames(np.tile([[100.0, 900.0]], (4, 1)), np.full(4, 1920.0))
    assert np.abs(ensemble.predict(observed, _frames(4)).mean_px
                  - ensemble.predict(observed, moved).mean_px).max() > 1e-3


def test_dispatch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Members of one config take the stacked path at every batch size; members of
    different configs, a single member and ``lean=False`` keep the previous paths."""
    calls: list[int] = []
    stacked_predict = StackedMdnLstm.predict_px

    def counting(self: StackedMdnLstm, observed_px: torch.Tensor,
                 position: torch.Tensor | None = None,
                 presence: torch.Tensor | None = None) -> object:
        calls.append(len(observed_px))
        return stacked_predict(self, observed_px, position, presence)

    monkeypatch.setattr(StackedMdnLstm, 'predict_px', counting)
    members = [perturbed_member(seed, components=3) for seed in range(3)]
    lean = EnsemblePredictor(members)
    for batch in (1, 32, 33, 400):
        lean.predict(_tracks(batch))
    assert calls == [1, 32, 33, 400]

    calls.clear()
    mixed = EnsemblePredictor([perturbed_member(0), perturbed_member(1, components=2)])
    assert mixed.stacked is None and mixed.fused is None
    observed = _tracks(5)
    parts = [m.predict(observed) for m in mixed.members]
    np.testing.assert_array_equal(mixed.predict(observed).mean_px,
                                  np.concatenate([p.mean_px for p in parts], axis=2))
    single = EnsemblePredictor(members[:1])
    assert single.stacked is None and single.fused is None
    np.testing.assert_array_equal(single.predict(observed).mean_px,
                                  members[0].predict(observed).mean_px)
    previous = EnsemblePredictor(members, lean=False)
    assert previous.stacked is None and previous.fused is not None
    previous.predict(observed)
    assert calls == []
    with pytest.raises(ValueError, match='same config'):
        StackedMdnLstm([m.model for m in mixed.members])
    with pytest.raises(ValueError, match='nothing'):
        StackedMdnLstm([])


def test_stacked_network_copies_the_weights() -> None:
    members = [perturbed_member(seed) for seed in range(2)]
    ensemble = EnsemblePredictor(members)
    observed = _tracks(3)
    before = ensemble.predict(observed).mean_px
    with torch.no_grad():
        members[0].model.head[2].bias.add_(100.0)
    np.testing.assert_array_equal(ensemble.predict(observed).mean_px, before)
