"""
The exploration experiment runner: one method, one environment, one seed -> coverage and return curves.

Every method's results come from here. A method is a runner function ``train_x(env_id, seed,
total_timesteps, callback, env_kwargs, **method_kwargs) -> dict`` that builds the env and the model, calls
``model.learn(total_timesteps, callback=callback)`` and returns extra per-run information (timings, ...).
``METHODS`` maps method names to ``"module:function"`` paths, imported only when a method is run.

Command line: runs the grid through ``sb3_bae.experiments.suite`` (a folder ``--out`` with one JSON line per
finished run in ``runs.jsonl``, per-step curves and plots; a rerun skips the finished runs) and prints the
summary table with the seconds per run split into fit / imagine / update::

    python -m sb3_bae.experiments.exploration --methods random --envs sb3_bae/Unichain-v0 --seeds 20 --n-jobs 2 \
        --stop-at-goal --out results/unichain
"""

import argparse
import dataclasses
import hashlib
import importlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_bae.common.random_agent import RandomAgent
from sb3_bae.metrics import CoverageCallback, make_coverage_tracker

__all__ = [
    "METHODS",
    "RunResult",
    "get_runner",
    "load_results",
    "main",
    "run_id",
    "run_key",
    "run_single",
    "summarize",
    "train_random",
]

METHODS: dict[str, str] = {
    "random": "sb3_bae.experiments.exploration:train_random",
    "ppo_entropy": "sb3_bae.experiments.methods_reactive:train_ppo_entropy",
    "ppo_l2": "sb3_bae.experiments.methods_reactive:train_ppo_l2",
    "ppo_vime": "sb3_bae.experiments.methods_reactive:train_ppo_vime",
    "bae_ensemble": "sb3_bae.experiments.methods_bae:train_bae_ensemble",
    "bae_svgp": "sb3_bae.experiments.methods_bae:train_bae_svgp",
    "bae_deep_kernel": "sb3_bae.experiments.methods_bae:train_bae_deep_kernel",
    "bae_exact_gp": "sb3_bae.experiments.methods_bae:train_bae_exact_gp",
}

Runner = Callable[..., dict[str, Any]]


@dataclasses.dataclass
class RunResult:
    """
    One run's metrics.

    :param method: method name (a key of ``METHODS``)
    :param env_id: gymnasium env id
    :param seed: the run's seed
    :param total_timesteps: real steps the run was given
    :param coverage: coverage fraction after every real step
    :param returns: cumulative extrinsic return after every real step
    :param steps_to_goal: real steps up to and including the first that reached the goal, ``None`` if never
    :param solved: whether the goal was reached
    :param final_coverage: coverage fraction at the end of the run
    :param wall_seconds: wall-clock duration of the run (building, training, metrics)
    :param extras: what the method's runner returned (e.g. timing breakdown)
    :param env_kwargs: ``gym.make`` keyword arguments of the run
    :param method_kwargs: keyword arguments given to the runner
    :param stop_at_goal: whether the run ended at the first step that reached the goal
    """

    method: str
    env_id: str
    seed: int
    total_timesteps: int
    coverage: list[float]
    returns: list[float]
    steps_to_goal: int | None
    solved: bool
    final_coverage: float
    wall_seconds: float
    extras: dict[str, Any] = dataclasses.field(default_factory=dict)
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    method_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    stop_at_goal: bool = False

    @property
    def key(self) -> str:
        """Identity of the run's configuration (see ``run_key``)."""
        return run_key(
            self.method, self.env_id, self.seed, self.total_timesteps, self.env_kwargs, self.method_kwargs, self.stop_at_goal
        )

    def to_json(self) -> str:
        """One JSON line."""
        return json.dumps(dataclasses.asdict(self), default=_json_default)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunResult":
        """
        :param data: a dict as written by ``to_json``
        :return: the result
        """
        names = {field.name for field in dataclasses.fields(cls)}
        return cls(**{name: value for name, value in data.items() if name in names})


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"Not JSON serialisable: {type(value).__name__}")


def run_key(
    method: str,
    env_id: str,
    seed: int,
    total_timesteps: int,
    env_kwargs: dict[str, Any] | None = None,
    method_kwargs: dict[str, Any] | None = None,
    stop_at_goal: bool = False,
) -> str:
    """
    The identity resume uses: a (method, env, seed) triple under one configuration (timesteps and kwargs), so
    that a rerun with other settings is not mistaken for a finished one.

    :param method: method name
    :param env_id: env id
    :param seed: seed
    :param total_timesteps: real steps
    :param env_kwargs: ``gym.make`` keyword arguments
    :param method_kwargs: runner keyword arguments
    :param stop_at_goal: whether runs end at the goal
    :return: a canonical JSON string
    """
    config = [method, env_id, int(seed), int(total_timesteps), env_kwargs or {}, method_kwargs or {}, bool(stop_at_goal)]
    return json.dumps(config, sort_keys=True, default=_json_default)


def run_id(key: str) -> str:
    """
    A short, file-name-safe form of a run's identity, for the names of the files the run writes: runs that
    differ only in their settings get different files (issue 11).

    :param key: a ``run_key``
    :return: the first 10 hex digits of the key's SHA-256
    """
    return hashlib.sha256(key.encode()).hexdigest()[:10]


def get_runner(method: str) -> Runner:
    """
    Import a method's runner.

    :param method: a key of ``METHODS``
    :return: the runner function
    """
    if method not in METHODS:
        raise ValueError(f"Unknown method {method!r}, expected one of {sorted(METHODS)}")
    module_name, function_name = METHODS[method].split(":")
    return getattr(importlib.import_module(module_name), function_name)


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


def train_random(
    env_id: str,
    seed: int,
    total_timesteps: int,
    callback: BaseCallback,
    env_kwargs: dict[str, Any],
    n_envs: int = 1,
) -> dict[str, Any]:
    """
    The Random baseline's runner (see the module docstring for the protocol).

    :param env_id: env id
    :param seed: seed of the envs and the action generator
    :param total_timesteps: real steps
    :param callback: the metrics callback
    :param env_kwargs: ``gym.make`` keyword arguments
    :param n_envs: number of parallel envs
    :return: no extras (``{}``)
    """
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    try:
        RandomAgent(env, seed=seed).learn(total_timesteps, callback=callback, log_interval=None)
    finally:
        env.close()
    return {}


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

    :param method: a key of ``METHODS``
    :param env_id: a registered env id
    :param seed: the run's seed
    :param total_timesteps: real steps; ``None`` gives the env's time limit T (one episode, as in the paper)
    :param env_kwargs: ``gym.make`` keyword arguments
    :param stop_at_goal: end the run at the first step that reaches the goal (else the envs reset and the run
        goes on to ``total_timesteps``); the curves then stop there
    :param method_kwargs: passed to the method's runner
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
    )


def _mc_error(values: np.ndarray) -> float:
    # 90% Monte Carlo standard error, 1.645 * s / sqrt(n) with the sample standard deviation
    if len(values) < 2:
        return 0.0
    return 1.645 * float(np.std(values, ddof=1)) / math.sqrt(len(values))


def _format(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def summarize(results: Iterable[RunResult]) -> str:
    """
    A Markdown table with one row per (env, method).

    Columns: seeds; seeds that reached the goal; median and mean steps to goal over the solved seeds; median
    final coverage; mean final coverage +- its 90% Monte Carlo standard error (1.645 std / sqrt(n), sample
    std); mean wall seconds per run; and the mean of every numeric extra the runners returned.

    :param results: run results
    :return: the table
    """
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for result in results:
        groups.setdefault((result.env_id, result.method), []).append(result)
    extra_names = sorted(
        {name for runs in groups.values() for run in runs for name, value in run.extras.items() if _is_number(value)}
    )
    header = [
        "env",
        "method",
        "seeds",
        "solved",
        "median steps to goal",
        "mean steps to goal",
        "median final coverage",
        "mean final coverage (90% MC s.e.)",
        "mean s / run",
        *extra_names,
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (env_id, method), runs in sorted(groups.items()):
        steps = np.array([run.steps_to_goal for run in runs if run.solved], dtype=float)
        coverage = np.array([run.final_coverage for run in runs])
        row = [
            env_id,
            method,
            str(len(runs)),
            f"{len(steps)}/{len(runs)}",
            _format(float(np.median(steps)) if len(steps) else None, 4),
            _format(float(np.mean(steps)) if len(steps) else None, 4),
            f"{np.median(coverage):.3f}",
            f"{np.mean(coverage):.3f} +- " + (f"{_mc_error(coverage):.3f}" if len(coverage) > 1 else "n/a"),
            f"{np.mean([run.wall_seconds for run in runs]):.3g}",
        ]
        for name in extra_names:
            values = [float(run.extras[name]) for run in runs if _is_number(run.extras.get(name))]
            row.append(_format(float(np.mean(values)) if values else None))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.number)) and not isinstance(value, bool)


def load_results(path: str | os.PathLike) -> list[RunResult]:
    """
    Read a JSON-lines results file (missing file: no results; a truncated last line is skipped).

    :param path: the file
    :return: the results in file order
    """
    path = Path(path)
    if not path.exists():
        return []
    results = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            results.append(RunResult.from_dict(json.loads(line)))
        except (json.JSONDecodeError, TypeError):
            print(f"Skipping an unreadable line in {path}", file=sys.stderr)
    return results


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point (see the module docstring).

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    # The suite runs the grid (process pool, resume, curves, plots); this command adds the timing table.
    from sb3_bae.experiments.suite import add_grid_arguments, grid_seeds, run_suite

    parser = argparse.ArgumentParser(description="Run exploration experiments and print the summary table.")
    add_grid_arguments(parser)
    parser.add_argument("--out", default="results/exploration", help="suite folder: runs.jsonl, curves, plots (resumed)")
    parser.add_argument("--stop-at-goal", action="store_true", help="end each run at its first step that reaches the goal")
    args = parser.parse_args(argv)
    results = run_suite(
        args.methods,
        args.envs,
        grid_seeds(parser, args),
        out=args.out,
        total_timesteps=args.timesteps,
        n_jobs=args.n_jobs,
        env_kwargs=args.env_kwargs,
        method_kwargs=args.method_kwargs,
        stop_at_goal=args.stop_at_goal,
        tensorboard_log=None,
    )
    print(summarize(results))


if __name__ == "__main__":
    main()
