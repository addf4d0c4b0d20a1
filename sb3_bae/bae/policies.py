"""Policies for BAEPPO: SB3's actor-critic, unchanged (the planning happens in the algorithm)."""

from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = ["MlpPolicy"]

MlpPolicy = ActorCriticPolicy
