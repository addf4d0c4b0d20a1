"""
Run a trained agent with the RL Zoo (``rl_zoo3.enjoy``), with this package's algorithms and environments
registered. Every flag of the Zoo's ``enjoy.py`` works::

    python -m sb3_bae.enjoy --algo bae_ppo --env sb3_bae/Unichain-v0 -f logs/ -n 200 --no-render

(also installed as the console script ``sb3-bae-enjoy``). The Unichain and Mountain Car environments have no
``human`` rendering: pass ``--no-render`` for them.

The reward it reports is the environment's own: the exploration-bonus wrappers that ``ppo_l2`` and ``ppo_vime``
train with (``vec_env_wrapper``) are left off the env the agent runs on, as they change only its rewards.
"""

import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["main", "without_bonus_wrappers"]


def _is_bonus_wrapper(entry: str | dict[str, Any]) -> bool:
    from sb3_bae.experiments.methods import import_object
    from sb3_bae.wrappers.base import IntrinsicRewardVecEnv

    wrapper = import_object(entry if isinstance(entry, str) else next(iter(entry)))
    return isinstance(wrapper, type) and issubclass(wrapper, IntrinsicRewardVecEnv)


def without_bonus_wrappers(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    :param hyperparams: the Zoo hyperparameters of a trained agent
    :return: a copy without the exploration-bonus ``VecEnv`` wrappers of this package in ``vec_env_wrapper``
    """
    hyperparams = dict(hyperparams)
    entries = hyperparams.get("vec_env_wrapper")
    if entries is None:
        return hyperparams
    kept = [entry for entry in (entries if isinstance(entries, list) else [entries]) if not _is_bonus_wrapper(entry)]
    if kept:
        hyperparams["vec_env_wrapper"] = kept
    else:
        del hyperparams["vec_env_wrapper"]
    return hyperparams


def _reporting_env_rewards(create_test_env: Callable[..., Any]) -> Callable[..., Any]:
    def create(*args: Any, hyperparams: dict[str, Any] | None = None, **kwargs: Any) -> Any:
        return create_test_env(*args, hyperparams=without_bonus_wrappers(hyperparams or {}), **kwargs)

    return create


def main(argv: Sequence[str] | None = None) -> None:
    """
    Register the algorithms and run the Zoo's ``enjoy``.

    :param argv: arguments (without the program name), ``None`` for ``sys.argv[1:]``
    """
    import rl_zoo3.enjoy

    import sb3_bae.zoo  # noqa: F401  (registers the algorithms and environments)

    saved_argv, saved_create = sys.argv, rl_zoo3.enjoy.create_test_env
    sys.argv = [saved_argv[0], *(sys.argv[1:] if argv is None else argv)]
    rl_zoo3.enjoy.create_test_env = _reporting_env_rewards(saved_create)
    try:
        rl_zoo3.enjoy.enjoy()
    finally:
        sys.argv, rl_zoo3.enjoy.create_test_env = saved_argv, saved_create


if __name__ == "__main__":
    main()
