"""The l2 prediction-error bonus (Stadie et al., 2015; Pathak et al., 2017): the paper's "l2 Error" baseline."""

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.nn import functional as F

from sb3_bae.dynamics.data import ActionEncoder, Normalizer
from sb3_bae.wrappers.base import (
    BonusModel,
    IntrinsicRewardVecEnv,
    check_bonus_spaces,
    check_number,
    check_positive_int,
    check_venv,
)

__all__ = ["PredictionErrorBonus", "PredictionErrorModel"]

FEATURES = ("raw", "icm")


def _mlp(input_dim: int, output_dim: int, net_arch: Sequence[int]) -> nn.Sequential:
    return nn.Sequential(*create_mlp(input_dim, output_dim, list(net_arch), nn.ReLU))


class PredictionErrorModel(BonusModel):
    """
    Reactive curiosity from the error of an online forward model (section 2.1):
    ``r^i = 1/2 ||f(phi(s), a) - phi(s')||^2`` and ``r = r^e + eta * r^i``, i.e. the paper's
    ``eta / 2 ||f_theta(s_t, a_t) - s_{t+1}||^2``.

    Observations are normalised with running statistics (and clipped to ``+-clip_obs``) so that the bonus
    does not depend on the units of each dimension. Features ``phi``:

    - ``"raw"``: ``phi(s)`` is the normalised observation (Stadie et al., 2015); the forward model predicts the
      change ``phi(s') - phi(s)``.
    - ``"icm"``: ``phi`` is an encoder trained with an inverse-dynamics loss, predicting ``a`` from
      ``(phi(s), phi(s'))`` (cross-entropy for Discrete, squared error on actions scaled to [-1, 1] for Box),
      so it keeps what the agent controls (Pathak et al., 2017). The forward model predicts ``phi(s')`` from
      ``(phi(s), a)`` on detached features: letting the forward loss shape the encoder would let it shrink
      the features towards a constant (Burda et al., 2018).

    Because the bonus is an error, it stays high on transitions whose outcome is random: the "noisy TV"
    of section 2.2. See ``sb3_bae.wrappers.base`` for the wrapper order and ``BonusModel`` for the training
    schedule. ``PredictionErrorBonus`` (a ``VecEnv`` wrapper) and ``PredictionErrorBonusWrapper`` (a gymnasium
    wrapper) hold one.

    :param observation_space: a flat ``Box``
    :param action_space: ``Discrete`` or flat ``Box``
    :param n_envs: transitions per call to ``observe`` (the number of environments of the wrapper)
    :param eta: bonus coefficient
    :param features: ``"raw"`` or ``"icm"``
    :param feature_dim: size of the ICM features (ignored for ``"raw"``)
    :param net_arch: hidden layer sizes of each network (forward, inverse and encoder)
    :param clip_obs: clip normalised observations to this range
    :param learning_rate: Adam learning rate
    :param buffer_size: replay buffer capacity in transitions
    :param batch_size: minibatch size of a model update
    :param train_freq: update the model every ``train_freq`` calls to ``observe``
    :param gradient_steps: minibatch updates per training round
    :param learning_starts: transitions collected before the first update (the bonus is zero until then)
    :param seed: seed of the networks' initialisation
    :param device: torch device of the networks
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int = 1,
        eta: float = 1.0,
        features: str = "raw",
        feature_dim: int = 32,
        net_arch: Sequence[int] = (64, 64),
        clip_obs: float = 10.0,
        learning_rate: float = 1e-3,
        buffer_size: int = 100_000,
        batch_size: int = 64,
        train_freq: int = 1,
        gradient_steps: int = 1,
        learning_starts: int = 64,
        seed: int | None = None,
        device: th.device | str = "cpu",
    ) -> None:
        if not isinstance(features, str) or features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
        check_positive_int("feature_dim", feature_dim)
        if isinstance(net_arch, (str, bytes)) or not isinstance(net_arch, Sequence):
            raise ValueError(f"net_arch must be a sequence of positive integers, got {net_arch!r}")
        for width in net_arch:
            try:
                check_positive_int("net_arch", width)
            except ValueError as error:
                raise ValueError(f"net_arch must be a sequence of positive integers, got {net_arch!r}") from error
        # +inf: no clipping
        check_number("clip_obs", clip_obs, positive=True, allow_inf=True)
        super().__init__(
            observation_space,
            action_space,
            n_envs=n_envs,
            eta=eta,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            learning_starts=learning_starts,
            seed=seed,
            device=device,
        )
        self.features = features
        self.feature_dim = int(feature_dim) if features == "icm" else self.obs_dim
        self.net_arch = tuple(int(width) for width in net_arch)
        self.clip_obs = float(clip_obs)
        self.action_encoder = ActionEncoder(self.action_space)
        self.obs_normalizer = Normalizer(self.obs_dim).to(self.device)
        self._build_networks(seed)
        self.inverse_loss = float("nan")

    def _build_networks(self, seed: int | None) -> None:
        act_dim = self.action_encoder.dim
        with th.random.fork_rng(devices=[]):
            if seed is not None:
                th.manual_seed(seed)
            self.forward_model = _mlp(self.feature_dim + act_dim, self.feature_dim, self.net_arch).to(self.device)
            self.encoder: nn.Module | None = None
            self.inverse_model: nn.Module | None = None
            if self.features == "icm":
                self.encoder = _mlp(self.obs_dim, self.feature_dim, self.net_arch).to(self.device)
                self.inverse_model = _mlp(2 * self.feature_dim, act_dim, self.net_arch).to(self.device)
        self.optimizer = th.optim.Adam(self._networks().parameters(), lr=self.learning_rate)

    def _networks(self) -> nn.ModuleDict:
        networks = {"forward_model": self.forward_model}
        if self.encoder is not None and self.inverse_model is not None:
            networks.update(encoder=self.encoder, inverse_model=self.inverse_model)
        return nn.ModuleDict(networks)

    def _state_modules(self) -> dict[str, Any]:
        return {"networks": self._networks(), "optimizer": self.optimizer, "obs_normalizer": self.obs_normalizer}

    def _normalize(self, obs: th.Tensor) -> th.Tensor:
        obs = obs.to(self.device, th.float32).reshape(-1, self.obs_dim)
        return self.obs_normalizer(obs).clamp(-self.clip_obs, self.clip_obs)

    def _features(self, obs: th.Tensor) -> th.Tensor:
        normalized = self._normalize(obs)
        return normalized if self.encoder is None else self.encoder(normalized)

    def _forward_errors(self, phi: th.Tensor, actions: th.Tensor, next_phi: th.Tensor) -> th.Tensor:
        """``1/2 ||f(phi(s), a) - phi(s')||^2`` per transition, ``(batch,)``."""
        inputs = th.cat([phi, self.action_encoder(actions.to(self.device), th.float32)], dim=-1)
        prediction = self.forward_model(inputs)
        if self.encoder is None:
            # Raw features: predict the change, the usual parametrisation of a dynamics model.
            prediction = phi + prediction
        return 0.5 * (prediction - next_phi).pow(2).sum(dim=-1)

    def _inverse_loss(self, phi: th.Tensor, actions: th.Tensor, next_phi: th.Tensor) -> th.Tensor:
        assert self.inverse_model is not None
        output = self.inverse_model(th.cat([phi, next_phi], dim=-1))
        actions = actions.to(self.device)
        if isinstance(self.action_space, spaces.Discrete):
            return F.cross_entropy(output, actions.reshape(-1).long())
        target = self.action_encoder(actions, th.float32)
        low = th.as_tensor(self.action_space.low, dtype=th.float32, device=self.device)
        high = th.as_tensor(self.action_space.high, dtype=th.float32, device=self.device)
        finite = th.isfinite(low) & th.isfinite(high) & (high > low)
        scaled = th.where(finite, 2 * (target - low) / (high - low).clamp_min(1e-8) - 1, target)
        return 0.5 * (output - scaled).pow(2).sum(dim=-1).mean()

    @th.no_grad()
    def _intrinsic_reward(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        self.obs_normalizer.update(self.obs_rms)
        phi = self._features(th.as_tensor(obs))
        next_phi = self._features(th.as_tensor(next_obs))
        return self._forward_errors(phi, th.as_tensor(actions), next_phi).cpu().numpy()

    def _train(self, gradient_steps: int) -> float:
        self.obs_normalizer.update(self.obs_rms)
        forward_losses, inverse_losses = [], []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(self.batch_size)
            phi = self._features(batch.observations)
            next_phi = self._features(batch.next_observations)
            loss = forward_loss = self._forward_errors(phi.detach(), batch.actions, next_phi.detach()).mean()
            if self.encoder is not None:
                inverse_loss = self._inverse_loss(phi, batch.actions, next_phi)
                loss = forward_loss + inverse_loss
                inverse_losses.append(inverse_loss.item())
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            forward_losses.append(forward_loss.item())
        if inverse_losses:
            self.inverse_loss = float(np.mean(inverse_losses))
        return float(np.mean(forward_losses))


class PredictionErrorBonus(IntrinsicRewardVecEnv):
    """
    The l2 prediction-error (or ICM) bonus as a ``VecEnv`` wrapper: ``r = r^e + eta * r^i`` with one
    ``PredictionErrorModel`` for all the environments (see it for the bonus, ``IntrinsicRewardVecEnv`` for the
    wrapper). The model's attributes (``forward_model``, ``obs_rms``, ``model_loss``, ...) are the wrapper's.

    :param venv: the vectorised environment to wrap (put ``Monitor`` inside it)
    :param eta: bonus coefficient
    :param features: ``"raw"`` or ``"icm"``
    :param feature_dim: size of the ICM features (ignored for ``"raw"``)
    :param net_arch: hidden layer sizes of each network (forward, inverse and encoder)
    :param clip_obs: clip normalised observations to this range
    :param learning_rate: Adam learning rate
    :param buffer_size: replay buffer capacity in transitions
    :param batch_size: minibatch size of a model update
    :param train_freq: update the model every ``train_freq`` calls to ``step``
    :param gradient_steps: minibatch updates per training round
    :param learning_starts: transitions collected before the first update (the bonus is zero until then)
    :param seed: seed of the networks' initialisation
    :param device: torch device of the networks
    """

    bonus_model: PredictionErrorModel

    def __init__(
        self,
        venv: VecEnv,
        eta: float = 1.0,
        features: str = "raw",
        feature_dim: int = 32,
        net_arch: Sequence[int] = (64, 64),
        clip_obs: float = 10.0,
        learning_rate: float = 1e-3,
        buffer_size: int = 100_000,
        batch_size: int = 64,
        train_freq: int = 1,
        gradient_steps: int = 1,
        learning_starts: int = 64,
        seed: int | None = None,
        device: th.device | str = "cpu",
    ) -> None:
        check_venv(type(self).__name__, venv)
        check_bonus_spaces(type(self).__name__, venv.observation_space, venv.action_space)
        model = PredictionErrorModel(
            venv.observation_space,
            venv.action_space,
            n_envs=venv.num_envs,
            eta=eta,
            features=features,
            feature_dim=feature_dim,
            net_arch=net_arch,
            clip_obs=clip_obs,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            learning_starts=learning_starts,
            seed=seed,
            device=device,
        )
        super().__init__(venv, model)
