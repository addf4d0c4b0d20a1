"""
Draw every map of ``sb3_bae.envs.MAZE_MAPS`` top-down (walls, start, goal) from the map itself, no MuJoCo.

Run from the repository root: ``python docs/results/maze_calibration/draw_mazes.py``; it writes
``<maze_name>.png`` next to this file. Axes are in cells (cell size 1); ``maze_size_scaling`` only rescales them.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from sb3_bae.envs import MAZE_MAPS

__all__ = ["draw_maze"]

OUT_DIR = Path(__file__).resolve().parent


def draw_maze(maze_name: str, path: Path) -> None:
    """
    :param maze_name: a key of ``MAZE_MAPS``
    :param path: PNG file to write
    """
    maze_map = MAZE_MAPS[maze_name]
    n_rows, n_cols = len(maze_map), len(maze_map[0])
    walls = np.array([[value == 1 for value in row] for row in maze_map], dtype=float)
    fig, ax = plt.subplots(figsize=(0.45 * n_cols + 1, 0.45 * n_rows + 0.8))
    # Simulation coordinates: the map is centred at the origin, row 0 on top
    extent = (-n_cols / 2, n_cols / 2, -n_rows / 2, n_rows / 2)
    ax.imshow(walls, cmap="Greys", vmin=0, vmax=1.25, extent=extent, interpolation="nearest")
    for (label, color), marker in zip((("r", "tab:green"), ("g", "tab:red")), ("start", "goal")):
        for i, row in enumerate(maze_map):
            for j, value in enumerate(row):
                if value == label:
                    centre = (j + 0.5 - n_cols / 2, n_rows / 2 - i - 0.5)
                    # Goal: gymnasium-robotics' success radius (0.45); start: the ball
                    ax.add_patch(Circle(centre, 0.45 if label == "g" else 0.1, color=color, alpha=0.8, label=marker))
    ax.set_xticks(np.arange(-n_cols / 2, n_cols / 2 + 1))
    ax.set_yticks(np.arange(-n_rows / 2, n_rows / 2 + 1))
    ax.tick_params(labelsize=6)
    ax.grid(color="0.85", linewidth=0.5)
    ax.set_title(f"{maze_name} ({n_rows} x {n_cols} cells)", fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    for name in MAZE_MAPS:
        draw_maze(name, OUT_DIR / f"{name}.png")
