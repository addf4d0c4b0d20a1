"""Experiment runners for the reactive baselines: pi-Entropy, l2 Error and VIME (section 5).

Each follows the runner protocol of ``sb3_bae.experiments.exploration``: build the env (``gym.make`` with
``Monitor``, in a ``DummyVecEnv``, then the bonus wrapper), a seeded SB3 ``PPO``, learn for
``total_timesteps`` real steps with the experiment's callback, return the time spent in the bonus.

Defaults (``PPO_SETTINGS``): the paper runs one episode per experiment (e.g. Unichain T=200), so PPO must
update within it: ``n_steps=40`` and ``batch_size=40`` give an update every 40 real steps (40 divides all the
paper's T: 200, 400, 4000, 5000). Learning stops after exactly ``total_timesteps`` real steps (SB3 would
otherwise finish the current rollout, running past the episode).
pi-Entropy adds ``ent_coef=0.02`` (the paper gives no value); l2 Error and VIME keep SB3's ``ent_coef=0``
so that the bonus alone drives exploration. The bonus wrappers use their own defaults with
``learning_starts=16``, ``seed=seed``. ``method_kwargs`` override the PPO keyword arguments, and
``wrapper_kwargs=dict(...)`` the wrapper's.
"""

from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.wrappers import IntrinsicRewardLogger, IntrinsicRewardVecEnv, PredictionErrorBonus, VIMEBonus

__all__ = ["PPO_SETTINGS", "WRAPPER_SETTINGS", "train_ppo", "train_ppo_entropy", "train_ppo_l2", "train_ppo_vime"]

# PPO settings shared by the reactive baselines (see the module docstring).
PPO_SETTINGS: dict[str, Any] = {
    "n_steps": 40,
    "batch_size": 40,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
}

ENTROPY_COEF = 0.02

# Bonus-wrapper settings of the runners, over the wrappers' own defaults.
WRAPPER_SETTINGS: dict[str, Any] = {"learning_starts": 16}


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
    bonus: type[IntrinsicRewardVecEnv] | None = None,
    wrapper_kwargs: dict[str, Any] | None = None,
    n_envs: int = 1,
    **ppo_kwargs: Any,
) -> dict[str, Any]:
    """
    Train SB3 ``PPO``, optionally with a reward-bonus wrapper, and report the seconds spent in the bonus.

    :param env_id: a registered environment id
    :param seed: seed of the env, the agent and the bonus model
    :param total_timesteps: real steps
    :param callback: the experiment's callback (coverage); ``IntrinsicRewardLogger`` is added with a bonus
    :param env_kwargs: keyword arguments for ``gym.make``
    :param bonus: the wrapper class (``PredictionErrorBonus``, ``VIMEBonus``) or None for plain PPO
    :param wrapper_kwargs: keyword arguments of the wrapper, over ``WRAPPER_SETTINGS``
    :param n_envs: number of environments (the paper's protocol: 1)
    :param ppo_kwargs: ``PPO`` keyword arguments, over ``PPO_SETTINGS``
    :return: ``{}`` for plain PPO, else ``{"time_bonus": ..., "time_model_fit": ...}`` in seconds
    """
    if bonus is None and wrapper_kwargs:
        raise ValueError(f"wrapper_kwargs given without a bonus wrapper: {wrapper_kwargs}")
    env = _make_env(env_id, seed, env_kwargs, n_envs)
    wrapper = None
    callbacks: list[BaseCallback] = [] if callback is None else [callback]
    if bonus is not None:
        wrapper = bonus(env, **{**WRAPPER_SETTINGS, "seed": seed, **(wrapper_kwargs or {})})
        env = wrapper
        callbacks.append(IntrinsicRewardLogger())
    try:
        model = PPO("MlpPolicy", env, seed=seed, device="cpu", **{**PPO_SETTINGS, **ppo_kwargs})
        model.learn(total_timesteps, callback=CallbackList([*callbacks, _StopAtTimesteps(total_timesteps)]))
    finally:
        env.close()
    if wrapper is None:
        return {}
    return {"time_bonus": wrapper.timings["bonus"], "time_model_fit": wrapper.timings["train"]}


def train_ppo_entropy(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback | None,
    env_kwargs: dict[str, Any] | None = None,
    **method_kwargs: Any,
) -> dict[str, Any]:
    """
    pi-Entropy: plain PPO with an entropy bonus in its loss (``ent_coef=0.02`` unless overridden).

    :param env_id: a registered environment id
    :param seed: seed of the env and the agent
    :param total_timesteps: real steps
    :param callback: the experiment's callback
    :param env_kwargs: keyword arguments for ``gym.make``
    :param method_kwargs: ``PPO`` keyword arguments (and ``n_envs``), over ``PPO_SETTINGS``
    :return: ``{}``
    """
    method_kwargs.setdefault("ent_coef", ENTROPY_COEF)
    return train_ppo(env_id, seed, total_timesteps, callback, env_kwargs, bonus=None, **method_kwargs)


def train_ppo_l2(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback | None,
    env_kwargs: dict[str, Any] | None = None,
    **method_kwargs: Any,
) -> dict[str, Any]:
    """
    l2 Error: PPO on ``r^e + eta/2 ||f(s,a) - s'||^2`` (``PredictionErrorBonus``).

    :param env_id: a registered environment id
    :param seed: seed of the env, the agent and the forward model
    :param total_timesteps: real steps
    :param callback: the experiment's callback
    :param env_kwargs: keyword arguments for ``gym.make``
    :param method_kwargs: ``PPO`` keyword arguments over ``PPO_SETTINGS``, ``n_envs``, and
        ``wrapper_kwargs`` (e.g. ``{"eta": 0.5, "features": "icm"}``)
    :return: ``{"time_bonus": ..., "time_model_fit": ...}`` in seconds
    """
    return train_ppo(env_id, seed, total_timesteps, callback, env_kwargs, bonus=PredictionErrorBonus, **method_kwargs)


def train_ppo_vime(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback | None,
    env_kwargs: dict[str, Any] | None = None,
    **method_kwargs: Any,
) -> dict[str, Any]:
    """
    VIME: PPO on ``r^e + eta KL / median(recent KL)`` of a BNN (``VIMEBonus``).

    :param env_id: a registered environment id
    :param seed: seed of the env, the agent and the BNN
    :param total_timesteps: real steps
    :param callback: the experiment's callback
    :param env_kwargs: keyword arguments for ``gym.make``
    :param method_kwargs: ``PPO`` keyword arguments over ``PPO_SETTINGS``, ``n_envs``, and
        ``wrapper_kwargs`` (e.g. ``{"eta": 0.5, "kl_window": 64}``)
    :return: ``{"time_bonus": ..., "time_model_fit": ...}`` in seconds
    """
    return train_ppo(env_id, seed, total_timesteps, callback, env_kwargs, bonus=VIMEBonus, **method_kwargs)
