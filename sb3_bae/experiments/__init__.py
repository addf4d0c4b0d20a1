"""
Experiments: the exploration runner (``python -m sb3_bae.experiments.exploration``) and what builds on it.

Names are imported lazily, so that running a submodule with ``python -m`` does not import it twice.
"""

import importlib
from typing import Any

__all__ = ["METHODS", "RunResult", "run_single", "summarize"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("sb3_bae.experiments.exploration"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
