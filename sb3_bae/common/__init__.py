"""Shared building blocks."""

from sb3_bae.common.random_agent import RandomAgent

__all__ = ["RandomAgent"]
