"""Discrete Mountain Car with the paper's sparse reward (section 5.2)."""

from typing import Any

import numpy as np
from gymnasium.envs.classic_control.mountain_car import MountainCarEnv

__all__ = ["MountainCarSparseEnv"]


class MountainCarSparseEnv(MountainCarEnv):
    """
    Gymnasium's discrete Mountain Car (its physics unchanged) with the paper's reward and spawn range.

    Each step pays ``step_reward`` (-1), except the step that reaches the goal (position >= 0.5, gymnasium's
    ``goal_position``, not the 0.6 clip limit), which pays ``goal_reward`` (+100) instead and terminates.
    The spawn position is uniform in ``[start_low, start_high]`` with zero velocity (reset ``options`` with
    ``"low"`` / ``"high"`` still override it, as in gymnasium). ``info["position"]`` holds the car's
    position and ``info["is_success"]`` whether the goal was reached.

    :param render_mode: as in gymnasium's ``MountainCarEnv``
    :param goal_velocity: velocity needed at the goal, as in gymnasium (0)
    :param step_reward: reward of every step that does not reach the goal
    :param goal_reward: reward of the step that reaches the goal
    :param start_low: lower end of the spawn position range
    :param start_high: upper end of the spawn position range
    """

    def __init__(
        self,
        render_mode: str | None = None,
        goal_velocity: float = 0.0,
        step_reward: float = -1.0,
        goal_reward: float = 100.0,
        start_low: float = -0.6,
        start_high: float = -0.4,
    ) -> None:
        super().__init__(render_mode=render_mode, goal_velocity=goal_velocity)
        if not self.min_position <= start_low <= start_high <= self.max_position:
            raise ValueError(
                f"start_low and start_high must satisfy {self.min_position} <= start_low <= start_high <= "
                f"{self.max_position}, got start_low={start_low}, start_high={start_high}"
            )
        self.step_reward = float(step_reward)
        self.goal_reward = float(goal_reward)
        self.start_low = float(start_low)
        self.start_high = float(start_high)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        :param seed: seed of the spawn-position generator
        :param options: optional ``"low"`` / ``"high"`` spawn bounds for this episode only
        :return: the first observation ``(position, velocity)`` and ``info`` (with ``"position"``)
        """
        bounds = {"low": self.start_low, "high": self.start_high, **(options or {})}
        obs, info = super().reset(seed=seed, options=bounds)
        return obs, {**info, "position": float(self.state[0]), "is_success": False}

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        :param action: 0 (push left), 1 (no push) or 2 (push right)
        :return: observation, reward, terminated, truncated (always ``False``; see ``TimeLimit``), info
        """
        obs, _, terminated, truncated, info = super().step(action)
        reward = self.goal_reward if terminated else self.step_reward
        return obs, reward, terminated, truncated, {**info, "position": float(self.state[0]), "is_success": terminated}
