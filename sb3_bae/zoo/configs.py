"""
The RL Zoo hyperparameter files under ``sb3_bae/zoo/hyperparams/`` (installed with the package), generated from
the method table and the experiments' settings.

One source of truth: one file per method of ``sb3_bae.experiments.methods.METHODS`` that has a Zoo algorithm;
the method's own keyword arguments (its dynamics model, pi-Entropy's ``ent_coef``, the bonus wrapper) over
``settings.bae_settings`` (``PAPER_SETTINGS``: the paper's warm-up T_warm, K and J, plus our defaults) or the
reactive baselines' ``settings.PPO_SETTINGS`` and ``WRAPPER_SETTINGS``; ``n_timesteps`` is each env's time
limit T (one episode, the paper's protocol). The YAML files are written by::

    python -m sb3_bae.zoo            # (re)writes sb3_bae/zoo/hyperparams/*.yml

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
from sb3_bae.experiments.methods import Method, zoo_methods
from sb3_bae.experiments.settings import PPO_SETTINGS, WRAPPER_SETTINGS, bae_settings

__all__ = ["CONFIG_DIR", "ZOO_METHODS", "build_config", "build_configs", "config_path", "main", "write_configs"]

# Package data (setup.cfg), so that an installed package finds its files wherever it runs
CONFIG_DIR = Path(__file__).resolve().parent / "hyperparams"

_COVERAGE = "sb3_bae.metrics.CoverageCallback"
BAE_LOG_EVERY = 10
_BONUS_LOGGER = "sb3_bae.wrappers.IntrinsicRewardLogger"


# Zoo algorithm name -> method (the methods of the table that have a YAML file)
ZOO_METHODS: dict[str, Method] = zoo_methods()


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
    method = ZOO_METHODS[algo]
    kwargs = dict(method.kwargs)
    if method.dynamics is not None:
        dynamics = kwargs.pop("dynamics")
        config.update(policy="MlpPolicy", dynamics=dynamics, **bae_settings(env_id, dynamics, **kwargs))
        # Logging only: BAEPPO dumps its logs (TensorBoard) every n_steps real steps; without real_update the
        # real rollout buffer (and its batch_size) is unused, so this changes nothing else
        config["n_steps"] = config["batch_size"] = BAE_LOG_EVERY
        config["callback"] = [_COVERAGE]
    elif method.name == "random":
        # RandomAgent has no policy network: no ``policy`` key
        config["callback"] = [_COVERAGE]
    else:
        bonus = kwargs.pop("bonus", None)
        config.update(policy="MlpPolicy", **{**PPO_SETTINGS, **kwargs})
        if bonus is None:
            config["callback"] = [_COVERAGE]
        else:
            config["vec_env_wrapper"] = [{bonus: dict(WRAPPER_SETTINGS)}]
            config["callback"] = [_COVERAGE, _BONUS_LOGGER]
    return _plain(config)


def build_configs(algo: str, env_ids: Sequence[str] = ENV_IDS) -> dict[str, dict[str, Any]]:
    """
    :param algo: a key of ``ZOO_METHODS``
    :param env_ids: the env ids (default: every env this package registers, ``sb3_bae.envs.ENV_IDS``)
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
            f"# Train: python -m sb3_bae.train --algo {algo} --env sb3_bae/Unichain-v0 (its default --conf-file)\n"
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
