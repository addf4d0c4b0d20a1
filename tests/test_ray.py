"""The suite's Ray backend on a real local Ray cluster: the same results as the local backend (issue 16).

A head node is started with ``ray start --head --block`` in a subprocess (its own ports, temp dir and
throwaway authentication token, so that it neither meets nor disturbs another cluster on the machine) and
stopped by terminating that process, which takes the cluster's processes with it. The suite runs as its
CLI, as a user would run it, with ``--backend ray --ray-address 127.0.0.1:<port>``.
"""

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("ray")

# Two methods: one without torch, one with PPO and a bonus wrapper (torch seeding inside Ray workers)
SUITE = ["--methods", "random", "ppo_l2", "--envs", "sb3_bae/Unichain-v0", "--seeds", "2", "--timesteps", "20"]
# Fields of a run that measure time, not the run
TIMING_FIELDS = ("wall_seconds",)
START_TIMEOUT = 90


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ray_cli() -> str:
    cli = Path(sys.executable).with_name("ray")
    if not cli.exists():
        pytest.skip(f"no ray command next to {sys.executable}")
    return str(cli)


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[tuple[str, dict[str, str]]]:
    """A one-node Ray cluster with 2 CPUs; yields its address and the environment that reaches it."""
    # Short: Ray's socket paths under the temp dir must stay below the OS limit of ~107 characters
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    port = _free_port()
    # Recent Ray enables token authentication by default; every process of the cluster needs the token
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "OMP_NUM_THREADS": "1"}
    command = [
        _ray_cli(),
        "start",
        "--head",
        "--block",
        "--num-cpus=2",
        f"--port={port}",
        "--node-ip-address=127.0.0.1",
        "--disable-usage-stats",
        "--include-dashboard=false",
        f"--dashboard-port={_free_port()}",
        f"--dashboard-agent-listen-port={_free_port()}",
        f"--ray-client-server-port={_free_port()}",
        "--object-store-memory=100000000",
        f"--temp-dir={temp_dir}",
    ]
    log_path = Path(temp_dir) / "head.log"
    with open(log_path, "w") as log:
        head = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while "Ray runtime started" not in log_path.read_text():
            if head.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ray start --head did not start:\n{log_path.read_text()}")
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", env
    finally:
        # ray start --block shuts its node down on SIGTERM (as `ray stop` would, but only this cluster)
        head.terminate()
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
        shutil.rmtree(temp_dir, ignore_errors=True)


def run_suite_cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "sb3_bae.experiments.suite", *SUITE, "--no-progress", *args]
    completed = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, f"{' '.join(command)}\n{completed.stdout}\n{completed.stderr}"
    return completed


def load_runs(path: Path) -> list[dict]:
    """The lines of ``runs.jsonl`` without their timings, sorted (Ray returns runs as they finish)."""
    runs = []
    for line in path.read_text().splitlines():
        run = json.loads(line)
        for field in TIMING_FIELDS:
            run.pop(field)
        run["extras"] = {key: value for key, value in run["extras"].items() if not key.startswith("time_")}
        run.pop("platform", None)  # each process's own record (its git call may time out under load)
        runs.append(run)
    return sorted(runs, key=lambda run: (run["method"], run["env_id"], run["seed"]))


@pytest.mark.slow
def test_ray_backend_gives_the_local_results(ray_cluster, tmp_path) -> None:
    address, env = ray_cluster
    run_suite_cli(env, "--backend", "ray", "--ray-address", address, "--out", str(tmp_path / "ray"))
    run_suite_cli(env, "--backend", "local", "--out", str(tmp_path / "local"))
    ray_runs, local_runs = load_runs(tmp_path / "ray" / "runs.jsonl"), load_runs(tmp_path / "local" / "runs.jsonl")
    assert len(ray_runs) == 4
    assert ray_runs == local_runs
    # The driver writes every file: curves and dashboards of the Ray runs are on this machine
    assert len(list((tmp_path / "ray" / "curves").rglob("*.csv"))) == 4
    assert (tmp_path / "ray" / "results.md").exists()

    # Resume on the cluster: a run whose line is missing runs again there, the finished ones do not
    runs_file = tmp_path / "ray" / "runs.jsonl"
    lines = runs_file.read_text().splitlines(keepends=True)
    runs_file.write_text("".join(lines[:-1]))
    resumed = run_suite_cli(env, "--backend", "ray", "--ray-address", address, "--out", str(tmp_path / "ray"))
    assert "Resuming: 3 of 4 runs already" in resumed.stderr
    assert load_runs(runs_file) == local_runs
