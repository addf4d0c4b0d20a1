"""
The runner of the BAE methods (BAE GP, BAE DK, BAE DeepEns, the exact-GP variant and their J=5 ablations).

It follows the runner protocol of ``sb3_bae.experiments.methods``: build the env and a seeded ``BAEPPO`` with
``settings.bae_settings``, learn for ``total_timesteps`` real steps with the coverage callback, return the
timing split.
"""

from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO
from sb3_bae.experiments.methods import resolve_classes
from sb3_bae.experiments.settings import bae_settings

__all__ = ["make_bae", "train_bae"]


def make_bae(env: VecEnv, env_id: str, dynamics: str, seed: int, **method_kwargs: Any) -> BAEPPO:
    """
    A seeded ``BAEPPO`` with the experiments' settings for ``env_id`` (``bae_settings``) on the CPU.

    :param env: the (vectorised) environment
    :param env_id: the id whose settings apply
    :param dynamics: dynamics model name
    :param seed: seed of the agent
    :param method_kwargs: BAEPPO keyword arguments overriding ``bae_settings`` (classes in ``policy_kwargs`` may
        be given by import path)
    :return: the agent
    """
    settings = bae_settings(env_id, dynamics, **method_kwargs)
    if "policy_kwargs" in settings:
        settings["policy_kwargs"] = resolve_classes(settings["policy_kwargs"])
    return BAEPPO("MlpPolicy", env, dynamics=dynamics, seed=seed, device="cpu", **settings)


def train_bae(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback,
    env_kwargs: dict | None = None,
    dynamics: str = "svgp",
    **method_kwargs: Any,
) -> dict[str, Any]:
    """
    Train ``BAEPPO`` with the given dynamics model and report the seconds spent per planning phase.

    :param env_id: a registered environment id
    :param seed: seed of the env and the agent
    :param total_timesteps: real steps
    :param callback: the experiment's coverage callback
    :param env_kwargs: keyword arguments for ``gym.make``
    :param dynamics: dynamics model name (``svgp``, ``deep_kernel``, ``ensemble``, ``exact_gp``)
    :param method_kwargs: BAEPPO keyword arguments overriding ``bae_settings`` (classes in ``policy_kwargs`` may
        be given by import path)
    :return: ``{"time_fit": ..., "time_imagine": ..., "time_update": ...}`` in seconds
    """
    env = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs or {})
    try:
        model = make_bae(env, env_id, dynamics, seed, **method_kwargs)
        model.learn(total_timesteps, callback=callback)
    finally:
        env.close()
    return {f"time_{phase}": seconds for phase, seconds in model.timings.items()}
