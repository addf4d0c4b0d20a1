"""
Train with the RL Zoo (``rl_zoo3.train``), with this package's algorithms and environments registered.

Every flag of the Zoo's ``train.py`` works (``-n``, ``--eval-freq``, ``--hyperparams``, ``--optimize``,
``--storage``, ``-f``, ``--tensorboard-log``, ...). Without ``--conf-file``, this package's file for the
method (``sb3_bae/zoo/hyperparams/<algo>.yml``, installed with the package) is used when it has an entry for the
env, or when the algorithm is one of this package's (whose message then says that the env has no entry); the
Zoo's own algorithms on other envs (e.g. ``--algo ppo --env CartPole-v1``) keep the Zoo's own files::

    python -m sb3_bae.train --algo bae_ppo --env sb3_bae/Unichain-v0 --seed 0 --tensorboard-log runs/
    python -m sb3_bae.train --algo ppo_vime --env sb3_bae/MountainCarSparse-v0 -n 400 -f logs/
    python -m sb3_bae.train --algo bae_ppo --env sb3_bae/Unichain-v0 -optimize --n-trials 20 -n 200 \\
        --storage logs/bae_ppo.log --study-name unichain

(also installed as the console script ``sb3-bae-train``).
"""

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

__all__ = ["default_conf_file", "main", "with_default_conf_file"]


def _parse_known(argv: Sequence[str]) -> argparse.Namespace:
    """The few Zoo flags read here, parsed as the Zoo's parser does (``=`` forms and abbreviations included)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")  # the Zoo's default env
    parser.add_argument("-conf", "--conf-file", default=None)
    return parser.parse_known_args(list(argv))[0]


def _is_zoo_algo(algo: str) -> bool:
    """Whether the RL Zoo itself ships hyperparameters for ``algo`` (``rl_zoo3/hyperparams/<algo>.yml``)."""
    import rl_zoo3

    return (Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml").is_file()


def default_conf_file(algo: str, env_id: str | None = None) -> str | None:
    """
    :param algo: a Zoo algorithm name
    :param env_id: the env to train on, ``None`` to ignore which envs the file has entries for
    :return: this package's ``hyperparams/<algo>.yml`` where it applies (it exists, and it has an entry for
        ``env_id`` or ``algo`` is not one of the Zoo's own), else ``None`` (the Zoo's own default)
    """
    from sb3_bae.zoo.configs import config_path

    path = config_path(algo)
    if not path.is_file():
        return None
    if env_id is None or not _is_zoo_algo(algo):
        return str(path)
    # One of the Zoo's own algorithms (ppo): ours only for the envs it has entries for
    return str(path) if env_id in (yaml.safe_load(path.read_text()) or {}) else None


def with_default_conf_file(argv: Sequence[str]) -> list[str]:
    """
    Add ``--conf-file <this package's hyperparams/<algo>.yml>`` to the arguments when none is given and it
    applies (``default_conf_file``).

    :param argv: command-line arguments (without the program name)
    :return: the arguments to hand to the Zoo
    """
    argv = list(argv)
    known = _parse_known(argv)
    if known.conf_file is None:
        conf = default_conf_file(known.algo, known.env)
        if conf is not None:
            argv += ["--conf-file", conf]
    return argv


def main(argv: Sequence[str] | None = None) -> None:
    """
    Register the algorithms and run the Zoo's ``train``.

    :param argv: arguments (without the program name), ``None`` for ``sys.argv[1:]``
    """
    from rl_zoo3.train import train

    import sb3_bae.zoo  # noqa: F401  (registers the algorithms, samplers and environments)

    argv = with_default_conf_file(sys.argv[1:] if argv is None else argv)
    saved = sys.argv
    # The Zoo parses sys.argv itself
    sys.argv = [saved[0], *argv]
    try:
        train()
    finally:
        sys.argv = saved


if __name__ == "__main__":
    main()
