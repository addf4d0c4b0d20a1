"""
Train with the RL Zoo (``rl_zoo3.train``), with this package's algorithms and environments registered.

Every flag of the Zoo's ``train.py`` works (``-n``, ``--eval-freq``, ``--hyperparams``, ``--optimize``,
``--storage``, ``-f``, ``--tensorboard-log``, ...). Without ``--conf-file``, the method's file
``zoo_configs/<algo>.yml`` is used when it exists::

    python -m sb3_bae.train --algo bae_ppo --env sb3_bae/Unichain-v0 --conf-file zoo_configs/bae_ppo.yml \\
        --seed 0 --tensorboard-log runs/
    python -m sb3_bae.train --algo ppo_vime --env sb3_bae/MountainCarSparse-v0 -n 400 -f logs/
    python -m sb3_bae.train --algo bae_ppo --env sb3_bae/Unichain-v0 -optimize --n-trials 20 -n 200 \\
        --storage logs/bae_ppo.log --study-name unichain

(also installed as the console script ``sb3-bae-train``).
"""

import sys
from collections.abc import Sequence

__all__ = ["default_conf_file", "main", "with_default_conf_file"]

_CONF_FLAGS = ("-conf", "--conf-file")


def _flag_value(argv: Sequence[str], names: Sequence[str]) -> str | None:
    for i, arg in enumerate(argv):
        for name in names:
            if arg == name and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
    return None


def default_conf_file(algo: str) -> str | None:
    """
    :param algo: a Zoo algorithm name
    :return: ``zoo_configs/<algo>.yml`` of this repository if it exists, else ``None`` (the Zoo's own default)
    """
    from sb3_bae.zoo.configs import config_path

    path = config_path(algo)
    return str(path) if path.is_file() else None


def with_default_conf_file(argv: Sequence[str]) -> list[str]:
    """
    Add ``--conf-file zoo_configs/<algo>.yml`` to the arguments when none is given and the file exists.

    :param argv: command-line arguments (without the program name)
    :return: the arguments to hand to the Zoo
    """
    argv = list(argv)
    if _flag_value(argv, _CONF_FLAGS) is None:
        conf = default_conf_file(_flag_value(argv, ("--algo",)) or "ppo")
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
