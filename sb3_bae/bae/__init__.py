from sb3_bae.bae.bae_ppo import BAEPPO
from sb3_bae.bae.imagination import NonFiniteImaginationError, imagine
from sb3_bae.bae.policies import MlpPolicy

__all__ = ["BAEPPO", "MlpPolicy", "NonFiniteImaginationError", "imagine"]
