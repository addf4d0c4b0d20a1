"""Reactive exploration baselines as ``VecEnv`` wrappers, usable with plain SB3 algorithms (section 5)."""

from sb3_bae.wrappers.base import IntrinsicRewardVecEnv
from sb3_bae.wrappers.callbacks import IntrinsicRewardLogger, find_bonus_wrapper
from sb3_bae.wrappers.prediction_error import PredictionErrorBonus
from sb3_bae.wrappers.vime import VIMEBonus

__all__ = ["IntrinsicRewardLogger", "IntrinsicRewardVecEnv", "PredictionErrorBonus", "VIMEBonus", "find_bonus_wrapper"]
