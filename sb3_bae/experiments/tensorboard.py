"""
TensorBoard comparison dashboards of a suite.

Layout under the TensorBoard root (``tensorboard --logdir runs/``)::

    runs/<env>/<method>_<seed>/      one run per method and seed: exploration/coverage,
                                     exploration/cumulative_return, exploration/solved, exploration/steps_to_goal
                                     (the suite's are ``<method>_<seed>_<run id>/``: one per run identity)
    runs/<env>/<method>_aggregate/   over seeds: <env>/coverage/{median,q25,q75}, <env>/return/{median,q25,q75}
    runs/<env>/layout/               the custom-scalars layout of the env (see ``dashboard_layout``)

``<env>`` is the env id with ``/`` replaced by ``-``. The per-seed tags are those ``CoverageCallback`` logs
through SB3, so Zoo runs (``sb3_bae.train --tensorboard-log runs/``) line up with suite runs. The aggregate tags
carry the env name, so that the *Scalars* dashboard shows one section per env with one chart per metric and
statistic, every method of the env in it; the *Custom Scalars* dashboard shows, per env, the median of every
method on one chart per metric, and a margin chart per metric with every method's median and 25-75 % band.
"""

import os
import re
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.custom_scalar import layout_pb2
from torch.utils.tensorboard import SummaryWriter

from sb3_bae.experiments.aggregate import curve_band, env_slug, group_results
from sb3_bae.experiments.results import RunResult, run_id

__all__ = [
    "LAYOUT_TAG",
    "METRICS",
    "RUN_TAGS",
    "STATS",
    "aggregate_dir",
    "aggregate_tag",
    "dashboard_layout",
    "read_layout",
    "read_run",
    "run_dir",
    "write_aggregate",
    "write_dashboards",
    "write_layout",
    "write_run",
]

# Metric -> RunResult attribute; per-seed tag of each metric
METRICS: dict[str, str] = {"coverage": "coverage", "return": "returns"}
RUN_TAGS: dict[str, str] = {"coverage": "exploration/coverage", "return": "exploration/cumulative_return"}
STATS: tuple[str, ...] = ("median", "q25", "q75")
LAYOUT_TAG = "custom_scalars__config__"


def run_dir(root: str | os.PathLike, env_id: str, method: str, seed: int, identity: str | None = None) -> Path:
    """
    :param root: TensorBoard root
    :param env_id: env id
    :param method: method name
    :param seed: seed
    :param identity: the run's ``run_id``, ``None`` for none
    :return: ``<root>/<env>/<method>_<seed>``, or ``<root>/<env>/<method>_<seed>_<identity>``
    """
    name = f"{method}_{seed}" if identity is None else f"{method}_{seed}_{identity}"
    return Path(root) / env_slug(env_id) / name


def aggregate_dir(root: str | os.PathLike, env_id: str, method: str) -> Path:
    """
    :param root: TensorBoard root
    :param env_id: env id
    :param method: method name
    :return: ``<root>/<env>/<method>_aggregate``
    """
    return Path(root) / env_slug(env_id) / f"{method}_aggregate"


def aggregate_tag(env_id: str, metric: str, stat: str) -> str:
    """
    :param env_id: env id
    :param metric: a key of ``METRICS``
    :param stat: one of ``STATS``
    :return: ``<env>/<metric>/<stat>``
    """
    return f"{env_slug(env_id)}/{metric}/{stat}"


def _fresh_writer(directory: Path) -> SummaryWriter:
    # Rewriting a run replaces it: old event files would duplicate every point
    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    return SummaryWriter(log_dir=str(directory))


def write_run(root: str | os.PathLike, result: RunResult, keyed: bool = False) -> Path:
    """
    Write one run's curves (the x axis is the real step, from 1), replacing the folder whole: the events go to a
    temporary folder, renamed once complete.

    :param root: TensorBoard root
    :param result: the run
    :param keyed: name the folder after the run's identity too (``run_dir``'s ``identity``), as the suite does
    :return: the run's folder
    """
    directory = run_dir(root, result.env_id, result.method, result.seed, run_id(result.key) if keyed else None)
    partial = directory.with_name(f".{directory.name}.partial")
    writer = _fresh_writer(partial)
    try:
        for metric, attribute in METRICS.items():
            for step, value in enumerate(getattr(result, attribute), start=1):
                writer.add_scalar(RUN_TAGS[metric], value, step)
        goal = result.steps_to_goal if result.solved else None
        for step in range(1, len(result.coverage) + 1):
            writer.add_scalar("exploration/solved", float(goal is not None and step >= goal), step)
        if goal is not None:
            writer.add_scalar("exploration/steps_to_goal", goal, goal)
    finally:
        writer.close()
    if directory.exists():
        shutil.rmtree(directory)
    os.replace(partial, directory)
    return directory


def read_run(directory: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """
    Read a run's scalars back with TensorBoard's own event reader.

    :param directory: a run folder (as ``write_run`` writes)
    :return: tag -> ``(step, value)`` of every event, in file order (empty if the folder holds no events)
    """
    accumulator = EventAccumulator(str(directory), size_guidance={"scalars": 0})
    accumulator.Reload()
    return {tag: [(event.step, event.value) for event in accumulator.Scalars(tag)] for tag in accumulator.Tags()["scalars"]}


def write_aggregate(root: str | os.PathLike, env_id: str, method: str, runs: Sequence[RunResult]) -> Path:
    """
    Write the median and 25 / 75 % quantiles over seeds of every metric (curves padded to the longest budget).

    :param root: TensorBoard root
    :param env_id: env id
    :param method: method name
    :param runs: the method's runs on the env
    :return: the aggregate's folder
    """
    directory = aggregate_dir(root, env_id, method)
    writer = _fresh_writer(directory)
    length = max(run.total_timesteps for run in runs)
    try:
        for metric, attribute in METRICS.items():
            band = curve_band([getattr(run, attribute) for run in runs], length)
            for stat, values in zip(STATS, (band.median, band.lower, band.upper)):
                tag = aggregate_tag(env_id, metric, stat)
                for step, value in zip(band.steps, values):
                    writer.add_scalar(tag, float(value), int(step))
    finally:
        writer.close()
    return directory


def dashboard_layout(env_id: str) -> dict[str, dict[str, list]]:
    """
    The custom-scalars layout of one env, in ``SummaryWriter.add_custom_scalars``' format: per metric, a chart of
    the medians of every method and a margin chart of every method's median with its 25-75 % band (TensorBoard
    draws a chart's series for every run that has its tags, i.e. for every ``<method>_aggregate`` run of the env).

    :param env_id: env id
    :return: ``{category: {chart: ["Multiline", [tag regexes]] or ["Margin", [value, lower, upper]]}}``
    """
    charts: dict[str, list] = {}
    for metric in METRICS:
        # Multiline tags are regular expressions
        charts[f"{metric}: median of every method"] = [
            "Multiline",
            [f"^{re.escape(aggregate_tag(env_id, metric, 'median'))}$"],
        ]
        charts[f"{metric}: median and 25-75% band"] = ["Margin", [aggregate_tag(env_id, metric, stat) for stat in STATS]]
    return {env_id: charts}


def write_layout(root: str | os.PathLike, env_id: str) -> Path:
    """
    Write the env's custom-scalars layout to ``<root>/<env>/layout`` (TensorBoard merges the layouts of all runs).

    :param root: TensorBoard root
    :param env_id: env id
    :return: the layout's folder
    """
    directory = Path(root) / env_slug(env_id) / "layout"
    writer = _fresh_writer(directory)
    try:
        writer.add_custom_scalars(dashboard_layout(env_id))
    finally:
        writer.close()
    return directory


def read_layout(directory: str | os.PathLike) -> layout_pb2.Layout:
    """
    Read a custom-scalars layout back with TensorBoard's own event reader.

    :param directory: a run folder holding a layout
    :return: the layout
    """
    accumulator = EventAccumulator(str(directory), size_guidance={"tensors": 0})
    accumulator.Reload()
    events = accumulator.Tensors(LAYOUT_TAG) if LAYOUT_TAG in accumulator.Tags()["tensors"] else []
    if not events:
        raise ValueError(f"No custom-scalars layout in {directory}")
    layout = layout_pb2.Layout()
    layout.ParseFromString(events[-1].tensor_proto.string_val[0])
    return layout


def write_dashboards(
    root: str | os.PathLike, results: Iterable[RunResult], runs: bool = True, keyed: bool = False
) -> list[Path]:
    """
    Write every run (optional), the aggregates and the layouts of a suite's results.

    :param root: TensorBoard root
    :param results: runs (one per env, method and seed)
    :param runs: also (re)write the per-seed runs
    :param keyed: name the per-seed runs after their identity too (see ``write_run``)
    :return: the written folders
    """
    written = []
    for env_id, methods in group_results(results).items():
        for method, method_runs in methods.items():
            if runs:
                written.extend(write_run(root, run, keyed=keyed) for run in method_runs)
            written.append(write_aggregate(root, env_id, method, method_runs))
        written.append(write_layout(root, env_id))
    return written
