"""The reactive bonuses as ``gymnasium.Wrapper`` classes, for plain gymnasium and any training loop.

They hold the same ``BonusModel`` as the ``VecEnv`` wrappers (``PredictionErrorModel``, ``VIMEModel``), one
per environment, and feed it one transition per ``step``. Under SB3 prefer the ``VecEnv`` wrappers
(``PredictionErrorBonus``, ``VIMEBonus``): one model learns from the transitions of all the environments.
"""

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD
from sb3_bae.wrappers.base import BonusModel, BonusModelAttributes, check_bonus_spaces, non_finite_rows
from sb3_bae.wrappers.prediction_error import PredictionErrorModel
from sb3_bae.wrappers.vime import VIMEModel

__all__ = ["BonusWrapper", "PredictionErrorBonusWrapper", "VIMEBonusWrapper"]


def _check_env(wrapper_name: str, env: Any) -> None:
    if not isinstance(env, gym.Env):
        raise ValueError(
            f"{wrapper_name} wraps a gymnasium.Env, got env={type(env).__name__}; "
            "for an SB3 VecEnv use PredictionErrorBonus / VIMEBonus."
        )
    check_bonus_spaces(wrapper_name, env.observation_space, env.action_space)


class BonusWrapper(BonusModelAttributes, gym.Wrapper):
    """
    Adds the bonus of a ``BonusModel`` to the reward of a gymnasium environment: ``r = r^e + eta * r^i``.

    Each ``step`` feeds the model the transition ``(s, a, s')`` (it trains on its own schedule, see
    ``BonusModel``), keeps the extrinsic reward in ``info["extrinsic_reward"]`` and the bonus in
    ``info["intrinsic_reward"]``. The bonus changes as the model learns, so the wrapped environment is not
    stationary: a seeded reset gives the same observations, not the same rewards. A NaN or inf observation
    from the environment raises a ``ValueError`` that names the real step. The model's attributes (``eta``,
    ``model_loss``, ``n_model_updates``, ...) are the wrapper's; ``save`` and ``load`` round-trip the model.

    Put ``Monitor`` inside (``make_vec_env(env_id, wrapper_class=...)`` does) so that episode statistics
    stay extrinsic.

    :param env: the environment to wrap (flat ``Box`` observations, ``Discrete`` or flat ``Box`` actions)
    :param bonus_model: the model, built with ``n_envs=1`` and the spaces of ``env``
    """

    def __init__(self, env: gym.Env, bonus_model: BonusModel) -> None:
        name = type(self).__name__
        _check_env(name, env)
        if not isinstance(bonus_model, BonusModel):
            raise ValueError(f"bonus_model must be a BonusModel, got {type(bonus_model).__name__}")
        if bonus_model.n_envs != 1:
            raise ValueError(f"bonus_model of {name} must have n_envs=1 (one transition per step), got {bonus_model.n_envs}")
        if bonus_model.observation_space != env.observation_space or bonus_model.action_space != env.action_space:
            raise ValueError(f"bonus_model was built for other spaces than those of the env wrapped by {name}")
        gym.Wrapper.__init__(self, env)
        self.bonus_model = bonus_model
        self._last_obs: np.ndarray | None = None

    def _check_observation(self, obs: Any, where: str) -> None:
        if non_finite_rows(np.asarray(obs)[None]):
            raise ValueError(
                f"{type(self).__name__}: the environment returned a non-finite observation {where}: {obs}. "
                "The bonus model cannot learn from NaN or inf states; check the environment."
            )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._check_observation(obs, f"at reset (after real step {self.bonus_model.num_timesteps})")
        self._last_obs = np.array(obs, copy=True)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._last_obs is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step() and after each episode end.")
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._check_observation(obs, f"at real step {self.bonus_model.num_timesteps + 1}")
        done = bool(terminated or truncated)
        info = dict(info)
        bonus = self.bonus_model.observe(
            self._last_obs[None],
            np.asarray(action)[None],
            np.asarray(obs)[None],
            np.array([reward], dtype=np.float64),
            np.array([done]),
            [info],
        )
        bonus = float(bonus[0])
        # setdefault: when bonus wrappers are stacked, the innermost reward is the extrinsic one.
        info.setdefault(EXTRINSIC_REWARD, float(reward))
        info[INTRINSIC_REWARD] = info.get(INTRINSIC_REWARD, 0.0) + bonus
        self._last_obs = None if done else np.array(obs, copy=True)
        return obs, float(reward) + bonus, terminated, truncated, info


class PredictionErrorBonusWrapper(BonusWrapper):
    """
    The l2 prediction-error (or ICM) bonus as a gymnasium wrapper: a ``BonusWrapper`` around a
    ``PredictionErrorModel`` of this environment (see it for the bonus and its arguments).

    :param env: the environment to wrap (put ``Monitor`` inside it)
    :param model_kwargs: arguments of ``PredictionErrorModel`` (``eta``, ``features``, ``learning_starts``,
        ``seed``, ...), the spaces and ``n_envs`` aside
    """

    bonus_model: PredictionErrorModel

    def __init__(self, env: gym.Env, **model_kwargs: Any) -> None:
        _check_env(type(self).__name__, env)
        super().__init__(env, PredictionErrorModel(env.observation_space, env.action_space, **model_kwargs))


class VIMEBonusWrapper(BonusWrapper):
    """
    The VIME bonus as a gymnasium wrapper: a ``BonusWrapper`` around a ``VIMEModel`` of this environment
    (see it for the bonus and its arguments). The raw information gain is also in ``info["information_gain"]``.

    :param env: the environment to wrap (put ``Monitor`` inside it)
    :param model_kwargs: arguments of ``VIMEModel`` (``eta``, ``kl_window``, ``bnn_kwargs``, ``seed``, ...), the
        spaces and ``n_envs`` aside
    """

    bonus_model: VIMEModel

    def __init__(self, env: gym.Env, **model_kwargs: Any) -> None:
        _check_env(type(self).__name__, env)
        super().__init__(env, VIMEModel(env.observation_space, env.action_space, **model_kwargs))
