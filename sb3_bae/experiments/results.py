"""
Run results and their identity: ``RunResult``, the run key that resume matches on, reading a results file, and
the 90 % Monte Carlo standard error of the paper's tables.

A leaf module: it imports nothing from the rest of the package, so that every other experiment module (the
runner, the suite, the aggregation, the dashboards) can depend on it without a circle.
"""

import dataclasses
import hashlib
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MC_Z", "RunResult", "load_results", "mc_standard_error", "run_id", "run_key", "save_results"]

# The confidence level of the tables: 90 %, two-sided normal quantile
MC_Z = 1.645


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
    differ only in their settings get different files.

    :param key: a ``run_key``
    :return: the first 10 hex digits of the key's SHA-256
    """
    return hashlib.sha256(key.encode()).hexdigest()[:10]


@dataclasses.dataclass
class RunResult:
    """
    One run's metrics.

    :param method: method name (a key of ``sb3_bae.experiments.methods.METHODS``)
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
    :param visits: how often the run observed each cell of its coverage tracker (the reset state and every
        step's state; empty in results written before it was recorded)
    :param platform: where the run was made (``sb3_bae.experiments.provenance.platform_info``: versions, CPU,
        commit; empty in results written before it was recorded). Runs repeat bit for bit only on the same one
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
    visits: list[int] = dataclasses.field(default_factory=list)
    platform: dict[str, Any] = dataclasses.field(default_factory=dict)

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


def load_results(path: str | os.PathLike) -> list[RunResult]:
    """
    Read a JSON-lines results file (missing file: no results; an unreadable line is skipped with a message).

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


def save_results(path: str | os.PathLike, results: Sequence[RunResult]) -> Path:
    """
    Write a JSON-lines results file that ``load_results`` reads, atomically (a temporary file renamed).

    :param path: the file (its folder is made if missing)
    :param results: the results, in the order to write them
    :return: the path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(result.to_json() + "\n" for result in results))
    os.replace(tmp, path)
    return path


def mc_standard_error(values: Sequence[float]) -> float | None:
    """
    The 90 % Monte Carlo standard error of a mean, ``1.645 * sd / sqrt(n)`` with the sample standard deviation.

    :param values: one value per seed
    :return: the half-width, ``None`` for fewer than two values (no sample standard deviation exists)
    """
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        return None
    return MC_Z * float(np.std(values, ddof=1)) / math.sqrt(len(values))
