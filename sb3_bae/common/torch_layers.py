"""Feature extractors for the policies of BAEPPO."""

import warnings

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["BoxScalingExtractor"]

# Half-widths beyond this are read as "unbounded" declared with a large number: scaled by them, a dimension
# would reach the network as nearly 0.
_HUGE_HALF_WIDTH = 1e4


class BoxScalingExtractor(BaseFeaturesExtractor):
    """
    Flattens the observation and maps every dimension with finite bounds to [-1, 1]; unbounded dimensions pass
    unchanged (for an observation space without finite bounds this is SB3's ``FlattenExtractor``). Bounds wider
    than +-1e4 (often "unbounded" written as a large number) are scaled too, with a warning.

    The planning policy is trained on imagined states spread over the whole state space, so its inputs should
    be on one scale: Mountain Car's velocity lives in [-0.07, 0.07] next to a position in [-1.2, 0.6], and an
    MLP at its initial weights hardly sees the sign of the velocity, which is what swinging up needs.

    :param observation_space: the (Box) observation space
    :param scale: map bounded dimensions to [-1, 1]; ``False`` keeps them as they are (e.g. when ``VecNormalize``
        already normalises the observations, whose ``observation_space`` still has the raw bounds)
    """

    def __init__(self, observation_space: spaces.Space, scale: bool = True) -> None:
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.flatten = nn.Flatten()
        if isinstance(observation_space, spaces.Box) and scale:
            low = np.asarray(observation_space.low, dtype=np.float64).reshape(-1)
            high = np.asarray(observation_space.high, dtype=np.float64).reshape(-1)
            bounded = np.isfinite(low) & np.isfinite(high) & (high > low)
        else:
            low = high = np.zeros(self.features_dim)
            bounded = np.zeros(self.features_dim, dtype=bool)
        self.scales = bool(bounded.any())
        huge = np.flatnonzero(bounded & ((high - low) / 2 > _HUGE_HALF_WIDTH))
        if huge.size:
            warnings.warn(
                f"Observation dimensions {huge.tolist()} have finite bounds wider than +-{_HUGE_HALF_WIDTH:g}, which "
                "BoxScalingExtractor maps to [-1, 1], so their values reach the policy as nearly 0. Declare them "
                "unbounded (+-inf), or pass policy_kwargs={'features_extractor_kwargs': {'scale': False}}.",
                stacklevel=2,
            )
        # Unbounded dimensions get centre 0 and half-width 1 (no inf arithmetic)
        low, high = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)
        center, half_width = (high + low) / 2, (high - low) / 2
        self.register_buffer("obs_center", th.as_tensor(center, dtype=th.float32))
        self.register_buffer("obs_half_width", th.as_tensor(half_width, dtype=th.float32))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        features = self.flatten(observations)
        if not self.scales:
            return features
        return (features - self.obs_center) / self.obs_half_width
