"""
Visitation maps: where an agent spent its real steps, drawn over the cells of a coverage tracker (the states of
a chain, Mountain Car's position bins, a maze's floor plan), one panel per method, side by side.
"""

from collections.abc import Mapping

import numpy as np

from sb3_bae.metrics.coverage import CoverageTracker

__all__ = ["draw_visitation", "visitation_image"]


def draw_visitation(tracker: CoverageTracker, visits: Mapping[str, np.ndarray], title: str = "") -> "object":
    """
    One panel per entry: the fraction of that entry's steps spent in each cell, on a log colour scale shared by
    all panels (unvisited cells white, walls grey).

    :param tracker: the coverage tracker whose cells the counts are over (``grid`` lays them out)
    :param visits: label -> ``(n_cells,)`` visit counts (e.g. pooled over seeds)
    :param title: the figure's title
    :return: the matplotlib figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fractions = {label: np.asarray(counts, dtype=float) / max(float(np.sum(counts)), 1.0) for label, counts in visits.items()}
    positive = [value for counts in fractions.values() for value in counts if value > 0]
    norm = LogNorm(vmin=min(positive, default=1e-4), vmax=max(positive, default=1.0))
    one_row = tracker.grid(np.zeros(tracker.n_cells)).shape[0] == 1
    n = max(len(fractions), 1)
    if one_row:
        fig, axes = plt.subplots(n, 1, figsize=(10, 0.55 * n + 1.2), squeeze=False, constrained_layout=True)
    else:
        fig, axes = plt.subplots(1, n, figsize=(2.6 * n + 1, 3.2), squeeze=False, constrained_layout=True)
    cmap = plt.get_cmap("viridis").copy()
    cmap.set_bad("lightgrey")
    cmap.set_under("white")
    image = None
    for ax, (label, values) in zip(axes.flat, fractions.items()):
        layout = tracker.grid(np.where(values > 0, values, norm.vmin / 10))
        image = ax.imshow(layout, cmap=cmap, norm=norm, aspect="auto" if one_row else "equal", interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        if one_row:
            ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize="small")
        else:
            ax.set_title(label, fontsize="small")
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), label="fraction of steps", shrink=0.8)
    if title:
        fig.suptitle(title)
    return fig


def visitation_image(tracker: CoverageTracker, visits: Mapping[str, np.ndarray], title: str = "") -> np.ndarray:
    """
    ``draw_visitation`` as an RGB array, for ``stable_baselines3.common.logger.Image(array, "HWC")``.

    :param tracker: the coverage tracker
    :param visits: label -> visit counts
    :param title: the figure's title
    :return: ``(height, width, 3)`` uint8
    """
    import matplotlib.pyplot as plt

    fig = draw_visitation(tracker, visits, title)
    fig.canvas.draw()
    array = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return array
