"""The trained LSTM-MDN behind the :class:`~uav_predict.predictors.base.Predictor` interface.

``predict`` uses the last ``config.observed`` points of each track (the window length the
network was trained on) and returns a Gaussian mixture per future step in pixels. It runs
under ``torch.inference_mode`` in float32 and converts to float64 numpy at the end.

A model folder may also hold an ensemble: an ``ensemble.yaml`` listing member folders
(``members: [seed0, seed1, ...]``, relative to it). The ensemble's prediction is the
equal-weight mixture of its members' mixtures (so ``K`` grows to members x K): averaging
networks trained from different seeds removes part of their seed-to-seed variance, and the
spread between members widens the predicted uncertainty where they disagree.

An ensemble may group its members into named experts, models trained for different label
styles or cameras::

    members: [seed0, seed1, seed2, styles0]
    experts: {anti_uav: [seed0, seed1, seed2], label_styles: [styles0]}

Each expert then has equal weight (shared equally by its members), and online self-scoring
(:mod:`uav_predict.self_scoring`) weighs the experts against each other and the filter by how
each has done on the camera and the track (:attr:`EnsemblePredictor.component_expert` tells
it which components belong to which expert).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from uav_common.configuration import read_yaml
from uav_common.errors import ConfigError, excerpt
from uav_predict.checkpoint import load_model
from uav_predict.ensemble_network import FusedMdnLstm, StackedMdnLstm, ensemble_layout
from uav_predict.errors import CheckpointError, UavPredictError
from uav_predict.model import MdnLstm
from uav_predict.predictors.base import ImageFrames, Prediction
from uav_predict.predictors.gaps import checked_shape, fill_holes, predict_with_gaps, present_rows

MODEL_FILE = 'model.pt'
PARTIAL_MODEL_FILE = 'model.partial.pt'  # an unfinished run's best (uav_predict.training)
ENSEMBLE_FILE = 'ensemble.yaml'
FUSED_MAX_TRACKS = 32  # the previous dispatch (lean=False), see EnsemblePredictor


class RnnMdnPredictor:
    """Predict with a trained :class:`~uav_predict.model.MdnLstm`.

    Args:
        model: The network (put into eval mode here).
        num_threads: If given, ``torch.set_num_threads`` before each call. This is
            process-wide; 1 is usually fastest for the small batches of online tracking.
    """

    name = 'rnn_mdn'
    reads_gaps = True
    learned = True
    takes_last_forecast = True  # see uav_predict.predictors.gaps.bridged_forecast

    def __init__(self, model: MdnLstm | FusedMdnLstm, *, num_threads: int | None = None) -> None:
        self.model = model.eval()
        self.config = model.config
        self.min_observations = model.config.observed
        self.horizon = model.config.horizon
        self.position_input = model.config.position_input
        #: Reads windows with NaN holes itself and tells the network which frames were
        #: detected (``presence_input``); other models get theirs filled by the caller.
        self.presence_input = model.config.presence_input
        self.num_threads = num_threads

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None, *,
                last_forecast: Prediction | None = None, known: np.ndarray | None = None
                ) -> Prediction:
        """See :meth:`uav_predict.predictors.base.Predictor.predict`.

        Args:
            observed_px: ``[B, T, 2]`` pixels, ``T >= min_observations``; the last
                ``min_observations`` points are used, the frames before them only when a
                track coasts (NaN rows: missed frames, :mod:`uav_predict.predictors.gaps`).
            frames: The tracks' image frames; required if the model has ``position_input``.
            last_forecast, known: This model's forecasts at the last detection of the
                coasting tracks ``known``, if the caller kept them
                (:func:`~uav_predict.predictors.gaps.bridged_forecast`).

        Raises:
            UavPredictError: On a wrong shape, too few points or infinite values, or
                missing or mismatched frames for a ``position_input`` model.
        """
        return predict_with_gaps(observed_px, self.min_observations, self.name,
                                 self._predict_complete, frames, last_forecast, known,
                                 fill=not self.presence_input)

    def _predict_complete(self, observed_px: np.ndarray, frames: ImageFrames | None
                          ) -> Prediction:
        """:meth:`predict` of windows whose last ``min_observations`` frames are detected
        (or, for a ``presence_input`` model, missed frames NaN: see :func:`model_window`)."""
        window, presence = model_window(observed_px, self.min_observations, self.name,
                                        self.presence_input)
        return self._forecast(window, presence, frames)

    def _forecast(self, window: np.ndarray, presence: np.ndarray | None,
                  frames: ImageFrames | None) -> Prediction:
        """The forecasts of the finite ``window [B, T, 2]`` px (``presence``: see
        :func:`model_window`)."""
        if self.num_threads is not None and torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        with torch.inference_mode():
            # Relative to the last point before the float32 cast: keeps sub-pixel precision
            # at large image coordinates.
            origin = window[:, -1:, :]
            inputs = torch.from_numpy((window - origin).astype(np.float32))
            loc, scale_tril, weight = self.model.predict_px(
                inputs, self._position(window, frames), _presence_tensor(presence))
            cov = scale_tril @ scale_tril.transpose(-1, -2)  # [B, N, K, 2, 2] px^2
        mean = loc.numpy().astype(np.float64) + origin[:, :, None, :]
        return Prediction(mean, cov.numpy().astype(np.float64), weight.numpy().astype(np.float64))

    def _position(self, window: np.ndarray, frames: ImageFrames | None) -> torch.Tensor | None:
        """The image-centre offsets of ``window`` for a ``position_input`` model, else None
        (:meth:`~uav_predict.model.MdnLstm.predict_px` refuses a missing one)."""
        return _position_features(self.config.position_input, window, frames, self.name)


def _checked_window(observed_px: np.ndarray, observed: int, name: str) -> np.ndarray:
    """The last ``observed`` points of each track of ``observed_px [B, T, 2]``, checked.

    Raises:
        UavPredictError: On a wrong shape, too few points or non-finite values.
    """
    window = checked_shape(observed_px, observed, name)[:, -observed:]
    if not np.isfinite(window).all():
        bad = np.flatnonzero(~np.isfinite(window).all(axis=(1, 2)))
        msg = f'observed_px has non-finite values in track(s) {bad[:10].tolist()}'
        raise UavPredictError(msg)
    return window


def model_window(observed_px: np.ndarray, observed: int, name: str, holes: bool
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """The last ``observed`` points of each track of ``observed_px [B, T, 2]``, checked, and
    which of them were detected.

    Args:
        observed_px: The windows; with ``holes``, NaN rows are missed frames.
        observed: Frames the model reads.
        name: The model's name, for errors.
        holes: Accept missed frames (a ``presence_input`` model): they are filled
            (:func:`~uav_predict.predictors.gaps.fill_holes`) and marked.

    Returns:
        ``(window [B, observed, 2], presence)``: ``presence [B, observed]`` True where a frame
        was detected, or None when every frame was (and always without ``holes``).

    Raises:
        UavPredictError: On a wrong shape, too few points or non-finite values (with
            ``holes``: an infinite value, a half-NaN point or a track without detection).
    """
    if not holes:
        return _checked_window(observed_px, observed, name), None
    window = checked_shape(observed_px, observed, name)[:, -observed:]
    present = present_rows(window, name)
    if present.all():
        return window, None
    return fill_holes(window, present), present


def _presence_tensor(presence: np.ndarray | None) -> torch.Tensor | None:
    """``presence [B, T]`` bool as the network's float32 input (None: all detected)."""
    return None if presence is None else torch.from_numpy(presence.astype(np.float32))


def _position_features(position_input: bool, window: np.ndarray, frames: ImageFrames | None,
                       name: str) -> torch.Tensor | None:
    """``[B, T, 2]`` image-centre offsets of ``window`` if the model takes them and
    ``frames`` are given, else None (the model refuses a missing one)."""
    if frames is None or not position_input:
        return None
    if len(frames) != window.shape[0]:
        msg = f'{name}: {len(frames)} image frames for {window.shape[0]} tracks'
        raise UavPredictError(msg)
    return torch.from_numpy(frames.position_features(window).astype(np.float32))


class EnsemblePredictor:
    """The equal-weight mixture of several :class:`RnnMdnPredictor` (see the module docstring).

    Members of one config (the usual case: one recipe, several seeds) run, by default, as one
    :class:`~uav_predict.ensemble_network.StackedMdnLstm`: every layer one batched product over
    the member axis, each member's own arithmetic and nothing more, in about one member's number
    of torch calls, with the same numbers as the members one by one up to float rounding.
    It is the fastest path at every batch size measured, so it is taken at all of them
    (``benchmarks/bench_inference.py``, default model, 1 thread, medians of the same run on
    the shared 2-core machine at load average 3, ms per call, previous dispatch / stacked:
    1 track 1.37 / 1.16, 10 tracks 2.77 / 1.87, 100 tracks 10.6 / 6.8, 400 tracks 28.8 /
    19.7; also faster at 2, 5, 32, 33 and 64 tracks, by 1.4-2.3 times). For 100 tracks the
    matrix products alone take 2.5 ms there: 160 MFLOP of float32, the members' arithmetic.

    The previous dispatch (``lean=False``) is kept for comparison: batches of up to
    ``fuse_max_tracks`` tracks through one :class:`~uav_predict.ensemble_network.FusedMdnLstm`
    pass (a block-diagonal network of ``M`` times the arithmetic, which wins only while per-call
    overhead dominates), larger batches one member after another. Members of different
    configs always run one after another.

    Args:
        members: Predictors with the same ``min_observations`` and ``horizon``.
        experts: The members' grouping into experts (each a tuple of member indices; every
            member in exactly one), or None: one expert of all members.
        expert_names: One name per expert (default ``expert0``, ``expert1``, ...).
        fuse_max_tracks: Largest batch predicted by the fused network (0: never fuse) when
            not ``lean``.
        lean: Run members of one config as one
            :class:`~uav_predict.ensemble_network.StackedMdnLstm`.

    Attributes:
        component_expert: ``[K]`` the expert of each component of a prediction (members in
            order, each member's components together).
        expert_names: The experts' names.
        expert_groups: The member indices of each expert (``experts``, or all in one).

    Raises:
        CheckpointError: If there are no members, they disagree on window or horizon, or
            ``experts`` is not a partition of the members.
    """

    name = 'rnn_mdn'
    reads_gaps = True
    learned = True
    takes_last_forecast = True  # see uav_predict.predictors.gaps.bridged_forecast

    def __init__(self, members: Sequence[RnnMdnPredictor], *,
                 experts: Sequence[Sequence[int]] | None = None,
                 expert_names: Sequence[str] | None = None,
                 fuse_max_tracks: int = FUSED_MAX_TRACKS, lean: bool = True) -> None:
        if not members:
            msg = 'an ensemble needs at least one member'
            raise CheckpointError(msg)
        shapes = {(m.min_observations, m.horizon) for m in members}
        if len(shapes) != 1:
            msg = f'ensemble members disagree on (observed, horizon): {sorted(shapes)}'
            raise CheckpointError(msg)
        self.members = list(members)
        self._group_experts(experts, expert_names)
        self.min_observations, self.horizon = shapes.pop()
        self.position_input = any(m.position_input for m in self.members)
        # one member that reads holes itself: every member is given its window unfilled
        # (the others fill it as bridged_forecast would: the same numbers)
        self.presence_input = any(m.presence_input for m in self.members)
        self.num_threads = self.members[0].num_threads
        self.fuse_max_tracks = fuse_max_tracks
        self.fused: RnnMdnPredictor | None = None
        self.stacked: StackedMdnLstm | None = None
        networks = [m.model for m in self.members]
        plain = [n for n in networks if type(n) is MdnLstm]  # not already fused
        same = len(networks) > 1 and len(plain) == len(networks)
        if same and lean:
            try:
                self.stacked = StackedMdnLstm(plain)
            except ValueError:  # members of different configs: one call each
                self.stacked = None
        elif same and fuse_max_tracks > 0:
            try:
                network = FusedMdnLstm(plain)
            except ValueError:  # members of different configs: one call each
                network = None
            if network is not None:
                self.fused = RnnMdnPredictor(network, num_threads=self.num_threads)

    def _group_experts(self, experts: Sequence[Sequence[int]] | None,
                       expert_names: Sequence[str] | None) -> None:
        """Set :attr:`component_expert`, :attr:`expert_names` and the members' weight
        factors (each expert's members share ``1 / E`` equally)."""
        M = len(self.members)
        groups = [tuple(range(M))] if experts is None else [tuple(g) for g in experts]
        flat = sorted(i for g in groups for i in g)
        if flat != list(range(M)) or not all(groups):
            msg = (f'experts {groups} must split the {M} members into non-empty groups, '
                   'each member in exactly one')
            raise CheckpointError(msg)
        names = (tuple(expert_names) if expert_names is not None
                 else tuple(f'expert{e}' for e in range(len(groups))))
        if len(names) != len(groups) or len(set(names)) != len(names):
            msg = f'expert names {list(names)} must be {len(groups)} distinct names'
            raise CheckpointError(msg)
        self.expert_names = names
        self.expert_groups = tuple(groups)
        expert_of = np.empty(M, dtype=np.int64)
        for e, group in enumerate(groups):
            expert_of[list(group)] = e
        components = [m.config.components for m in self.members]
        self.component_expert = np.repeat(expert_of, components)
        # a member's share of the mixture: 1 / (E |its expert|), against the 1 / M it has
        factor = M / (len(groups) * np.bincount(expert_of)[expert_of])
        self._component_factor = (None if np.all(factor == 1.0)
                                  else np.repeat(factor, components))

    def _regroup(self, prediction: Prediction) -> Prediction:
        """Give each expert equal weight (a no-op when they have equally many members)."""
        if self._component_factor is None:
            return prediction
        return Prediction(prediction.mean_px, prediction.cov_px2,
                          prediction.weight * self._component_factor)

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None, *,
                last_forecast: Prediction | None = None, known: np.ndarray | None = None
                ) -> Prediction:
        """See :meth:`uav_predict.predictors.base.Predictor.predict` (and
        :meth:`RnnMdnPredictor.predict` for missed frames)."""
        return predict_with_gaps(observed_px, self.min_observations, self.name,
                                 self._predict_complete, frames, last_forecast, known,
                                 fill=not self.presence_input)

    def _predict_complete(self, observed_px: np.ndarray, frames: ImageFrames | None
                          ) -> Prediction:
        window, presence = model_window(observed_px, self.min_observations, self.name,
                                        self.presence_input)
        if self.stacked is not None:
            return self._regroup(self._predict_stacked(self.stacked, window, presence, frames))
        if self.fused is not None and len(window) <= self.fuse_max_tracks:
            return self._regroup(self.fused._forecast(window, presence, frames))
        parts = [member._forecast(window, presence, frames) for member in self.members]
        share = 1.0 / len(parts)
        return self._regroup(Prediction(np.concatenate([p.mean_px for p in parts], axis=2),
                                        np.concatenate([p.cov_px2 for p in parts], axis=2),
                                        np.concatenate([p.weight * share for p in parts],
                                                       axis=2)))

    def _predict_stacked(self, network: StackedMdnLstm, window: np.ndarray,
                         presence: np.ndarray | None, frames: ImageFrames | None
                         ) -> Prediction:
        """The forecasts of the checked ``window`` (``presence``: see :func:`model_window`)
        through the stacked members."""
        if self.num_threads is not None and torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        position = _position_features(network.config.position_input, window, frames,
                                      self.name)
        with torch.inference_mode():
            origin = window[:, -1:, :]  # float64 offset, as RnnMdnPredictor.predict
            inputs = torch.from_numpy((window - origin).astype(np.float32))
            loc_t, cov_t, weight_t = network.predict_px(inputs, position,
                                                        _presence_tensor(presence))
            mean, cov, weight = ensemble_layout(loc_t.numpy(), cov_t.numpy(), weight_t.numpy())
        mean += origin[:, :, None, :]
        return Prediction(mean, cov, weight)


def _ensemble_experts(path: Path, spec: dict, members: list[str]
                      ) -> tuple[list[tuple[int, ...]], list[str]] | tuple[None, None]:
    """The ``experts`` mapping of an ``ensemble.yaml`` (``{name: [member, ...]}``) as member
    index groups and names, or ``(None, None)`` without one."""
    experts = spec.get('experts')
    if experts is None:
        return None, None
    if not isinstance(experts, dict) or not experts or not all(
            isinstance(name, str) and name and isinstance(group, list) and group
            and all(isinstance(m, str) for m in group) for name, group in experts.items()):
        msg = f'{path}: expected "experts: {{name: [member, ...], ...}}" (non-empty lists)'
        raise CheckpointError(msg)
    index = {m: i for i, m in enumerate(members)}
    listed = [m for group in experts.values() for m in group]
    unknown = [m for m in listed if m not in index]
    if unknown or sorted(listed) != sorted(members):
        what = (f'{excerpt(unknown[0])} is not a member' if unknown
                else 'every member must be in exactly one expert')
        msg = f'{path}: experts: {what}'
        raise CheckpointError(msg)
    return ([tuple(index[m] for m in group) for group in experts.values()],
            list(experts))


def ensemble_from_spec(path: Path, spec: object, num_threads: int | None = None
                       ) -> EnsemblePredictor:
    """The ensemble that the contents ``spec`` of the ``ensemble.yaml`` at ``path`` describe
    (members resolved against its folder, optional ``experts``), loaded.

    Raises:
        CheckpointError: As :func:`load_predictor`, naming ``path``.
    """
    folders = _ensemble_members(path, spec)
    assert isinstance(spec, dict)  # _ensemble_members refuses anything else
    experts, names = _ensemble_experts(path, spec, spec['members'])
    return EnsemblePredictor([load_single(member, num_threads) for member in folders],
                             experts=experts, expert_names=names)


def _ensemble_members(path: Path, spec: object) -> list[Path]:
    """The member folders the contents ``spec`` of the ``ensemble.yaml`` at ``path`` list,
    resolved against its folder.

    Members are single models: a member that is the ensemble's own folder (``members:
    ['.']``), another ensemble, or listed twice is refused, so loading cannot recurse.
    """
    members = spec.get('members') if isinstance(spec, dict) else None
    if not isinstance(members, list) or not members or not all(
            isinstance(m, str) and m for m in members):
        msg = f'{path}: expected "members: [folder, ...]" (a non-empty list of folder names)'
        raise CheckpointError(msg)
    folders = [path.parent / m for m in members]
    seen: set[Path] = set()
    own = path.parent.resolve()
    for name, folder in zip(members, folders, strict=True):
        where = folder.resolve()
        if where == own:
            msg = f"{path}: member {excerpt(name)} is the ensemble's own folder"
            raise CheckpointError(msg)
        if folder.is_dir() and (folder / ENSEMBLE_FILE).exists():
            msg = (f'{path}: member {excerpt(name)} is itself an ensemble (members must be '
                   f'single models, folders with a {MODEL_FILE})')
            raise CheckpointError(msg)
        if where in seen:
            msg = f'{path}: member {excerpt(name)} is listed twice'
            raise CheckpointError(msg)
        seen.add(where)
    return folders


def load_predictor(model_dir: str | Path, *,
                   num_threads: int | None = None) -> RnnMdnPredictor | EnsemblePredictor:
    """The predictor saved in ``model_dir`` (its ``model.pt``, or the members its
    ``ensemble.yaml`` lists), or in a ``.pt`` file itself.

    A folder's ``model.pt`` exists only once its training run has finished; a folder with
    only the ``model.partial.pt`` of an unfinished run is refused, naming it.

    Raises:
        CheckpointError: If a checkpoint is missing, corrupt, foreign or mismatched, the
            ensemble file is malformed, or a run has not finished.
    """
    path = Path(model_dir)
    if path.is_dir() and (path / ENSEMBLE_FILE).is_file():
        # members that are ensembles are refused: each is a single model
        try:
            spec = read_yaml(path / ENSEMBLE_FILE, kind='file')
        except ConfigError as exc:
            msg = f'cannot read ensemble file {path / ENSEMBLE_FILE}: {exc}'
            raise CheckpointError(msg) from exc
        return ensemble_from_spec(path / ENSEMBLE_FILE, spec, num_threads)
    return load_single(path, num_threads)


def load_single(path: str | Path, num_threads: int | None = None) -> RnnMdnPredictor:
    """:func:`load_predictor` of a single model: a folder's ``model.pt`` or a ``.pt`` file."""
    return RnnMdnPredictor(load_model(model_file(path)), num_threads=num_threads)


def model_file(path: str | Path) -> Path:
    """The checkpoint of a single model: a folder's ``model.pt``, or ``path`` itself.

    Raises:
        CheckpointError: If the folder holds an unfinished training run.
    """
    path = Path(path)
    if not path.is_dir():
        return path
    if not (path / MODEL_FILE).exists() and (path / PARTIAL_MODEL_FILE).exists():
        msg = (f'{path} holds an unfinished training run ({PARTIAL_MODEL_FILE}, no '
               f'{MODEL_FILE}): finish it with uav-predict train --resume, or load '
               f'{path / PARTIAL_MODEL_FILE} explicitly')
        raise CheckpointError(msg)
    return path / MODEL_FILE
