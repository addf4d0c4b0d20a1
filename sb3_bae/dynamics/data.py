"""Transition storage and the building blocks of the encoding every dynamics model shares.

The dataset stores raw transitions ``(s, a, s')`` (BAEPPO fits and imagines in the agent's units: under
``VecNormalize`` it keeps the env's own observations and maps a copy, ``BAEPPO.planning_dataset``). The
dynamics model owns the encoding: it turns them into normalised inputs ``[s, enc(a)]`` and normalised targets
``s' - s`` (``ActionEncoder``: one-hot for Discrete actions, left unnormalised; Box actions clipped to bounds;
``Normalizer``: the affine statistics of the data it was last fitted on).
"""

import math
from collections.abc import Callable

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
        if isinstance(observation_space, spaces.Box) and len(observation_space.shape) > 1:
            hint = (
                "Image or matrix observations are not supported; flatten them "
                "(gymnasium.wrappers.FlattenObservation) if their entries are state variables."
            )
        elif isinstance(observation_space, (spaces.Dict, spaces.Tuple)):
            hint = "Flatten Dict or Tuple observations first (gymnasium.wrappers.FlattenObservation)."
        else:
            hint = (
                "Encode discrete observations as a vector first (gymnasium.wrappers.FlattenObservation turns "
                "Discrete, MultiDiscrete and MultiBinary ones into a flat Box)."
            )
        raise ValueError(f"Dynamics models need a flat Box observation space, got {observation_space}. {hint}")
    if not isinstance(action_space, (spaces.Discrete, spaces.Box)):
        raise ValueError(f"Dynamics models support Discrete and Box action spaces, got {action_space}.")
    if isinstance(action_space, spaces.Discrete) and action_space.start != 0:
        # SB3's categorical policies draw 0 .. n-1, so actions would not match the env's.
        raise ValueError(f"Discrete action spaces must start at 0, got {action_space} (start={action_space.start}).")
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
        # One-hot columns stay as they are: normalising a never-taken action's column would blow it up.
        self.normalize = not self.discrete
        # Identity matrices by (dtype, device), whose rows are the one-hot codes of the unchecked path.
        self._identities: dict[tuple[th.dtype, th.device], th.Tensor] = {}

    def __call__(self, actions: th.Tensor, dtype: th.dtype = th.float32, checked: bool = True) -> th.Tensor:
        """
        :param actions: ``(batch,)`` or ``(batch, 1)`` integers, or ``(batch, act_dim)`` floats
        :param checked: check that discrete actions lie in the space (``one_hot`` raises otherwise); ``False``
            skips the check, whose reduction and host synchronisation cost more than the encoding itself, for
            actions known to lie in the space (``DynamicsModel.frozen()`` blocks: the imagination loop's actions
            come from the policy). Unchecked, an action below ``start`` wraps around to another action's code
        :return: ``(batch, self.dim)``
        """
        if self.discrete:
            index = actions.reshape(-1).long() - int(self.action_space.start)
            if checked:
                return nn.functional.one_hot(index, self.dim).to(dtype)
            key = (dtype, index.device)
            if key not in self._identities:
                self._identities[key] = th.eye(self.dim, dtype=dtype, device=index.device)
            return self._identities[key][index]
        actions = actions.reshape(-1, self.dim).to(dtype)
        low, high = self._low.to(actions), self._high.to(actions)
        return th.maximum(th.minimum(actions, high), low)


class Normalizer(nn.Module):
    """
    A frozen affine normalisation ``(x - mean) / std``, set from the data each time a model fits.

    Buffers, so that it travels with the model's ``state_dict``.

    :param dim: number of features
    :param min_std: a feature with a smaller standard deviation is not scaled by ``fit`` (a constant feature
        must not blow up), and ``update`` floors the standard deviation here
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, dim: int, min_std: float = 1e-3) -> None:
        super().__init__()
        self.min_std = min_std
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    @th.no_grad()
    def fit(self, data: th.Tensor, mask: th.Tensor | None = None, min_std: th.Tensor | None = None) -> None:
        """
        Set the statistics to the mean and (population) standard deviation of ``data``; features where
        ``mask`` is False stay unnormalised, and features whose standard deviation is below ``min_std`` are
        centred but not scaled.

        :param data: ``(n, dim)``
        :param mask: boolean ``(dim,)`` of the features to normalise, all if None
        :param min_std: a threshold per feature ``(dim,)`` instead of the normaliser's ``min_std``
        """
        data = data.to(th.float64)
        mean = data.mean(0)
        std = data.var(0, unbiased=False).sqrt() if data.shape[0] > 1 else th.ones_like(mean)
        # A (near-)constant feature has no scale to normalise by: left unscaled, since dividing by the floor
        # made a new value 1000x larger (a BNN's information gain overflowed to inf on such an input).
        threshold = self.min_std if min_std is None else min_std.to(std)
        std = th.where(std < threshold, th.ones_like(std), std)
        if mask is not None:
            mask = mask.to(data.device)
            mean = th.where(mask, mean, th.zeros_like(mean))
            std = th.where(mask, std, th.ones_like(std))
        self.mean.copy_(mean)
        self.std.copy_(std)

    def update(self, rms: RunningMeanStd) -> None:
        """
        Copy the statistics of SB3's ``RunningMeanStd`` (for data seen one batch at a time).

        :param rms: running statistics
        """
        self.mean.copy_(th.as_tensor(np.asarray(rms.mean, dtype=np.float64)))
        self.std.copy_(th.as_tensor(np.sqrt(np.asarray(rms.var, dtype=np.float64))).clamp_min(self.min_std))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: th.Tensor) -> th.Tensor:
        return x * self.std + self.mean


def _as_rows(values: np.ndarray | th.Tensor, width: int, dtype: th.dtype) -> th.Tensor:
    tensor = values if isinstance(values, th.Tensor) else th.as_tensor(np.asarray(values))
    return tensor.detach().cpu().reshape(-1, width).to(dtype)


class TransitionDataset:
    """
    Real transitions ``(s, a, s')`` and rewards, stored raw, in the agent's units.

    Storage grows by doubling, so adding one transition per real step costs amortised O(1) instead of a copy
    of everything. The dataset also keeps the range of every state seen so far (``obs_low`` / ``obs_high``,
    starts and next states), which BAEPPO bounds imagination with, and the largest change of each dimension
    in one transition (``max_step``), which measures how far from the visited states one step can reach;
    both are updated on every ``add``.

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
        self.obs_dim = int(observation_space.shape[0])
        # Discrete actions are stored as one column of (integer-valued) floats.
        self.action_dim = 1 if isinstance(action_space, spaces.Discrete) else int(np.prod(action_space.shape))
        self.dtype = dtype
        capacity = max(1, capacity)
        self._observations = th.zeros((capacity, self.obs_dim), dtype=dtype)
        self._actions = th.zeros((capacity, self.action_dim), dtype=dtype)
        self._next_observations = th.zeros((capacity, self.obs_dim), dtype=dtype)
        self._rewards = th.zeros(capacity, dtype=dtype)
        self._size = 0
        self.obs_low = th.full((self.obs_dim,), math.inf, dtype=dtype)
        self.obs_high = th.full((self.obs_dim,), -math.inf, dtype=dtype)
        self.max_step = th.zeros(self.obs_dim, dtype=dtype)

    def __len__(self) -> int:
        return self._size

    @property
    def observations(self) -> th.Tensor:
        """States ``s``, ``(n, obs_dim)``; a view, not a copy."""
        return self._observations[: self._size]

    @property
    def actions(self) -> th.Tensor:
        """Actions in env units, ``(n, action_dim)`` (``(n, 1)`` indices for Discrete); a view, not a copy."""
        return self._actions[: self._size]

    @property
    def next_observations(self) -> th.Tensor:
        """Next states ``s'``, ``(n, obs_dim)``; a view, not a copy."""
        return self._next_observations[: self._size]

    @property
    def rewards(self) -> th.Tensor:
        """Real extrinsic rewards ``(n,)`` (zeros where none were given); a view, not a copy."""
        return self._rewards[: self._size]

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
        obs_t = _as_rows(obs, self.obs_dim, self.dtype)
        next_t = _as_rows(next_obs, self.obs_dim, self.dtype)
        act_t = _as_rows(actions, self.action_dim, self.dtype)
        check_finite("transition states", obs_t)
        check_finite("transition next states", next_t)
        check_finite("transition actions", act_t)
        n = obs_t.shape[0]
        if next_t.shape[0] != n or act_t.shape[0] != n:
            raise ValueError(f"Got {n} states, {act_t.shape[0]} actions and {next_t.shape[0]} next states.")
        self._reserve(self._size + n)
        rows = slice(self._size, self._size + n)
        self._observations[rows] = obs_t
        self._actions[rows] = act_t
        self._next_observations[rows] = next_t
        if rewards is not None:
            self._rewards[rows] = th.as_tensor(np.asarray(rewards, dtype=np.float64)).reshape(n).to(self.dtype)
        self._size += n
        self._include_in_summaries(obs_t, next_t)

    def _include_in_summaries(self, obs: th.Tensor, next_obs: th.Tensor) -> None:
        """Widen ``obs_low``, ``obs_high`` and ``max_step`` by a batch of transitions (at least one)."""
        both = th.cat([obs, next_obs])
        self.obs_low = th.minimum(self.obs_low, both.min(0).values)
        self.obs_high = th.maximum(self.obs_high, both.max(0).values)
        self.max_step = th.maximum(self.max_step, (next_obs - obs).abs().max(0).values)

    def with_states_mapped(self, function: Callable[[th.Tensor], th.Tensor]) -> "TransitionDataset":
        """
        A new dataset with the same transitions, their states and next states mapped by ``function`` (e.g. into
        the units a policy sees) and the summaries computed from the mapped states.

        :param function: maps ``(n, obs_dim)`` states to ``(n, obs_dim)``, row by row
        """
        mapped = TransitionDataset(self.observation_space, self.action_space, capacity=len(self), dtype=self.dtype)
        if len(self):
            mapped.add(function(self.observations), self.actions, function(self.next_observations), rewards=self.rewards)
        return mapped

    def visited_states(self) -> th.Tensor:
        """Every distinct state seen, starts and next states, ``(m, obs_dim)`` with ``m <= 2 n`` (a new tensor)."""
        return th.unique(th.cat([self.observations, self.next_observations]), dim=0)

    def _recompute_summaries(self) -> None:
        """``obs_low``, ``obs_high`` and ``max_step`` from the stored rows."""
        self.obs_low = th.full((self.obs_dim,), math.inf, dtype=self.dtype)
        self.obs_high = th.full((self.obs_dim,), -math.inf, dtype=self.dtype)
        self.max_step = th.zeros(self.obs_dim, dtype=self.dtype)
        if self._size:
            self._include_in_summaries(self.observations, self.next_observations)

    def __setstate__(self, state: dict) -> None:
        # A dataset pickled by an older version (BAEPPO.save pickles it whole) may lack newer summaries.
        self.__dict__.update(state)
        self._recompute_summaries()

    _STORAGE = ("_observations", "_actions", "_next_observations", "_rewards")

    def _reserve(self, size: int) -> None:
        capacity = self._observations.shape[0]
        if size <= capacity:
            return
        while capacity < size:
            capacity *= 2
        for name in self._STORAGE:
            old = getattr(self, name)
            setattr(self, name, th.cat([old, old.new_zeros((capacity - old.shape[0], *old.shape[1:]))]))

    def state_dict(self) -> dict:
        """Everything needed to rebuild the dataset (used by ``BAEPPO.save``)."""
        return {name.lstrip("_"): getattr(self, name)[: self._size].clone() for name in self._STORAGE}

    def load_state_dict(self, state: dict) -> None:
        n = state["observations"].shape[0]
        self._size = 0
        self._reserve(n)
        for name in self._STORAGE:
            getattr(self, name)[:n] = state[name.lstrip("_")]
        self._size = n
        self._recompute_summaries()
