"""Transition storage and the encodings every dynamics model shares.

Models see normalised inputs ``[obs, encoded action]`` and predict the normalised state difference
``s' - s``. Discrete actions are one-hot encoded (and left unnormalised); Box actions are clipped to bounds.
"""

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.running_mean_std import RunningMeanStd
from torch import nn

__all__ = ["ActionEncoder", "Normalizer", "TransitionDataset", "check_finite", "check_spaces"]


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Raise a clear error for spaces the dynamics models do not support.

    :param observation_space: must be a flat ``Box``
    :param action_space: ``Discrete`` or ``Box``
    """
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"Dynamics models need a flat Box observation space, got {observation_space}. "
            "Flatten Dict observations first (gymnasium.wrappers.FlattenObservation)."
        )
    if not isinstance(action_space, (spaces.Discrete, spaces.Box)):
        raise ValueError(f"Dynamics models support Discrete and Box action spaces, got {action_space}.")
    if isinstance(action_space, spaces.Box) and len(action_space.shape) != 1:
        raise ValueError(f"Box action spaces must be flat, got shape {action_space.shape}.")


def check_finite(name: str, tensor: th.Tensor) -> None:
    """Raise ``ValueError`` naming ``name`` when ``tensor`` holds NaN or inf."""
    if not bool(th.isfinite(tensor).all()):
        raise ValueError(f"{name} contains NaN or inf values.")


class ActionEncoder:
    """
    Turns actions into model inputs: one-hot for ``Discrete``, clipped to bounds for ``Box``.

    :param action_space: the environment's action space
    """

    def __init__(self, action_space: spaces.Space) -> None:
        self.action_space = action_space
        self.discrete = isinstance(action_space, spaces.Discrete)
        if self.discrete:
            self.dim = int(action_space.n)
        else:
            self.dim = int(np.prod(action_space.shape))
            self._low = th.as_tensor(action_space.low, dtype=th.float64)
            self._high = th.as_tensor(action_space.high, dtype=th.float64)

    def __call__(self, actions: th.Tensor, dtype: th.dtype = th.float32) -> th.Tensor:
        """
        :param actions: ``(batch,)`` or ``(batch, 1)`` integers, or ``(batch, act_dim)`` floats
        :return: ``(batch, self.dim)``
        """
        if self.discrete:
            index = actions.reshape(-1).long() - int(self.action_space.start)
            return nn.functional.one_hot(index, self.dim).to(dtype)
        actions = actions.reshape(-1, self.dim).to(dtype)
        low, high = self._low.to(actions), self._high.to(actions)
        return th.maximum(th.minimum(actions, high), low)


class Normalizer(nn.Module):
    """
    A frozen affine normalisation ``(x - mean) / std``, copied from running statistics when a model fits.

    Buffers, so that it travels with the model's ``state_dict``.

    :param dim: number of features
    :param min_std: floor on the standard deviation (a constant feature must not blow up)
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, dim: int, min_std: float = 1e-3) -> None:
        super().__init__()
        self.min_std = min_std
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    def update(self, rms: RunningMeanStd, mask: np.ndarray | None = None) -> None:
        """
        Copy statistics from ``rms``; features where ``mask`` is False stay unnormalised.

        :param rms: running statistics (SB3's ``RunningMeanStd``)
        :param mask: boolean array of the features to normalise, all if None
        """
        mean = np.asarray(rms.mean, dtype=np.float64).copy()
        std = np.sqrt(np.asarray(rms.var, dtype=np.float64)).clip(min=self.min_std)
        if mask is not None:
            mean[~mask] = 0.0
            std[~mask] = 1.0
        self.mean.copy_(th.as_tensor(mean))
        self.std.copy_(th.as_tensor(std))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: th.Tensor) -> th.Tensor:
        return x * self.std + self.mean


class TransitionDataset:
    """
    Real transitions ``(s, a, s')`` stored as model inputs ``[s, enc(a)]`` and targets ``s' - s``.

    Storage grows by doubling, so adding one transition per real step costs amortised O(1) instead of a copy
    of everything. Running input/target statistics (SB3's ``RunningMeanStd``) are updated on every ``add``.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param capacity: initial number of rows allocated
    :param dtype: storage dtype of the tensors
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        capacity: int = 1024,
        dtype: th.dtype = th.float32,
    ) -> None:
        check_spaces(observation_space, action_space)
        self.observation_space = observation_space
        self.action_space = action_space
        self.action_encoder = ActionEncoder(action_space)
        self.obs_dim = int(observation_space.shape[0])
        self.input_dim = self.obs_dim + self.action_encoder.dim
        self.dtype = dtype
        self._inputs = th.zeros((max(1, capacity), self.input_dim), dtype=dtype)
        self._targets = th.zeros((max(1, capacity), self.obs_dim), dtype=dtype)
        self._rewards = th.zeros(max(1, capacity), dtype=dtype)
        self._size = 0
        self.input_rms = RunningMeanStd(shape=(self.input_dim,))
        self.target_rms = RunningMeanStd(shape=(self.obs_dim,))
        # One-hot columns stay as they are: normalising a never-taken action's column would blow it up.
        self.normalize_mask = np.ones(self.input_dim, dtype=bool)
        if self.action_encoder.discrete:
            self.normalize_mask[self.obs_dim :] = False

    def __len__(self) -> int:
        return self._size

    @property
    def inputs(self) -> th.Tensor:
        """Raw (unnormalised) model inputs, ``(n, obs_dim + action_dim)``; a view, not a copy."""
        return self._inputs[: self._size]

    @property
    def targets(self) -> th.Tensor:
        """Raw state differences ``s' - s``, ``(n, obs_dim)``; a view, not a copy."""
        return self._targets[: self._size]

    @property
    def rewards(self) -> th.Tensor:
        """Real extrinsic rewards ``(n,)`` (zeros where none were given); a view, not a copy."""
        return self._rewards[: self._size]

    def encode(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: ``(batch, obs_dim)``
        :param actions: ``(batch,)`` or ``(batch, act_dim)``
        :return: raw model inputs ``(batch, input_dim)``
        """
        obs = th.as_tensor(obs).reshape(-1, self.obs_dim)
        actions = th.as_tensor(actions)
        return th.cat([obs.to(self.dtype), self.action_encoder(actions, self.dtype)], dim=-1)

    def add(
        self,
        obs: np.ndarray | th.Tensor,
        actions: np.ndarray | th.Tensor,
        next_obs: np.ndarray | th.Tensor,
        rewards: np.ndarray | th.Tensor | None = None,
    ) -> None:
        """
        Append a batch of transitions.

        :param obs: ``(batch, obs_dim)``
        :param actions: ``(batch,)`` or ``(batch, act_dim)``
        :param next_obs: ``(batch, obs_dim)``
        :param rewards: extrinsic rewards ``(batch,)``, for a learned reward model; zeros if None
        """
        obs_t = th.as_tensor(np.asarray(obs) if not isinstance(obs, th.Tensor) else obs).reshape(-1, self.obs_dim)
        next_t = th.as_tensor(np.asarray(next_obs) if not isinstance(next_obs, th.Tensor) else next_obs).reshape(
            -1, self.obs_dim
        )
        act_t = th.as_tensor(np.asarray(actions) if not isinstance(actions, th.Tensor) else actions)
        inputs = self.encode(obs_t, act_t)
        targets = (next_t - obs_t).to(self.dtype)
        check_finite("transition inputs", inputs)
        check_finite("transition targets", targets)
        n = inputs.shape[0]
        self._reserve(self._size + n)
        self._inputs[self._size : self._size + n] = inputs
        self._targets[self._size : self._size + n] = targets
        if rewards is not None:
            self._rewards[self._size : self._size + n] = th.as_tensor(np.asarray(rewards, dtype=np.float64)).reshape(n)
        self._size += n
        self.input_rms.update(inputs.double().numpy())
        self.target_rms.update(targets.double().numpy())

    def _reserve(self, size: int) -> None:
        capacity = self._inputs.shape[0]
        if size <= capacity:
            return
        while capacity < size:
            capacity *= 2
        self._inputs = th.cat([self._inputs, self._inputs.new_zeros((capacity - self._inputs.shape[0], self.input_dim))])
        self._targets = th.cat([self._targets, self._targets.new_zeros((capacity - self._targets.shape[0], self.obs_dim))])
        self._rewards = th.cat([self._rewards, self._rewards.new_zeros(capacity - self._rewards.shape[0])])

    def state_dict(self) -> dict:
        """Everything needed to rebuild the dataset (used by ``BAEPPO.save``)."""
        return {
            "inputs": self.inputs.clone(),
            "targets": self.targets.clone(),
            "rewards": self.rewards.clone(),
            "input_rms": (self.input_rms.mean.copy(), self.input_rms.var.copy(), self.input_rms.count),
            "target_rms": (self.target_rms.mean.copy(), self.target_rms.var.copy(), self.target_rms.count),
        }

    def load_state_dict(self, state: dict) -> None:
        n = state["inputs"].shape[0]
        self._inputs = th.zeros((max(1, self._inputs.shape[0], n), self.input_dim), dtype=self.dtype)
        self._targets = th.zeros((self._inputs.shape[0], self.obs_dim), dtype=self.dtype)
        self._rewards = th.zeros(self._inputs.shape[0], dtype=self.dtype)
        self._inputs[:n] = state["inputs"]
        self._targets[:n] = state["targets"]
        self._rewards[:n] = state["rewards"]
        self._size = n
        for rms, (mean, var, count) in ((self.input_rms, state["input_rms"]), (self.target_rms, state["target_rms"])):
            rms.mean, rms.var, rms.count = mean.copy(), var.copy(), count
