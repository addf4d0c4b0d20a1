import re

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_bae.experiments.aggregate import curve_band
from sb3_bae.experiments.results import RunResult
from sb3_bae.experiments.tensorboard import (
    aggregate_dir,
    aggregate_tag,
    read_layout,
    run_dir,
    write_aggregate,
    write_dashboards,
    write_layout,
    write_run,
)

ENV = "sb3_bae/Unichain-v0"


def make_result(method, seed, coverage, returns, steps_to_goal=None):
    return RunResult(
        method=method,
        env_id=ENV,
        seed=seed,
        total_timesteps=5,
        coverage=coverage,
        returns=returns,
        steps_to_goal=steps_to_goal,
        solved=steps_to_goal is not None,
        final_coverage=coverage[-1],
        wall_seconds=1.0,
    )


def scalars(directory, tag):
    accumulator = EventAccumulator(str(directory), size_guidance={"scalars": 0})
    accumulator.Reload()
    return [(event.step, event.value) for event in accumulator.Scalars(tag)]


def test_run_layout_and_tags(tmp_path):
    result = make_result("bae_svgp", 3, [0.1, 0.2, 0.4], [0.0, 0.0, 1.0], steps_to_goal=3)
    directory = write_run(tmp_path, result)
    assert directory == tmp_path / "sb3_bae-Unichain-v0" / "bae_svgp_3" == run_dir(tmp_path, ENV, "bae_svgp", 3)
    coverage = scalars(directory, "exploration/coverage")
    assert [step for step, _ in coverage] == [1, 2, 3]
    np.testing.assert_allclose([value for _, value in coverage], [0.1, 0.2, 0.4], rtol=1e-6)
    assert [value for _, value in scalars(directory, "exploration/cumulative_return")] == [0.0, 0.0, 1.0]
    assert [value for _, value in scalars(directory, "exploration/solved")] == [0.0, 0.0, 1.0]
    assert scalars(directory, "exploration/steps_to_goal") == [(3, 3.0)]
    # Rewriting replaces the run instead of duplicating its points
    write_run(tmp_path, result)
    assert len(scalars(directory, "exploration/coverage")) == 3


def test_aggregate_series(tmp_path):
    runs = [
        make_result("random", 0, [0.1, 0.2, 0.3, 0.3, 0.4], [0.0] * 5),
        make_result("random", 1, [0.1, 0.3, 0.5], [0.0, 1.0, 1.0], steps_to_goal=2),
        make_result("random", 2, [0.2, 0.2, 0.2, 0.6, 0.6], [0.0] * 5),
    ]
    directory = write_aggregate(tmp_path, ENV, "random", runs)
    assert directory == aggregate_dir(tmp_path, ENV, "random")
    band = curve_band([run.coverage for run in runs], 5)
    for stat, expected in (("median", band.median), ("q25", band.lower), ("q75", band.upper)):
        series = scalars(directory, aggregate_tag(ENV, "coverage", stat))
        assert [step for step, _ in series] == [1, 2, 3, 4, 5]
        np.testing.assert_allclose([value for _, value in series], expected, rtol=1e-6)
    # Seed 1 stopped at the goal after 3 steps: its last value is held (0.5 at steps 4 and 5)
    assert scalars(directory, aggregate_tag(ENV, "coverage", "median"))[4][1] == pytest.approx(0.5)
    assert [v for _, v in scalars(directory, aggregate_tag(ENV, "return", "median"))] == [0.0] * 5


def test_layout_read_back(tmp_path):
    directory = write_layout(tmp_path, ENV)
    layout = read_layout(directory)
    assert [category.title for category in layout.category] == [ENV]
    charts = {chart.title: chart for chart in layout.category[0].chart}
    assert set(charts) == {
        "coverage: median of every method",
        "coverage: median and 25-75% band",
        "return: median of every method",
        "return: median and 25-75% band",
    }
    (pattern,) = charts["coverage: median of every method"].multiline.tag
    assert re.fullmatch(pattern, aggregate_tag(ENV, "coverage", "median"))
    assert not re.fullmatch(pattern, aggregate_tag("sb3_bae/Unichain100-v0", "coverage", "median"))
    (series,) = charts["return: median and 25-75% band"].margin.series
    assert (series.value, series.lower, series.upper) == tuple(
        aggregate_tag(ENV, "return", s) for s in ("median", "q25", "q75")
    )
    with pytest.raises(ValueError, match="No custom-scalars layout"):
        read_layout(write_run(tmp_path, make_result("random", 0, [0.1], [0.0])))


def test_write_dashboards(tmp_path):
    runs = [
        make_result(method, seed, [0.1, 0.2 * (seed + 1)], [0.0, 0.0]) for method in ("random", "bae_svgp") for seed in (0, 1)
    ]
    written = write_dashboards(tmp_path, runs)
    names = sorted(path.name for path in written)
    assert names == ["bae_svgp_0", "bae_svgp_1", "bae_svgp_aggregate", "layout", "random_0", "random_1", "random_aggregate"]
    # The same tag in every method's aggregate: one chart per metric with every method
    tag = aggregate_tag(ENV, "coverage", "median")
    assert scalars(aggregate_dir(tmp_path, ENV, "random"), tag)[-1][1] == pytest.approx(0.3)
    assert scalars(aggregate_dir(tmp_path, ENV, "bae_svgp"), tag)[-1][1] == pytest.approx(0.3)
