"""
The runners of the baselines: Random, and SB3 ``PPO`` with or without a reward-bonus wrapper (pi-Entropy,
l2 Error, VIME; section 5).

They follow the runner protocol of ``sb3_bae.experiments.methods``. ``train_ppo`` builds the env
(``gym.make`` with ``Monitor``, in a ``DummyVecEnv``, then the bonus wrapper), a seeded SB3 ``PPO`` with
``settings.PPO_SETTINGS``, learns for exactly ``total_timesteps`` real steps (SB3 would otherwise finish the
current rollout, running past the episode) with the experiment's callback, and returns the time spent in the
bonus. What makes each method is in the method table: pi-Entropy is ``ent_coef=ENTROPY_COEF``, l2 Error and
VIME name their wrapper with ``bonus``. The bonus wrappers use their own defaults with
``WRAPPER_SETTINGS`` and ``seed=seed``; ``wrapper_kwargs=dict(...)`` overrides them.
"""

from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.common.random_agent import RandomAgent
from sb3_bae.experiments.methods import import_object, resolve_classes
from sb3_bae.experiments.settings import PPO_SETTINGS, WRAPPER_SETTINGS
from sb3_bae.wrappers import IntrinsicRewardLogger, IntrinsicRewardVecEnv

__all__ = ["train_ppo", "train_random"]


class _StopAtTimesteps(BaseCallback):
    """Ends ``learn`` once ``total_timesteps`` real steps are done, even in the middle of a rollout."""

    def __init__(self, total_timesteps: int) -> None:
        super().__init__()
        self.total_timesteps = total_timesteps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.total_timesteps


def _make_env(env_id: str, seed: int, env_kwargs: dict[str, Any] | None, n_envs: int) -> VecEnv:
    # make_vec_env puts Monitor inside each env, so episode statistics stay extrinsic.
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs or {})


def train_ppo(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback | None,
    env_kwargs: dict[str, Any] | None = None,
    bonus: type[IntrinsicRewardVecEnv] | str | None = None,
    wrapper_kwargs: dict[str, Any] | None = None,
    n_envs: int = 1,
    policy: str | type = "MlpPolicy",
    **ppo_kwargs: Any,
) -> dict[str, Any]:
    """
    Train SB3 ``PPO``, optionally with a reward-bonus wrapper, and report the seconds spent in the bonus.

    :param env_id: a registered environment id
    :param seed: seed of the env, the agent and the bonus model
    :param total_timesteps: real steps
    :param callback: the experiment's callback (coverage); ``IntrinsicRewardLogger`` is added with a bonus
    :param env_kwargs: keyword arguments for ``gym.make``
    :param bonus: the wrapper class (``PredictionErrorBonus``, ``VIMEBonus``) or its import path
        (``"sb3_bae.wrappers.VIMEBonus"``), None for plain PPO
    :param wrapper_kwargs: keyword arguments of the wrapper, over ``WRAPPER_SETTINGS``
    :param n_envs: number of environments (the paper's protocol: 1)
    :param policy: SB3's policy alias (``"MlpPolicy"``), a policy class, or a class's import path (BAEPPO's
        ``"sb3_bae.bae.policies.MlpPolicy"``, to compare with BAE's policy on the same footing)
    :param ppo_kwargs: ``PPO`` keyword arguments, over ``PPO_SETTINGS`` (classes in ``policy_kwargs`` may be given
        by import path)
    :return: ``{}`` for plain PPO, else ``{"time_bonus": ..., "time_model_fit": ...}`` in seconds
    """
    if bonus is None and wrapper_kwargs:
        raise ValueError(f"wrapper_kwargs given without a bonus wrapper: {wrapper_kwargs}")
    env = _make_env(env_id, seed, env_kwargs, n_envs)
    wrapper = None
    callbacks: list[BaseCallback] = [] if callback is None else [callback]
    if isinstance(bonus, str):
        bonus = import_object(bonus)
    if bonus is not None:
        wrapper = bonus(env, **{**WRAPPER_SETTINGS, "seed": seed, **(wrapper_kwargs or {})})
        env = wrapper
        callbacks.append(IntrinsicRewardLogger())
    try:
        settings = {**PPO_SETTINGS, **ppo_kwargs}
        if "policy_kwargs" in settings:
            settings["policy_kwargs"] = resolve_classes(settings["policy_kwargs"])
        if isinstance(policy, str) and policy not in PPO.policy_aliases:
            policy = import_object(policy)
        model = PPO(policy, env, seed=seed, device="cpu", **settings)
        model.learn(total_timesteps, callback=CallbackList([*callbacks, _StopAtTimesteps(total_timesteps)]))
    finally:
        env.close()
    if wrapper is None:
        return {}
    return {"time_bonus": wrapper.timings["bonus"], "time_model_fit": wrapper.timings["train"]}


def train_random(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback,
    env_kwargs: dict[str, Any] | None = None,
    n_envs: int = 1,
) -> dict[str, Any]:
    """
    The Random baseline: uniform actions (``RandomAgent``).

    :param env_id: env id
    :param seed: seed of the envs and the action generator
    :param total_timesteps: real steps
    :param callback: the metrics callback
    :param env_kwargs: ``gym.make`` keyword arguments
    :param n_envs: number of parallel envs
    :return: no extras (``{}``)
    """
    env = _make_env(env_id, seed, env_kwargs, n_envs)
    try:
        RandomAgent(env, seed=seed).learn(total_timesteps, callback=callback, log_interval=None)
    finally:
        env.close()
    return {}
