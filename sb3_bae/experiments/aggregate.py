"""
Aggregation of a suite's runs into the paper's formats: median curves with the 25-75 % band, and a table of
means with their 90 % Monte Carlo standard error (section 5).

Curves of different lengths (a run that ends at the goal stops there) are extended to a common length by
holding their last value: coverage and cumulative return do not change after the run has ended. The table
reports, per (env, method), the values at termination (the last point of each run).

Command line (reads ``<suite>/runs.jsonl``, writes ``results.md`` and one ``<env>.png`` per env)::

    python -m sb3_bae.experiments.aggregate results/unichain --report-dir docs/results
"""

import argparse
import collections
import dataclasses
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from sb3_bae.experiments.methods import method_label
from sb3_bae.experiments.provenance import describe_platform
from sb3_bae.experiments.results import RunResult, load_results, mc_standard_error

__all__ = [
    "CurveBand",
    "EnvSummary",
    "aggregate",
    "curve_band",
    "draw_env",
    "env_slug",
    "file_groups",
    "format_mean_error",
    "group_results",
    "latest_results",
    "main",
    "markdown_report",
    "markdown_table",
    "pad_curve",
    "platform_summary",
    "plot_env",
    "plot_visits",
    "pooled_visits",
    "summarize_group",
    "tv_fractions",
]


def env_slug(env_id: str) -> str:
    """
    :param env_id: a gymnasium env id (``sb3_bae/Unichain-v0``)
    :return: a file-name-safe version (``sb3_bae-Unichain-v0``, as the RL Zoo names its folders)
    """
    return env_id.replace("/", "-")


@dataclasses.dataclass
class CurveBand:
    """
    Per-step statistics over seeds.

    :param steps: real step of each point (1-based)
    :param median: median over seeds
    :param lower: 25th percentile
    :param upper: 75th percentile
    :param n: number of seeds
    """

    steps: np.ndarray
    median: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n: int


def pad_curve(curve: Sequence[float], length: int) -> np.ndarray:
    """
    Extend a curve to ``length`` points by holding its last value (a run that ended keeps its final value).

    :param curve: the values after each real step (at least one)
    :param length: target length (at least ``len(curve)``)
    :return: the padded curve
    """
    values = np.asarray(curve, dtype=float)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError("A curve must be a non-empty 1-D sequence")
    if length < len(values):
        raise ValueError(f"Cannot pad a curve of {len(values)} points to {length}")
    return np.concatenate([values, np.full(length - len(values), values[-1])])


def curve_band(curves: Sequence[Sequence[float]], length: int | None = None) -> CurveBand:
    """
    Median and 25-75 % band over seeds, step by step (linear-interpolation percentiles, numpy's default).

    :param curves: one curve per seed
    :param length: number of points (default: the longest curve); shorter curves hold their last value
    :return: the band
    """
    if len(curves) == 0:
        raise ValueError("No curves to aggregate")
    length = max(len(curve) for curve in curves) if length is None else length
    stacked = np.stack([pad_curve(curve, length) for curve in curves])
    lower, median, upper = np.percentile(stacked, [25.0, 50.0, 75.0], axis=0)
    return CurveBand(np.arange(1, length + 1), median, lower, upper, len(curves))


def format_mean_error(mean: float, error: float | None, spec: str, error_spec: str | None = None) -> str:
    """
    :param mean: a mean
    :param error: its standard error, ``None`` where none exists (one seed)
    :param spec: format spec of the mean (``".3f"``)
    :param error_spec: format spec of the error, ``None`` for ``spec``
    :return: ``"<mean> +- <error>"``, or ``"<mean> +- n/a"`` without an error
    """
    error_text = "n/a" if error is None else format(error, error_spec or spec)
    return f"{format(mean, spec)} +- {error_text}"


@dataclasses.dataclass
class EnvSummary:
    """
    One (env, method) row of the table.

    :param env_id: env id
    :param method: method name
    :param n: number of seeds
    :param coverage_mean: mean final coverage
    :param coverage_error: its 90 % Monte Carlo standard error, ``None`` for one seed
    :param return_mean: mean final cumulative extrinsic return
    :param return_error: its 90 % Monte Carlo standard error, ``None`` for one seed
    :param n_solved: seeds that reached the goal
    :param median_steps_to_goal: median steps to goal over the solved seeds (``None`` if none)
    :param mean_steps_to_goal: mean steps to goal over the solved seeds (``None`` if none)
    :param steps_error: its 90 % Monte Carlo standard error (``None`` for fewer than two solved seeds)
    :param mean_steps_censored: mean steps to goal over every seed, an unsolved run counted as its T (the
        run's real steps): a figure that does not drop the failures
    :param steps_censored_error: its 90 % Monte Carlo standard error, ``None`` for one seed
    :param mean_seconds: mean wall seconds per run
    :param mean_phase_seconds: mean seconds per run of each phase the runners timed (``time_<phase>`` extras:
        ``fit``, ``imagine``, ``update`` for BAE, ``bonus`` and ``model_fit`` for the bonus wrappers)
    """

    env_id: str
    method: str
    n: int
    coverage_mean: float
    coverage_error: float | None
    return_mean: float
    return_error: float | None
    n_solved: int
    median_steps_to_goal: float | None
    mean_seconds: float
    mean_steps_to_goal: float | None = None
    steps_error: float | None = None
    mean_steps_censored: float = 0.0
    steps_censored_error: float | None = None
    mean_phase_seconds: dict[str, float] = dataclasses.field(default_factory=dict)


def _phase_seconds(runs: Sequence[RunResult]) -> dict[str, float]:
    phases: dict[str, list[float]] = {}
    for run in runs:
        for name, value in run.extras.items():
            if name.startswith("time_") and isinstance(value, (int, float)) and not isinstance(value, bool):
                phases.setdefault(name.removeprefix("time_"), []).append(float(value))
    return {phase: float(np.mean(values)) for phase, values in phases.items()}


def summarize_group(runs: Sequence[RunResult]) -> EnvSummary:
    """
    :param runs: the runs of one (env, method), one per seed
    :return: the row
    """
    if not runs:
        raise ValueError("No runs to summarize")
    coverage = [run.coverage[-1] if run.coverage else run.final_coverage for run in runs]
    returns = [run.returns[-1] if run.returns else 0.0 for run in runs]
    steps = [run.steps_to_goal for run in runs if run.solved and run.steps_to_goal is not None]
    censored = [run.steps_to_goal if run.solved and run.steps_to_goal is not None else run.total_timesteps for run in runs]
    return EnvSummary(
        env_id=runs[0].env_id,
        method=runs[0].method,
        n=len(runs),
        coverage_mean=float(np.mean(coverage)),
        coverage_error=mc_standard_error(coverage),
        return_mean=float(np.mean(returns)),
        return_error=mc_standard_error(returns),
        n_solved=len(steps),
        median_steps_to_goal=float(np.median(steps)) if steps else None,
        mean_seconds=float(np.mean([run.wall_seconds for run in runs])),
        mean_phase_seconds=_phase_seconds(runs),
        mean_steps_to_goal=float(np.mean(steps)) if steps else None,
        steps_error=mc_standard_error(steps),
        mean_steps_censored=float(np.mean(censored)),
        steps_censored_error=mc_standard_error(censored),
    )


def group_results(results: Iterable[RunResult]) -> dict[str, dict[str, list[RunResult]]]:
    """
    :param results: runs
    :return: env id -> method -> runs sorted by seed (envs and methods in first-seen order)
    """
    groups: dict[str, dict[str, list[RunResult]]] = {}
    for result in results:
        groups.setdefault(result.env_id, {}).setdefault(result.method, []).append(result)
    for methods in groups.values():
        for runs in methods.values():
            runs.sort(key=lambda run: run.seed)
    return groups


def latest_results(results: Iterable[RunResult]) -> list[RunResult]:
    """
    Keep one run per (env, method, seed): the last one (a results file may hold reruns with other settings).

    :param results: runs in file order
    :return: the kept runs, in first-seen order
    """
    latest: dict[tuple[str, str, int], RunResult] = {}
    for result in results:
        latest[(result.env_id, result.method, result.seed)] = result
    return list(latest.values())


def file_groups(paths: Iterable[str | os.PathLike]) -> Iterator[tuple[Path, str, str, list[RunResult]]]:
    """
    The runs of several results files, one group per file, env and method (the last run of each seed), for tables
    that set files side by side (``docs/results/screen_table.py``).

    :param paths: ``runs.jsonl`` files
    :return: ``(path, env id, method, runs sorted by seed)`` in file order, then first-seen order
    """
    for path in map(Path, paths):
        for env_id, methods in group_results(latest_results(load_results(path))).items():
            for method, runs in methods.items():
                yield path, env_id, method, runs


def markdown_table(results: Iterable[RunResult]) -> str:
    """
    The paper's table: per (env, method), mean +- 90 % MC standard error at termination of the coverage and the
    cumulative extrinsic return (``n/a`` for a single seed, which has no standard error), seeds solved, the
    median and the mean +- s.e. of the steps to goal over the solved seeds, the mean +- s.e. of the steps to goal
    with an unsolved run counted as its T (the paper's Table 1 gives a mean and its s.e.; it does not say how
    it counts failures), the mean seconds per run and, where the runners timed them, the mean seconds per run
    of each phase (BAE: fit / imagine / update).

    :param results: runs
    :return: a Markdown table
    """
    header = [
        "env",
        "method",
        "seeds",
        "final coverage (mean +- 90% MC s.e.)",
        "final return (mean +- 90% MC s.e.)",
        "solved",
        "median steps to goal",
        "mean steps to goal (+- 90% MC s.e.)",
        "mean steps, unsolved as T (+- 90% MC s.e.)",
        "s / run",
        "of which (s / run)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env_id, methods in group_results(results).items():
        for method, runs in methods.items():
            row = summarize_group(runs)
            steps = "-" if row.median_steps_to_goal is None else f"{row.median_steps_to_goal:g}"
            mean_steps = (
                "-" if row.mean_steps_to_goal is None else format_mean_error(row.mean_steps_to_goal, row.steps_error, ".0f")
            )
            cells = [
                env_id,
                method_label(method),
                str(row.n),
                format_mean_error(row.coverage_mean, row.coverage_error, ".3f"),
                format_mean_error(row.return_mean, row.return_error, ".3g", ".2g"),
                f"{row.n_solved}/{row.n}",
                steps,
                mean_steps,
                format_mean_error(row.mean_steps_censored, row.steps_censored_error, ".0f"),
                f"{row.mean_seconds:.3g}",
                ", ".join(f"{phase} {seconds:.3g}" for phase, seconds in row.mean_phase_seconds.items()) or "-",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def draw_env(env_id: str, methods: dict[str, list[RunResult]]) -> "object":
    """
    One figure for an env: coverage and cumulative return against real steps, the median of each method with
    its 25-75 % band.

    :param env_id: env id (the title)
    :param methods: method -> runs
    :return: the matplotlib figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for method, runs in methods.items():
        length = max(run.total_timesteps for run in runs)
        for ax, attribute in zip(axes, ("coverage", "returns")):
            band = curve_band([getattr(run, attribute) for run in runs], length)
            (line,) = ax.plot(band.steps, band.median, label=f"{method_label(method)} (n={band.n})")
            ax.fill_between(band.steps, band.lower, band.upper, color=line.get_color(), alpha=0.2, linewidth=0)
    axes[0].set(xlabel="real steps", ylabel="coverage (fraction of states visited)", ylim=(0, 1.02))
    axes[1].set(xlabel="real steps", ylabel="cumulative extrinsic return")
    axes[0].legend(fontsize="small")
    fig.suptitle(f"{env_id}: median and 25-75% band over seeds")
    return fig


def _save(fig: "object", path: str | os.PathLike) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    return path


def plot_env(env_id: str, methods: dict[str, list[RunResult]], path: str | os.PathLike) -> Path:
    """
    ``draw_env``'s figure as a PNG.

    :param env_id: env id (the title)
    :param methods: method -> runs
    :param path: PNG file to write
    :return: the path
    """
    return _save(draw_env(env_id, methods), path)


def pooled_visits(runs: Sequence[RunResult]) -> np.ndarray | None:
    """
    :param runs: runs of one (env, method)
    :return: the visit counts summed over the runs, ``None`` if a run has none recorded
    """
    if not runs or any(not run.visits for run in runs):
        return None
    return np.sum([np.asarray(run.visits) for run in runs], axis=0)


def plot_visits(env_id: str, methods: dict[str, list[RunResult]], path: str | os.PathLike) -> Path | None:
    """
    The visitation maps of an env: per method, the fraction of all its runs' steps spent in each cell of the
    env's coverage tracker (seeds pooled), side by side.

    :param env_id: env id (the title)
    :param methods: method -> runs
    :param path: PNG file to write
    :return: the path, ``None`` (nothing written) when no method has recorded visits
    """
    from sb3_bae.metrics import draw_visitation, make_coverage_tracker

    visits = {method_label(method): pooled_visits(runs) for method, runs in methods.items()}
    visits = {label: counts for label, counts in visits.items() if counts is not None}
    if not visits:
        return None
    first_runs = next(iter(methods.values()))
    tracker = make_coverage_tracker(env_id, first_runs[0].env_kwargs)
    return _save(draw_visitation(tracker, visits, f"{env_id}: where the steps went (seeds pooled)"), path)


def tv_fractions(results: Iterable[RunResult]) -> dict[tuple[str, str], float]:
    """
    For envs with a noisy TV (a ``tv_state`` among their ``gym.make`` kwargs): the fraction of each method's
    steps spent in the TV's state (seeds pooled).

    :param results: runs
    :return: ``(env id, method) -> fraction``
    """
    import gymnasium as gym

    fractions = {}
    for env_id, methods in group_results(results).items():
        for method, runs in methods.items():
            kwargs = {**gym.spec(env_id).kwargs, **runs[0].env_kwargs}
            visits = pooled_visits(runs)
            if kwargs.get("tv_state") is not None and visits is not None:
                fractions[(env_id, method)] = float(visits[int(kwargs["tv_state"])] / visits.sum())
    return fractions


def platform_summary(results: Iterable[RunResult]) -> str:
    """
    Where the runs were made, for the report: each platform with its number of runs (those written before it was
    recorded counted apart). Runs repeat bit for bit only on their own platform.

    :param results: runs
    :return: Markdown (empty without runs)
    """
    counts = collections.Counter(describe_platform(r.platform) if r.platform else None for r in results)
    if not counts:
        return ""
    parts = [
        f"{where or 'not recorded (made before runs recorded it)'}: {count} run{'s' if count > 1 else ''}"
        for where, count in counts.most_common()
    ]
    return "\nWhere the runs were made: " + "; ".join(parts) + ".\n"


def markdown_report(results: Iterable[RunResult]) -> str:
    """
    The page ``results.md``: a title naming the envs, the table (``markdown_table``), each env's plot and where
    the runs were made (``platform_summary``).

    :param results: runs
    :return: Markdown
    """
    results = list(results)
    groups = group_results(results)
    plots = ""
    for env_id, methods in groups.items():
        plots += f"\n![{env_id}]({env_slug(env_id)}.png)\n"
        if any(pooled_visits(runs) is not None for runs in methods.values()):
            plots += f"\n![{env_id}: visits]({env_slug(env_id)}_visits.png)\n"
    tv = tv_fractions(results)
    if tv:
        lines = ["| env | method | fraction of steps in the TV state |", "|---|---|---|"]
        lines += [f"| {env_id} | {method_label(method)} | {fraction:.3f} |" for (env_id, method), fraction in tv.items()]
        plots += "\n" + "\n".join(lines) + "\n"
    return f"# Results: {', '.join(groups)}\n\n{markdown_table(results)}{plots}{platform_summary(results)}"


def aggregate(results: Iterable[RunResult], report_dir: str | os.PathLike) -> list[Path]:
    """
    Write ``results.md`` (``markdown_report``: the table and links to the plots) and one ``<env>.png`` per env.

    :param results: runs
    :param report_dir: output folder
    :return: the written paths
    """
    results = list(results)
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    table = report_dir / "results.md"
    table.write_text(markdown_report(results))
    paths = [table]
    for env_id, methods in group_results(results).items():
        paths.append(plot_env(env_id, methods, report_dir / f"{env_slug(env_id)}.png"))
        visits = plot_visits(env_id, methods, report_dir / f"{env_slug(env_id)}_visits.png")
        if visits is not None:
            paths.append(visits)
    return paths


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point (see the module docstring).

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    parser = argparse.ArgumentParser(description="Aggregate a suite's runs into a Markdown table and plots.")
    parser.add_argument("suite", help="suite folder (holding runs.jsonl) or a JSON-lines results file")
    parser.add_argument("--report-dir", default=None, help="output folder (default: the suite folder)")
    args = parser.parse_args(argv)
    source = Path(args.suite)
    runs_file = source / "runs.jsonl" if source.is_dir() else source
    every_run = load_results(runs_file)
    results = latest_results(every_run)
    if not results:
        parser.error(f"No runs in {runs_file}")
    kept = {result.key for result in results}
    others = {result.key for result in every_run} - kept
    if others:
        print(
            f"{len(others)} run(s) of {runs_file} with other settings for the same env, method and seed are left out "
            "(the last line of each wins)",
            file=sys.stderr,
        )
    report_dir = args.report_dir or (source if source.is_dir() else source.parent)
    for path in aggregate(results, report_dir):
        print(f"Wrote {path}")
    print(markdown_table(results))


if __name__ == "__main__":
    main()
