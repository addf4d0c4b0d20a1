"""
One run of an experiment: one method, one environment, one seed -> a ``RunResult`` with the coverage and
return curves.

Every result of the suites comes from ``run_single``; the suite (``sb3_bae.experiments.suite``) runs grids of
them in parallel and resumes them.
"""

import time
from typing import Any

import gymnasium as gym

from sb3_bae.experiments.methods import Runner, get_method
from sb3_bae.experiments.provenance import platform_info
from sb3_bae.experiments.results import RunResult
from sb3_bae.metrics import CoverageCallback, make_coverage_tracker

__all__ = ["default_timesteps", "get_runner", "run_single"]


def get_runner(method: str) -> Runner:
    """
    Import a method's runner, with the method's own keyword arguments bound.

    :param method: a key of ``sb3_bae.experiments.methods.METHODS``
    :return: the runner
    """
    return get_method(method).load_runner()


def default_timesteps(env_id: str, env_kwargs: dict[str, Any] | None = None) -> int:
    """
    The paper's protocol: one episode, i.e. the env's time limit T.

    :param env_id: a registered env id
    :param env_kwargs: ``gym.make`` keyword arguments (a ``max_episode_steps`` there wins)
    :return: T
    """
    limit = (env_kwargs or {}).get("max_episode_steps", gym.spec(env_id).max_episode_steps)
    if limit is None:
        raise ValueError(f"{env_id} has no time limit; pass total_timesteps")
    return int(limit)


def run_single(
    method: str,
    env_id: str,
    seed: int,
    total_timesteps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    stop_at_goal: bool = False,
    **method_kwargs: Any,
) -> RunResult:
    """
    Run one method on one env with one seed and collect its metrics.

    :param method: a key of ``sb3_bae.experiments.methods.METHODS``
    :param env_id: a registered env id
    :param seed: the run's seed
    :param total_timesteps: real steps; ``None`` gives the env's time limit T (one episode, as in the paper)
    :param env_kwargs: ``gym.make`` keyword arguments
    :param stop_at_goal: end the run at the first step that reaches the goal (else the envs reset and the run
        goes on to ``total_timesteps``); the curves then stop there
    :param method_kwargs: passed to the method's runner, over the method's own keyword arguments
    :return: the run's result
    """
    env_kwargs = dict(env_kwargs or {})
    if total_timesteps is None:
        total_timesteps = default_timesteps(env_id, env_kwargs)
    runner = get_runner(method)
    start = time.perf_counter()
    callback = CoverageCallback(make_coverage_tracker(env_id, env_kwargs), stop_at_goal=stop_at_goal)
    extras = runner(env_id, seed, total_timesteps, callback, env_kwargs, **method_kwargs)
    wall_seconds = time.perf_counter() - start
    assert callback.tracker is not None
    return RunResult(
        method=method,
        env_id=env_id,
        seed=int(seed),
        total_timesteps=int(total_timesteps),
        coverage=list(callback.coverage),
        returns=list(callback.cumulative_return),
        steps_to_goal=callback.steps_to_goal,
        solved=callback.solved,
        final_coverage=callback.tracker.final_coverage,
        wall_seconds=wall_seconds,
        extras=dict(extras or {}),
        env_kwargs=env_kwargs,
        method_kwargs=dict(method_kwargs),
        stop_at_goal=stop_at_goal,
        visits=callback.tracker.visit_counts.tolist(),
        platform=platform_info(),
    )
