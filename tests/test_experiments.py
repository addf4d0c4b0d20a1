import numpy as np
import pytest

from sb3_bae.experiments import METHODS, RunResult, run_single, summarize
from sb3_bae.experiments.exploration import get_runner, load_results, main, train_random


def test_method_registry():
    assert get_runner("random") is train_random
    for name in ["ppo_entropy", "ppo_l2", "ppo_vime"]:
        assert METHODS[name] == f"sb3_bae.experiments.methods_reactive:train_{name}"
    for name in ["bae_ensemble", "bae_svgp", "bae_deep_kernel", "bae_exact_gp"]:
        assert METHODS[name] == f"sb3_bae.experiments.methods_bae:train_{name}"
    with pytest.raises(ValueError, match="Unknown method"):
        get_runner("dqn")


def test_run_single_tiny():
    result = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=30)
    assert (result.method, result.env_id, result.seed, result.total_timesteps) == ("random", "sb3_bae/Unichain-v0", 0, 30)
    assert len(result.coverage) == len(result.returns) == 30
    assert result.final_coverage == pytest.approx(result.coverage[-1])
    assert 1 / 50 < result.final_coverage <= 31 / 50  # at least the spawn and one more state, at most 31 states
    assert result.solved == (result.steps_to_goal is not None)
    assert result.wall_seconds > 0 and result.extras == {}
    again = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=30)
    assert again.coverage == result.coverage and again.returns == result.returns
    # Default: one episode of the env's time limit T
    short = run_single("random", "sb3_bae/MountainCarSparse-v0", seed=1, env_kwargs={"max_episode_steps": 15})
    assert short.total_timesteps == 15 and len(short.coverage) == 15
    assert short.returns[-1] == -15.0


def test_stop_at_goal():
    kwargs = {"n_states": 3, "start_state": 1, "noise_var": 0.0}
    full = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=60, env_kwargs=kwargs)
    stopped = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=60, env_kwargs=kwargs, stop_at_goal=True)
    assert full.solved and len(full.coverage) == 60
    assert stopped.steps_to_goal == full.steps_to_goal == len(stopped.coverage) < 60
    assert stopped.coverage == full.coverage[: len(stopped.coverage)]
    assert stopped.key != full.key


def _result(method, seed, final_coverage, steps_to_goal, wall_seconds=1.0, extras=None):
    return RunResult(
        method=method,
        env_id="sb3_bae/Unichain-v0",
        seed=seed,
        total_timesteps=10,
        coverage=[final_coverage],
        returns=[0.0],
        steps_to_goal=steps_to_goal,
        solved=steps_to_goal is not None,
        final_coverage=final_coverage,
        wall_seconds=wall_seconds,
        extras=extras or {},
    )


def test_summarize_numbers():
    results = [
        _result("a", 0, 0.2, 10, 1.0, {"fit_seconds": 1.0}),
        _result("a", 1, 0.4, None, 2.0, {"fit_seconds": 3.0}),
        _result("a", 2, 0.9, 40, 3.0, {"fit_seconds": 2.0, "note": "text"}),
        _result("b", 0, 0.5, None),
    ]
    lines = summarize(results).splitlines()
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    rows = {line.split("|")[2].strip(): [cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]}
    assert len(lines) == 4 and "fit_seconds" in header and "note" not in header
    a = dict(zip(header, rows["a"], strict=True))
    se = 1.645 * np.std([0.2, 0.4, 0.9], ddof=1) / np.sqrt(3)
    assert a["seeds"] == "3" and a["solved"] == "2/3"
    assert a["median steps to goal"] == "25" and a["mean steps to goal"] == "25"
    assert a["median final coverage"] == "0.400"
    assert a["mean final coverage (90% MC s.e.)"] == f"0.500 +- {se:.3f}"
    assert a["mean s / run"] == "2" and a["fit_seconds"] == "2"
    b = dict(zip(header, rows["b"], strict=True))
    assert b["solved"] == "0/1" and b["median steps to goal"] == "-" and b["fit_seconds"] == "-"
    assert b["mean final coverage (90% MC s.e.)"] == "0.500 +- n/a"  # one seed: no standard error


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["--methods", "random", "--envs", "sb3_bae/Unichain100-v0", "--seeds", "2", "--timesteps", "20", "--out", str(out)]
    main([*argv, "--n-jobs", "2"])
    printed = capsys.readouterr().out
    assert "| sb3_bae/Unichain100-v0 | random | 2 | 0/2 |" in printed
    first = load_results(out / "runs.jsonl")
    assert [r.seed for r in first] in ([0, 1], [1, 0]) and all(len(r.coverage) == 20 for r in first)
    # A rerun with a third seed runs only that one; the finished runs are read back unchanged
    main([*argv[:5], "3", *argv[6:]])
    again = {r.seed: r for r in load_results(out / "runs.jsonl")}
    assert sorted(again) == [0, 1, 2] and len(load_results(out / "runs.jsonl")) == 3
    assert again[0].coverage == next(r for r in first if r.seed == 0).coverage
