"""Reactive exploration baselines as ``VecEnv`` and ``gymnasium`` wrappers, usable with plain SB3 algorithms (section 5)."""

from sb3_bae.wrappers.base import BonusModel, IntrinsicRewardVecEnv
from sb3_bae.wrappers.callbacks import IntrinsicRewardLogger, find_bonus_wrapper
from sb3_bae.wrappers.gym_wrappers import BonusWrapper, PredictionErrorBonusWrapper, VIMEBonusWrapper
from sb3_bae.wrappers.prediction_error import PredictionErrorBonus, PredictionErrorModel
from sb3_bae.wrappers.vime import VIMEBonus, VIMEModel

__all__ = [
    "BonusModel",
    "BonusWrapper",
    "IntrinsicRewardLogger",
    "IntrinsicRewardVecEnv",
    "PredictionErrorBonus",
    "PredictionErrorBonusWrapper",
    "PredictionErrorModel",
    "VIMEBonus",
    "VIMEBonusWrapper",
    "VIMEModel",
    "find_bonus_wrapper",
]
