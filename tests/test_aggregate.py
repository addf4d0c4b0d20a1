import numpy as np
import pytest
from scipy import stats

from sb3_bae.experiments.aggregate import (
    aggregate,
    curve_band,
    env_slug,
    file_groups,
    format_mean_error,
    latest_results,
    main,
    markdown_report,
    markdown_table,
    mc_standard_error,
    pad_curve,
    summarize_group,
)
from sb3_bae.experiments.results import RunResult, save_results

ENV = "sb3_bae/Unichain-v0"


def make_result(method, seed, coverage, returns=None, steps_to_goal=None, total_timesteps=None, env_id=ENV):
    returns = list(returns) if returns is not None else [0.0] * len(coverage)
    return RunResult(
        method=method,
        env_id=env_id,
        seed=seed,
        total_timesteps=total_timesteps or len(coverage),
        coverage=list(coverage),
        returns=returns,
        steps_to_goal=steps_to_goal,
        solved=steps_to_goal is not None,
        final_coverage=coverage[-1],
        wall_seconds=2.0,
    )


def test_env_slug():
    assert env_slug("sb3_bae/Unichain-v0") == "sb3_bae-Unichain-v0"
    assert env_slug("CartPole-v1") == "CartPole-v1"


def test_pad_curve_holds_last_value():
    np.testing.assert_array_equal(pad_curve([0.1, 0.3], 5), [0.1, 0.3, 0.3, 0.3, 0.3])
    np.testing.assert_array_equal(pad_curve([0.5], 1), [0.5])
    with pytest.raises(ValueError):
        pad_curve([0.1, 0.2, 0.3], 2)
    with pytest.raises(ValueError):
        pad_curve([], 3)


def test_curve_band_closed_form():
    # Five constant curves 1..5: median 3, quartiles 2 and 4 at every step
    band = curve_band([[float(k)] * 4 for k in range(1, 6)])
    np.testing.assert_allclose(band.median, 3.0)
    np.testing.assert_allclose(band.lower, 2.0)
    np.testing.assert_allclose(band.upper, 4.0)
    np.testing.assert_array_equal(band.steps, [1, 2, 3, 4])
    assert band.n == 5


def test_curve_band_unequal_lengths_against_numpy():
    rng = np.random.default_rng(0)
    curves = [np.cumsum(rng.random(n)) for n in (7, 10, 4, 10)]
    band = curve_band(curves, length=12)
    padded = np.array([np.r_[c, np.full(12 - len(c), c[-1])] for c in curves])
    for step in range(12):
        column = sorted(padded[:, step])
        # With 4 values, numpy's linear percentiles are: median = mean of the middle two,
        # q25 = v0 + 0.75 (v1 - v0), q75 = v2 + 0.25 (v3 - v2)
        assert band.median[step] == pytest.approx((column[1] + column[2]) / 2)
        assert band.lower[step] == pytest.approx(column[0] + 0.75 * (column[1] - column[0]))
        assert band.upper[step] == pytest.approx(column[2] + 0.25 * (column[3] - column[2]))
    assert len(band.steps) == 12
    with pytest.raises(ValueError):
        curve_band([])


def test_mc_standard_error_against_scipy():
    values = [0.2, 0.5, 0.9, 0.4, 0.7, 1.0]
    assert mc_standard_error(values) == pytest.approx(1.645 * stats.sem(values))
    assert mc_standard_error([3.0]) is None  # one seed: no standard error exists
    assert mc_standard_error([]) is None
    assert mc_standard_error([2.0, 2.0, 2.0]) == 0.0


def test_summarize_group():
    runs = [
        make_result("bae_svgp", 0, [0.2, 0.6, 1.0], [0, 0, 1], steps_to_goal=3),
        make_result("bae_svgp", 1, [0.2, 0.4], [0, 1], steps_to_goal=2, total_timesteps=3),
        make_result("bae_svgp", 2, [0.2, 0.3, 0.4], [0, 0, 0]),
    ]
    row = summarize_group(runs)
    assert (row.n, row.n_solved, row.median_steps_to_goal) == (3, 2, 2.5)
    assert row.coverage_mean == pytest.approx(0.6)
    assert row.coverage_error == pytest.approx(1.645 * stats.sem([1.0, 0.4, 0.4]))
    assert row.return_mean == pytest.approx(2 / 3)
    assert row.return_error == pytest.approx(1.645 * stats.sem([1, 1, 0]))
    assert row.mean_steps_to_goal == pytest.approx(2.5)
    assert row.steps_error == pytest.approx(1.645 * stats.sem([3, 2]))
    # The unsolved seed counts as its T (3 steps)
    assert row.mean_steps_censored == pytest.approx((3 + 2 + 3) / 3)
    assert row.steps_censored_error == pytest.approx(1.645 * stats.sem([3, 2, 3]))
    unsolved = summarize_group([make_result("random", 0, [0.1])])
    assert unsolved.n_solved == 0 and unsolved.median_steps_to_goal is None
    assert unsolved.mean_steps_to_goal is None and unsolved.steps_error is None
    assert unsolved.mean_steps_censored == 1 and unsolved.steps_censored_error is None
    assert unsolved.coverage_error is None and unsolved.return_error is None


def test_markdown_table():
    results = [make_result("random", s, [0.1, 0.2 + 0.1 * s]) for s in range(3)]
    results += [make_result("bae_svgp", s, [0.5, 1.0], [0, 1], steps_to_goal=2) for s in range(2)]
    table = markdown_table(results)
    lines = table.strip().splitlines()
    assert len(lines) == 4 and lines[1].startswith("|---|")
    random_row = next(line for line in lines if "| Random |" in line)
    cells = [cell.strip() for cell in random_row.strip("|").split("|")]
    assert cells[2] == "3" and cells[5] == "0/3" and cells[6] == "-"
    assert cells[3] == f"{0.3:.3f} +- {1.645 * stats.sem([0.2, 0.3, 0.4]):.3f}"
    bae_row = next(line for line in lines if "| BAE GP |" in line)
    assert "| 2/2 |" in bae_row and "1.000 +- 0.000" in bae_row  # two equal seeds: a real zero


def test_one_seed_table_has_no_standard_error():
    # Issue 11: a single seed printed "+- 0.000", a standard error that does not exist
    table = markdown_table([make_result("random", 0, [0.1, 0.25], [0, 1])])
    row = next(line for line in table.splitlines() if "| Random |" in line)
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[3] == "0.250 +- n/a" and cells[4] == "1 +- n/a"
    assert "0.000" not in row
    assert format_mean_error(0.5, 0.01234, ".3f") == "0.500 +- 0.012"
    assert format_mean_error(2.0, 0.5, ".3g", ".2g") == "2 +- 0.5"


def test_latest_results():
    first = make_result("random", 0, [0.1])
    second = make_result("random", 0, [0.9])
    other = make_result("random", 1, [0.5])
    kept = latest_results([first, other, second])
    assert [run.final_coverage for run in kept] == [0.9, 0.5]


def test_file_groups_keep_files_apart_and_the_last_run_of_a_seed(tmp_path):
    first = save_results(tmp_path / "a.jsonl", [make_result("random", 1, [0.2]), make_result("random", 0, [0.1])])
    second = save_results(
        tmp_path / "b.jsonl",
        [make_result("random", 0, [0.3]), make_result("random", 0, [0.4]), make_result("bae_svgp", 0, [0.5])],
    )
    groups = [
        (path.name, env, method, [run.final_coverage for run in runs])
        for path, env, method, runs in file_groups([first, second])
    ]
    assert groups == [
        ("a.jsonl", ENV, "random", [0.1, 0.2]),
        ("b.jsonl", ENV, "random", [0.4]),
        ("b.jsonl", ENV, "bae_svgp", [0.5]),
    ]


def test_aggregate_writes_table_and_plots(tmp_path):
    results = [make_result(m, s, [0.1, 0.2, 0.3 + 0.1 * s]) for m in ("random", "ppo_entropy") for s in range(2)]
    results += [make_result("random", 0, [0.1, 0.5], env_id="sb3_bae/MountainCarSparse-v0")]
    paths = aggregate(results, tmp_path / "report")
    names = sorted(path.name for path in paths)
    assert names == ["results.md", "sb3_bae-MountainCarSparse-v0.png", "sb3_bae-Unichain-v0.png"]
    for path in paths:
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "report" / "results.md").read_text() == markdown_report(results)


def test_main_reads_a_suite(tmp_path, capsys):
    suite = tmp_path / "suite"
    suite.mkdir()
    results = [make_result("random", s, [0.1, 0.2 * (s + 1)]) for s in range(2)]
    (suite / "runs.jsonl").write_text("".join(result.to_json() + "\n" for result in results))
    main([str(suite), "--report-dir", str(tmp_path / "out")])
    assert (tmp_path / "out" / "results.md").read_text() == markdown_report(results)
    assert (tmp_path / "out" / "sb3_bae-Unichain-v0.png").is_file()
    assert "Random" in capsys.readouterr().out


def test_main_says_which_runs_it_leaves_out(tmp_path, capsys):
    suite = tmp_path / "suite"
    suite.mkdir()
    short = make_result("random", 0, [0.1, 0.2])
    long = make_result("random", 0, [0.1, 0.2, 0.3, 0.4])
    (suite / "runs.jsonl").write_text(short.to_json() + "\n" + long.to_json() + "\n")
    main([str(suite)])
    captured = capsys.readouterr()
    assert "1 run(s)" in captured.err and "other settings" in captured.err
    assert (suite / "results.md").read_text() == markdown_report([long])


def test_phase_seconds_in_the_table():
    runs = [make_result("bae_svgp", s, [0.5, 1.0]) for s in range(2)]
    for run, fit in zip(runs, (1.0, 3.0), strict=True):
        run.extras = {"time_fit": fit, "time_imagine": 4.0, "time_update": 0.5, "note": "text", "flag": True}
    row = summarize_group(runs)
    assert row.mean_phase_seconds == {"fit": 2.0, "imagine": 4.0, "update": 0.5}
    table = markdown_table([*runs, make_result("random", 0, [0.1])])
    assert "| fit 2, imagine 4, update 0.5 |" in table
    random_row = next(line for line in table.splitlines() if "| Random |" in line)
    assert random_row.rstrip().endswith("| - |")  # no timed phases


def test_markdown_report_page():
    results = [make_result("random", 0, [0.1]), make_result("random", 0, [0.2], env_id="sb3_bae/MountainCarSparse-v0")]
    page = markdown_report(results)
    assert page.startswith("# Results: sb3_bae/Unichain-v0, sb3_bae/MountainCarSparse-v0\n\n")
    assert markdown_table(results) in page
    assert "![sb3_bae/Unichain-v0](sb3_bae-Unichain-v0.png)" in page
    assert "![sb3_bae/MountainCarSparse-v0](sb3_bae-MountainCarSparse-v0.png)" in page
