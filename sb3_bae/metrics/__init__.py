"""Exploration metrics: coverage trackers per environment family and the SB3 callback that logs them."""

from sb3_bae.metrics.callback import CoverageCallback
from sb3_bae.metrics.coverage import ChainCoverage, CoverageTracker, MazeCoverage, PositionCoverage, make_coverage_tracker

__all__ = [
    "ChainCoverage",
    "CoverageCallback",
    "CoverageTracker",
    "MazeCoverage",
    "PositionCoverage",
    "make_coverage_tracker",
]
