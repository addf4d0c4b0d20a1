"""
Experiments: the method table (``methods``), one run (``runner.run_single``), suites of runs in parallel with
resume (``python -m sb3_bae.experiments.suite``), their aggregation into the paper's tables and plots
(``aggregate``), TensorBoard dashboards (``tensorboard``) and pictures of what a BAE agent believes
(``belief_profile``).

Layering, without a circle: ``results``, ``settings`` and ``provenance`` (where a run was made) are leaves;
``methods`` reads ``settings``; the runners (``methods_bae``, ``methods_reactive``) read both; ``runner`` runs one
method; ``aggregate`` and ``tensorboard`` read results; ``suite`` sits on top of them all.

Names are imported lazily, so that running a submodule with ``python -m`` does not import it twice.
"""

import importlib
from typing import Any

__all__ = ["METHODS", "Method", "RunResult", "load_results", "markdown_table", "run_single", "run_suite"]

_HOMES = {
    "METHODS": "methods",
    "Method": "methods",
    "RunResult": "results",
    "load_results": "results",
    "markdown_table": "aggregate",
    "run_single": "runner",
    "run_suite": "suite",
}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(f"sb3_bae.experiments.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
