import dataclasses
import json
import subprocess
from importlib import metadata
from pathlib import Path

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


def test_platform_info_names_the_checkout_commit():
    root = Path(sb3_bae.__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    commit = platform_info()["commit"]
    if head.returncode != 0 or not (root / ".git").exists():
        assert commit is None  # not a checkout of this package: no commit rather than someone else's
    else:
        assert commit.split("+")[0] == head.stdout.strip()


def test_describe_platform():
    info = {"cpu": {"model": "Some CPU", "machine": "x86_64", "flags": ["avx2"]}, "packages": {"torch": "2.0", "numpy": "1.0"}}
    assert describe_platform(info) == "Some CPU (x86_64, avx2), torch 2.0, numpy 1.0"
    info["cpu"]["torch_capability"] = "AVX512"
    assert describe_platform(info) == "Some CPU (x86_64, AVX512), torch 2.0, numpy 1.0"
    assert describe_platform({}) == "unknown CPU (?, ?), torch None, numpy None"


def test_a_run_records_where_it_was_made_and_old_lines_still_load():
    result = run_single("random", "sb3_bae/Unichain-v0", seed=0, total_timesteps=5)
    assert result.platform == platform_info()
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
