"""
Where a run was made: the package versions, the CPU and the commit of the code, recorded with every run.

A run is reproducible bit for bit only on the same CPU and the same builds of its libraries: torch and numpy
pick their kernels by CPU (AVX2, AVX-512, ...) and the order of floating-point sums changes with them, and one
different digit early in a run of thousands of steps sends it elsewhere (docs/results/reproducibility/README.md).
Across machines the results are reproducible as statistics over seeds, so each run says where it was made.

A leaf module: it imports nothing else of the package and never imports torch itself (it reads what torch
reports where a run has loaded it).
"""

import copy
import functools
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["DESCRIBED_PACKAGES", "PACKAGES", "describe_platform", "platform_info"]

# The distributions whose builds decide a run's floating-point results
PACKAGES = ("sb3-bae", "torch", "numpy", "stable-baselines3", "gymnasium", "gymnasium-robotics", "mujoco")
# Those a report names (the package's own version is in the commit)
DESCRIBED_PACKAGES = PACKAGES[1:]
# What "+dirty" looks at: the code and its requirements, not the results a suite appends to
_CODE_PATHS = ("sb3_bae", "pyproject.toml")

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
        # --no-optional-locks: a status must not take the index lock from a git command the user runs meanwhile
        command = ["git", "--no-optional-locks", "-C", str(source), *args]
        completed = subprocess.run(command, capture_output=True, text=True, timeout=10)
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
    changes = _git(package.parent, "status", "--porcelain", "--untracked-files=normal", "--", *_CODE_PATHS)
    return commit + ("+dirty" if changes else "")


@functools.cache
def _static_platform_info() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
        "cpu": _cpu(),
        "commit": _commit(),
    }


def platform_info() -> dict[str, Any]:
    """
    What makes this process's runs: the Python and package versions, the CPU, the code's commit and torch's
    threads (read once per process, but the threads at each call; a fresh dict each time).

    :return: a dict: ``python`` (its version), ``packages`` (the version of each of ``PACKAGES``, None where not
        installed), ``cpu`` (``model``, ``machine``, the ``flags`` of ``_CPU_FLAGS`` it has and, where torch is
        loaded already, ``torch_capability``), ``commit`` (the code's git commit, with ``+dirty`` when the package's
        code or ``pyproject.toml`` has changes; None outside a git checkout of this package) and, where torch is
        loaded, ``torch_threads`` (sums over more threads add in another order)
    """
    info = copy.deepcopy(_static_platform_info())
    torch = sys.modules.get("torch")
    if torch is not None:
        info["torch_threads"] = torch.get_num_threads()
    return info


def describe_platform(info: dict[str, Any]) -> str:
    """
    One line for a report: everything of ``platform_info`` but the commit: the CPU, the kernels torch chose on it
    (or its vector features), torch's threads, Python and the versions of ``DESCRIBED_PACKAGES``.

    :param info: a ``platform_info()`` dict (as read back from a results file)
    :return: e.g. ``"AMD EPYC (x86_64, AVX512, 1 torch thread), Python 3.11.7, torch 2.13.0+cpu, numpy 2.4.6, ..."``
    """
    cpu = info.get("cpu", {})
    packages = info.get("packages", {})
    features = cpu.get("torch_capability") or "/".join(cpu.get("flags", [])) or "?"
    threads = info.get("torch_threads")
    threads_text = "" if threads is None else f", {threads} torch thread{'s' if threads != 1 else ''}"
    where = f"{cpu.get('model') or 'unknown CPU'} ({cpu.get('machine') or '?'}, {features}{threads_text})"
    versions = ", ".join(f"{name} {packages.get(name)}" for name in DESCRIBED_PACKAGES)
    return f"{where}, Python {info.get('python')}, {versions}"
