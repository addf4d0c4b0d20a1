"""
Coverage trackers: the cumulative fraction of an environment's state space visited, per real step.

Each tracker maps a step's ``info`` dict to one cell of a fixed partition of the state space and keeps:

- ``coverage``: after every real step, the fraction of cells visited so far (the reset state counts as
  visited, through ``observe_reset``);
- ``steps_to_goal``: the number of real steps taken up to and including the first step that reached the
  goal (``info["is_success"]``), ``None`` while the goal has not been reached; ``solved`` is whether it was.

Trackers read ``info`` rather than observations, so they stay right under observation wrappers.
"""

from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_bae.common.info_keys import IS_SUCCESS
from sb3_bae.envs.maze import PointMazeSparseEnv, maze_xy_to_cell
from sb3_bae.envs.mountain_car import MountainCarSparseEnv
from sb3_bae.envs.unichain import UnichainEnv

__all__ = ["ChainCoverage", "CoverageTracker", "MazeCoverage", "PositionCoverage", "make_coverage_tracker"]


class CoverageTracker(ABC):
    """
    Base class: a partition of the state space into ``n_cells`` cells and the record of visits to them.

    :param n_cells: number of cells the coverage fraction is taken over
    """

    def __init__(self, n_cells: int) -> None:
        if n_cells < 1:
            raise ValueError(f"n_cells must be positive, got {n_cells}")
        self.n_cells = int(n_cells)
        self.reset()

    @abstractmethod
    def cell(self, info: dict[str, Any]) -> int:
        """
        :param info: a step's or a reset's ``info`` dict
        :return: index in ``[0, n_cells)`` of the cell the environment is in
        """

    def reset(self) -> None:
        """Forget every visit and step."""
        self.visited = np.zeros(self.n_cells, dtype=bool)
        # How often each cell was observed (the reset state and every step's state): where the agent spent its time
        self.visit_counts = np.zeros(self.n_cells, dtype=np.int64)
        self.n_visited = 0
        self.coverage: list[float] = []
        self.steps_to_goal: int | None = None

    @property
    def n_steps(self) -> int:
        """Real steps recorded so far."""
        return len(self.coverage)

    @property
    def solved(self) -> bool:
        """Whether the goal has been reached."""
        return self.steps_to_goal is not None

    @property
    def final_coverage(self) -> float:
        """Fraction of cells visited so far (counting reset states)."""
        return self.n_visited / self.n_cells

    def grid(self, values: np.ndarray) -> np.ndarray:
        """
        Lay per-cell values out as an image for plotting: one row of cells here, the maze's floor plan in
        ``MazeCoverage``.

        :param values: ``(n_cells,)``
        :return: a 2-d float array (NaN where no cell is)
        """
        return np.asarray(values, dtype=float).reshape(1, self.n_cells)

    def _visit(self, info: dict[str, Any]) -> None:
        index = self.cell(info)
        self.visit_counts[index] += 1
        if not self.visited[index]:
            self.visited[index] = True
            self.n_visited += 1

    def observe_reset(self, info: dict[str, Any]) -> None:
        """
        Mark a reset (initial) state as visited; it adds no point to the curve.

        :param info: the ``info`` dict returned by ``reset``
        """
        self._visit(info)

    def observe_step(self, info: dict[str, Any]) -> None:
        """
        Record one real step: mark the new state visited, check the goal, add one point to the curve.

        :param info: the ``info`` dict returned by ``step``
        """
        self._visit(info)
        self.coverage.append(self.final_coverage)
        if self.steps_to_goal is None and info.get(IS_SUCCESS, False):
            self.steps_to_goal = self.n_steps


class ChainCoverage(CoverageTracker):
    """
    Unichain: one cell per chain state, read from ``info["state"]``.

    :param n_states: number of chain states
    """

    def __init__(self, n_states: int) -> None:
        super().__init__(n_states)

    def cell(self, info: dict[str, Any]) -> int:
        state = int(info["state"])
        if not 0 <= state < self.n_cells:
            raise ValueError(f"ChainCoverage: state {state} outside [0, {self.n_cells - 1}]")
        return state


class PositionCoverage(CoverageTracker):
    """
    Mountain Car: ``n_bins`` equal-width bins of the position range, read from ``info["position"]``.

    50 bins over gymnasium's ``[-1.2, 0.6]`` are 0.036 wide, about the distance the car travels in one step
    at a third of its top speed (0.07), fine enough to tell a spread of positions from a few swings.

    :param n_bins: number of position bins
    :param low: lowest position
    :param high: highest position (the car's clip limit; values at ``high`` fall in the last bin)
    """

    def __init__(self, n_bins: int = 50, low: float = -1.2, high: float = 0.6) -> None:
        if not low < high:
            raise ValueError(f"PositionCoverage needs low < high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)
        super().__init__(n_bins)

    def cell(self, info: dict[str, Any]) -> int:
        fraction = (float(info["position"]) - self.low) / (self.high - self.low)
        return int(np.clip(np.floor(fraction * self.n_cells), 0, self.n_cells - 1))


class MazeCoverage(CoverageTracker):
    """
    Point mazes: every free maze cell cut into ``resolution x resolution`` sub-cells, read from ``info["xy"]``.

    Only free sub-cells count (wall cells have none). With the default 4 (sub-cells of a quarter cell, 2.5
    times the ball's radius of 0.1), the U-maze has 7 * 16 = 112 sub-cells and the medium maze 26 * 16 = 416:
    reaching a new one needs real travel rather than jitter, and the fraction still grows smoothly.

    :param maze_map: the maze map (``1`` walls, anything else free)
    :param cell_size: side of one maze cell
    :param resolution: sub-cells per maze cell along each axis
    """

    def __init__(self, maze_map: list[list[int | str]], cell_size: float = 1.0, resolution: int = 4) -> None:
        if resolution < 1:
            raise ValueError(f"resolution must be a positive integer, got {resolution}")
        self.maze_map = [list(row) for row in maze_map]
        self.cell_size = float(cell_size)
        self.resolution = int(resolution)
        free = np.array([[value != 1 for value in row] for row in self.maze_map], dtype=bool)
        fine = np.kron(free, np.ones((self.resolution, self.resolution), dtype=bool))
        # Index of each free sub-cell on the fine grid, -1 for walls
        self._index = np.full(fine.shape, -1, dtype=np.int64)
        self._index[fine] = np.arange(int(fine.sum()))
        super().__init__(int(fine.sum()))

    def grid(self, values: np.ndarray) -> np.ndarray:
        """
        :param values: ``(n_cells,)``, one per free sub-cell
        :return: the fine grid of sub-cells (rows as in the maze map, row 0 at the top), NaN on walls
        """
        image = np.full(self._index.shape, np.nan)
        free = self._index >= 0
        image[free] = np.asarray(values, dtype=float)[self._index[free]]
        return image

    def cell(self, info: dict[str, Any]) -> int:
        row, col = maze_xy_to_cell(np.asarray(info["xy"]), self.maze_map, self.cell_size, self.resolution)
        index = int(self._index[row, col])
        if index < 0:
            # The ball's centre cannot enter a wall; a position there is the boundary, counted as its nearest
            # free sub-cell so that a contact never raises
            rows, cols = np.nonzero(self._index >= 0)
            nearest = int(np.argmin((rows - row) ** 2 + (cols - col) ** 2))
            index = int(self._index[rows[nearest], cols[nearest]])
        return index


def make_coverage_tracker(
    env: str | gym.Env | VecEnv, env_kwargs: dict[str, Any] | None = None, **tracker_kwargs: Any
) -> CoverageTracker:
    """
    Build the coverage tracker that fits an environment.

    :param env: an env id (built once with ``gym.make`` to read its settings), a gymnasium env (wrappers
        allowed) or a VecEnv (its first env is read)
    :param env_kwargs: ``gym.make`` keyword arguments, when ``env`` is an id
    :param tracker_kwargs: passed to the tracker (``n_bins``, ``resolution``, ...)
    :return: a fresh tracker
    """
    if isinstance(env, str):
        made = gym.make(env, **(env_kwargs or {}))
        try:
            return make_coverage_tracker(made, **tracker_kwargs)
        finally:
            made.close()
    base = env.get_attr("unwrapped", indices=[0])[0] if isinstance(env, VecEnv) else env.unwrapped
    if isinstance(base, UnichainEnv):
        return ChainCoverage(base.n_states, **tracker_kwargs)
    if isinstance(base, MountainCarSparseEnv):
        return PositionCoverage(**{"low": base.min_position, "high": base.max_position, **tracker_kwargs})
    if isinstance(base, PointMazeSparseEnv):
        return MazeCoverage(base.maze_map, base.cell_size, **tracker_kwargs)
    raise ValueError(
        f"No coverage tracker for {type(base).__name__}; known: UnichainEnv, MountainCarSparseEnv, PointMazeSparseEnv"
    )
