"""
The RL Zoo hyperparameter files under ``zoo_configs/``, generated from the experiment runners' settings.

One source of truth: the BAE entries come from ``methods_bae.bae_settings`` (``PAPER_SETTINGS``: the paper's
warm-up T_warm, K and J, plus our defaults), the reactive baselines' from ``methods_reactive.PPO_SETTINGS``,
``ENTROPY_COEF`` and ``WRAPPER_SETTINGS``, and ``n_timesteps`` is each env's time limit T (one episode, the
paper's protocol). The YAML files are written by::

    python -m sb3_bae.zoo            # (re)writes zoo_configs/*.yml

and ``tests/test_zoo.py`` checks that the files on disk equal what this module generates.

Zoo training runs the full ``n_timesteps`` (the coverage callback does not stop at the goal, so that the
saved agent and the Zoo's evaluation see the whole budget); the experiment suite
(``sb3_bae.experiments.suite``) ends each run at the goal as the paper does.
"""

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.envs import ENV_IDS
from sb3_bae.experiments.methods_bae import bae_settings
from sb3_bae.experiments.methods_reactive import ENTROPY_COEF, PPO_SETTINGS, WRAPPER_SETTINGS

__all__ = ["CONFIG_DIR", "ZOO_METHODS", "ZooMethod", "build_config", "build_configs", "config_path", "main", "write_configs"]

# zoo_configs/ at the repository root (next to the sb3_bae package)
CONFIG_DIR = Path(__file__).resolve().parents[2] / "zoo_configs"

_COVERAGE = "sb3_bae.metrics.CoverageCallback"
BAE_LOG_EVERY = 10
_BONUS_LOGGER = "sb3_bae.wrappers.IntrinsicRewardLogger"


class ZooMethod:
    """
    One method as the Zoo sees it: an algorithm name in ``rl_zoo3.ALGOS`` with its own YAML file.

    :param algo: the Zoo algorithm name (also the file name ``<algo>.yml`` and the log sub-folder)
    :param experiment_method: the matching method of ``sb3_bae.experiments.exploration.METHODS``
    :param description: the paper's name of the method
    """

    def __init__(self, algo: str, experiment_method: str, description: str) -> None:
        self.algo = algo
        self.experiment_method = experiment_method
        self.description = description

    def __repr__(self) -> str:
        return f"ZooMethod({self.algo!r}, {self.experiment_method!r}, {self.description!r})"


ZOO_METHODS: dict[str, ZooMethod] = {
    method.algo: method
    for method in [
        ZooMethod("bae_ppo", "bae_svgp", "BAE GP (BAEPPO with an SVGP)"),
        ZooMethod("bae_ppo_dk", "bae_deep_kernel", "BAE DK (BAEPPO with a deep-kernel SVGP)"),
        ZooMethod("bae_ppo_ensemble", "bae_ensemble", "BAE DeepEns (BAEPPO with a deep ensemble, JRD)"),
        ZooMethod("ppo", "ppo_entropy", "pi-Entropy (PPO with an entropy bonus)"),
        ZooMethod("ppo_l2", "ppo_l2", "l2 Error (PPO + PredictionErrorBonus)"),
        ZooMethod("ppo_vime", "ppo_vime", "VIME (PPO + VIMEBonus)"),
        ZooMethod("random", "random", "Random (uniform actions)"),
    ]
}

_BAE_DYNAMICS = {"bae_ppo": "svgp", "bae_ppo_dk": "deep_kernel", "bae_ppo_ensemble": "ensemble"}
_BONUS_WRAPPERS = {"ppo_l2": "sb3_bae.wrappers.PredictionErrorBonus", "ppo_vime": "sb3_bae.wrappers.VIMEBonus"}


def _plain(value: Any) -> Any:
    # YAML-friendly builtins (no numpy scalars, no tuples)
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if hasattr(value, "item"):
        return value.item()
    return value


def build_config(algo: str, env_id: str) -> dict[str, Any]:
    """
    The Zoo hyperparameters of one method on one environment.

    :param algo: a key of ``ZOO_METHODS``
    :param env_id: a registered env id
    :return: the entry, in the Zoo's format (``n_timesteps``, ``policy``, wrappers, ``callback``, algorithm kwargs)
    """
    if algo not in ZOO_METHODS:
        raise ValueError(f"Unknown Zoo method {algo!r}, expected one of {sorted(ZOO_METHODS)}")
    n_timesteps = gym.spec(env_id).max_episode_steps
    if n_timesteps is None:
        raise ValueError(f"{env_id} has no time limit T")
    config: dict[str, Any] = {"n_timesteps": int(n_timesteps)}
    if algo in _BAE_DYNAMICS:
        config.update(policy="MlpPolicy", dynamics=_BAE_DYNAMICS[algo], **bae_settings(env_id, _BAE_DYNAMICS[algo]))
        # Logging only: BAEPPO dumps its logs (TensorBoard) every n_steps real steps; without real_update the
        # real rollout buffer (and its batch_size) is unused, so this changes nothing else
        config["n_steps"] = config["batch_size"] = BAE_LOG_EVERY
        config["callback"] = [_COVERAGE]
    elif algo == "random":
        # RandomAgent has no policy network: no ``policy`` key
        config["callback"] = [_COVERAGE]
    else:
        config.update(policy="MlpPolicy", **PPO_SETTINGS)
        if algo == "ppo":
            config["ent_coef"] = ENTROPY_COEF
            config["callback"] = [_COVERAGE]
        else:
            config["vec_env_wrapper"] = [{_BONUS_WRAPPERS[algo]: dict(WRAPPER_SETTINGS)}]
            config["callback"] = [_COVERAGE, _BONUS_LOGGER]
    return _plain(config)


def build_configs(algo: str, env_ids: Sequence[str] = ENV_IDS) -> dict[str, dict[str, Any]]:
    """
    :param algo: a key of ``ZOO_METHODS``
    :param env_ids: the env ids (default: the five paper environments)
    :return: the contents of ``<algo>.yml``: env id -> entry
    """
    return {env_id: build_config(algo, env_id) for env_id in env_ids}


def config_path(algo: str, directory: str | Path = CONFIG_DIR) -> Path:
    """
    :param algo: a Zoo algorithm name
    :param directory: the config folder
    :return: ``<directory>/<algo>.yml``
    """
    return Path(directory) / f"{algo}.yml"


def write_configs(directory: str | Path = CONFIG_DIR, algos: Sequence[str] | None = None) -> list[Path]:
    """
    Write one YAML file per method.

    :param directory: output folder
    :param algos: Zoo method names (default: all of ``ZOO_METHODS``)
    :return: the written paths
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for algo in algos or list(ZOO_METHODS):
        method = ZOO_METHODS[algo]
        header = (
            f"# {method.description}: RL Zoo hyperparameters, one entry per environment.\n"
            f"# Generated by `python -m sb3_bae.zoo` (do not edit by hand).\n"
            f"# Train: python -m sb3_bae.train --algo {algo} --env sb3_bae/Unichain-v0 --conf-file zoo_configs/{algo}.yml\n"
        )
        path = config_path(algo, directory)
        path.write_text(header + yaml.safe_dump(build_configs(algo), sort_keys=False, default_flow_style=False))
        paths.append(path)
    return paths


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point: (re)write the YAML files.

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    parser = argparse.ArgumentParser(description="Write the RL Zoo YAML files of every method.")
    parser.add_argument("--out", default=str(CONFIG_DIR), help="output folder")
    args = parser.parse_args(argv)
    for path in write_configs(args.out):
        print(f"Wrote {path}")


if __name__ == "__main__":
    main()
