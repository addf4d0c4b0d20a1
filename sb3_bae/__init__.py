"""sb3-bae: Bayesian Active Exploration for Stable-Baselines3."""

from sb3_bae.bae import BAEPPO
from sb3_bae.envs import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["BAEPPO", "__version__", "register_envs"]
