"""The shared machinery of the reactive exploration bonuses: ``r_t = r^e_t + r^i_t`` (section 2.1).

A bonus lives in a ``BonusModel``: the model of the dynamics, its replay buffer, its training schedule and
the bonus of a transition. Two kinds of wrapper hold one and add its bonus to the reward:

- ``IntrinsicRewardVecEnv`` (``PredictionErrorBonus``, ``VIMEBonus``), an SB3 ``VecEnvWrapper``: one model
  trained on the transitions of *all* environments, one batched forward pass per step, whatever the
  vectorisation (under ``SubprocVecEnv`` the model stays in the main process). Pass the wrapped ``VecEnv``
  to the algorithm instead of an env id.
- ``BonusWrapper`` (``PredictionErrorBonusWrapper``, ``VIMEBonusWrapper``; ``sb3_bae.wrappers.gym_wrappers``), a
  ``gymnasium.Wrapper``: one model per environment, for plain gymnasium and any training loop.

Wrapper order (innermost first)::

    gym.make(env_id) -> Monitor -> DummyVecEnv / SubprocVecEnv -> PredictionErrorBonus / VIMEBonus
        [-> VecNormalize]
    gym.make(env_id) -> Monitor -> PredictionErrorBonusWrapper / VIMEBonusWrapper

With ``Monitor`` inside, the episode statistics (``rollout/ep_rew_mean``), ``evaluate_policy`` (which uses
Monitor's episode info when the env is Monitor-wrapped) and any callback reading ``info["episode"]``
report *extrinsic* returns. The wrappers also keep the extrinsic reward of every step in
``info["extrinsic_reward"]`` and the bonus in ``info["intrinsic_reward"]`` (the keys of
``sb3_bae.common.info_keys``). A ``VecNormalize`` that scales rewards must go outside, so that the recorded
extrinsic reward is the environment's.
"""

import math
import numbers
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD, TERMINAL_OBSERVATION

__all__ = [
    "BonusModel",
    "BonusModelAttributes",
    "IntrinsicRewardVecEnv",
    "check_bonus_spaces",
    "check_number",
    "check_positive_int",
    "check_venv",
    "non_finite_rows",
]


def check_bonus_spaces(wrapper_name: str, observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Raise ``ValueError`` naming the wrapper and the space when a bonus wrapper cannot model the transitions.

    :param wrapper_name: name of the wrapper, for the message
    :param observation_space: must be a flat ``Box``
    :param action_space: ``Discrete`` or flat ``Box``
    """
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"{wrapper_name} needs a flat Box observation_space, got {observation_space}. "
            "Flatten Dict observations first (gymnasium.wrappers.FlattenObservation)."
        )
    if isinstance(action_space, spaces.Box):
        if len(action_space.shape) != 1:
            raise ValueError(f"{wrapper_name} needs a flat Box action_space, got shape {action_space.shape}.")
    elif not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"{wrapper_name} supports Discrete and Box action_space, got {action_space}.")


def check_positive_int(name: str, value: Any, minimum: int = 1) -> None:
    """
    Raise ``ValueError`` naming the argument unless ``value`` is an integer (not a bool) ``>= minimum``.

    :param name: the argument's name, for the message
    :param value: its value
    :param minimum: the smallest value allowed
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_number(name: str, value: Any, positive: bool = False, allow_inf: bool = False) -> None:
    """
    Raise ``ValueError`` naming the argument unless ``value`` is a real number (not a bool, not NaN) that is
    finite (or ``+inf`` with ``allow_inf``) and ``> 0`` with ``positive``, else ``>= 0``.

    :param name: the argument's name, for the message
    :param value: its value
    :param positive: zero is not allowed
    :param allow_inf: ``+inf`` is allowed
    """
    is_real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    bound = "> 0" if positive else ">= 0"
    if not is_real or math.isnan(value) or (math.isinf(value) and not allow_inf) or value < 0 or (positive and value == 0):
        kind = "a number" if allow_inf else "a finite number"
        raise ValueError(f"{name} must be {kind} {bound}, got {value!r}")


def check_venv(wrapper_name: str, venv: Any) -> None:
    """
    Raise ``ValueError`` naming the wrapper unless ``venv`` is an SB3 ``VecEnv``.

    :param wrapper_name: name of the wrapper, for the message
    :param venv: what it was given
    """
    if not isinstance(venv, VecEnv):
        raise ValueError(
            f"{wrapper_name} wraps a VecEnv, got venv={type(venv).__name__}; use DummyVecEnv([lambda: Monitor(env)]) "
            "or, for a single gymnasium env, the gymnasium wrappers of sb3_bae.wrappers.gym_wrappers."
        )


def non_finite_rows(values: np.ndarray) -> list[int]:
    """
    Indices of the rows (first axis) of ``values`` that hold a NaN or an inf.

    :param values: ``(batch, ...)``
    """
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    return np.flatnonzero(~np.isfinite(values).all(axis=1)).tolist()


class BonusModel(ABC):
    """
    A reactive bonus: a model of the dynamics trained online from its own replay buffer, and the bonus
    ``eta * r^i(s, a, s')`` of a transition. The wrappers (``IntrinsicRewardVecEnv``, ``BonusWrapper``) feed it
    the real transitions through ``observe`` and add what it returns to the reward; it can also be fed
    transitions by hand.

    Each call to ``observe`` takes one transition per environment and, in order: computes their bonus with
    the current model (zero until the model's first update, since an untrained model's output means
    nothing), stores them in the replay buffer, and, once ``learning_starts`` transitions have been collected,
    every ``train_freq`` calls takes ``gradient_steps`` minibatch steps. A NaN or inf in a transition raises
    a ``ValueError``.

    Subclasses implement ``_intrinsic_reward`` (the bonus before ``eta``), ``_train`` and ``_state_modules``.

    :param observation_space: a flat ``Box``
    :param action_space: ``Discrete`` or flat ``Box``
    :param n_envs: transitions per call to ``observe`` (the number of environments of the wrapper)
    :param eta: bonus coefficient, ``r = r^e + eta * r^i``
    :param learning_rate: Adam learning rate of the model
    :param buffer_size: replay buffer capacity in transitions (over all envs)
    :param batch_size: minibatch size of a model update
    :param train_freq: update the model every ``train_freq`` calls to ``observe``
    :param gradient_steps: minibatch updates per training round
    :param learning_starts: transitions collected before the first update
    :param seed: seed of the model's initialisation (the minibatches use numpy's global generator, as SB3's
        replay buffer does, which SB3 algorithms seed)
    :param device: torch device of the model
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int = 1,
        eta: float = 1.0,
        learning_rate: float = 1e-3,
        buffer_size: int = 100_000,
        batch_size: int = 64,
        train_freq: int = 1,
        gradient_steps: int = 1,
        learning_starts: int = 64,
        seed: int | None = None,
        device: th.device | str = "cpu",
    ) -> None:
        check_positive_int("n_envs", n_envs)
        check_number("eta", eta)
        check_number("learning_rate", learning_rate, positive=True)
        check_positive_int("buffer_size", buffer_size)
        check_positive_int("batch_size", batch_size)
        check_positive_int("train_freq", train_freq)
        check_positive_int("gradient_steps", gradient_steps, minimum=0)
        check_positive_int("learning_starts", learning_starts, minimum=0)
        if seed is not None:
            check_positive_int("seed", seed, minimum=0)
        try:
            device = th.device(device)
        except (RuntimeError, TypeError) as error:
            raise ValueError(f"device must be a torch device or its name, got {device!r}") from error
        check_bonus_spaces(type(self).__name__, observation_space, action_space)
        self.observation_space = observation_space
        self.action_space = action_space
        self.n_envs = int(n_envs)
        self.eta = float(eta)
        self.learning_rate = float(learning_rate)
        self.buffer_size = int(buffer_size)
        self.batch_size = int(batch_size)
        self.train_freq = int(train_freq)
        self.gradient_steps = int(gradient_steps)
        self.learning_starts = int(learning_starts)
        self.seed_value = seed
        self.device = device
        self.obs_dim = int(observation_space.shape[0])
        self.replay_buffer = ReplayBuffer(
            self.buffer_size,
            observation_space,
            action_space,
            device=self.device,
            n_envs=self.n_envs,
            handle_timeout_termination=False,
        )
        # Statistics of every state seen (both ends of each transition), so that the bonus does not depend on units.
        self.obs_rms = RunningMeanStd(shape=(self.obs_dim,))
        self.num_timesteps = 0
        self.n_model_updates = 0
        self.model_loss = math.nan
        self.last_bonus = np.zeros(self.n_envs, dtype=np.float32)
        # Seconds spent scoring transitions and training the model, for the experiment tables.
        self.timings = {"bonus": 0.0, "train": 0.0}
        self._n_steps = 0

    @property
    def bonus_mean(self) -> float:
        """Mean bonus ``eta * r^i`` of the latest call to ``observe`` over the environments."""
        return float(self.last_bonus.mean())

    # -- what a subclass provides ------------------------------------------------------------------------

    @abstractmethod
    def _intrinsic_reward(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """
        The bonus before ``eta`` of each transition, with the current model.

        :param obs: ``(n_envs, obs_dim)``
        :param actions: ``(n_envs,)`` or ``(n_envs, act_dim)``
        :param next_obs: ``(n_envs, obs_dim)``
        :return: ``(n_envs,)``
        """

    @abstractmethod
    def _train(self, gradient_steps: int) -> float:
        """Minibatch updates of the model from ``self.replay_buffer``; returns the mean loss."""

    @abstractmethod
    def _state_modules(self) -> dict[str, Any]:
        """The objects with ``state_dict`` / ``load_state_dict`` that ``save`` and ``load`` round-trip."""

    def _store(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> None:  # noqa: B027 (optional hook)
        """Called after the transitions enter the replay buffer, for a model that keeps its own storage."""

    def _build_networks(self, seed: int | None) -> None:  # noqa: B027 (optional hook)
        """(Re)build the networks and their optimiser from ``seed`` (torch's global generator if None)."""

    def seed(self, seed: int | None) -> None:
        """
        Seed a model that was built without a seed and has not seen a transition yet: its networks are built
        again from ``seed`` (``_build_networks``). SB3's algorithms seed their env with their own seed, so
        ``PPO(..., seed=s)`` on a bonus wrapper makes the bonus repeatable as well, with the networks the same seed
        would give as the wrapper's own ``seed=s``. A model built with its own seed, or one that has started
        learning, is left as it is. (SB3 seeds the env again in ``load(..., env=...)``: a wrapper that has seen
        nothing is then rebuilt, which loses nothing.)

        :param seed: the seed, ``None`` for no change
        """
        if seed is None or self.seed_value is not None or self.num_timesteps > 0:
            return
        self._build_networks(int(seed))

    def _extra_state(self) -> dict[str, Any]:
        """Further state (tensors and numbers) that ``save`` writes; empty by default."""
        return {}

    def _set_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Restore what ``_extra_state`` returned."""

    # -- the bonus -----------------------------------------------------------------------------------------

    def observe(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        infos: list[dict[str, Any]] | None = None,
    ) -> np.ndarray:
        """
        Score one batch of real transitions (one per env), store them and train on schedule.

        :param obs: ``(n_envs, obs_dim)``
        :param actions: ``(n_envs,)`` or ``(n_envs, act_dim)``
        :param next_obs: ``(n_envs, obs_dim)`` (terminal observations at episode ends)
        :param rewards: extrinsic rewards, stored alongside (zeros if None)
        :param dones: episode ends, stored alongside (False if None)
        :param infos: step infos, for the replay buffer
        :return: the bonus ``eta * r^i`` of each transition, ``(n_envs,)``
        """
        obs = np.asarray(obs, dtype=np.float32).reshape(self.n_envs, self.obs_dim)
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(self.n_envs, self.obs_dim)
        actions = np.asarray(actions)
        for name, values in (("obs", obs), ("actions", actions), ("next_obs", next_obs)):
            rows = non_finite_rows(values)
            if rows:
                raise ValueError(f"{type(self).__name__}.observe: {name} holds NaN or inf (env index {rows[0]})")
        self.obs_rms.update(np.concatenate([obs, next_obs]).astype(np.float64))
        start = time.perf_counter()
        if self.n_model_updates > 0 and self.eta > 0:
            bonus = self.eta * np.asarray(self._intrinsic_reward(obs, actions, next_obs), dtype=np.float64)
        else:
            bonus = np.zeros(self.n_envs)
        self.timings["bonus"] += time.perf_counter() - start
        self.replay_buffer.add(
            obs,
            next_obs,
            actions,
            np.zeros(self.n_envs) if rewards is None else np.asarray(rewards),
            np.zeros(self.n_envs) if dones is None else np.asarray(dones),
            infos if infos is not None else [{} for _ in range(self.n_envs)],
        )
        self._store(obs, actions, next_obs)
        self.num_timesteps += self.n_envs
        self._n_steps += 1
        if self.num_timesteps >= self.learning_starts and self._n_steps % self.train_freq == 0 and self.gradient_steps > 0:
            start = time.perf_counter()
            self.model_loss = float(self._train(self.gradient_steps))
            self.timings["train"] += time.perf_counter() - start
            self.n_model_updates += self.gradient_steps
        self.last_bonus = bonus.astype(np.float32)
        return self.last_bonus

    # -- persistence -------------------------------------------------------------------------------------

    def save(self, path: str) -> None:
        """
        Save the model, its optimiser, the observation statistics and the counters (torch state dicts).

        The replay buffer is not saved.

        :param path: file to write
        """
        state = {name: module.state_dict() for name, module in self._state_modules().items()}
        state["obs_rms"] = {
            "mean": th.as_tensor(self.obs_rms.mean),
            "var": th.as_tensor(self.obs_rms.var),
            "count": float(self.obs_rms.count),
        }
        state["counters"] = {
            "num_timesteps": self.num_timesteps,
            "n_model_updates": self.n_model_updates,
            "n_steps": self._n_steps,
        }
        state["extra"] = self._extra_state()
        th.save(state, path)

    def load(self, path: str) -> None:
        """
        Load what ``save`` wrote into this model, built with the same arguments.

        :param path: file written by ``save``
        """
        state = th.load(path, map_location=self.device, weights_only=True)
        for name, module in self._state_modules().items():
            module.load_state_dict(state[name])
        self.obs_rms.mean = state["obs_rms"]["mean"].cpu().numpy().astype(np.float64)
        self.obs_rms.var = state["obs_rms"]["var"].cpu().numpy().astype(np.float64)
        self.obs_rms.count = float(state["obs_rms"]["count"])
        self.num_timesteps = int(state["counters"]["num_timesteps"])
        self.n_model_updates = int(state["counters"]["n_model_updates"])
        self._n_steps = int(state["counters"]["n_steps"])
        self._set_extra_state(state["extra"])


class BonusModelAttributes:
    """
    Mixin of the wrappers that hold a ``bonus_model``: the model's attributes (``eta``, ``model_loss``,
    ``replay_buffer``, ...) read and write through the wrapper, so that a wrapper is used like its model.
    """

    bonus_model: BonusModel

    def __getattr__(self, name: str) -> Any:
        # Only reached when the usual lookup fails; __dict__.get avoids recursing before bonus_model is set.
        model = self.__dict__.get("bonus_model")
        if model is not None and not name.startswith("__"):
            try:
                return getattr(model, name)
            except AttributeError:
                pass
        parent = getattr(super(), "__getattr__", None)
        if parent is not None:
            return parent(name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        model = self.__dict__.get("bonus_model")
        owned = name in self.__dict__ or hasattr(type(self), name)
        if model is not None and not owned and hasattr(model, name):
            setattr(model, name, value)
        else:
            super().__setattr__(name, value)

    def save(self, path: str) -> None:
        """
        Save the bonus model (``BonusModel.save``).

        :param path: file to write
        """
        self.bonus_model.save(path)

    def load(self, path: str) -> None:
        """
        Load a bonus model saved by ``save`` (``BonusModel.load``).

        :param path: file written by ``save``
        """
        self.bonus_model.load(path)


class IntrinsicRewardVecEnv(BonusModelAttributes, VecEnvWrapper):
    """
    The reward-bonus ``VecEnvWrapper``: adds the bonus of a ``BonusModel`` to every reward. One model for all
    environments; each step feeds it the ``num_envs`` new transitions (for an episode end the next state is
    ``info["terminal_observation"]``, not the reset observation). A NaN or inf observation from the
    environment raises a ``ValueError`` that names the real step and the env index. The model's attributes
    (``eta``, ``model_loss``, ``n_model_updates``, ``replay_buffer``, ...) are the wrapper's.

    ``PredictionErrorBonus`` and ``VIMEBonus`` build their model from their arguments; use this class to wrap
    a ``BonusModel`` of your own.

    :param venv: the vectorised environment to wrap (put ``Monitor`` inside it)
    :param bonus_model: the model, built with ``n_envs=venv.num_envs`` and the spaces of ``venv``
    """

    def __init__(self, venv: VecEnv, bonus_model: BonusModel) -> None:
        name = type(self).__name__
        check_venv(name, venv)
        check_bonus_spaces(name, venv.observation_space, venv.action_space)
        if not isinstance(bonus_model, BonusModel):
            raise ValueError(f"bonus_model must be a BonusModel, got {type(bonus_model).__name__}")
        if bonus_model.n_envs != venv.num_envs:
            raise ValueError(f"bonus_model has n_envs={bonus_model.n_envs} but the VecEnv has {venv.num_envs} envs")
        if bonus_model.observation_space != venv.observation_space or bonus_model.action_space != venv.action_space:
            raise ValueError(f"bonus_model was built for other spaces than those of the VecEnv wrapped by {name}")
        VecEnvWrapper.__init__(self, venv)
        self.bonus_model = bonus_model
        self._last_obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None

    def _check_env_observations(
        self, obs: np.ndarray, where: str, dones: np.ndarray | None = None, infos: list[dict[str, Any]] | None = None
    ) -> None:
        """Name the real step and the environment when it returns NaN or inf, before the model sees it."""
        candidates = [("observation", np.asarray(obs))]
        if dones is not None and infos is not None:
            terminal = np.array(obs, dtype=np.float64, copy=True)
            for i, done in enumerate(dones):
                if done and infos[i].get(TERMINAL_OBSERVATION) is not None:
                    terminal[i] = infos[i][TERMINAL_OBSERVATION]
            candidates.append(("terminal observation", terminal))
        for what, values in candidates:
            rows = non_finite_rows(values)
            if rows:
                raise ValueError(
                    f"{type(self).__name__}: the environment returned a non-finite {what} {where} (env index {rows[0]}): "
                    f"{np.asarray(values)[rows[0]]}. The bonus model cannot learn from NaN or inf states; check the "
                    "environment (stable_baselines3.common.vec_env.VecCheckNan finds the first such step)."
                )

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the wrapped envs and a bonus model built without a seed (``BonusModel.seed``), as SB3 seeds envs."""
        self.bonus_model.seed(seed)
        return self.venv.seed(seed)

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        # VecEnvWrapper does not forward the reset infos; callbacks (coverage) read them.
        self.reset_infos = self.venv.reset_infos
        self._check_env_observations(obs, f"at reset (after real step {self.bonus_model.num_timesteps})")
        self._last_obs = np.array(obs, copy=True)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.array(actions, copy=True)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._last_obs is None or self._actions is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step().")
        obs, rewards, dones, infos = self.venv.step_wait()
        self.reset_infos = self.venv.reset_infos
        # Real steps as SB3 counts them (num_timesteps after this step, num_envs per VecEnv step)
        self._check_env_observations(obs, f"at real step {self.bonus_model.num_timesteps + self.num_envs}", dones, infos)
        next_obs = np.array(obs, copy=True)
        for i, done in enumerate(dones):
            if done and infos[i].get(TERMINAL_OBSERVATION) is not None:
                next_obs[i] = infos[i][TERMINAL_OBSERVATION]
        bonus = self.bonus_model.observe(self._last_obs, self._actions, next_obs, rewards, dones, infos)
        for i, info in enumerate(infos):
            # setdefault: when bonus wrappers are stacked, the innermost reward is the extrinsic one.
            info.setdefault(EXTRINSIC_REWARD, float(rewards[i]))
            info[INTRINSIC_REWARD] = info.get(INTRINSIC_REWARD, 0.0) + float(bonus[i])
        self._last_obs = np.array(obs, copy=True)
        return obs, (rewards + bonus).astype(np.float32), dones, infos

    def observe(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        infos: list[dict[str, Any]] | None = None,
    ) -> np.ndarray:
        """
        Feed transitions to the bonus model without stepping the environment (``BonusModel.observe``).

        :param obs: ``(n_envs, obs_dim)``
        :param actions: ``(n_envs,)`` or ``(n_envs, act_dim)``
        :param next_obs: ``(n_envs, obs_dim)`` (terminal observations at episode ends)
        :param rewards: extrinsic rewards, stored alongside (zeros if None)
        :param dones: episode ends, stored alongside (False if None)
        :param infos: step infos, for the replay buffer
        :return: the bonus ``eta * r^i`` of each transition, ``(n_envs,)``
        """
        return self.bonus_model.observe(obs, actions, next_obs, rewards, dones, infos)
