"""
Experiment suites: methods x envs x seeds in parallel processes, on top of ``runner.run_single``.

Each run follows the paper's protocol by default: one episode of the env's time limit T, ending at the first
step that reaches the goal (``--no-stop-at-goal`` runs on to T). A suite folder ``--out`` holds::

    runs.jsonl                             one RunResult per finished run (the format of results.load_results)
    curves/<env>/<method>_<seed>_<id>.csv  per-step curves: step, coverage, return, solved, steps_to_goal
    results.md, <env>.png                  the table and the plots (``aggregate.py``; ``--report-dir`` moves them)
    runs/<env>/<method>_<seed>_<id>/ ...   TensorBoard dashboards (``tensorboard.py``; ``--tensorboard-log`` moves them)

``<id>`` is the run's identity (``results.run_id`` of its ``run_key``: method, env, seed, timesteps, kwargs,
stop at goal), so runs with other settings write other files. A run is finished once its line is in
``runs.jsonl``: the line is appended last, in one write, after the run's CSV and TensorBoard run. Rerunning the
same command after an interruption skips the finished runs and does the others; it first cuts away a last line
that a kill left half-written, and rewrites from its line any file of a finished run that is missing or does not
agree with it (the line holds the whole run). When the driver dies, even by SIGKILL, its worker processes exit
within a second or so.

Local (the default backend, one torch thread per process)::

    python -m sb3_bae.experiments.suite --methods random ppo_entropy bae_svgp --envs sb3_bae/Unichain-v0 \\
        --seeds 20 --n-jobs 2 --out results/unichain

On a cluster with Ray (optional: ``pip install sb3-bae[cluster]``; each run is a one-CPU Ray task, results come
back to the driver, which writes every file; every node needs sb3-bae installed)::

    ray start --head                  # on the head node; `ray start --address=<head>:6379` on the others
    python -m sb3_bae.experiments.suite ... --backend ray --ray-address auto --out results/unichain

(also installed as the console script ``sb3-bae-suite``; ``python -m sb3_bae.experiments.exploration`` is an alias).
"""

import argparse
import csv
import dataclasses
import fnmatch
import json
import os
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from sb3_bae.experiments.aggregate import aggregate, env_slug, markdown_table
from sb3_bae.experiments.methods import METHODS, get_method
from sb3_bae.experiments.results import RunResult, load_results, run_id, run_key
from sb3_bae.experiments.runner import default_timesteps, run_single
from sb3_bae.experiments.settings import merge_kwargs
from sb3_bae.experiments.tensorboard import METRICS, RUN_TAGS, read_run, run_dir, write_dashboards, write_run
from sb3_bae.metrics import make_coverage_tracker

__all__ = [
    "BACKENDS",
    "CURVE_COLUMNS",
    "Job",
    "add_grid_arguments",
    "curve_path",
    "grid_seeds",
    "kwargs_for_method",
    "main",
    "plan_jobs",
    "read_curves",
    "repair_results_file",
    "run_files_agree",
    "run_suite",
    "write_curves",
]

BACKENDS = ("local", "ray")
CURVE_COLUMNS = ("step", "coverage", "return", "solved", "steps_to_goal")
RUNS_FILE = "runs.jsonl"
# How often a pool worker checks that the driver is still alive
PARENT_POLL_SECONDS = 0.5


@dataclasses.dataclass(frozen=True)
class Job:
    """
    One run to do.

    :param method: a key of ``methods.METHODS``
    :param env_id: env id
    :param seed: seed
    :param total_timesteps: real steps
    :param env_kwargs: ``gym.make`` keyword arguments
    :param method_kwargs: runner keyword arguments
    :param stop_at_goal: end the run at the goal
    """

    method: str
    env_id: str
    seed: int
    total_timesteps: int
    env_kwargs: dict[str, Any]
    method_kwargs: dict[str, Any]
    stop_at_goal: bool

    @property
    def key(self) -> str:
        """The run's identity, as ``RunResult.key``."""
        return run_key(
            self.method, self.env_id, self.seed, self.total_timesteps, self.env_kwargs, self.method_kwargs, self.stop_at_goal
        )

    @property
    def run_id(self) -> str:
        """The short identity in the names of the run's files (``results.run_id`` of ``key``)."""
        return run_id(self.key)


def kwargs_for_method(method: str, method_kwargs: dict[str, dict[str, Any]] | None) -> dict[str, Any]:
    """
    The runner keyword arguments of one method.

    :param method: method name
    :param method_kwargs: ``{pattern: kwargs}``, patterns being method names or shell-style wildcards
        (``"bae_*"``); every matching entry applies, in order, later ones winning (``dynamics_kwargs`` and
        ``policy_kwargs`` key by key, as ``settings.merge_kwargs`` merges them)
    :return: the merged keyword arguments
    """
    merged: dict[str, Any] = {}
    for pattern, kwargs in (method_kwargs or {}).items():
        if not isinstance(kwargs, dict):
            raise ValueError(f"method_kwargs[{pattern!r}] must be a dict of runner kwargs, got {kwargs!r}")
        if fnmatch.fnmatchcase(method, pattern):
            merged = merge_kwargs(merged, kwargs)
    return merged


def plan_jobs(
    methods: Sequence[str],
    env_ids: Sequence[str],
    seeds: Sequence[int],
    total_timesteps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    method_kwargs: dict[str, dict[str, Any]] | None = None,
    stop_at_goal: bool = True,
) -> list[Job]:
    """
    Every (env, method, seed) of a suite.

    :param methods: method names
    :param env_ids: env ids
    :param seeds: seeds
    :param total_timesteps: real steps per run, ``None`` for each env's T
    :param env_kwargs: ``gym.make`` keyword arguments of every env
    :param method_kwargs: ``{method name or pattern: runner kwargs}`` (see ``kwargs_for_method``)
    :param stop_at_goal: end every run at the goal (the paper's protocol)
    :return: the jobs, env by env, method by method, seed by seed
    """
    for method in methods:
        get_method(method).load_runner()  # fail fast on an unknown or unavailable method
    # A pattern that matches no method (a typo) would run the defaults and store them as the default runs
    unmatched = [pattern for pattern in method_kwargs or {} if not any(fnmatch.fnmatchcase(m, pattern) for m in methods)]
    if unmatched:
        raise ValueError(f"method_kwargs patterns {unmatched} match none of the suite's methods {list(methods)}")
    env_kwargs = dict(env_kwargs or {})
    jobs = []
    for env_id in env_ids:
        steps = int(total_timesteps) if total_timesteps is not None else default_timesteps(env_id, env_kwargs)
        for method in methods:
            kwargs = kwargs_for_method(method, method_kwargs)
            jobs.extend(Job(method, env_id, int(seed), steps, env_kwargs, kwargs, bool(stop_at_goal)) for seed in seeds)
    return jobs


def curve_path(out: str | os.PathLike, run: Job | RunResult) -> Path:
    """
    :param out: suite folder
    :param run: a job or its result (the same path for both)
    :return: ``<out>/curves/<env>/<method>_<seed>_<id>.csv``, ``<id>`` the run's ``run_id``
    """
    return Path(out) / "curves" / env_slug(run.env_id) / f"{run.method}_{run.seed}_{run_id(run.key)}.csv"


def _tensorboard_dir(root: str | os.PathLike, run: Job | RunResult) -> Path:
    return run_dir(root, run.env_id, run.method, run.seed, run_id(run.key))


def write_curves(path: str | os.PathLike, result: RunResult) -> Path:
    """
    Write a run's per-step curves as CSV (atomically: a temporary file renamed).

    Columns: ``step`` (real step, from 1), ``coverage``, ``return`` (cumulative extrinsic), ``solved`` (1 from the
    step that reached the goal on), ``steps_to_goal`` (the run's, empty if never reached).

    :param path: the CSV file
    :param result: the run
    :return: the path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    goal = result.steps_to_goal if result.solved else None
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(CURVE_COLUMNS)
        for step, (coverage, ret) in enumerate(zip(result.coverage, result.returns), start=1):
            solved = int(goal is not None and step >= goal)
            writer.writerow([step, repr(float(coverage)), repr(float(ret)), solved, "" if goal is None else goal])
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)
    return path


def read_curves(path: str | os.PathLike) -> dict[str, list[float]]:
    """
    :param path: a CSV written by ``write_curves``
    :return: column -> values (``steps_to_goal`` entries are ``None`` when the run never reached the goal)
    """
    columns: dict[str, list[Any]] = {name: [] for name in CURVE_COLUMNS}
    with open(path, newline="") as file:
        for row in csv.DictReader(file):
            for name in CURVE_COLUMNS:
                value = row[name]
                columns[name].append(None if value == "" else (int(value) if name in ("step", "solved") else float(value)))
    return columns


def _parse_line(line: bytes) -> RunResult | None:
    try:
        return RunResult.from_dict(json.loads(line))
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError, AttributeError):
        return None


def repair_results_file(path: str | os.PathLike) -> int:
    """
    Cut away a last line of a results file that a kill left half-written (with a warning), so that the next
    appended line starts a line of its own. A complete last line that only lacks its newline gets one.

    :param path: a JSON-lines results file (a missing one is left missing)
    :return: the number of bytes cut away
    """
    path = Path(path)
    if not path.exists():
        return 0
    with open(path, "rb+") as file:
        data = file.read()
        body = data[:-1] if data.endswith(b"\n") else data
        start = body.rfind(b"\n") + 1
        last = body[start:]
        if not last.strip() or _parse_line(last) is not None:
            if data and not data.endswith(b"\n"):
                file.write(b"\n")
                file.flush()
                os.fsync(file.fileno())
            return 0
        file.truncate(start)
        file.flush()
        os.fsync(file.fileno())
    warnings.warn(
        f"Removed a half-written last line of {path} ({len(data) - start} bytes, the run is redone): {last[:80]!r}...",
        stacklevel=2,
    )
    return len(data) - start


def _append_line(path: Path, line: str) -> None:
    # One write of the whole line, then fsync: a kill leaves the line whole or a torn tail that
    # repair_results_file cuts away; the file is only ever appended to by the suite's driver
    path.parent.mkdir(parents=True, exist_ok=True)
    data = line.encode() + b"\n"
    fd = os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        size = os.fstat(fd).st_size
        if size > 0 and os.pread(fd, 1, size - 1) != b"\n":
            data = b"\n" + data
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def _curves_agree(path: Path, result: RunResult) -> bool:
    try:
        curves = read_curves(path)
    except (OSError, ValueError, KeyError, TypeError, csv.Error):
        return False
    points = list(zip(result.coverage, result.returns))
    goal = result.steps_to_goal if result.solved else None
    return (
        curves["step"] == list(range(1, len(points) + 1))
        and list(zip(curves["coverage"], curves["return"])) == [(float(c), float(r)) for c, r in points]
        and all(value == goal for value in curves["steps_to_goal"])
    )


def _tensorboard_agrees(directory: Path, result: RunResult) -> bool:
    if not directory.is_dir():
        return False
    try:
        scalars = read_run(directory)
    except Exception:  # a damaged event file, whatever TensorBoard's reader raises: the run is rewritten
        return False
    for metric, attribute in METRICS.items():
        values = getattr(result, attribute)
        points = scalars.get(RUN_TAGS[metric], [])
        # Event files hold float32; a second event file (a stale writer) would repeat the steps
        if [step for step, _ in points] != list(range(1, len(values) + 1)):
            return False
        if [value for _, value in points] != [float(np.float32(value)) for value in values]:
            return False
    return True


def run_files_agree(out: str | os.PathLike, result: RunResult, tensorboard_log: str | os.PathLike | None) -> bool:
    """
    Whether a finished run's files exist and hold what its line in ``runs.jsonl`` holds.

    :param out: suite folder
    :param result: the run, as read from ``runs.jsonl``
    :param tensorboard_log: TensorBoard root, ``None`` for no dashboards
    :return: the CSV (and the TensorBoard run) agree with ``result``
    """
    if not _curves_agree(curve_path(out, result), result):
        return False
    return tensorboard_log is None or _tensorboard_agrees(_tensorboard_dir(tensorboard_log, result), result)


def _write_run_files(out: Path, tb_root: Path | None, result: RunResult) -> None:
    write_curves(curve_path(out, result), result)
    if tb_root is not None:
        write_run(tb_root, result, keyed=True)


def _execute(job: Job) -> tuple[Job, RunResult | None, str | None]:
    # One torch thread per run: the runs of a suite share the machine's cores
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch as th

    th.set_num_threads(1)
    try:
        result = run_single(
            job.method, job.env_id, job.seed, job.total_timesteps, job.env_kwargs, job.stop_at_goal, **job.method_kwargs
        )
    except Exception:
        return job, None, traceback.format_exc()
    return job, result, None


def _exit_with_parent(parent_pid: int) -> None:
    # Reparented (to init or a subreaper): the driver is gone, whatever killed it
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_SECONDS)
    os._exit(1)


def _init_worker(parent_pid: int) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    # A driver killed by SIGKILL cannot stop its pool, whose workers would wait on the task pipe forever (issue 11)
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), name="suite-watchdog", daemon=True).start()


def _local_results(jobs: Sequence[Job], n_jobs: int) -> Iterator[tuple[Job, RunResult | None, str | None]]:
    if n_jobs <= 1:
        for job in jobs:
            yield _execute(job)
        return
    context = get_context("spawn")
    with ProcessPoolExecutor(n_jobs, mp_context=context, initializer=_init_worker, initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(_execute, job) for job in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _ray_results(jobs: Sequence[Job], address: str | None) -> Iterator[tuple[Job, RunResult | None, str | None]]:
    try:
        import ray
    except ImportError as error:
        raise ImportError("--backend ray needs Ray, an optional extra: pip install 'sb3-bae[cluster]'") from error
    if not ray.is_initialized():
        ray.init(address=address, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    remote = ray.remote(num_cpus=1)(_execute)
    pending = [remote.remote(job) for job in jobs]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    except BaseException:
        for ref in pending:
            ray.cancel(ref)
        raise


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="suite", unit="run", disable=not enabled, dynamic_ncols=True)


def run_suite(
    methods: Sequence[str],
    env_ids: Sequence[str],
    seeds: Sequence[int],
    out: str | os.PathLike,
    total_timesteps: int | None = None,
    n_jobs: int = 1,
    backend: str = "local",
    env_kwargs: dict[str, Any] | None = None,
    method_kwargs: dict[str, dict[str, Any]] | None = None,
    stop_at_goal: bool = True,
    tensorboard_log: str | os.PathLike | None = "",
    report_dir: str | os.PathLike | None = None,
    ray_address: str | None = None,
    progress: bool = True,
) -> list[RunResult]:
    """
    Run every (env, method, seed) not yet finished in ``out``, then aggregate all of them.

    :param methods: method names (keys of ``methods.METHODS``)
    :param env_ids: env ids
    :param seeds: seeds
    :param out: suite folder (see the module docstring)
    :param total_timesteps: real steps per run, ``None`` for each env's T
    :param n_jobs: parallel processes of the local backend (1 runs in this process)
    :param backend: ``"local"`` (processes on this machine) or ``"ray"`` (needs the ``cluster`` extra)
    :param env_kwargs: ``gym.make`` keyword arguments of every env
    :param method_kwargs: ``{method name or pattern: runner kwargs}`` (see ``kwargs_for_method``)
    :param stop_at_goal: end every run at its first step that reaches the goal (the paper's protocol)
    :param tensorboard_log: TensorBoard root; ``""`` for ``<out>/runs``, ``None`` for no dashboards
    :param report_dir: folder of the table and plots, ``None`` for ``out``
    :param ray_address: Ray cluster address (``"auto"``, ``"ray://host:10001"``), ``None`` for Ray's default
    :param progress: show a progress bar
    :return: the results of the requested runs (finished before and now), in job order
    """
    if backend not in BACKENDS:
        raise ValueError(f"Unknown backend {backend!r}, expected one of {BACKENDS}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tb_root = None if tensorboard_log is None else Path(tensorboard_log or out / "runs")
    jobs = plan_jobs(methods, env_ids, seeds, total_timesteps, env_kwargs, method_kwargs, stop_at_goal)
    runs_file = out / RUNS_FILE
    repair_results_file(runs_file)
    done = {result.key: result for result in load_results(runs_file)}

    # A finished run's line holds all of it: files that went missing or were changed are rewritten from it
    restored = 0
    for job in jobs:
        result = done.get(job.key)
        if result is not None and not run_files_agree(out, result, tb_root):
            _write_run_files(out, tb_root, result)
            restored += 1
    if restored:
        print(f"Rewrote the files of {restored} finished run(s) from {runs_file}", file=sys.stderr)

    todo = [job for job in jobs if job.key not in done]
    for env_id in dict.fromkeys(job.env_id for job in todo):
        # Every run measures its env's coverage: an env without a tracker is refused before any run starts.
        make_coverage_tracker(env_id, env_kwargs)
    if len(todo) < len(jobs):
        print(f"Resuming: {len(jobs) - len(todo)} of {len(jobs)} runs already in {runs_file}", file=sys.stderr)
    results = _ray_results(todo, ray_address) if backend == "ray" and todo else _local_results(todo, n_jobs)
    failures = []
    with _progress(len(jobs), len(jobs) - len(todo), progress) as bar:
        for job, result, error in results:
            bar.update(1)
            if result is None:
                failures.append(job)
                bar.write(f"Run {job.method} {job.env_id} seed {job.seed} failed:\n{error}")
                continue
            _write_run_files(out, tb_root, result)
            # Last: the line marks the run as finished
            _append_line(runs_file, result.to_json())
            done[job.key] = result
            goal = f"goal at {result.steps_to_goal}" if result.solved else "no goal"
            bar.set_postfix_str(f"{job.method} seed {job.seed}: coverage {result.final_coverage:.2f}, {goal}")

    finished = [done[job.key] for job in jobs if job.key in done]
    if finished:
        aggregate(finished, report_dir or out)
        if tb_root is not None:
            write_dashboards(tb_root, finished, runs=False)
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed; the others are saved, rerun the command to retry them")
    return finished


def add_grid_arguments(parser: argparse.ArgumentParser) -> None:
    """
    The grid arguments: methods, envs, seeds, parallel processes, timesteps, env and method kwargs.

    :param parser: the command's parser
    """
    parser.add_argument("--methods", nargs="+", required=True, choices=sorted(METHODS), help="methods to run")
    parser.add_argument("--envs", nargs="+", required=True, help="env ids (e.g. sb3_bae/Unichain-v0)")
    parser.add_argument("--seeds", type=int, default=20, help="number of seeds: runs use seeds first..first+N-1")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed")
    parser.add_argument("--n-jobs", type=int, default=1, help="parallel processes of the local backend")
    parser.add_argument("--timesteps", type=int, default=None, help="real steps per run (default: the env's T)")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="gym.make kwargs of every env, as JSON")
    parser.add_argument(
        "--method-kwargs",
        type=json.loads,
        default={},
        help='runner kwargs per method as JSON, keys may be patterns: \'{"bae_*": {"horizon": 20}}\'',
    )


def grid_seeds(parser: argparse.ArgumentParser, args: argparse.Namespace) -> range:
    """The seeds named by ``--first-seed`` and ``--seeds`` (a parser error unless ``--seeds`` is positive)."""
    if args.seeds < 1:
        parser.error("--seeds must be positive")
    return range(args.first_seed, args.first_seed + args.seeds)


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point (see the module docstring).

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    parser = argparse.ArgumentParser(description="Run an exploration suite (methods x envs x seeds) and aggregate it.")
    add_grid_arguments(parser)
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="where the runs go (ray: pip install sb3-bae[cluster])"
    )
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (e.g. auto)")
    parser.add_argument("--out", required=True, help="suite folder (results, curves, default report and dashboards)")
    parser.add_argument("--report-dir", default=None, help="folder of results.md and the plots (default: --out)")
    parser.add_argument("--tensorboard-log", default="", help="TensorBoard root (default: <out>/runs; 'none' for none)")
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument(
        "--stop-at-goal", dest="stop_at_goal", action="store_true", default=True, help="end each run at the goal (default)"
    )
    goal.add_argument("--no-stop-at-goal", dest="stop_at_goal", action="store_false", help="run on to T after the goal")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    results = run_suite(
        args.methods,
        args.envs,
        grid_seeds(parser, args),
        out=args.out,
        total_timesteps=args.timesteps,
        n_jobs=args.n_jobs,
        backend=args.backend,
        env_kwargs=args.env_kwargs,
        method_kwargs=args.method_kwargs,
        stop_at_goal=args.stop_at_goal,
        tensorboard_log=None if args.tensorboard_log.lower() == "none" else args.tensorboard_log,
        report_dir=args.report_dir,
        ray_address=args.ray_address,
        progress=not args.no_progress,
    )
    print(markdown_table(results))


if __name__ == "__main__":
    main()
