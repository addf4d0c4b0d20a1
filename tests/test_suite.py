import sys
import types

import pytest

from sb3_bae.experiments import exploration
from sb3_bae.experiments import suite as suite_module
from sb3_bae.experiments.exploration import load_results, run_single
from sb3_bae.experiments.suite import curve_path, kwargs_for_method, main, plan_jobs, read_curves, run_suite, write_curves
from sb3_bae.experiments.tensorboard import aggregate_dir, read_layout, run_dir

ENV = "sb3_bae/Unichain-v0"
# A 3-state chain that a random walk solves within a few steps
SMALL = {"n_states": 3, "start_state": 1, "noise_var": 0.0}


def test_kwargs_for_method():
    method_kwargs = {"bae_*": {"horizon": 5, "n_imagined": 2}, "bae_svgp": {"horizon": 7}, "ppo_l2": {"n_steps": 8}}
    assert kwargs_for_method("bae_svgp", method_kwargs) == {"horizon": 7, "n_imagined": 2}
    assert kwargs_for_method("bae_ensemble", method_kwargs) == {"horizon": 5, "n_imagined": 2}
    assert kwargs_for_method("random", method_kwargs) == {}
    with pytest.raises(ValueError, match="must be a dict"):
        kwargs_for_method("random", {"random": 3})


def test_plan_jobs():
    jobs = plan_jobs(["random", "ppo_entropy"], [ENV, "sb3_bae/MountainCarSparse-v0"], range(3))
    assert len(jobs) == 12 and len({job.key for job in jobs}) == 12
    assert all(job.stop_at_goal for job in jobs)  # the paper's protocol by default
    assert {job.total_timesteps for job in jobs if job.env_id == ENV} == {200}
    assert {job.total_timesteps for job in jobs if job.env_id != ENV} == {400}
    job = jobs[0]
    assert job.key == exploration.run_key(job.method, job.env_id, job.seed, job.total_timesteps, {}, {}, True)
    with pytest.raises(ValueError, match="Unknown method"):
        plan_jobs(["dqn"], [ENV], [0])


def test_curves_round_trip(tmp_path):
    result = run_single("random", ENV, seed=0, total_timesteps=40, env_kwargs=SMALL, stop_at_goal=True)
    assert result.solved and len(result.coverage) == result.steps_to_goal < 40  # ended at the goal
    path = write_curves(curve_path(tmp_path, ENV, "random", 0), result)
    assert path == tmp_path / "curves" / "sb3_bae-Unichain-v0" / "random_0.csv"
    curves = read_curves(path)
    assert curves["step"] == list(range(1, len(result.coverage) + 1))
    assert curves["coverage"] == result.coverage and curves["return"] == result.returns
    assert curves["solved"][-1] == 1 and sum(curves["solved"]) == 1
    assert set(curves["steps_to_goal"]) == {result.steps_to_goal}
    unsolved = run_single("random", ENV, seed=0, total_timesteps=3)
    assert set(read_curves(write_curves(tmp_path / "u.csv", unsolved))["steps_to_goal"]) == {None}


class _Interrupt:
    """run_single that raises KeyboardInterrupt at its ``stop_at``-th call (1-based), counting calls."""

    def __init__(self, stop_at=None):
        self.stop_at = stop_at
        self.calls = []

    def __call__(self, method, env_id, seed, *args, **kwargs):
        self.calls.append((method, seed))
        if self.stop_at is not None and len(self.calls) == self.stop_at:
            raise KeyboardInterrupt
        return run_single(method, env_id, seed, *args, **kwargs)


def test_interrupted_suite_resumes(tmp_path, monkeypatch):
    out, tb = tmp_path / "suite", tmp_path / "runs"
    kwargs = dict(out=out, total_timesteps=12, env_kwargs={"n_states": 8}, tensorboard_log=tb, progress=False)
    interrupted = _Interrupt(stop_at=4)
    monkeypatch.setattr(suite_module, "run_single", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_suite(["random", "ppo_entropy"], [ENV], range(3), **kwargs)
    assert [run.seed for run in load_results(out / "runs.jsonl")] == [0, 1, 2]
    assert not (out / "results.md").exists()

    resumed = _Interrupt()
    monkeypatch.setattr(suite_module, "run_single", resumed)
    results = run_suite(["random", "ppo_entropy"], [ENV], range(3), **kwargs)
    # Only the three unfinished ppo_entropy runs were done again
    assert resumed.calls == [("ppo_entropy", 0), ("ppo_entropy", 1), ("ppo_entropy", 2)]
    assert [(run.method, run.seed) for run in results] == [(m, s) for m in ("random", "ppo_entropy") for s in range(3)]
    assert len(load_results(out / "runs.jsonl")) == 6
    for run in results:
        assert read_curves(curve_path(out, ENV, run.method, run.seed))["coverage"] == run.coverage
        assert run_dir(tb, ENV, run.method, run.seed).is_dir()
    assert (out / "results.md").read_text().count("| sb3_bae/Unichain-v0 |") == 2
    assert (out / "sb3_bae-Unichain-v0.png").is_file()
    assert aggregate_dir(tb, ENV, "ppo_entropy").is_dir() and read_layout(tb / "sb3_bae-Unichain-v0" / "layout").category

    # A finished suite does nothing more; a missing CSV is rebuilt from runs.jsonl
    curve_path(out, ENV, "random", 1).unlink()
    again = _Interrupt()
    monkeypatch.setattr(suite_module, "run_single", again)
    run_suite(["random", "ppo_entropy"], [ENV], range(3), **kwargs)
    assert again.calls == []
    assert read_curves(curve_path(out, ENV, "random", 1))["coverage"] == results[1].coverage


def test_truncated_line_and_failures(tmp_path, monkeypatch):
    out = tmp_path / "suite"
    run_suite(["random"], [ENV], [0], out=out, total_timesteps=5, tensorboard_log=None, progress=False)
    # A write cut short by a kill: the partial line is skipped, the run redone
    (out / "runs.jsonl").open("a").write('{"method": "random", "env_id"')

    def flaky(method, env_id, seed, *args, **kwargs):
        if seed == 2:
            raise RuntimeError("boom")
        return run_single(method, env_id, seed, *args, **kwargs)

    monkeypatch.setattr(suite_module, "run_single", flaky)
    with pytest.raises(RuntimeError, match="1 run"):
        run_suite(["random"], [ENV], range(3), out=out, total_timesteps=5, tensorboard_log=None, progress=False)
    assert sorted(run.seed for run in load_results(out / "runs.jsonl")) == [0, 1]
    assert "| 2 |" in (out / "results.md").read_text()  # the finished runs are aggregated


def test_cli_parallel_stops_at_goal(tmp_path, capsys):
    out = tmp_path / "suite"
    args = ["--methods", "random", "--envs", ENV, "--seeds", "2", "--n-jobs", "2", "--out", str(out), "--timesteps", "60"]
    main(
        [*args, "--env-kwargs", '{"n_states": 3, "start_state": 1, "noise_var": 0.0}', "--report-dir", str(tmp_path / "docs")]
    )
    results = load_results(out / "runs.jsonl")
    assert sorted(run.seed for run in results) == [0, 1]
    for run in results:
        assert run.stop_at_goal and run.solved and len(run.coverage) == run.steps_to_goal < 60
        expected = run_single("random", ENV, run.seed, 60, SMALL, stop_at_goal=True)
        assert run.coverage == expected.coverage  # same seed, same run, in a worker process
    assert (tmp_path / "docs" / "results.md").is_file() and (tmp_path / "docs" / "sb3_bae-Unichain-v0.png").is_file()
    assert (out / "runs" / "sb3_bae-Unichain-v0" / "random_aggregate").is_dir()
    assert "| 2/2 |" in capsys.readouterr().out


def test_ray_backend_is_optional(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(ImportError, match=r"sb3-bae\[cluster\]"):
        run_suite(["random"], [ENV], [0], out=tmp_path, total_timesteps=3, backend="ray", progress=False)
    with pytest.raises(ValueError, match="Unknown backend"):
        run_suite(["random"], [ENV], [0], out=tmp_path, backend="slurm")


def test_ray_backend_with_a_stand_in(tmp_path, monkeypatch):
    # A minimal in-process stand-in with Ray's API (init, remote, wait, get) checks the backend's plumbing
    calls = {"init": 0, "resources": []}

    class Ref:
        def __init__(self, value):
            self.value = value

    def remote(**resources):
        calls["resources"].append(resources)
        return lambda function: types.SimpleNamespace(remote=lambda *a: Ref(function(*a)))

    def init(address=None, runtime_env=None):
        calls["init"] += 1
        assert runtime_env["env_vars"]["OMP_NUM_THREADS"] == "1"

    fake = types.SimpleNamespace(
        is_initialized=lambda: calls["init"] > 0,
        init=init,
        remote=remote,
        wait=lambda refs, num_returns: (refs[:num_returns], refs[num_returns:]),
        get=lambda ref: ref.value,
        cancel=lambda ref: None,
    )
    monkeypatch.setitem(sys.modules, "ray", fake)
    results = run_suite(["random"], [ENV], range(2), out=tmp_path, total_timesteps=4, backend="ray", progress=False)
    assert calls["init"] == 1 and calls["resources"] == [{"num_cpus": 1}]
    assert [run.seed for run in results] == [0, 1]
    assert results[0].coverage == run_single("random", ENV, 0, 4, stop_at_goal=True).coverage
