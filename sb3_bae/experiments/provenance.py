"""
Where a run was made: the package versions, the CPU and the commit of the code, recorded with every run.

A run is reproducible bit for bit only on the same CPU and the same builds of its libraries: torch and numpy
pick their kernels by CPU (AVX2, AVX-512, ...) and the order of floating-point sums changes with them, and one
different digit early in a run of thousands of steps sends it elsewhere (docs/results/reproducibility.md).
Across machines the results are reproducible as statistics over seeds, so each run says where it was made.

A leaf module: it imports no torch and nothing else of the package, only reads metadata.
"""

import functools
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PACKAGES", "describe_platform", "platform_info"]

# The distributions whose builds decide a run's floating-point results
PACKAGES = ("sb3-bae", "torch", "numpy", "stable-baselines3", "gymnasium", "gymnasium-robotics", "mujoco")

# CPU features that choose torch's and numpy's kernels
_CPU_FLAGS = ("avx2", "avx512f", "fma")


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def _cpu() -> dict[str, Any]:
    # /proc/cpuinfo names the model and its features on Linux; elsewhere only platform's guess is known
    model, flags = None, set()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            name, _, value = line.partition(":")
            if name.strip() == "model name" and model is None:
                model = value.strip()
            elif name.strip() == "flags" and not flags:
                flags = set(value.split())
    model = model or platform.processor() or None
    cpu = {"model": model, "machine": platform.machine(), "flags": [flag for flag in _CPU_FLAGS if flag in flags]}
    # The kernels torch dispatches to on this CPU, where torch is loaded already (this module never loads it)
    torch = sys.modules.get("torch")
    if torch is not None:
        cpu["torch_capability"] = torch.backends.cpu.get_cpu_capability()
    return cpu


def _git(source: Path, *args: str) -> str | None:
    try:
        completed = subprocess.run(["git", "-C", str(source), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return completed.stdout.strip() if completed.returncode == 0 else None


def _commit() -> str | None:
    # The code's commit where the package runs from its own git checkout (an editable install), not from a
    # site-packages that happens to lie inside some other repository
    package = Path(__file__).resolve().parents[1]
    toplevel = _git(package, "rev-parse", "--show-toplevel")
    if toplevel is None or Path(toplevel).resolve() != package.parent:
        return None
    commit = _git(package, "rev-parse", "HEAD")
    if not commit:
        return None
    changes = _git(package, "status", "--porcelain", "--untracked-files=no")
    return commit + ("+dirty" if changes else "")


@functools.cache
def platform_info() -> dict[str, Any]:
    """
    What made this process's runs: the Python and package versions, the CPU and the code's commit.

    :return: a dict: ``python`` (its version), ``packages`` (the version of each of ``PACKAGES``, None where not
        installed), ``cpu`` (``model``, ``machine``, the ``flags`` of ``_CPU_FLAGS`` it has and, where torch is
        loaded already, ``torch_capability``) and ``commit`` (the code's git commit, with ``+dirty`` when tracked
        files have changes; None outside a git checkout)
    """
    return {
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
        "cpu": _cpu(),
        "commit": _commit(),
    }


def describe_platform(info: dict[str, Any]) -> str:
    """
    One line for a report: the CPU, the kernels torch chose on it (or its vector features) and the versions of
    torch and numpy.

    :param info: a ``platform_info()`` dict (as read back from a results file)
    :return: e.g. ``"AMD EPYC (x86_64, AVX512), torch 2.13.0+cpu, numpy 2.4.6"``
    """
    cpu = info.get("cpu", {})
    packages = info.get("packages", {})
    features = cpu.get("torch_capability") or "/".join(cpu.get("flags", [])) or "?"
    where = f"{cpu.get('model') or 'unknown CPU'} ({cpu.get('machine') or '?'}, {features})"
    return f"{where}, torch {packages.get('torch')}, numpy {packages.get('numpy')}"
