"""The mazes' cell size (``maze_size_scaling``) and the paper's open medium maze (issue 15, item 1)."""

from collections import deque

import gymnasium as gym
import numpy as np
import pytest

from sb3_bae.envs import MAZE_MAPS, PointMazeSparseEnv, maze_xy_to_cell
from sb3_bae.metrics.coverage import MazeCoverage, make_coverage_tracker


def _cells(maze_map, value):
    return [(i, j) for i, row in enumerate(maze_map) for j, cell in enumerate(row) if cell == value]


def _shortest_path(maze_map):
    """Length in cell moves of the shortest 4-connected path from "r" to "g", ``None`` when there is none."""
    (start,), (goal,) = _cells(maze_map, "r"), _cells(maze_map, "g")
    distance = {start: 0}
    queue = deque([start])
    while queue:
        row, col = queue.popleft()
        if (row, col) == goal:
            return distance[goal]
        for d_row, d_col in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nxt = (row + d_row, col + d_col)
            if maze_map[nxt[0]][nxt[1]] != 1 and nxt not in distance:
                distance[nxt] = distance[(row, col)] + 1
                queue.append(nxt)
    return None


@pytest.mark.parametrize("maze_name", sorted(MAZE_MAPS))
def test_maze_maps_are_walled_and_solvable(maze_name):
    maze_map = MAZE_MAPS[maze_name]
    n_rows, n_cols = len(maze_map), len(maze_map[0])
    assert all(len(row) == n_cols for row in maze_map)
    assert all(
        value == 1 for value in maze_map[0] + maze_map[-1] + [row[0] for row in maze_map] + [row[-1] for row in maze_map]
    )
    assert len(_cells(maze_map, "r")) == 1 and len(_cells(maze_map, "g")) == 1
    assert set(value for row in maze_map for value in row) <= {0, 1, "r", "g"}
    assert _shortest_path(maze_map) is not None
    assert n_rows >= 5


def test_open_medium_maze_is_the_papers():
    maze_map = MAZE_MAPS["medium_open"]
    # A square room, 8 x 8 cells inside the walls, start and goal in opposite corners
    assert len(maze_map) == len(maze_map[0]) == 10
    assert _cells(maze_map, "r") == [(1, 1)] and _cells(maze_map, "g") == [(8, 8)]
    interior = np.array([[value == 1 for value in row[1:-1]] for row in maze_map[1:-1]])
    # Open: most of the room is free, and a corner-to-corner path of 14 cell moves remains
    assert 4 <= interior.sum() <= 16
    assert _shortest_path(maze_map) == 14
    # Obstacles are columns (no wall neighbour) and ledges (attached to the outer wall)
    touching_wall = [
        (i, j) for i, j in zip(*np.nonzero(interior)) if i in (0, interior.shape[0] - 1) or j in (0, interior.shape[1] - 1)
    ]
    assert touching_wall and len(touching_wall) < interior.sum()


def test_open_medium_maze_registration():
    env = gym.make("sb3_bae/PointOpenMediumMaze-v0")
    assert env.spec.max_episode_steps == 5000
    base = env.unwrapped
    assert isinstance(base, PointMazeSparseEnv)
    # Registered at the calibrated cell size (docs/results/maze_calibration)
    assert base.maze_map == MAZE_MAPS["medium_open"] and base.cell_size == 0.5
    np.testing.assert_allclose(base.goal_xy, [0.5 * 3.5, -0.5 * 3.5])
    _, info = env.reset(seed=0)
    assert base.xy_to_cell(info["xy"]) == (1, 1) and base.xy_to_cell(base.goal_xy) == (8, 8)
    tracker = make_coverage_tracker(env)
    assert tracker.n_cells == (64 - 10) * 16
    env.close()


@pytest.mark.parametrize("scaling", [2.0, 3.0])
def test_maze_size_scaling_grows_the_arena(scaling):
    small = gym.make("sb3_bae/PointUMaze-v0")
    large = gym.make("sb3_bae/PointUMaze-v0", maze_size_scaling=scaling)
    assert small.unwrapped.cell_size == 1.0 and large.unwrapped.cell_size == scaling
    # Everything placed by the map scales with the cell: goal, start, the arena's extent
    np.testing.assert_allclose(large.unwrapped.goal_xy, scaling * small.unwrapped.goal_xy)
    goal_cell = _cells(MAZE_MAPS["umaze"], "g")[0]
    assert large.unwrapped.xy_to_cell(large.unwrapped.goal_xy) == goal_cell
    for seed in range(3):
        _, info = large.reset(seed=seed)
        assert large.unwrapped.xy_to_cell(info["xy"]) == _cells(MAZE_MAPS["umaze"], "r")[0]
    # Pushing right along the bottom corridor, the ball stops at the right wall, further out in the larger maze
    reach = {}
    for name, env in (("small", small), ("large", large)):
        env.reset(seed=0)
        for _ in range(300):
            obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
        reach[name] = float(obs[0])
        env.close()
    # Right wall's inner face: 1.5 cells right of the origin; the ball (radius 0.1) stops against it
    np.testing.assert_allclose(reach["small"], 1.5 - 0.1, atol=0.02)
    np.testing.assert_allclose(reach["large"], 1.5 * scaling - 0.1, atol=0.02)


def test_coverage_cells_follow_the_cell_size():
    scaling = 2.0
    tracker = make_coverage_tracker("sb3_bae/PointUMaze-v0", {"maze_size_scaling": scaling}, resolution=2)
    assert isinstance(tracker, MazeCoverage)
    assert tracker.cell_size == scaling and tracker.n_cells == 7 * 4
    maze_map = MAZE_MAPS["umaze"]
    # Centre of cell (3, 2) (bottom corridor, middle) in the scaled maze: x = 0, y = -2 * scaling / 2 ... 5 x 5 map
    centre = np.array([(2 + 0.5) * scaling - 2.5 * scaling, 2.5 * scaling - (3 + 0.5) * scaling])
    assert maze_xy_to_cell(centre, maze_map, scaling) == (3, 2)
    # A quarter cell left and up of the centre is sub-cell (6, 4) at resolution 2; at cell size 1 it is elsewhere
    point = centre + np.array([-0.25, 0.25]) * scaling
    assert maze_xy_to_cell(point, maze_map, scaling, resolution=2) == (6, 4)
    assert maze_xy_to_cell(point, maze_map, 1.0, resolution=2) != (6, 4)
    # Walking the bottom corridor of the large maze visits its 3 cells x 2 x 2 sub-cells; at cell size 1 the same
    # positions would fall outside the corridor
    for x in np.linspace(-1.5 * scaling + 0.1, 1.5 * scaling - 0.1, 50):
        for dy in (-0.3, 0.3):
            tracker.observe_step({"xy": np.array([x, centre[1] + dy * scaling])})
    assert tracker.n_visited == 12


def test_maze_size_scaling_must_be_positive():
    with pytest.raises(ValueError, match="maze_size_scaling"):
        PointMazeSparseEnv(maze_size_scaling=0.0)
