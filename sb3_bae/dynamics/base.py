"""The interface every Bayesian dynamics model implements, and the prediction type it returns."""

from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import AbstractContextManager, ExitStack, contextmanager
from typing import NamedTuple

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_bae.common.optim import adam_kwargs
from sb3_bae.dynamics.data import ActionEncoder, Normalizer, TransitionDataset, check_finite, check_spaces
from sb3_bae.exploration.information_gain import gaussian_information_gain

__all__ = ["TARGET_MIN_STD", "TARGET_ROUNDOFF", "DynamicsModel", "Prediction"]

# Below this standard deviation a target dimension (a state change) is taken as constant and left unscaled. It is
# far below the inputs' threshold: Mountain Car's velocity changes by at most 0.0035 a step (standard deviation
# about 0.001), and left in raw units they sat under every model's noise floor, which is set for unit variance.
TARGET_MIN_STD = 1e-6
# A state change is also left unscaled below this multiple of the largest magnitude of its state dimension: changes
# of a few float32 steps (relative resolution 1.2e-7) are round-off, e.g. of a resting body's height at 10, which
# scaling would turn into a unit-variance target of noise; a state at 1000 still has its changes of 0.001 scaled.
TARGET_ROUNDOFF = 8 * th.finfo(th.float32).eps


class Prediction(NamedTuple):
    """
    Posterior predictive of the next state, per output dimension, in the environment's units.

    :param mean: predictive mean of ``s'``, ``(batch, obs_dim)``
    :param epistemic_var: variance of the latent dynamics function (what more data would remove)
    :param aleatoric_var: observation-noise variance (what no amount of data removes)
    """

    mean: th.Tensor
    epistemic_var: th.Tensor
    aleatoric_var: th.Tensor


class _FrozenUnits(NamedTuple):
    """The normalisers' statistics, read once per ``frozen()`` block."""

    input_mean: th.Tensor
    input_std: th.Tensor
    target_mean: th.Tensor
    target_std: th.Tensor
    target_var: th.Tensor
    dtype: th.dtype
    device: th.device


class DynamicsModel(nn.Module, ABC):
    """
    Base class of the dynamics models BAE plans with.

    Subclasses work in normalised space: they implement ``_fit_normalized`` (gradient steps on normalised
    inputs ``[s, enc(a)]`` and normalised targets ``s' - s``) and ``_predict_normalized``. This class handles
    encoding, normalisation, un-normalisation, sampling and the information gain. Call
    ``_build_optimizer()`` at the end of a subclass constructor, once all parameters exist, so the optimiser
    (an attribute, saved by ``BAEPPO.save``) covers them.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate for ``fit``
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, learning_rate: float = 1e-2) -> None:
        super().__init__()
        check_spaces(observation_space, action_space)
        if learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {learning_rate}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.action_encoder = ActionEncoder(action_space)
        self.obs_dim = int(observation_space.shape[0])
        self.input_dim = self.obs_dim + self.action_encoder.dim
        self.learning_rate = learning_rate
        self.input_normalizer = Normalizer(self.input_dim)
        self.target_normalizer = Normalizer(self.obs_dim, min_std=TARGET_MIN_STD)
        self.optimizer: th.optim.Optimizer | None = None
        # Set inside ``frozen()`` only: inputs then come from the planning loop, whose outputs are checked instead.
        self._frozen_units: _FrozenUnits | None = None

    def _build_optimizer(self) -> None:
        # Parameters a subclass keeps fixed (``requires_grad=False``) stay out of the optimiser.
        trainable = [parameter for parameter in self.parameters() if parameter.requires_grad]
        self.optimizer = th.optim.Adam(trainable, lr=self.learning_rate, **adam_kwargs(trainable[0].device))
        # A model predicts in eval mode (no dropout) from construction on; ``fit`` switches to train mode.
        self.eval()

    @property
    def dtype(self) -> th.dtype:
        return self.target_normalizer.std.dtype

    @property
    def device(self) -> th.device:
        return self.target_normalizer.std.device

    def make_dataset(self, capacity: int = 1024) -> TransitionDataset:
        """A dataset with this model's spaces."""
        return TransitionDataset(self.observation_space, self.action_space, capacity=capacity)

    def encode(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Normalised model inputs ``(batch, input_dim)`` for raw observations and actions."""
        obs = th.as_tensor(obs, device=self.device).reshape(-1, self.obs_dim).to(self.dtype)
        actions = th.as_tensor(actions, device=self.device)
        check_finite("observations", obs)
        check_finite("actions", actions.to(self.dtype))
        return self.input_normalizer(th.cat([obs, self.action_encoder(actions, self.dtype)], dim=-1))

    def _prepare(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(obs, normalised inputs)`` for a prediction: checked, except inside ``frozen()``."""
        if self._frozen_units is not None:
            return self._frozen_inputs(obs, actions)
        obs = th.as_tensor(obs, device=self.device).reshape(-1, self.obs_dim).to(self.dtype)
        return obs, self.encode(obs, actions)

    def normalized_data(self, dataset: TransitionDataset) -> tuple[th.Tensor, th.Tensor]:
        """
        The dataset as this model sees it: normalised inputs ``[s, enc(a)]`` and targets ``s' - s``, with the
        statistics of its last ``fit``.

        :param dataset: real transitions
        :return: ``(inputs (n, input_dim), targets (n, obs_dim))``
        """
        raw_inputs, raw_targets = self._raw_data(dataset)
        return self.input_normalizer(raw_inputs), self.target_normalizer(raw_targets)

    def _raw_data(self, dataset: TransitionDataset) -> tuple[th.Tensor, th.Tensor]:
        """Unnormalised inputs ``[s, enc(a)]`` and targets ``s' - s`` of every transition."""
        obs = dataset.observations.to(self.device, self.dtype)
        raw_inputs = th.cat([obs, self.action_encoder(dataset.actions.to(self.device), self.dtype)], dim=-1)
        return raw_inputs, dataset.next_observations.to(self.device, self.dtype) - obs

    def _fit_statistics(self, dataset: TransitionDataset) -> None:
        raw_inputs, raw_targets = self._raw_data(dataset)
        mask = th.ones(self.input_dim, dtype=th.bool)
        mask[self.obs_dim :] = self.action_encoder.normalize
        self.input_normalizer.fit(raw_inputs, mask)
        magnitude = raw_inputs[:, : self.obs_dim].abs().amax(dim=0)
        self.target_normalizer.fit(raw_targets, min_std=(TARGET_ROUNDOFF * magnitude).clamp_min(TARGET_MIN_STD))

    def fit(self, dataset: TransitionDataset, n_steps: int) -> float:
        """
        Continue training (warm start) on all transitions of ``dataset``. The input and target statistics
        are set from the whole dataset first.

        :param dataset: the real transitions so far
        :param n_steps: number of gradient steps
        :return: the mean training loss over the steps
        """
        if len(dataset) == 0:
            raise ValueError("Cannot fit a dynamics model on an empty dataset.")
        if n_steps < 0:
            raise ValueError(f"n_steps must be non-negative, got {n_steps}")
        self._fit_statistics(dataset)
        inputs, targets = self.normalized_data(dataset)
        self.train()
        try:
            return self._fit_normalized(inputs, targets, n_steps)
        finally:
            self.eval()

    @abstractmethod
    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        """Gradient steps on normalised data; returns the mean loss."""

    @abstractmethod
    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(mean, epistemic_var, aleatoric_var)`` of the normalised state difference, each ``(batch, obs_dim)``."""

    def _to_env_units(self, obs: th.Tensor, mean: th.Tensor, epistemic_var: th.Tensor, aleatoric_var: th.Tensor) -> Prediction:
        scale = self.target_normalizer.std.pow(2)
        next_mean = obs + self.target_normalizer.inverse(mean)
        return Prediction(next_mean, epistemic_var * scale, aleatoric_var * scale)

    def _frozen_contexts(self) -> list[AbstractContextManager]:
        """Context managers that cache parameter-only computations (factorisations, parametrised weights)."""
        return []

    @contextmanager
    def frozen(self) -> Iterator[None]:
        """
        A block of predictions with fixed parameters (the imagination loop): computations that depend on the
        parameters only, such as the Cholesky factor of the inducing covariance or spectrally normalised
        weights, run once for the whole block instead of at every call, and inputs are not checked for
        NaN / inf or (discrete actions) for lying in the action space at each call (the caller checks the
        outputs and passes the policy's actions). Do not ``fit`` inside it.
        """
        with th.no_grad(), ExitStack() as stack:
            for context in self._frozen_contexts():
                stack.enter_context(context)
            self._frozen_units = _FrozenUnits(
                self.input_normalizer.mean,
                self.input_normalizer.std,
                self.target_normalizer.mean,
                self.target_normalizer.std,
                self.target_normalizer.std.pow(2),
                self.dtype,
                self.device,
            )
            try:
                yield
            finally:
                self._frozen_units = None

    @th.no_grad()
    def predict(self, obs: th.Tensor, actions: th.Tensor) -> Prediction:
        """
        Posterior predictive of ``s'`` given ``(s, a)``.

        :param obs: ``(batch, obs_dim)``
        :param actions: ``(batch,)`` / ``(batch, 1)`` for Discrete, ``(batch, act_dim)`` for Box
        :return: the prediction, each field ``(batch, obs_dim)``
        """
        obs, inputs = self._prepare(obs, actions)
        mean, epistemic_var, aleatoric_var = self._predict_normalized(inputs)
        return self._to_env_units(obs, mean, epistemic_var, aleatoric_var)

    @th.no_grad()
    def sample(self, obs: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """
        A draw of ``s'`` from the posterior predictive ``p(s'|s,a)``, ``(batch, obs_dim)``.

        :param obs: ``(batch, obs_dim)``
        :param actions: actions as in ``predict``
        :param generator: torch generator for reproducible draws
        """
        return self.step(obs, actions, generator)[0]

    @th.no_grad()
    def information_gain(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        Expected information gain of each transition, ``(batch,)`` (eq. 3).

        :param obs: ``(batch, obs_dim)``
        :param actions: actions as in ``predict``
        """
        prediction = self.predict(obs, actions)
        return gaussian_information_gain(prediction.epistemic_var, prediction.aleatoric_var)

    @th.no_grad()
    def step(
        self, obs: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None, aleatoric: bool = True
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        One imagined step: a draw of ``s'`` and the EIG of ``(s, a)``, from a single prediction (the planning
        loop's hot path).

        :param obs: ``(batch, obs_dim)``
        :param actions: actions as in ``predict``
        :param generator: torch generator for reproducible draws
        :param aleatoric: draw from the posterior predictive (True) or from the posterior of the latent
            dynamics function only, without observation noise (False)
        :return: ``(next_obs (batch, obs_dim), information_gain (batch,))``
        """
        if self._frozen_units is not None:
            return self._frozen_step(obs, actions, generator, aleatoric)
        prediction = self.predict(obs, actions)
        noise = th.randn(prediction.mean.shape, generator=generator, dtype=self.dtype, device=self.device)
        variance = prediction.epistemic_var + prediction.aleatoric_var if aleatoric else prediction.epistemic_var
        next_obs = prediction.mean + variance.sqrt() * noise
        return next_obs, gaussian_information_gain(prediction.epistemic_var, prediction.aleatoric_var)

    def _frozen_inputs(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``_prepare`` inside ``frozen()``: the same operations, with the statistics read once per block."""
        units = self._frozen_units
        assert units is not None
        obs = th.as_tensor(obs, device=units.device).reshape(-1, self.obs_dim).to(units.dtype)
        actions = th.as_tensor(actions, device=units.device)
        encoded = self.action_encoder(actions, units.dtype, checked=False)
        inputs = (th.cat([obs, encoded], dim=-1) - units.input_mean) / units.input_std
        return obs, inputs

    def _frozen_step(
        self, obs: th.Tensor, actions: th.Tensor, generator: th.Generator | None, aleatoric: bool
    ) -> tuple[th.Tensor, th.Tensor]:
        # ``step`` inside ``frozen()``: the same operations in the same order on tensors already on the model's
        # device, with the normalisers' statistics read once per block instead of through module lookups.
        units = self._frozen_units
        assert units is not None
        obs, inputs = self._frozen_inputs(obs, actions)
        mean, epistemic_var, aleatoric_var = self._predict_normalized(inputs)
        next_mean = obs + (mean * units.target_std + units.target_mean)
        epistemic_var, aleatoric_var = epistemic_var * units.target_var, aleatoric_var * units.target_var
        noise = th.randn(next_mean.shape, generator=generator, dtype=units.dtype, device=units.device)
        variance = epistemic_var + aleatoric_var if aleatoric else epistemic_var
        return next_mean + variance.sqrt() * noise, gaussian_information_gain(epistemic_var, aleatoric_var)
