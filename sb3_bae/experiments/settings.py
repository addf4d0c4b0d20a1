"""
The experiments' hyperparameters: the paper's per-environment planning settings, ours where the paper gives
none, and those of the reactive baselines.

A leaf module (no torch, no SB3): the runners, the method table and the Zoo configs all read their settings
from here, so a YAML file and a suite run of the same method get the same values.
"""

import copy
from typing import Any

__all__ = [
    "DEFAULT_SETTINGS",
    "DYNAMICS_SETTINGS",
    "ENTROPY_COEF",
    "PAPER_SETTINGS",
    "PPO_SETTINGS",
    "WRAPPER_SETTINGS",
    "bae_settings",
    "merge_kwargs",
]

# The paper's planning settings per environment (section 5, appendix D): warm-up T_warm, K, J.
PAPER_SETTINGS: dict[str, dict[str, Any]] = {
    "sb3_bae/Unichain-v0": {"learning_starts": 10, "n_imagined": 10, "horizon": 200},
    "sb3_bae/Unichain100-v0": {"learning_starts": 10, "n_imagined": 10, "horizon": 200},
    # Beyond the paper: the noisy chain's settings
    "sb3_bae/UnichainTV-v0": {"learning_starts": 10, "n_imagined": 10, "horizon": 200},
    "sb3_bae/MountainCarSparse-v0": {"learning_starts": 50, "n_imagined": 10, "horizon": 100},
    "sb3_bae/PointUMaze-v0": {"learning_starts": 500, "n_imagined": 10, "horizon": 20},
    "sb3_bae/PointUMaze-v1": {"learning_starts": 500, "n_imagined": 10, "horizon": 20},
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
    # Half of the K imagined trajectories start from real states drawn from the dataset, the other half from the
    # current state. From the current state alone the planner's policy collapsed onto one action once the
    # information near the agent was spent, and never learned the way to a frontier beyond its reach: BAE GP
    # 14/20 on Unichain100-v0 (20/20 with the half from the data), BAE DeepEns 13/20 on Unichain-v0 (19/20). The
    # deep kernel keeps all its starts at the current state: with the half from the data it lost seeds on both
    # chains and on Mountain Car (docs/results/chain_screens/README.md).
    # The SVGP's starts from visited states are spread over the visited region, its edges first, instead of drawn
    # uniformly from the dataset (where the agent sat longest gives most of them): Unichain-v0 20/20 (median 80;
    # 19/20 uniform), Unichain100-v0 18/20 (168; 18/20, 158), Mountain Car 18/20 (292.5; 16/20, 253; both before
    # the models scaled its velocity change, session 31), U-maze coverage 0.817 over 15 seeds (0.755), medium maze
    # 8/10 (9/10), noisy-TV chain 11/20 (10/20); the ensemble lost seeds with it and keeps uniform starts
    # (docs/results/chain_screens/README.md).
    "svgp": {"model_train_steps": 10, "imagined_start_fraction": 0.5, "imagined_start_sampling": "spread"},
    # 20 model steps per real step solved 16/20 noisy-Unichain seeds against 15/20 with 10
    # (docs/results/deep_kernel_tuning.md). The imagination box keeps the default margin 0.5: the wider 1.0
    # chosen on the noisy Unichain left Mountain Car at 1/4 screened seeds (the imagined trajectories ran to
    # the box's far velocity edges, where the deep kernel's gain does not depend on position), 0.5 solved the
    # 3 failed seeds 0, 2, 3 (docs/results/mountain_car/README.md).
    "deep_kernel": {"model_train_steps": 20},
    # The ensemble's gain is the pairwise-KL estimate of the mutual information (never negative) instead of the
    # paper's order-2 Jensen-Renyi divergence, which goes negative beyond the visited states and walls imagination
    # off from them (U-maze coverage 0.680 against 0.450, medium maze 5/10 against 1/10; session 27).
    # Each member's mean carries a randomised prior drawn from a GP (random Fourier features, lengthscale 1), so
    # that the members disagree at the data's edge instead of extrapolating alike past it; every prediction's
    # variance is at least the members' mean squared error on the data (so that noiseless, well-fitted transitions
    # keep no gain); and the planner's entropy stays above 0.3 of its start's. Against the pairwise-KL estimate
    # alone: U-maze coverage 0.785 (0.680) over 15 seeds, medium maze 8/10 (5/10), Unichain-v0 16/20 (14/20),
    # Unichain100-v0 11/20 (10/20), Mountain Car 19/20 (18/20), at J=5 5/20 (3/20); but the noisy-TV chain 10/20
    # (14/20 on the same machine) (docs/results/chain_screens/README.md, session 34, with the settings screened
    # on the way).
    "ensemble": {
        "imagined_start_fraction": 0.5,
        "planning_min_entropy": 0.3,
        "dynamics_kwargs": {
            "information_measure": "pairwise_kl",
            "variance_floor": "residual",
            "prior_scale": 1.0,
            "prior_function": "fourier",
            "prior_lengthscale": 1.0,
        },
    },
}

# Keyword arguments whose values are dicts of their own: an override updates them key by key
_NESTED = ("dynamics_kwargs", "policy_kwargs")

# PPO settings shared by the reactive baselines. The paper runs one episode per experiment (e.g. Unichain
# T=200), so PPO must update within it: an update every 40 real steps (40 divides all the paper's T).
PPO_SETTINGS: dict[str, Any] = {
    "n_steps": 40,
    "batch_size": 40,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
}

# pi-Entropy's entropy coefficient (the paper gives no value); l2 Error and VIME keep 0 so that the bonus
# alone drives exploration.
ENTROPY_COEF = 0.02

# Bonus-wrapper settings of the runners, over the wrappers' own defaults.
WRAPPER_SETTINGS: dict[str, Any] = {"learning_starts": 16}


def bae_settings(env_id: str, dynamics: str | None = None, **overrides: Any) -> dict[str, Any]:
    """
    BAEPPO keyword arguments: our defaults, those of the dynamics model, the paper's K / J / warm-up for
    ``env_id``, then ``overrides`` (``merge_kwargs``: ``dynamics_kwargs`` and ``policy_kwargs`` key by key).

    :param env_id: a registered environment id
    :param dynamics: dynamics model name (its ``DYNAMICS_SETTINGS`` apply), or None
    :param overrides: BAEPPO keyword arguments that take precedence
    :return: the keyword arguments
    """
    per_model = DYNAMICS_SETTINGS.get(dynamics, {}) if dynamics is not None else {}
    # Copies: a caller (or BAEPPO, which keeps its dynamics_kwargs) must not share the tables' nested dicts
    return merge_kwargs(copy.deepcopy({**DEFAULT_SETTINGS, **per_model, **PAPER_SETTINGS.get(env_id, {})}), overrides)


def merge_kwargs(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """
    ``base`` updated with ``overrides``, ``dynamics_kwargs`` and ``policy_kwargs`` key by key (so that
    ``dynamics_kwargs={"prior_scale": 1.0}`` keeps the ensemble's ``information_measure``; pass the key with
    ``None`` to drop what ``base`` sets for it).

    :param base: keyword arguments
    :param overrides: keyword arguments that take precedence
    :return: a new dict (``base`` is not modified)
    """
    merged = dict(base)
    for key, value in overrides.items():
        nested = key in _NESTED and isinstance(value, dict) and isinstance(merged.get(key), dict)
        merged[key] = {**merged[key], **value} if nested else value
    return merged
