import pytest

from sb3_bae.experiments import exploration, suite
from sb3_bae.experiments.results import load_results, save_results
from sb3_bae.experiments.runner import default_timesteps, run_single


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


def test_default_timesteps():
    assert default_timesteps("sb3_bae/MountainCarSparse-v0") == 400
    assert default_timesteps("sb3_bae/Unichain-v0", {"max_episode_steps": 7}) == 7


def test_exploration_command_is_the_suite():
    # One CLI for grids: the older command is an alias with the same defaults
    assert exploration.main is suite.main


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["--methods", "random", "--envs", "sb3_bae/Unichain100-v0", "--seeds", "2", "--timesteps", "20", "--out", str(out)]
    exploration.main([*argv, "--n-jobs", "2", "--no-progress"])
    printed = capsys.readouterr().out
    assert "| sb3_bae/Unichain100-v0 | Random | 2 |" in printed
    first = load_results(out / "runs.jsonl")
    assert [r.seed for r in first] in ([0, 1], [1, 0]) and all(len(r.coverage) == 20 for r in first)
    assert all(r.stop_at_goal for r in first)  # the suite's default
    # A rerun with a third seed runs only that one; the finished runs are read back unchanged
    exploration.main([*argv[:5], "3", *argv[6:], "--no-progress"])
    again = {r.seed: r for r in load_results(out / "runs.jsonl")}
    assert sorted(again) == [0, 1, 2] and len(load_results(out / "runs.jsonl")) == 3
    assert again[0].coverage == next(r for r in first if r.seed == 0).coverage


def test_saved_results_load_back_in_order(tmp_path):
    first = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=20)
    second = run_single("random", "sb3_bae/Unichain-v0", seed=1, total_timesteps=20)
    path = save_results(tmp_path / "new" / "runs.jsonl", [second, first])
    assert [result.to_json() for result in load_results(path)] == [second.to_json(), first.to_json()]
    assert not list(path.parent.glob("*.tmp"))  # written through a renamed temporary file
