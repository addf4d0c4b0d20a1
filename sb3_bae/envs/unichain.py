"""The Unichain environment (section 5.1 and appendix D.1 of the paper)."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["UnichainEnv"]


class UnichainEnv(gym.Env[np.ndarray, np.int64]):
    """
    A chain of ``n_states`` states in a line; the agent moves left, stays, or moves right.

    Dynamics: action 0 moves one state left, 1 stays, 2 moves one state right; the two ends are walls (a move
    into a wall leaves the state unchanged). Rewards are sparse and depend on the state reached (appendix D.1):
    0.001 for the first state 0 (the "reward trap"), 1 for the last state ``n_states - 1`` (which terminates
    the episode), 0 otherwise. Truncation at T is left to gymnasium's ``TimeLimit`` (set by the registration).

    Observation: the paper's two-variable continuous encoding of the integer state ``s``,
    ``(theta, sin(theta))`` with ``theta = 2 pi s / n_states``, as ``float32``. With ``noise_var > 0`` every
    returned observation (after ``reset`` and after each ``step``) is that encoding plus independent
    Gaussian noise ``N(0, noise_var)`` on each of the two coordinates; the integer state itself moves
    deterministically, so the noise is purely aleatoric in what the agent sees. ``info["state"]`` always
    holds the true integer state, and ``info["is_success"]`` whether the last state was reached.

    The noisy TV (``tv_state``, beyond the paper): staying in that state "watches the TV", whose next observation
    is pure noise, the encoding of a state of the chain drawn uniformly at random (plus the observation noise);
    the true state does not change and ``info["tv"]`` is ``True`` after such a step. A prediction-error bonus is
    drawn to it forever; the information gain about the dynamics should not be (Proposition 2.1).

    :param n_states: number of states ``L`` (at least 3)
    :param start_state: the spawn state ``s_0`` (0-based)
    :param noise_var: variance of the Gaussian observation noise (0 for none)
    :param trap_reward: reward for reaching state 0
    :param goal_reward: reward for reaching the last state
    :param tv_state: the state holding the noisy TV (0-based, not the last state), ``None`` for none
    :param render_mode: ``None``, ``"ansi"`` (a text picture of the chain) or ``"rgb_array"`` (a strip image)
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        n_states: int = 50,
        start_state: int = 2,
        noise_var: float = 0.0,
        trap_reward: float = 0.001,
        goal_reward: float = 1.0,
        tv_state: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if int(n_states) != n_states or n_states < 3:
            raise ValueError(f"n_states must be an integer >= 3, got {n_states}")
        if int(start_state) != start_state or not 0 <= start_state < n_states:
            raise ValueError(f"start_state must be an integer in [0, n_states - 1] = [0, {n_states - 1}], got {start_state}")
        if tv_state is not None and (int(tv_state) != tv_state or not 0 <= tv_state < n_states - 1):
            raise ValueError(f"tv_state must be None or an integer in [0, n_states - 2] = [0, {n_states - 2}], got {tv_state}")
        if not np.isfinite(noise_var) or noise_var < 0:
            raise ValueError(f"noise_var must be a finite non-negative variance, got {noise_var}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.n_states = int(n_states)
        self.start_state = int(start_state)
        self.noise_var = float(noise_var)
        self.trap_reward = float(trap_reward)
        self.goal_reward = float(goal_reward)
        self.tv_state = None if tv_state is None else int(tv_state)
        self.render_mode = render_mode

        self.action_space = spaces.Discrete(3)
        if self.noise_var > 0:
            # Gaussian noise is unbounded
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        else:
            high = np.array([2 * np.pi * (self.n_states - 1) / self.n_states, 1.0], dtype=np.float32)
            self.observation_space = spaces.Box(np.array([0.0, -1.0], dtype=np.float32), high, dtype=np.float32)
        self.state = self.start_state

    def encode(self, state: int | np.ndarray) -> np.ndarray:
        """
        The noiseless observation of one or several integer states.

        :param state: integer state(s)
        :return: ``(..., 2)`` array ``(theta, sin theta)``, ``theta = 2 pi s / n_states``
        """
        theta = 2 * np.pi * np.asarray(state, dtype=np.float64) / self.n_states
        return np.stack([theta, np.sin(theta)], axis=-1).astype(np.float32)

    def _observation(self, watching_tv: bool = False) -> np.ndarray:
        shown = int(self.np_random.integers(self.n_states)) if watching_tv else self.state
        obs = self.encode(shown)
        if self.noise_var > 0:
            obs = (obs + self.np_random.normal(0.0, np.sqrt(self.noise_var), size=2)).astype(np.float32)
        return obs

    def _info(self, watching_tv: bool = False) -> dict[str, Any]:
        info: dict[str, Any] = {"state": self.state, "is_success": self.state == self.n_states - 1}
        if self.tv_state is not None:
            info["tv"] = watching_tv
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        :param seed: seed of the observation-noise generator
        :param options: unused
        :return: the first observation and ``info`` (with ``"state"``)
        """
        super().reset(seed=seed)
        self.state = self.start_state
        return self._observation(), self._info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        :param action: 0 (left), 1 (stay) or 2 (right)
        :return: observation, reward, terminated, truncated (always ``False``; see ``TimeLimit``), info
        """
        if not self.action_space.contains(action):
            raise ValueError(f"UnichainEnv: invalid action {action!r}, expected 0, 1 or 2")
        watching_tv = self.tv_state is not None and self.state == self.tv_state and int(action) == 1
        self.state = int(np.clip(self.state + int(action) - 1, 0, self.n_states - 1))
        terminated = self.state == self.n_states - 1
        if terminated:
            reward = self.goal_reward
        elif self.state == 0:
            reward = self.trap_reward
        else:
            reward = 0.0
        return self._observation(watching_tv), reward, terminated, False, self._info(watching_tv)

    def render(self) -> str | np.ndarray | None:
        """
        Picture the chain: ``"ansi"`` gives a string (``o`` the agent, ``G`` the goal), ``"rgb_array"`` a
        ``(10, 10 * n_states, 3)`` image (grey states, green goal, red agent).
        """
        if self.render_mode == "ansi":
            cells = ["."] * self.n_states
            cells[-1] = "G"
            cells[self.state] = "o"
            return "".join(cells)
        if self.render_mode == "rgb_array":
            width = 10
            image = np.full((width, width * self.n_states, 3), 200, dtype=np.uint8)
            image[:, width * (self.n_states - 1) :] = (60, 180, 75)
            image[:, width * self.state : width * (self.state + 1)] = (230, 25, 75)
            image[:, ::width] = 0
            return image
        return None
