"""Experiment runners for the BAE methods (BAE GP, BAE DK, BAE DeepEns, and the exact-GP variant).

Each follows the runner protocol of ``sb3_bae.experiments.exploration``: build the env and a seeded
``BAEPPO``, learn for ``total_timesteps`` real steps with the coverage callback, return the timing split.
"""

from functools import partial
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO

__all__ = [
    "DEFAULT_SETTINGS",
    "DYNAMICS_SETTINGS",
    "PAPER_SETTINGS",
    "bae_settings",
    "train_bae",
    "train_bae_deep_kernel",
    "train_bae_ensemble",
    "train_bae_exact_gp",
    "train_bae_svgp",
]

# The paper's planning settings per environment (section 5, appendix D): warm-up T_warm, K, J.
PAPER_SETTINGS: dict[str, dict[str, Any]] = {
    "sb3_bae/Unichain-v0": {"learning_starts": 10, "n_imagined": 10, "horizon": 200},
    "sb3_bae/Unichain100-v0": {"learning_starts": 10, "n_imagined": 10, "horizon": 200},
    "sb3_bae/MountainCarSparse-v0": {"learning_starts": 50, "n_imagined": 10, "horizon": 100},
    "sb3_bae/PointUMaze-v0": {"learning_starts": 500, "n_imagined": 10, "horizon": 20},
    "sb3_bae/PointMediumMaze-v0": {"learning_starts": 500, "n_imagined": 10, "horizon": 20},
    "sb3_bae/PointOpenMediumMaze-v0": {"learning_starts": 500, "n_imagined": 10, "horizon": 20},
}

# Settings of ours where the paper gives none, shared by every BAE variant.
DEFAULT_SETTINGS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "planning_epochs": 5,
    "model_train_steps": 50,
    "gamma": 0.99,
}


# Settings of ours for one dynamics model, over DEFAULT_SETTINGS.
DYNAMICS_SETTINGS: dict[str, dict[str, Any]] = {
    # The SVGP sets q(v) in closed form at every step (``variational="closed_form"``), so its steps train the
    # kernel, inducing points and noise only; 10 per real step screened 6/6 Unichain-v0 seeds (median 77) and
    # 4/4 Unichain100-v0 seeds (median 144.5) before the 20-seed runs in docs/results.
    "svgp": {"model_train_steps": 10},
    # Measured on the noisy Unichain over 20 seeds (README, "Results"): with the fixed outputscale, 20 model
    # steps per real step solved 16/20 (10: 15/20); with the 0.5 box imagined trajectories drifted past the
    # left wall into never-seen states, and the 1.0 box solved 19/20. Worse on the noiseless Unichain100.
    "deep_kernel": {"model_train_steps": 20, "imagined_obs_margin": 1.0},
}


def bae_settings(env_id: str, dynamics: str | None = None, **overrides: Any) -> dict[str, Any]:
    """
    BAEPPO keyword arguments: our defaults, those of the dynamics model, the paper's K / J / warm-up for
    ``env_id``, then ``overrides``.

    :param env_id: a registered environment id
    :param dynamics: dynamics model name (its ``DYNAMICS_SETTINGS`` apply), or None
    :param overrides: BAEPPO keyword arguments that take precedence
    """
    per_model = DYNAMICS_SETTINGS.get(dynamics, {}) if dynamics is not None else {}
    return {**DEFAULT_SETTINGS, **per_model, **PAPER_SETTINGS.get(env_id, {}), **overrides}


def train_bae(
    dynamics: str,
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback,
    env_kwargs: dict | None = None,
    **method_kwargs: Any,
) -> dict[str, Any]:
    """
    Train ``BAEPPO`` with the given dynamics model and report the seconds spent per planning phase.

    :param dynamics: dynamics model name (``svgp``, ``deep_kernel``, ``ensemble``, ``exact_gp``)
    :param env_id: a registered environment id
    :param seed: seed of the env and the agent
    :param total_timesteps: real steps
    :param callback: the experiment's coverage callback
    :param env_kwargs: keyword arguments for ``gym.make``
    :param method_kwargs: BAEPPO keyword arguments overriding ``bae_settings``
    :return: ``{"time_fit": ..., "time_imagine": ..., "time_update": ...}`` in seconds
    """
    env = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs or {})
    model = BAEPPO(
        "MlpPolicy", env, dynamics=dynamics, seed=seed, device="cpu", **bae_settings(env_id, dynamics, **method_kwargs)
    )
    model.learn(total_timesteps, callback=callback)
    return {f"time_{phase}": seconds for phase, seconds in model.timings.items()}


# BAE GP, BAE DK, BAE DeepEns (JRD information gain, as in MAX), and the exact-GP variant.
train_bae_svgp = partial(train_bae, "svgp")
train_bae_deep_kernel = partial(train_bae, "deep_kernel")
train_bae_ensemble = partial(train_bae, "ensemble")
train_bae_exact_gp = partial(train_bae, "exact_gp")
