"""Exploration metrics: coverage trackers per environment family, the SB3 callback that logs them, and
visitation maps."""

from sb3_bae.metrics.callback import CoverageCallback
from sb3_bae.metrics.coverage import ChainCoverage, CoverageTracker, MazeCoverage, PositionCoverage, make_coverage_tracker
from sb3_bae.metrics.visitation import draw_visitation, visitation_image

__all__ = [
    "ChainCoverage",
    "CoverageCallback",
    "CoverageTracker",
    "MazeCoverage",
    "PositionCoverage",
    "draw_visitation",
    "make_coverage_tracker",
    "visitation_image",
]
