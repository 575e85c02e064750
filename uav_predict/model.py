"""The LSTM mixture-density network (RNN-MDN) of Becker et al. 2021, as a torch module.

An embedding of each observed input (``Linear`` + ReLU, 64 wide), an LSTM encoder (hidden
64) and an MLP head on the last hidden state give, for each of the next ``N`` steps, a 2D
Gaussian mixture with ``K`` components and full covariance (``K = 1``: the paper's model).

Input, for an observed window ``x [T, 2] px``: ``scale = max(median step length,
scale_floor_px)``; per step the position relative to the last observation and the first
difference, both divided by ``scale`` (``[T, 4]``); with ``position_input`` also the offset
from the image centre in image widths, clipped to +-1 (``[T, 6]``); with ``presence_input``
one more, last: 1 for a detected frame and 0 for a missed one filled by interpolation
(the window is then the filled one, :func:`uav_predict.predictors.gaps.fill_holes`; a
complete window has all ones). Output in the same frame,
mapped back as ``mean_px = last_px + scale * mean``, ``scale_tril_px = scale * scale_tril``:
exactly translation invariant and scale equivariant. With ``residual`` (the default) the
network predicts a residual on a constant-velocity extrapolation
(:func:`cv_extrapolation_matrix`). Covariances: a Cholesky factor per component,
``L = [[d_u, 0], [c * d_v, d_v]]``, ``d = softplus(raw) + min_sigma`` (units of ``scale``).

Returns a ``torch.distributions`` object, batch shape ``[B, N]``, event shape ``[2]``:
``MultivariateNormal`` for ``K = 1``, ``MixtureSameFamily`` over it for ``K > 1``; the loss
is ``-log_prob``. Why each choice: docs/TRAINING.md ("The model").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Distribution, MixtureSameFamily, MultivariateNormal
from torch.nn import functional

from uav_common.configuration import require
from uav_predict.errors import UavPredictError

if TYPE_CHECKING:
    from uav_predict.ensemble_network import FusedMdnLstm

BASELINES = ('least_squares', 'kalman_cv', 'last_two', 'none')
INPUT_FEATURES = 4  # relative position (2) + first difference (2), both in units of the scale
POSITION_FEATURES = 2  # offset from the image centre, image widths (position_input)
PRESENCE_FEATURES = 1  # 1 detected, 0 a missed frame filled by interpolation (presence_input)
# Upper bounds of ModelConfig. A checkpoint is untrusted input and its config is checked
# before the network is built: without bounds, ``hidden_size: 1000000`` asks torch for a
# 16 TB LSTM. The caps are far above the paper's model (8 observed, 12 future, 64 wide,
# about 40k parameters) and anything trained here.
MAX_STEPS = 1000  # observed and horizon
MAX_COMPONENTS = 100
MAX_LAYER_SIZE = 4096  # embedding_size, hidden_size, head_size
MAX_PARAMETERS = 50_000_000  # 200 MB of float32 weights


@dataclass(frozen=True)
class ModelConfig:
    """Shape and input representation of the RNN-MDN.

    Attributes:
        observed: ``T``, observed points per window (the paper uses 8).
        horizon: ``N``, future steps predicted.
        components: ``K``, Gaussian mixture components per step (1 = the paper's model; 3,
            the shipped recipe, config/defaults/train.yaml).
        embedding_size: Width of the input embedding.
        hidden_size: LSTM hidden state size.
        head_size: Width of the MLP head's hidden layer.
        residual: Predict a residual on the constant-velocity extrapolation ``baseline``.
        baseline: ``least_squares`` (line fit over the window), ``kalman_cv`` (the mean
            forecast of the paper's constant-velocity Kalman filter run over the window, the
            shipped recipe), ``last_two`` (last two points) or ``none`` (mean relative to the
            last observation). Used when ``residual``.
        scale_floor_px: Lower clip of the per-window median step, pixels.
        min_sigma: Floor added to the Cholesky diagonal, in units of the window scale.
        position_input: Also feed each point's offset from the image centre (see the module
            docstring); the model then needs the image frame of every track.
        presence_input: Also feed, per observed step, 1 where the frame was detected and 0
            where it was missed (a hole filled by interpolation): a model that knows which
            points of a window with missed detections are real (docs/MISSED_DETECTIONS.md;
            the shipped recipe; a checkpoint whose config lacks the key is read without it,
            :data:`uav_predict.checkpoint.ABSENT_INPUTS`).

    Sizes are integers (not booleans) with upper bounds: ``observed`` and ``horizon`` at
    most ``MAX_STEPS``, ``components`` at most ``MAX_COMPONENTS``, layer widths at most
    ``MAX_LAYER_SIZE``, and the whole network at most ``MAX_PARAMETERS`` weights
    (:attr:`parameter_count`), so a config read from a checkpoint cannot make the network's
    construction allocate without limit.
    """

    observed: int = 8
    horizon: int = 12
    components: int = 3
    embedding_size: int = 64
    hidden_size: int = 64
    head_size: int = 64
    residual: bool = True
    baseline: str = 'kalman_cv'
    scale_floor_px: float = 0.5
    min_sigma: float = 0.01
    position_input: bool = False
    presence_input: bool = True

    def __post_init__(self) -> None:
        for name, low, high, why in (
                ('observed', 3, MAX_STEPS, ' (a median step needs at least two steps)'),
                ('horizon', 1, MAX_STEPS, ''), ('components', 1, MAX_COMPONENTS, ''),
                ('embedding_size', 1, MAX_LAYER_SIZE, ''), ('hidden_size', 1, MAX_LAYER_SIZE, ''),
                ('head_size', 1, MAX_LAYER_SIZE, '')):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool)
                    and low <= value <= high, name, value,
                    f'an integer from {low} to {high}{why}')
        require(isinstance(self.residual, bool), 'residual', self.residual, 'true or false')
        require(isinstance(self.baseline, str) and self.baseline in BASELINES, 'baseline',
                self.baseline, f'one of {", ".join(BASELINES)}')
        for name, unit in (('scale_floor_px', 'a positive number of pixels'),
                           ('min_sigma', 'a positive number (units of the window scale)')):
            value = getattr(self, name)
            require(isinstance(value, int | float) and not isinstance(value, bool)
                    and math.isfinite(value) and value > 0, name, value, unit)
        for name in ('position_input', 'presence_input'):
            require(isinstance(getattr(self, name), bool), name, getattr(self, name),
                    'true or false')
        require(self.parameter_count <= MAX_PARAMETERS, 'model size', self.parameter_count,
                f'at most {MAX_PARAMETERS} weights (embedding_size={self.embedding_size}, '
                f'hidden_size={self.hidden_size}, head_size={self.head_size}, '
                f'horizon x components={self.horizon} x {self.components})')

    @property
    def parameter_count(self) -> int:
        """Number of weights of :class:`MdnLstm` with this config (known before building it)."""
        E, H, D = self.embedding_size, self.hidden_size, self.head_size
        outputs = self.horizon * self.components * MdnLstm.PARAMETERS_PER_COMPONENT
        embedding = (self.input_features + 1) * E
        lstm = 4 * H * (E + H) + 2 * 4 * H  # input and hidden weights, two bias vectors
        head = (H + 1) * D + (D + 1) * outputs
        return embedding + lstm + head

    @property
    def input_features(self) -> int:
        """Features per observed step."""
        return (INPUT_FEATURES + POSITION_FEATURES * self.position_input
                + PRESENCE_FEATURES * self.presence_input)


def cv_extrapolation_matrix(observed: int, horizon: int, baseline: str) -> np.ndarray:
    """``A [N, T]`` with ``extrapolation [N, 2] = A @ window [T, 2]``: a constant-velocity guess.

    Both baselines are linear in the window with rows summing to 1, so they commute with
    translation and scaling, which keeps the model's invariances exact.

    Args:
        observed: ``T``.
        horizon: ``N``.
        baseline: ``least_squares``: the least-squares line through all ``T`` points, evaluated
            ``1..N`` steps after the last one (averages out label noise); ``kalman_cv``: the
            mean forecast of :class:`uav_predict.predictors.kalman.KalmanCV` with its default
            (the paper's) settings, which is linear in the window because the gains do not
            depend on the data, obtained by filtering unit impulses; ``last_two``:
            ``x[T-1] + k (x[T-1] - x[T-2])``; ``none``: the last point repeated.
    """
    T, N = observed, horizon
    A = np.zeros((N, T))
    steps = np.arange(1, N + 1, dtype=float)
    if baseline == 'least_squares':
        t = np.arange(T, dtype=float)
        design = np.stack([np.ones(T), t], axis=1)  # [T, 2]: intercept, velocity per frame
        coefficients = np.linalg.pinv(design)  # [2, T]
        query = np.stack([np.ones(N), T - 1 + steps], axis=1)  # [N, 2]
        A = query @ coefficients
    elif baseline == 'kalman_cv':
        from uav_predict.predictors.kalman import KalmanConfig, KalmanCV

        impulses = np.zeros((T, T, 2))  # [T impulses, T frames, 2]
        impulses[np.arange(T), np.arange(T), 0] = 1.0
        mean = KalmanCV(KalmanConfig(horizon=N)).predict(impulses).point_px()  # [T, N, 2]
        A = mean[:, :, 0].T  # the u response at step n to an impulse at frame t
    elif baseline == 'last_two':
        A[:, -1] = 1.0 + steps
        A[:, -2] = -steps
    else:
        A[:, -1] = 1.0
    return A


def window_scale(observed_px: torch.Tensor, floor_px: float) -> torch.Tensor:
    """``[B]`` median step length of each window, clipped below at ``floor_px``.

    Args:
        observed_px: ``[B, T, 2]`` pixels.
    """
    steps = torch.linalg.vector_norm(observed_px[:, 1:] - observed_px[:, :-1], dim=-1)  # [B, T-1]
    return steps.median(dim=1).values.clamp_min(floor_px)


def encode_inputs(observed_px: torch.Tensor, floor_px: float,
                  position: torch.Tensor | None = None, presence: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The translation- and scale-free representation of observed windows.

    Args:
        observed_px: ``[B, T, 2]`` observed positions, pixels, oldest first (any common
            offset per window: only differences are used); missed frames already filled.
        floor_px: Lower clip of the window scale.
        position: ``[B, T, 2]`` offsets from the image centre in image widths, appended as
            features when given (``position_input`` models).
        presence: ``[B, T]`` 1 for a detected frame, 0 for a filled one, appended last when
            given (``presence_input`` models).

    Returns:
        ``features [B, T, 4]`` (relative position and first difference, units of the scale;
        two more with ``position``, one more with ``presence``), ``origin_px [B, 2]`` (the
        last observation) and ``scale_px [B]``.
    """
    origin = observed_px[:, -1]  # [B, 2] px
    scale = window_scale(observed_px, floor_px)  # [B] px
    relative = (observed_px - origin[:, None, :]) / scale[:, None, None]  # [B, T, 2]
    steps = torch.zeros_like(relative)
    steps[:, 1:] = relative[:, 1:] - relative[:, :-1]
    parts = [relative, steps]
    if position is not None:
        parts.append(position)
    if presence is not None:
        parts.append(presence.to(relative.dtype)[..., None])
    return torch.cat(parts, dim=-1), origin, scale


def model_inputs(config: ModelConfig, observed_px: torch.Tensor,
                 position: torch.Tensor | None, presence: torch.Tensor | None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`encode_inputs` with what ``config`` takes: ``position`` is refused missing by a
    ``position_input`` model and dropped by the others; ``presence`` defaults to all ones (a
    complete window) for a ``presence_input`` model and is dropped by the others.

    Raises:
        UavPredictError: If a ``position_input`` model gets no ``position``.
    """
    if not config.position_input:
        position = None
    elif position is None:
        msg = ('this model uses the image position (position_input: true): it needs the '
               'image frame (size, centre) of every track')
        raise UavPredictError(msg)
    if not config.presence_input:
        presence = None
    elif presence is None:
        presence = observed_px.new_ones(observed_px.shape[:2])
    return encode_inputs(observed_px, config.scale_floor_px, position, presence)


def mixture_distribution(loc: torch.Tensor, scale_tril: torch.Tensor,
                         logits: torch.Tensor) -> Distribution:
    """A Gaussian mixture with batch shape ``[B, N]`` and event shape ``[2]``.

    Args:
        loc: ``[B, N, K, 2]`` component means.
        scale_tril: ``[B, N, K, 2, 2]`` lower-triangular Cholesky factors.
        logits: ``[B, N, K]`` unnormalised mixture weights.

    Returns:
        ``MultivariateNormal`` for ``K = 1``, else ``MixtureSameFamily``.
    """
    # The constraints hold by construction; skipping torch's checks saves time per batch.
    if loc.shape[2] == 1:
        return MultivariateNormal(loc[:, :, 0], scale_tril=scale_tril[:, :, 0],
                                  validate_args=False)
    return MixtureSameFamily(Categorical(logits=logits, validate_args=False),
                             MultivariateNormal(loc, scale_tril=scale_tril, validate_args=False),
                             validate_args=False)


class MdnLstm(nn.Module):
    """Embedding -> LSTM -> MLP head -> Gaussian mixture over the next ``N`` positions.

    ``forward`` works in the scaled frame (see the module docstring); :meth:`predict_px`
    maps back to pixels.
    """

    PARAMETERS_PER_COMPONENT = 6  # mean (2), Cholesky diagonal (2), shape c (1), logit (1)
    extrapolation: torch.Tensor  # buffer [N, T], see cv_extrapolation_matrix

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.embedding = nn.Sequential(nn.Linear(config.input_features, config.embedding_size),
                                       nn.ReLU())
        self.lstm = nn.LSTM(config.embedding_size, config.hidden_size, batch_first=True)
        outputs = config.horizon * config.components * self.PARAMETERS_PER_COMPONENT
        last = nn.Linear(config.head_size, outputs)
        self.head = nn.Sequential(nn.Linear(config.hidden_size, config.head_size), nn.ReLU(),
                                  last)
        # Small last layer: the untrained model predicts the baseline with a spread growing
        # with the step (0.5 + 0.5 n window scales), so the first batches see sane gradients.
        with torch.no_grad():
            last.weight.mul_(0.1)
            bias = last.bias.view(config.horizon, config.components,
                                  self.PARAMETERS_PER_COMPONENT)
            bias.zero_()
            sigma = 0.5 + 0.5 * torch.arange(1, config.horizon + 1, dtype=torch.float32)
            bias[:, :, 2:4] = torch.log(torch.expm1(sigma))[:, None, None]
        baseline = config.baseline if config.residual else 'none'
        A = cv_extrapolation_matrix(config.observed, config.horizon, baseline)
        # Saved with the weights: the network learned residuals on exactly this map, even if
        # the Kalman filter's defaults change later.
        self.register_buffer('extrapolation', torch.as_tensor(A, dtype=torch.float32))

    def mixture_parameters(self, features: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The raw mixture in the scaled frame (no distribution object: cheap for inference).

        Args:
            features: ``[B, T, F]`` from :func:`encode_inputs` (``F`` is
                ``config.input_features``); ``T`` must equal
                ``config.observed`` when ``residual`` is on (the baseline is a fixed map).

        Returns:
            ``loc [B, N, K, 2]`` (relative to the last observation, units of the window
            scale), ``scale_tril [B, N, K, 2, 2]`` and ``logits [B, N, K]``.
        """
        B = features.shape[0]
        N, K = self.config.horizon, self.config.components
        _, (h, _) = self.lstm(self.embedding(features))  # h: [1, B, H]
        raw = self.head(h[-1]).view(B, N, K, self.PARAMETERS_PER_COMPONENT)
        return mixture_from_raw(raw, features, self.extrapolation, self.config)

    def forward(self, features: torch.Tensor) -> Distribution:
        """The predicted distribution in the scaled frame.

        Args:
            features: ``[B, T, F]``, see :meth:`mixture_parameters`.

        Returns:
            Batch shape ``[B, N]``, event ``[2]``: future positions relative to the last
            observation, in units of the window scale.
        """
        return mixture_distribution(*self.mixture_parameters(features))

    def predict_px(self, observed_px: torch.Tensor, position: torch.Tensor | None = None,
                   presence: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mixture parameters in pixels.

        Args:
            observed_px: ``[B, T, 2]`` observed positions, pixels (``T = config.observed``),
                missed frames filled.
            position: ``[B, T, 2]`` image-centre offsets, required by ``position_input``
                models (see :func:`encode_inputs`).
            presence: ``[B, T]`` 1 detected, 0 filled, for ``presence_input`` models
                (default: all detected); ignored by the others.

        Returns:
            ``loc_px [B, N, K, 2]``, ``scale_tril_px [B, N, K, 2, 2]``, ``weight [B, N, K]``.
        """
        return network_predict_px(self, observed_px, position, presence)


def mixture_from_raw(raw: torch.Tensor, features: torch.Tensor, extrapolation: torch.Tensor,
                      config: ModelConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(loc, scale_tril, logits)`` of :meth:`MdnLstm.mixture_parameters` from the head's
    output ``raw [B, N, K, 6]`` (``K`` components of any number of networks)."""
    B, N, K, _ = raw.shape
    loc = raw[..., 0:2]  # [B, N, K, 2]
    if config.residual:
        baseline = extrapolation @ features[..., 0:2]  # [N, T] @ [B, T, 2] -> [B, N, 2]
        loc = loc + baseline[:, :, None, :]
    diagonal = functional.softplus(raw[..., 2:4]) + config.min_sigma  # [B, N, K, 2]
    off_diagonal = raw[..., 4] * diagonal[..., 1]  # [B, N, K]
    scale_tril = torch.stack([diagonal[..., 0], torch.zeros_like(off_diagonal),
                              off_diagonal, diagonal[..., 1]], dim=-1)
    return loc, scale_tril.view(B, N, K, 2, 2), raw[..., 5]


def network_predict_px(model: MdnLstm | FusedMdnLstm, observed_px: torch.Tensor,
                       position: torch.Tensor | None, presence: torch.Tensor | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:meth:`MdnLstm.predict_px` for a network or a
    :class:`~uav_predict.ensemble_network.FusedMdnLstm` of several."""
    features, origin, scale = model_inputs(model.config, observed_px, position, presence)
    loc, scale_tril, logits = model.mixture_parameters(features)
    loc_px = origin[:, None, None, :] + scale[:, None, None, None] * loc
    return loc_px, scale[:, None, None, None, None] * scale_tril, logits.softmax(dim=-1)


def scaled_targets(future_px: torch.Tensor, origin_px: torch.Tensor,
                   scale_px: torch.Tensor) -> torch.Tensor:
    """``[B, N, 2]`` future positions in the scaled frame of their observed window."""
    return (future_px - origin_px[:, None, :]) / scale_px[:, None, None]


def nll(distribution: Distribution, target: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood per future point (``target [B, N, 2]``), a scalar."""
    return -distribution.log_prob(target).mean()
