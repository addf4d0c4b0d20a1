import os
import signal
import subprocess
import sys
import time
import types

import psutil
import pytest

from sb3_bae.experiments import results as experiment_results
from sb3_bae.experiments import suite as suite_module
from sb3_bae.experiments.results import load_results, run_id
from sb3_bae.experiments.runner import run_single
from sb3_bae.experiments.suite import (
    curve_path,
    kwargs_for_method,
    main,
    plan_jobs,
    read_curves,
    repair_results_file,
    run_files_agree,
    run_suite,
    write_curves,
)
from sb3_bae.experiments.tensorboard import RUN_TAGS, aggregate_dir, read_layout, read_run, run_dir

ENV = "sb3_bae/Unichain-v0"
# A 3-state chain that a random walk solves within a few steps
SMALL = {"n_states": 3, "start_state": 1, "noise_var": 0.0}


def test_kwargs_for_method():
    method_kwargs = {"bae_*": {"horizon": 5, "n_imagined": 2}, "bae_svgp": {"horizon": 7}, "ppo_l2": {"n_steps": 8}}
    assert kwargs_for_method("bae_svgp", method_kwargs) == {"horizon": 7, "n_imagined": 2}
    assert kwargs_for_method("bae_ensemble", method_kwargs) == {"horizon": 5, "n_imagined": 2}
    assert kwargs_for_method("random", method_kwargs) == {}
    # Patterns merge the models' own kwargs key by key, as bae_settings merges them over the experiments' settings
    nested = {"bae_*": {"dynamics_kwargs": {"prior_scale": 1.0}}, "bae_ensemble": {"dynamics_kwargs": {"n_members": 3}}}
    assert kwargs_for_method("bae_ensemble", nested) == {"dynamics_kwargs": {"prior_scale": 1.0, "n_members": 3}}
    with pytest.raises(ValueError, match="must be a dict"):
        kwargs_for_method("random", {"random": 3})


def test_plan_jobs():
    jobs = plan_jobs(["random", "ppo_entropy"], [ENV, "sb3_bae/MountainCarSparse-v0"], range(3))
    assert len(jobs) == 12 and len({job.key for job in jobs}) == 12
    assert all(job.stop_at_goal for job in jobs)  # the paper's protocol by default
    assert {job.total_timesteps for job in jobs if job.env_id == ENV} == {200}
    assert {job.total_timesteps for job in jobs if job.env_id != ENV} == {400}
    job = jobs[0]
    assert job.key == experiment_results.run_key(job.method, job.env_id, job.seed, job.total_timesteps, {}, {}, True)
    with pytest.raises(ValueError, match="Unknown method"):
        plan_jobs(["dqn"], [ENV], [0])
    with pytest.raises(ValueError, match=r"\['bea_\*'\] match none"):
        plan_jobs(["random", "bae_svgp"], [ENV], [0], method_kwargs={"bae_*": {"horizon": 4}, "bea_*": {"horizon": 4}})


def test_curves_round_trip(tmp_path):
    result = run_single("random", ENV, seed=0, total_timesteps=40, env_kwargs=SMALL, stop_at_goal=True)
    assert result.solved and len(result.coverage) == result.steps_to_goal < 40  # ended at the goal
    path = write_curves(curve_path(tmp_path, result), result)
    assert path == tmp_path / "curves" / "sb3_bae-Unichain-v0" / f"random_0_{run_id(result.key)}.csv"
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
        assert read_curves(curve_path(out, run))["coverage"] == run.coverage
        assert run_dir(tb, ENV, run.method, run.seed, run_id(run.key)).is_dir()
        assert run_files_agree(out, run, tb)
    assert (out / "results.md").read_text().count("| sb3_bae/Unichain-v0 |") == 2
    assert (out / "sb3_bae-Unichain-v0.png").is_file()
    assert aggregate_dir(tb, ENV, "ppo_entropy").is_dir() and read_layout(tb / "sb3_bae-Unichain-v0" / "layout").category

    # A finished suite does nothing more; a missing CSV is rebuilt from runs.jsonl
    curve_path(out, results[1]).unlink()
    again = _Interrupt()
    monkeypatch.setattr(suite_module, "run_single", again)
    run_suite(["random", "ppo_entropy"], [ENV], range(3), **kwargs)
    assert again.calls == []
    assert read_curves(curve_path(out, results[1]))["coverage"] == results[1].coverage


def test_truncated_line_and_failures(tmp_path, monkeypatch):
    out = tmp_path / "suite"
    run_suite(["random"], [ENV], [0], out=out, total_timesteps=5, tensorboard_log=None, progress=False)
    # A write cut short by a kill: the partial line is cut away, the run redone
    (out / "runs.jsonl").open("a").write('{"method": "random", "env_id"')

    def flaky(method, env_id, seed, *args, **kwargs):
        if seed == 2:
            raise RuntimeError("boom")
        return run_single(method, env_id, seed, *args, **kwargs)

    monkeypatch.setattr(suite_module, "run_single", flaky)
    with pytest.warns(UserWarning, match="half-written"), pytest.raises(RuntimeError, match="1 run"):
        run_suite(["random"], [ENV], range(3), out=out, total_timesteps=5, tensorboard_log=None, progress=False)
    assert sorted(run.seed for run in load_results(out / "runs.jsonl")) == [0, 1]
    assert (out / "runs.jsonl").read_text().count("\n") == 2  # two whole lines, nothing else
    assert "| 2 |" in (out / "results.md").read_text()  # the finished runs are aggregated


def _suite_args(out, *extra):
    return ["--methods", "random", "--envs", ENV, "--seeds", "1", "--out", str(out), "--no-progress", *extra]


def test_runs_with_other_settings_keep_their_files(tmp_path, capsys):
    # Issue 11: the same (method, seed) under 200 then 20 steps, then 200 again; the files were named by
    # method and seed only, so the second run overwrote the first one's curve and TensorBoard run
    out = tmp_path / "suite"
    main(_suite_args(out))
    main(_suite_args(out, "--timesteps", "20"))
    capsys.readouterr()
    main(_suite_args(out))
    assert "Resuming: 1 of 1" in capsys.readouterr().err
    long, short = sorted(load_results(out / "runs.jsonl"), key=lambda run: -run.total_timesteps)
    assert (long.total_timesteps, short.total_timesteps) == (200, 20) and long.key != short.key
    assert len(read_curves(curve_path(out, long))["step"]) == 200
    assert len(read_curves(curve_path(out, short))["step"]) == 20
    for run in (long, short):
        scalars = read_run(run_dir(out / "runs", ENV, "random", 0, run_id(run.key)))
        assert [step for step, _ in scalars[RUN_TAGS["coverage"]]] == list(range(1, run.total_timesteps + 1))
        assert run_files_agree(out, run, out / "runs")
    assert len(list((out / "curves" / "sb3_bae-Unichain-v0").iterdir())) == 2


def test_finished_run_with_changed_files_is_restored(tmp_path, monkeypatch):
    out, tb = tmp_path / "suite", tmp_path / "runs"
    kwargs = dict(out=out, total_timesteps=30, tensorboard_log=tb, progress=False)
    (result,) = run_suite(["random"], [ENV], [0], **kwargs)
    other = run_single("random", ENV, 0, 10, stop_at_goal=True)
    # The files of another run's settings in the place of this run's (what the old naming did)
    write_curves(curve_path(out, result), other)
    run_dir_path = run_dir(tb, ENV, "random", 0, run_id(result.key))
    for event_file in run_dir_path.iterdir():
        event_file.unlink()
    assert not run_files_agree(out, result, tb)

    calls = _Interrupt()
    monkeypatch.setattr(suite_module, "run_single", calls)
    run_suite(["random"], [ENV], [0], **kwargs)
    assert calls.calls == []  # the line holds the whole run: its files are rewritten from it, not rerun
    assert run_files_agree(out, result, tb)
    assert read_curves(curve_path(out, result))["coverage"] == result.coverage


def test_resume_repairs_a_torn_last_line(tmp_path):
    out = tmp_path / "suite"
    kwargs = dict(out=out, total_timesteps=6, tensorboard_log=None, progress=False)
    run_suite(["random"], [ENV], range(3), **kwargs)
    runs_file = out / "runs.jsonl"
    data = runs_file.read_bytes()
    whole = data[: data.rstrip(b"\n").rfind(b"\n") + 1]
    # A kill in the middle of the last append
    runs_file.write_bytes(data[: len(whole) + 40])
    with pytest.warns(UserWarning, match="half-written last line"):
        results = run_suite(["random"], [ENV], range(3), **kwargs)
    assert [run.seed for run in results] == [0, 1, 2]
    lines = runs_file.read_bytes().splitlines(keepends=True)
    assert len(lines) == 3 and all(line.endswith(b"\n") for line in lines)
    assert b"".join(lines[:2]) == whole  # cut back to the last whole line, then the redone run appended
    assert [run.seed for run in load_results(runs_file)] == [0, 1, 2]

    # Whole files are left alone; a whole last line without its newline gets one
    assert repair_results_file(runs_file) == 0
    runs_file.write_bytes(runs_file.read_bytes().rstrip(b"\n"))
    assert repair_results_file(runs_file) == 0 and runs_file.read_bytes().endswith(b"}\n")
    assert len(load_results(runs_file)) == 3
    assert repair_results_file(tmp_path / "missing.jsonl") == 0


def _alive(pid):
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_sigkill_of_the_suite_stops_its_workers(tmp_path):
    # Two runs far longer than the test, in two pool workers; SIGKILL gives the driver no chance to stop them
    args = _suite_args(tmp_path / "suite", "--timesteps", "100000000", "--no-stop-at-goal", "--tensorboard-log", "none")
    command = [sys.executable, "-m", "sb3_bae.experiments.suite", *args, "--seeds", "2", "--n-jobs", "2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    driver = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 2:
            assert driver.poll() is None, "the suite exited before its workers started"
            assert time.monotonic() < deadline, "the suite's workers did not start"
            children = psutil.Process(driver.pid).children(recursive=True)
            workers = [child.pid for child in children if "spawn_main" in " ".join(child.cmdline())]
            time.sleep(0.2)
        time.sleep(1.0)  # the workers are in their runs
        assert all(_alive(pid) for pid in workers)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=10)
        # Without the watchdog they would run for hours; on a loaded machine a worker may still be importing torch
        # when the driver dies, and it exits only once its watchdog starts, hence a generous deadline
        deadline = time.monotonic() + 60
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(pid) for pid in workers), "pool workers outlived the killed suite"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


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


def test_an_env_without_a_coverage_tracker_is_refused_before_any_run(tmp_path):
    with pytest.raises(ValueError, match="No coverage tracker for CartPoleEnv"):
        run_suite(["random"], ["CartPole-v1"], [0], tmp_path, total_timesteps=5, progress=False, tensorboard_log=None)
    assert not (tmp_path / "runs.jsonl").exists() or (tmp_path / "runs.jsonl").read_text() == ""
