"""
RL Zoo integration: BAEPPO, the Random baseline and the method aliases as Zoo algorithms, and the ``--optimize``
samplers.

Importing this module registers, in ``rl_zoo3.ALGOS`` (one name per YAML file of ``sb3_bae/zoo/hyperparams/``, so that each
method gets its own log sub-folder ``logs/<algo>/`` and its own default config):

==================== ============ ============================================
algo                 class        config
==================== ============ ============================================
``bae_ppo``          ``BAEPPO``   ``sb3_bae/zoo/hyperparams/bae_ppo.yml`` (BAE GP, SVGP)
``bae_ppo_dk``       ``BAEPPO``   ``sb3_bae/zoo/hyperparams/bae_ppo_dk.yml`` (BAE DK)
``bae_ppo_ensemble`` ``BAEPPO``   ``sb3_bae/zoo/hyperparams/bae_ppo_ensemble.yml`` (DeepEns)
``ppo_l2``           ``PPO``      ``sb3_bae/zoo/hyperparams/ppo_l2.yml`` (l2 Error)
``ppo_vime``         ``PPO``      ``sb3_bae/zoo/hyperparams/ppo_vime.yml`` (VIME)
``random``           RandomAgent  ``sb3_bae/zoo/hyperparams/random.yml``
==================== ============ ============================================

(pi-Entropy is the Zoo's own ``ppo`` with ``sb3_bae/zoo/hyperparams/ppo.yml``), and the matching samplers and converters in
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``. Registration is idempotent.
"""

from typing import Any

import optuna
from rl_zoo3 import hyperparams_opt
from rl_zoo3.utils import ALGOS
from stable_baselines3 import PPO

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO
from sb3_bae.common.random_agent import RandomAgent
from sb3_bae.zoo.configs import CONFIG_DIR, ZOO_METHODS, build_config, build_configs, config_path, write_configs

__all__ = [
    "CONFIG_DIR",
    "ZOO_ALGOS",
    "ZOO_METHODS",
    "build_config",
    "build_configs",
    "config_path",
    "convert_bae_ppo_params",
    "register",
    "sample_bae_ppo_params",
    "sample_random_params",
    "write_configs",
]

ZOO_ALGOS: dict[str, type] = {
    "bae_ppo": BAEPPO,
    "bae_ppo_dk": BAEPPO,
    "bae_ppo_ensemble": BAEPPO,
    "ppo_l2": PPO,
    "ppo_vime": PPO,
    "random": RandomAgent,
}


def sample_bae_ppo_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler of BAEPPO's planning settings (the Zoo's ``--optimize``).

    Searched: the imagined horizon J, the number of imagined trajectories K, the EIG weight, the PPO epochs per
    imagined batch, the learning rate and the gradient steps of each dynamics fit. The values are BAEPPO keyword
    arguments as they are, so ``convert_bae_ppo_params`` is the identity.

    :param trial: the Optuna trial
    :param n_actions: action dimension (unused)
    :param n_envs: number of envs (unused)
    :param additional_args: the Zoo's extra arguments (unused)
    :return: BAEPPO keyword arguments
    """
    return {
        "horizon": trial.suggest_categorical("horizon", [5, 10, 20, 50, 100, 200]),
        "n_imagined": trial.suggest_categorical("n_imagined", [2, 5, 10, 20]),
        "eig_coef": trial.suggest_float("eig_coef", 0.1, 10.0, log=True),
        "planning_epochs": trial.suggest_categorical("planning_epochs", [1, 3, 5, 10]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "model_train_steps": trial.suggest_categorical("model_train_steps", [10, 25, 50, 100]),
    }


def convert_bae_ppo_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    :param sampled_params: a trial's ``params`` (as stored by Optuna)
    :return: BAEPPO keyword arguments (``--trial-id`` loading); the sampler's parameters are already those
    """
    return dict(sampled_params)


def sample_random_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    The Random baseline has nothing to tune.

    :param trial: the Optuna trial (unused)
    :param n_actions: action dimension (unused)
    :param n_envs: number of envs (unused)
    :param additional_args: the Zoo's extra arguments (unused)
    :return: ``{}``
    """
    return {}


def register() -> None:
    """Add the algorithms, samplers and converters of this package to the Zoo's registries (idempotent)."""
    ALGOS.update(ZOO_ALGOS)
    for algo in ("bae_ppo", "bae_ppo_dk", "bae_ppo_ensemble"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = sample_bae_ppo_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo] = convert_bae_ppo_params
    for algo in ("ppo_l2", "ppo_vime"):
        # The bonus variants tune PPO's own settings
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = hyperparams_opt.sample_ppo_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo] = hyperparams_opt.convert_onpolicy_params
    hyperparams_opt.HYPERPARAMS_SAMPLER["random"] = sample_random_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["random"] = dict


register()
