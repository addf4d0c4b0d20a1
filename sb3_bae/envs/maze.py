"""Point-mass mazes from gymnasium-robotics with a fixed start, a fixed goal and a sparse reward (section 5.3)."""

import contextlib
import copy
import functools
import io
import math
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["MAZE_MAPS", "PointMazeSparseEnv", "maze_xy_to_cell"]

# gymnasium-robotics map notation: 1 wall, 0 free, "r" reset cell, "g" goal cell. "umaze" and "medium" are
# gymnasium-robotics' U_MAZE and MEDIUM_MAZE (a corridor maze) with the start and the goal fixed at opposite
# ends; "medium_open" is the paper's medium maze (section 5.3, appendix D.3): a square open room, 8 x 8 cells
# inside the walls, with four single-cell columns and three two-cell ledges from the walls, start and goal
# in opposite corners (issue 15).
MAZE_MAPS: dict[str, list[list[int | str]]] = {
    "umaze": [
        [1, 1, 1, 1, 1],
        [1, "g", 0, 0, 1],
        [1, 1, 1, 0, 1],
        [1, "r", 0, 0, 1],
        [1, 1, 1, 1, 1],
    ],
    "medium": [
        [1, 1, 1, 1, 1, 1, 1, 1],
        [1, "r", 0, 1, 1, 0, 0, 1],
        [1, 0, 0, 1, 0, 0, 0, 1],
        [1, 1, 0, 0, 0, 1, 1, 1],
        [1, 0, 0, 1, 0, 0, 0, 1],
        [1, 0, 1, 0, 0, 1, 0, 1],
        [1, 0, 0, 0, 1, 0, "g", 1],
        [1, 1, 1, 1, 1, 1, 1, 1],
    ],
    "medium_open": [
        [1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
        [1, "r", 0, 0, 0, 1, 0, 0, 0, 1],
        [1, 0, 0, 0, 0, 1, 0, 0, 0, 1],
        [1, 0, 0, 1, 0, 0, 0, 1, 0, 1],
        [1, 1, 1, 0, 0, 0, 0, 0, 0, 1],
        [1, 0, 0, 0, 0, 1, 0, 0, 0, 1],
        [1, 0, 1, 0, 0, 0, 0, 1, 1, 1],
        [1, 0, 0, 0, 0, 0, 0, 0, 0, 1],
        [1, 0, 0, 0, 0, 0, 0, 0, "g", 1],
        [1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
    ],
}


def maze_xy_to_cell(
    xy: np.ndarray, maze_map: list[list[int | str]], cell_size: float = 1.0, resolution: int = 1
) -> tuple[int, int]:
    """
    Map a position in the simulation's coordinates to the (row, column) of the grid that cuts every maze
    cell into ``resolution x resolution`` sub-cells (gymnasium-robotics' convention: the map is centred at
    the origin, row 0 is the top, i.e. largest ``y``). With ``resolution=1`` this is the maze cell.

    :param xy: ``(2,)`` position ``(x, y)``
    :param maze_map: the maze map (list of rows)
    :param cell_size: side of one maze cell (gymnasium-robotics' ``maze_size_scaling``)
    :param resolution: sub-cells per maze cell along each axis
    :return: ``(row, col)`` on the sub-cell grid, clipped to the grid
    """
    n_rows, n_cols = len(maze_map), len(maze_map[0])
    sub = cell_size / resolution
    row = math.floor((n_rows * cell_size / 2 - float(xy[1])) / sub)
    col = math.floor((float(xy[0]) + n_cols * cell_size / 2) / sub)
    return min(max(row, 0), n_rows * resolution - 1), min(max(col, 0), n_cols * resolution - 1)


@functools.cache
def _point_maze_class() -> type:
    """
    gymnasium-robotics' ``PointMazeEnv`` with ``maze_size_scaling`` as a constructor argument: ``PointMazeEnv``
    passes ``maze_size_scaling=1`` to ``MazeEnv`` itself, so a class between the two in the MRO replaces it.
    Built on first use so that importing this module does not import gymnasium-robotics.
    """
    # gymnasium-robotics' import prints a notice about Adroit reward versions to stderr, which does not concern us
    with contextlib.redirect_stderr(io.StringIO()):
        from gymnasium_robotics.envs.maze.maze_v4 import MazeEnv
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

    class _ScaledMazeEnv(MazeEnv):
        def __init__(self, **kwargs: Any) -> None:
            super().__init__(**{**kwargs, "maze_size_scaling": self._cell_size})

    class ScaledPointMazeEnv(PointMazeEnv, _ScaledMazeEnv):
        def __init__(self, maze_size_scaling: float = 1.0, **kwargs: Any) -> None:
            self._cell_size = float(maze_size_scaling)
            super().__init__(**kwargs)

    return ScaledPointMazeEnv


class PointMazeSparseEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    gymnasium-robotics' PointMaze (a force-actuated ball) with a fixed start, a fixed goal at the opposite end,
    reward 1 on reaching the goal and termination there (``continuing_task=False``).

    The underlying ``PointMazeEnv`` is built with a map holding one "r" (reset) and one "g" (goal) cell
    (``MAZE_MAPS``). The goal is the centre of the goal cell (gymnasium-robotics' goal noise is removed so
    the goal is the same in every episode, which is why it is left out of the observation); the start is the
    centre of the reset cell plus gymnasium-robotics' uniform noise of ``+- reset_noise`` cells per axis.
    The goal counts as reached within 0.45 of its centre (gymnasium-robotics' threshold, which does not
    grow with the cell size).

    ``maze_size_scaling`` is the side of one maze cell in the simulation's units (gymnasium-robotics' argument
    of that name): the walls, the arena and the start noise grow with it, while the ball, its speed limit,
    the force per action and the goal radius stay the same, so a larger cell makes the same map take more
    steps to cross.

    Observation: flat ``float32`` ``(x, y, vx, vy)``; action: 2-d force in ``[-1, 1]``. ``info["xy"]`` holds
    the ball's position and ``info["is_success"]`` whether the goal was reached. For metrics the map is kept
    as ``maze_map`` (with ``cell_size`` and ``xy_to_cell``).

    :param maze_name: a key of ``MAZE_MAPS``: ``"umaze"``, ``"medium"`` (gymnasium-robotics' corridor-style
        medium maze) or ``"medium_open"`` (the paper's open medium room with columns and ledges)
    :param reset_noise: half-width of the uniform start-position noise, in cells
    :param maze_size_scaling: side of one maze cell (gymnasium-robotics' ``maze_size_scaling``), positive
    :param render_mode: as in gymnasium-robotics (``"human"``, ``"rgb_array"``, ``"depth_array"``)
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 50}

    def __init__(
        self,
        maze_name: str = "umaze",
        reset_noise: float = 0.25,
        render_mode: str | None = None,
        maze_size_scaling: float = 1.0,
    ) -> None:
        if maze_name not in MAZE_MAPS:
            raise ValueError(f"Unknown maze_name {maze_name!r}, expected one of {sorted(MAZE_MAPS)}")
        if not 0 <= reset_noise < 0.5:
            raise ValueError(f"reset_noise must be in [0, 0.5) cells, got {reset_noise}")
        if not maze_size_scaling > 0:
            raise ValueError(f"maze_size_scaling must be positive, got {maze_size_scaling}")
        self.maze_name = maze_name
        self.maze_map = copy.deepcopy(MAZE_MAPS[maze_name])
        self.reset_noise = float(reset_noise)
        self.render_mode = render_mode
        # Built on first use so that registering (and importing sb3_bae) does not pay gymnasium-robotics' import
        self._maze_env = _point_maze_class()(
            maze_map=self.maze_map,
            render_mode=render_mode,
            reward_type="sparse",
            continuing_task=False,
            maze_size_scaling=float(maze_size_scaling),
        )
        # Not a constructor argument: gymnasium-robotics would forward it to MuJoCo
        self._maze_env.position_noise_range = self.reset_noise
        # MuJoCo has compiled the model; gymnasium-robotics leaves its temporary XML file behind otherwise
        with contextlib.suppress(OSError):
            os.remove(self._maze_env.tmp_xml_file_path)
        self.cell_size = float(self._maze_env.maze.maze_size_scaling)
        self.goal_xy = np.asarray(self._maze_env.maze.unique_goal_locations[0], dtype=np.float64).copy()
        self.action_space = self._maze_env.action_space
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)

    @property
    def mujoco_data(self) -> Any:
        """The MuJoCo ``MjData`` of the simulation (``qpos`` = ball position, ``qvel`` = velocity)."""
        return self._maze_env.data

    def xy_to_cell(self, xy: np.ndarray, resolution: int = 1) -> tuple[int, int]:
        """
        :param xy: ``(2,)`` position
        :param resolution: sub-cells per maze cell along each axis
        :return: ``(row, col)`` of the (sub-)cell that holds ``xy``
        """
        return maze_xy_to_cell(xy, self.maze_map, self.cell_size, resolution)

    def _split(self, obs_dict: dict[str, np.ndarray], info: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        xy = obs_dict["achieved_goal"].copy()
        success = bool(np.linalg.norm(xy - self.goal_xy) <= 0.45)
        return obs_dict["observation"].astype(np.float32), {**info, "xy": xy, "is_success": success}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        :param seed: seeds the start-position noise
        :param options: passed to gymnasium-robotics (``"reset_cell"``; a ``"goal_cell"`` is ignored)
        :return: the first observation ``(x, y, vx, vy)`` and ``info`` (with ``"xy"``)
        """
        super().reset(seed=seed)
        obs_dict, info = self._maze_env.reset(seed=seed, options=options)
        # Fixed goal: undo gymnasium-robotics' per-episode goal noise
        self._maze_env.goal = self.goal_xy.copy()
        self._maze_env.update_target_site_pos()
        obs_dict["desired_goal"] = self.goal_xy.copy()
        return self._split(obs_dict, info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        :param action: ``(2,)`` force, clipped to ``[-1, 1]``
        :return: observation, reward (1 at the goal, else 0), terminated (at the goal), truncated (``False``;
            see ``TimeLimit``), info
        """
        obs_dict, reward, terminated, truncated, info = self._maze_env.step(action)
        obs, info = self._split(obs_dict, info)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> Any:
        """Render through gymnasium-robotics (needs ``render_mode``)."""
        return self._maze_env.render()

    def close(self) -> None:
        """Close the MuJoCo simulation and its renderer."""
        self._maze_env.close()
