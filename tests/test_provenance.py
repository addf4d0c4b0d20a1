import dataclasses
import json
import shutil
import subprocess
from importlib import metadata
from pathlib import Path

import pytest

import sb3_bae
from sb3_bae.experiments.aggregate import markdown_report, platform_summary
from sb3_bae.experiments.provenance import PACKAGES, describe_platform, platform_info
from sb3_bae.experiments.results import RunResult
from sb3_bae.experiments.runner import run_single


def test_platform_info_names_the_installed_builds():
    info = platform_info()
    assert info["packages"]["torch"] == metadata.version("torch")
    assert info["packages"]["numpy"] == metadata.version("numpy")
    assert set(info["packages"]) == set(PACKAGES)
    assert info["cpu"]["machine"] and isinstance(info["cpu"]["flags"], list)
    json.dumps(info)  # it goes into every results line


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_platform_info_names_the_checkout_commit():
    root = Path(sb3_bae.__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    commit = platform_info()["commit"]
    if head.returncode != 0 or not (root / ".git").exists():
        assert commit is None  # not a checkout of this package: no commit rather than someone else's
    else:
        assert commit is not None, "a checkout of the package has a commit"
        assert commit.split("+")[0] == head.stdout.strip()


def test_platform_info_is_a_fresh_dict_with_the_threads_of_the_moment():
    import torch as th

    first, second = platform_info(), platform_info()
    assert first == second and first is not second
    first["packages"]["torch"] = "changed"
    assert platform_info()["packages"]["torch"] == metadata.version("torch")  # the cache is not handed out
    threads = th.get_num_threads()
    try:
        th.set_num_threads(1)
        assert platform_info()["torch_threads"] == 1
    finally:
        th.set_num_threads(threads)


def test_describe_platform():
    packages = {name: "1.0" for name in PACKAGES}
    info = {"python": "3.11.7", "cpu": {"model": "Some CPU", "machine": "x86_64", "flags": ["avx2"]}, "packages": packages}
    versions = "torch 1.0, numpy 1.0, stable-baselines3 1.0, gymnasium 1.0, gymnasium-robotics 1.0, mujoco 1.0"
    assert describe_platform(info) == f"Some CPU (x86_64, avx2), Python 3.11.7, {versions}"
    info["cpu"]["torch_capability"], info["torch_threads"] = "AVX512", 1
    assert describe_platform(info) == f"Some CPU (x86_64, AVX512, 1 torch thread), Python 3.11.7, {versions}"
    # Runs whose builds differ in any package are told apart
    other = {**info, "packages": {**packages, "mujoco": "2.0"}}
    assert describe_platform(other) != describe_platform(info)
    assert describe_platform({}).startswith("unknown CPU (?, ?), Python None, torch None")


def test_a_run_records_where_it_was_made_and_old_lines_still_load():
    result = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=5)
    assert result.platform == platform_info() and result.platform is not platform_info()
    assert result.platform["packages"]["numpy"] == metadata.version("numpy")
    back = RunResult.from_dict(json.loads(result.to_json()))
    assert back.platform == result.platform
    older = {k: v for k, v in dataclasses.asdict(result).items() if k != "platform"}
    assert RunResult.from_dict(older).platform == {}
    # The report says where its runs were made, and counts the older runs apart
    summary = platform_summary([result, result, RunResult.from_dict(older)])
    assert f"{describe_platform(result.platform)}: 2 runs" in summary
    assert "not recorded (made before runs recorded it): 1 run." in summary
    assert platform_summary([result]).strip() in markdown_report([result])
    assert platform_summary([]) == ""
