"""
The paper's environments, registered with gymnasium under the ``sb3_bae/`` namespace.

Every setting is a ``gym.make`` keyword argument; the time limit T is the registration's
``max_episode_steps`` (gymnasium's ``TimeLimit``), so ``gym.make(env_id, max_episode_steps=...)`` overrides it.

==================================  ==========================================================================  =====
id                                  setting (paper)                                                             T
==================================  ==========================================================================  =====
``sb3_bae/Unichain-v0``             50 states, observation noise N(0, 0.01), spawn state 2                      200
``sb3_bae/Unichain100-v0``          100 states, noiseless, spawn state 1                                        400
``sb3_bae/UnichainTV-v0``           beyond the paper: Unichain-v0 with a noisy TV in state 4 (staying there     200
                                    shows the encoding of a random state)
``sb3_bae/MountainCarSparse-v0``    discrete Mountain Car, -1 per step, +100 at the goal                        400
``sb3_bae/PointUMaze-v0``           PointMaze U-maze (gymnasium-robotics' U_MAZE), reward 1 at the goal         4000
``sb3_bae/PointUMaze-v1``           the paper's U-maze: the same map at cell size 2, reward 1 at the goal       4000
``sb3_bae/PointMediumMaze-v0``      gymnasium-robotics' corridor-style MEDIUM_MAZE, reward 1 at the goal        5000
``sb3_bae/PointOpenMediumMaze-v0``  the paper's medium maze: 8 x 8 open room, columns and wall ledges,          5000
                                    start and goal in opposite corners, cell size 0.5, reward 1 at the goal
==================================  ==========================================================================  =====

The mazes take ``maze_size_scaling`` (the side of one cell, gymnasium-robotics' argument; 1 unless the table
says otherwise): the calibration of the reactive methods against the paper at several sizes is in
``docs/results/maze_calibration/README.md``.
"""

from typing import Any

import gymnasium as gym

from sb3_bae.envs.maze import MAZE_MAPS, PointMazeSparseEnv, maze_xy_to_cell
from sb3_bae.envs.mountain_car import MountainCarSparseEnv
from sb3_bae.envs.unichain import UnichainEnv

__all__ = [
    "ENV_IDS",
    "MAZE_MAPS",
    "MountainCarSparseEnv",
    "PointMazeSparseEnv",
    "UnichainEnv",
    "maze_xy_to_cell",
    "register_envs",
]

# id -> (entry point, default kwargs, max_episode_steps T)
_REGISTRATIONS: dict[str, tuple[str, dict[str, Any], int]] = {
    "sb3_bae/Unichain-v0": (
        "sb3_bae.envs.unichain:UnichainEnv",
        {"n_states": 50, "start_state": 2, "noise_var": 0.01},
        200,
    ),
    "sb3_bae/Unichain100-v0": (
        "sb3_bae.envs.unichain:UnichainEnv",
        {"n_states": 100, "start_state": 1, "noise_var": 0.0},
        400,
    ),
    # Beyond the paper (issue 14): the noisy chain with a noisy TV two states right of the spawn, away from the goal
    "sb3_bae/UnichainTV-v0": (
        "sb3_bae.envs.unichain:UnichainEnv",
        {"n_states": 50, "start_state": 2, "noise_var": 0.01, "tv_state": 4},
        200,
    ),
    "sb3_bae/MountainCarSparse-v0": ("sb3_bae.envs.mountain_car:MountainCarSparseEnv", {}, 400),
    "sb3_bae/PointUMaze-v0": ("sb3_bae.envs.maze:PointMazeSparseEnv", {"maze_name": "umaze"}, 4000),
    # Cell size 2: where the reactive methods cover about 40% as in the paper (docs/results/maze_calibration, issue 15)
    "sb3_bae/PointUMaze-v1": (
        "sb3_bae.envs.maze:PointMazeSparseEnv",
        {"maze_name": "umaze", "maze_size_scaling": 2.0},
        4000,
    ),
    "sb3_bae/PointMediumMaze-v0": ("sb3_bae.envs.maze:PointMazeSparseEnv", {"maze_name": "medium"}, 5000),
    # Cell size 0.5: where pi-Entropy solves the paper's fraction of seeds (docs/results/maze_calibration, issue 15)
    "sb3_bae/PointOpenMediumMaze-v0": (
        "sb3_bae.envs.maze:PointMazeSparseEnv",
        {"maze_name": "medium_open", "maze_size_scaling": 0.5},
        5000,
    ),
}

ENV_IDS: tuple[str, ...] = tuple(_REGISTRATIONS)


def register_envs() -> None:
    """Register the ``sb3_bae/`` environments with gymnasium (idempotent: registered ids are left alone)."""
    for env_id, (entry_point, kwargs, max_episode_steps) in _REGISTRATIONS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs), max_episode_steps=max_episode_steps)
