"""
What a BAE agent believes, step by step: a diagnostic for runs that stall.

Two records, made at chosen real steps right after that step's planning update:

- ``BeliefMapCallback``, for any env: a picture per recorded step with, for each action, a heat map of the
  dynamics model's expected information gain over a grid of one or two chosen state dimensions (the others
  fixed, by default at the current state), the visited states, and the last planning phase's imagined
  trajectories. It is saved as a PNG and written as the TensorBoard image ``bae/belief``.
- ``ChainProfileCallback``, for the Unichain: text profiles of the information gain and predicted move of each
  action in every chain state, the policy's probability of "right", and where the imagined states went.

Command line (``python -m sb3_bae.experiments.unichain_profile`` is the same command)::

    python -m sb3_bae.experiments.belief_profile --dynamics deep_kernel --seed 0 --steps 60 --every 5
    python -m sb3_bae.experiments.belief_profile --env sb3_bae/MountainCarSparse-v0 --dynamics svgp \\
        --steps 300 --at 60 150 300 --dim-names position velocity --action-names left none right \\
        --out docs/results/mountain_car_belief

On a Unichain it prints one text block every ``--every`` steps (states sub-sampled by ``--stride``); with
``--out`` it draws the pictures, at the steps ``--at`` or else every ``--every`` steps, over ``--dims``
(default ``0 1``) and ``--ranges`` (default: the observation space's bounds where finite, else the box
imagination is clipped to, the visited range widened by ``imagined_obs_margin``). ``--method-kwargs`` takes
BAEPPO keyword arguments as JSON, e.g. ``'{"imagined_sampling": "epistemic"}'``.
"""

import argparse
import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Image, TensorBoardOutputFormat

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO
from sb3_bae.envs.unichain import UnichainEnv
from sb3_bae.experiments.methods_bae import make_bae

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "BeliefMap",
    "BeliefMapCallback",
    "ChainProfile",
    "ChainProfileCallback",
    "belief_map",
    "belief_run",
    "figure_array",
    "main",
    "plot_belief",
    "profile_run",
]

ACTION_NAMES = ("left", "stay", "right")
# The TensorBoard image of ``BeliefMapCallback``, kept out of the text outputs.
BELIEF_KEY = "bae/belief"
BELIEF_EXCLUDE = ("stdout", "log", "json", "csv")


# ----------------------------------------------------------------------------------------------------------
# The Unichain: text profiles along the chain


@dataclass
class ChainProfile:
    """
    The agent's view of the chain after one real step.

    :param step: real step
    :param state: the true state the agent is in
    :param visited: sorted true states visited so far
    :param information_gain: ``(3, n_states)`` EIG of each action in each state
    :param predicted_move: ``(3, n_states)`` predicted mean change of the state index per action
    :param aleatoric_var: ``(obs_dim,)`` learned noise variance (env units) at the current state, action "stay"
    :param prob_right: ``(n_states,)`` the policy's probability of "right" per state
    :param imagined_states: quantiles (5, 25, 50, 75, 95 %) of the state index over the imagined batch
    """

    step: int
    state: int
    visited: list[int]
    information_gain: np.ndarray
    predicted_move: np.ndarray
    aleatoric_var: np.ndarray
    prob_right: np.ndarray
    imagined_states: np.ndarray

    def format(self, stride: int = 3) -> str:
        """A text block, every ``stride``-th state."""
        columns = slice(None, None, stride)

        def rounded(values: np.ndarray, digits: int) -> list[float]:
            return np.round(np.asarray(values, dtype=np.float64), digits).tolist()

        lines = [
            f"step {self.step}: state {self.state}, visited {len(self.visited)} states "
            f"[{self.visited[0]}, {self.visited[-1]}], noise var {rounded(self.aleatoric_var, 4)}",
            f"  imagined state quantiles (5/25/50/75/95%): {rounded(self.imagined_states, 1)}",
            f"  states            {np.arange(self.prob_right.shape[0])[columns].tolist()}",
        ]
        for index, name in enumerate(ACTION_NAMES):
            if name != "stay":
                lines.append(f"  EIG({name:5s})       {rounded(self.information_gain[index, columns], 2)}")
                lines.append(f"  move({name:5s})      {rounded(self.predicted_move[index, columns], 1)}")
        lines.append(f"  pi(right)         {rounded(self.prob_right[columns], 2)}")
        return "\n".join(lines)


class ChainProfileCallback(BaseCallback):
    """
    Record a ``ChainProfile`` every ``every`` real steps of a ``BAEPPO`` run on a single Unichain env.

    :param every: record at real steps that are multiples of this (after the warm-up)
    :param verbose: 1 prints each profile as it is recorded
    :param stride: state sub-sampling of the printed profiles
    """

    def __init__(self, every: int = 5, verbose: int = 0, stride: int = 3) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be positive, got {every}")
        self.every = every
        self.stride = stride
        self.profiles: list[ChainProfile] = []
        self._visited: set[int] = set()

    def _init_callback(self) -> None:
        if not isinstance(self.model, BAEPPO):
            raise TypeError(f"ChainProfileCallback needs a BAEPPO model, got {type(self.model).__name__}")
        chain = self.training_env.get_attr("unwrapped")[0]  # type: ignore[union-attr]
        if not isinstance(chain, UnichainEnv):
            raise TypeError(f"ChainProfileCallback needs a Unichain env, got {type(chain).__name__}")
        self.chain = chain

    def _on_step(self) -> bool:
        self._visited.add(int(self.locals["infos"][0]["state"]))
        model = self.model
        assert isinstance(model, BAEPPO)
        if self.num_timesteps % self.every != 0 or self.num_timesteps <= model.learning_starts:
            return True
        self.profiles.append(self._profile(model))
        if self.verbose:
            print(self.profiles[-1].format(self.stride))
        return True

    @th.no_grad()
    def _profile(self, model: BAEPPO) -> ChainProfile:
        n_states = self.chain.n_states
        obs = th.as_tensor(self.chain.encode(np.arange(n_states)), device=model.device)
        per_state = 2 * np.pi / n_states  # theta per state
        gains, moves = [], []
        for action in range(3):
            actions = th.full((n_states,), action, device=model.device)
            prediction = model.dynamics.predict(obs, actions)
            gains.append(model.dynamics.information_gain(obs, actions).cpu().numpy())
            moves.append(((prediction.mean[:, 0] - obs[:, 0]) / per_state).cpu().numpy())
        state = int(self.chain.state)
        noise = model.dynamics.predict(obs[state : state + 1], th.ones(1, device=model.device)).aleatoric_var[0]
        probs = model.policy.get_distribution(obs).distribution.probs[:, 2]  # type: ignore[attr-defined]
        buffer = model.imagined_buffer
        imagined = buffer.observations.reshape(-1, obs.shape[1])[:, 0] / per_state
        return ChainProfile(
            step=self.num_timesteps,
            state=state,
            visited=sorted(self._visited),
            information_gain=np.stack(gains),
            predicted_move=np.stack(moves),
            aleatoric_var=noise.cpu().numpy(),
            prob_right=probs.cpu().numpy(),
            imagined_states=np.quantile(imagined, [0.05, 0.25, 0.5, 0.75, 0.95]),
        )


# ----------------------------------------------------------------------------------------------------------
# Any env: the information gain over a 1-d or 2-d slice of the state space, as a picture

# Inches per action panel of a belief picture, and the extra width of its colour bar.
PANEL_SIZE = (4.0, 3.6)
COLORBAR_WIDTH = 1.0
# Observation bounds at least this large count as none (the grid then spans imagination's box).
UNBOUNDED = 1e6


@dataclass
class BeliefMap:
    """
    The dynamics model's information gain over a grid of one or two state dimensions after one real step,
    with the real and the imagined states (all in the agent's units).

    :param step: real step
    :param dims: the chosen state dimensions, ``(x,)`` or ``(x, y)``
    :param grid: the grid's coordinates along each chosen dimension
    :param fixed: ``(obs_dim,)`` the state whose other dimensions the grid keeps
    :param state: ``(obs_dim,)`` the current real state
    :param action_names: one name per evaluated action
    :param information_gain: ``(n_actions, n_y, n_x)`` EIG of each action at each grid point: ``[a, i, j]`` is
        at ``x = grid[0][j]`` and ``y = grid[1][i]`` (``n_y = 1`` for one dimension)
    :param visited: ``(n, obs_dim)`` the real states visited so far
    :param imagined: ``(J, K, obs_dim)`` the last planning phase's imagined states (K trajectories of J
        steps), None before the first plan
    :param imagined_starts: ``(J, K)`` 1 where an imagined trajectory (re)starts from the real state, or None
    """

    step: int
    dims: tuple[int, ...]
    grid: list[np.ndarray]
    fixed: np.ndarray
    state: np.ndarray
    action_names: list[str]
    information_gain: np.ndarray
    visited: np.ndarray
    imagined: np.ndarray | None = None
    imagined_starts: np.ndarray | None = None

    def grid_points(self) -> np.ndarray:
        """The grid as states, ``(n_y, n_x, obs_dim)``: ``fixed`` with the chosen dimensions set."""
        axes = np.meshgrid(*self.grid, indexing="xy") if len(self.dims) == 2 else [self.grid[0][None, :]]
        points = np.broadcast_to(self.fixed, (*axes[0].shape, self.fixed.shape[0])).copy()
        for dim, values in zip(self.dims, axes):
            points[..., dim] = values
        return points


def _check_dims(dims: Sequence[int], obs_dim: int | None = None) -> tuple[int, ...]:
    chosen = tuple(int(dim) for dim in dims)
    in_range = obs_dim is None or all(0 <= dim < obs_dim for dim in chosen)
    if not 1 <= len(chosen) <= 2 or len(set(chosen)) != len(chosen) or not in_range:
        where = f" in [0, {obs_dim})" if obs_dim is not None else ""
        raise ValueError(f"dims must be one or two distinct state dimensions{where}, got {list(dims)}")
    return chosen


def _check_picture_options(
    observation_space: spaces.Space,
    action_space: spaces.Space,
    dims: Sequence[int],
    fixed: np.ndarray | None,
    actions: Sequence[Any] | None,
    action_names: Sequence[str] | None,
    dim_names: Sequence[str] | None,
) -> tuple[int, ...]:
    """
    Check a picture's options against the spaces before a run, so that a wrong one fails at once rather than at
    the first picture.

    :param observation_space: the env's (flat ``Box``) observation space
    :param action_space: the env's action space
    :param dims: one or two state dimensions
    :param fixed: ``(obs_dim,)`` values of the other dimensions, or None
    :param actions: the actions to evaluate, None for the defaults
    :param action_names: one name per action, or None
    :param dim_names: one name per chosen dimension, or None
    :return: the chosen dimensions
    :raises ValueError: naming the option that does not fit
    """
    obs_dim = int(observation_space.shape[0])  # type: ignore[index]
    chosen = _check_dims(dims, obs_dim)
    if fixed is not None and np.asarray(fixed).reshape(-1).shape != (obs_dim,):
        raise ValueError(f"fixed must have the observation's {obs_dim} values, got {np.asarray(fixed).size}")
    n_actions = len(actions) if actions is not None else len(_default_actions(action_space)[0])
    if action_names is not None and len(action_names) != n_actions:
        raise ValueError(f"action_names must name each of the {n_actions} actions, got {list(action_names)}")
    if dim_names is not None and len(dim_names) != len(chosen):
        raise ValueError(f"dim_names must name each of the chosen dimensions {list(chosen)}, got {list(dim_names)}")
    return chosen


def _default_actions(action_space: spaces.Space) -> tuple[list[Any], list[str]]:
    """Every action of a Discrete space; the low end, the middle and the high end of a Box."""
    if isinstance(action_space, spaces.Discrete):
        actions = [int(action_space.start) + index for index in range(int(action_space.n))]
        return actions, [str(action) for action in actions]
    assert isinstance(action_space, spaces.Box)
    low = np.where(np.isfinite(action_space.low), action_space.low, -1.0)
    high = np.where(np.isfinite(action_space.high), action_space.high, 1.0)
    actions = [low, (low + high) / 2, high]
    return actions, [str(np.round(action, 2).tolist()) for action in actions]


def _default_ranges(model: BAEPPO, dims: tuple[int, ...]) -> list[tuple[float, float]]:
    """The observation space's bounds where finite (below ``UNBOUNDED``), else the box imagination is clipped to."""
    space_low, space_high = model._observation_bounds()  # in the agent's units, also under VecNormalize
    seen_low, seen_high = model.imagined_obs_bounds()
    ranges = []
    for dim in dims:
        # Some envs mark "unbounded" with float32's largest value (CartPole's velocities) rather than inf.
        low = float(space_low[dim]) if abs(float(space_low[dim])) < UNBOUNDED else float(seen_low[dim])
        high = float(space_high[dim]) if abs(float(space_high[dim])) < UNBOUNDED else float(seen_high[dim])
        if not high - low > 1e-6:  # one state seen and no margin
            low, high = low - 0.5, high + 0.5
        ranges.append((low, high))
    return ranges


@th.no_grad()
def belief_map(
    model: BAEPPO,
    state: np.ndarray,
    dims: Sequence[int] = (0, 1),
    ranges: Sequence[tuple[float, float]] | None = None,
    resolution: int = 50,
    fixed: np.ndarray | None = None,
    actions: Sequence[Any] | None = None,
    action_names: Sequence[str] | None = None,
) -> BeliefMap:
    """
    The ``BeliefMap`` of a ``BAEPPO`` model now: ``model.dynamics.information_gain`` of each action over a
    ``resolution``-point grid per chosen dimension, the visited states and the latest imagined batch.

    :param model: the agent
    :param state: ``(obs_dim,)`` the current real state (agent units)
    :param dims: one or two state dimensions to span
    :param ranges: ``(low, high)`` per chosen dimension; None for the observation space's bounds where finite,
        else the box imagination is clipped to (the visited range widened by ``imagined_obs_margin``)
    :param resolution: grid points per chosen dimension
    :param fixed: ``(obs_dim,)`` the values of the other dimensions; None for ``state``
    :param actions: the actions to evaluate; None for every action of a Discrete space, or the low end, the
        middle and the high end of a Box
    :param action_names: one name per action; None for the actions themselves
    :return: the map
    """
    obs_dim = int(model.observation_space.shape[0])  # type: ignore[index]
    dims = _check_picture_options(model.observation_space, model.action_space, dims, fixed, actions, action_names, None)
    state = np.asarray(state, dtype=np.float32).reshape(-1)
    if state.shape != (obs_dim,):
        raise ValueError(f"state must have the observation's {obs_dim} values, got {state.shape[0]}")
    fixed = state if fixed is None else np.asarray(fixed, dtype=np.float32).reshape(-1)
    if resolution < 2:
        raise ValueError(f"resolution must be at least 2, got {resolution}")
    if ranges is None:
        ranges = _default_ranges(model, dims)
    ranges = [tuple(float(value) for value in pair) for pair in ranges]
    if len(ranges) != len(dims) or not all(len(pair) == 2 and pair[0] < pair[1] for pair in ranges):
        raise ValueError(f"ranges must give one (low, high) with low < high per chosen dimension {dims}, got {ranges}")
    default_actions, default_names = _default_actions(model.action_space)
    if actions is None:
        actions, names = default_actions, list(action_names or default_names)
    else:
        names = list(action_names or [str(np.round(action, 2).tolist()) for action in actions])

    belief = BeliefMap(
        step=int(model.num_timesteps),
        dims=dims,
        grid=[np.linspace(low, high, resolution, dtype=np.float32) for low, high in ranges],
        fixed=fixed,
        state=state,
        action_names=names,
        information_gain=np.empty(0),
        visited=model.planning_dataset().observations.cpu().numpy().copy(),
    )
    points = belief.grid_points()
    obs = th.as_tensor(points.reshape(-1, obs_dim), device=model.device)
    gains = []
    for action in actions:
        if isinstance(model.action_space, spaces.Discrete):
            batch = th.full((obs.shape[0],), int(action), device=model.device)
        else:
            batch = th.as_tensor(np.asarray(action, dtype=np.float32), device=model.device).expand(obs.shape[0], -1)
        gains.append(model.dynamics.information_gain(obs, batch).cpu().numpy().reshape(points.shape[:2]))
    belief.information_gain = np.stack(gains)
    buffer = model.imagined_buffer
    if buffer is not None:
        belief.imagined = np.array(buffer.observations, copy=True)
        belief.imagined_starts = np.array(buffer.episode_starts, copy=True)
    return belief


def _edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges around evenly spaced grid coordinates."""
    half = (centres[1] - centres[0]) / 2
    return np.concatenate([centres[:1] - half, (centres[1:] + centres[:-1]) / 2, centres[-1:] + half])


def _pieces(trajectory: np.ndarray, starts: np.ndarray | None) -> list[np.ndarray]:
    """An imagined trajectory cut where it restarts from the real state after a termination."""
    cuts = [] if starts is None else [index for index in range(1, len(trajectory)) if starts[index]]
    return np.split(trajectory, cuts)


def plot_belief(belief: BeliefMap, dim_names: Sequence[str] | None = None, title: str = "", dpi: int = 100) -> "Figure":
    """
    One panel per action: the information gain as a heat map (one colour scale for all), the visited states,
    the imagined trajectories as lines, the current state as a star. With one dimension, the vertical axis
    is the imagined step and the visited states lie along the bottom.

    :param belief: the map
    :param dim_names: a name per chosen dimension for the axes; None for ``obs[i]``
    :param title: first part of the figure's title (e.g. the env and the method)
    :param dpi: dots per inch; the figure is ``PANEL_SIZE`` inches per action plus ``COLORBAR_WIDTH`` wide
    :return: a matplotlib figure on the Agg canvas (no display needed)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(dim_names) if dim_names is not None else [f"obs[{dim}]" for dim in belief.dims]
    if len(names) != len(belief.dims):
        raise ValueError(f"dim_names must name each of the chosen dimensions {belief.dims}, got {names}")
    one_d = len(belief.dims) == 1
    n_actions = len(belief.action_names)
    width, height = PANEL_SIZE
    fig = Figure(figsize=(width * n_actions + COLORBAR_WIDTH, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n_actions, sharex=True, sharey=True, squeeze=False)[0]
    horizon = belief.imagined.shape[0] if belief.imagined is not None else 1
    x_edges = _edges(belief.grid[0])
    y_edges = np.array([-0.5, horizon - 0.5]) if one_d else _edges(belief.grid[1])
    vmax = max(float(belief.information_gain.max()), 1e-12)

    def position(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plot coordinates of states ``(..., obs_dim)``: the chosen dimensions, or dimension and step."""
        x = states[..., belief.dims[0]]
        return x, (np.arange(len(states)) if one_d else states[..., belief.dims[1]])

    mesh = None
    for index, (ax, action, gain) in enumerate(zip(axes, belief.action_names, belief.information_gain)):
        mesh = ax.pcolormesh(x_edges, y_edges, gain, cmap="viridis", vmin=0.0, vmax=vmax, shading="flat")
        # Imagined lines first, so that the visited states stay visible on top of them.
        if belief.imagined is not None:
            for column in range(belief.imagined.shape[1]):
                starts = belief.imagined_starts[:, column] if belief.imagined_starts is not None else None
                steps = np.arange(horizon)
                for piece, piece_steps in zip(_pieces(belief.imagined[:, column], starts), _pieces(steps, starts)):
                    x, y = position(piece)
                    y = piece_steps if one_d else y
                    label = "imagined (last plan)" if column == 0 and piece_steps[0] == 0 else None
                    ax.plot(x, y, color="tab:orange", linewidth=0.8, alpha=0.7, label=label)
        if len(belief.visited):
            x, y = position(belief.visited)
            y = np.zeros(len(x)) if one_d else y
            style = (
                {"marker": "|", "s": 60, "linewidths": 1.0} if one_d else {"edgecolors": "black", "s": 7, "linewidths": 0.3}
            )
            ax.scatter(x, y, c="white", zorder=4, label="visited", **style)
        x, y = belief.state[belief.dims[0]], (0.0 if one_d else belief.state[belief.dims[1]])
        ax.scatter([x], [y], s=140, marker="*", c="red", edgecolors="white", linewidths=0.6, zorder=5, label="current state")
        ax.set(
            title=f"EIG of action {action}, step {belief.step}",
            xlabel=names[0],
            xlim=(x_edges[0], x_edges[-1]),
            ylim=(y_edges[0], y_edges[-1]),
        )
        if index == 0:
            ax.set_ylabel("imagined step" if one_d else names[1])
            ax.legend(loc="upper right", fontsize="x-small", framealpha=0.7)
    fig.colorbar(mesh, ax=list(axes), label="expected information gain (nats)")
    others = [dim for dim in range(belief.fixed.shape[0]) if dim not in belief.dims]
    fixed = f"; other dims {others} fixed at {np.round(belief.fixed[others], 3).tolist()}" if others else ""
    fig.suptitle(f"{title + ': ' if title else ''}what the agent believes at real step {belief.step}{fixed}")
    return fig


def figure_array(fig: "Figure") -> np.ndarray:
    """
    The rendered figure as an RGB image.

    :param fig: a figure on the Agg canvas
    :return: ``(height, width, 3)`` uint8, as ``logger.Image(array, "HWC")`` takes it
    """
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]


class BeliefMapCallback(BaseCallback):
    """
    Draw a ``BeliefMap`` of a ``BAEPPO`` run at chosen real steps after the warm-up (right after that step's
    planning update, from the first env): a PNG per step in ``folder`` and the TensorBoard image
    ``bae/belief`` at that step.

    :param at: real steps to draw at; None for every ``every`` steps
    :param every: draw at multiples of this many real steps when ``at`` is None
    :param dims: one or two state dimensions to span
    :param ranges: ``(low, high)`` per chosen dimension, None for the defaults of ``belief_map``
    :param resolution: grid points per chosen dimension
    :param fixed: ``(obs_dim,)`` values of the other dimensions; None for the current state
    :param actions: actions to evaluate, None for those of ``belief_map``
    :param action_names: one name per action
    :param dim_names: one name per chosen dimension
    :param folder: where to save ``belief_step{step}.png``; None saves no PNG
    :param title: first part of each figure's title
    :param verbose: 1 prints the path of each PNG
    """

    def __init__(
        self,
        at: Sequence[int] | None = None,
        every: int = 50,
        dims: Sequence[int] = (0, 1),
        ranges: Sequence[tuple[float, float]] | None = None,
        resolution: int = 50,
        fixed: np.ndarray | None = None,
        actions: Sequence[Any] | None = None,
        action_names: Sequence[str] | None = None,
        dim_names: Sequence[str] | None = None,
        folder: str | Path | None = None,
        title: str = "",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if at is None and every < 1:
            raise ValueError(f"every must be positive, got {every}")
        self.at = None if at is None else sorted({int(step) for step in at})
        self.every = every
        self.dims = _check_dims(dims)
        self.ranges, self.resolution, self.fixed = ranges, resolution, fixed
        self.actions, self.action_names, self.dim_names = actions, action_names, dim_names
        self.folder = None if folder is None else Path(folder)
        self.title = title
        self.maps: list[BeliefMap] = []
        self.paths: list[Path] = []

    def _init_callback(self) -> None:
        if not isinstance(self.model, BAEPPO):
            raise TypeError(f"BeliefMapCallback needs a BAEPPO model, got {type(self.model).__name__}")
        self.dims = _check_picture_options(
            self.model.observation_space,
            self.model.action_space,
            self.dims,
            self.fixed,
            self.actions,
            self.action_names,
            self.dim_names,
        )
        early = [step for step in self.at or [] if step <= self.model.learning_starts]
        if early:
            warnings.warn(
                f"BeliefMapCallback: steps {early} are in the warm-up (learning_starts="
                f"{self.model.learning_starts}), before the first plan, and are skipped"
            )
        # SB3's learn sets the run's last step before it initialises the callbacks.
        late = [step for step in self.at or [] if step > self.model._total_timesteps]
        if late:
            warnings.warn(
                f"BeliefMapCallback: steps {late} come after the run's last step ({self.model._total_timesteps}) "
                "and are not drawn"
            )
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)

    def _chosen(self, step: int) -> bool:
        """Whether a chosen step lies in the last vectorised step ``(step - n_envs, step]``."""
        previous = step - self.training_env.num_envs
        if self.at is not None:
            return any(previous < chosen <= step for chosen in self.at)
        return step // self.every > previous // self.every

    def _on_step(self) -> bool:
        model = self.model
        assert isinstance(model, BAEPPO)
        if self.num_timesteps <= model.learning_starts or not self._chosen(self.num_timesteps):
            return True
        belief = belief_map(
            model,
            self.locals["new_obs"][0],
            self.dims,
            self.ranges,
            self.resolution,
            self.fixed,
            self.actions,
            self.action_names,
        )
        self.maps.append(belief)
        fig = plot_belief(belief, self.dim_names, self.title)
        if self.folder is not None:
            self.paths.append(self.folder / f"belief_step{belief.step}.png")
            fig.savefig(self.paths[-1], dpi=fig.dpi)
            if self.verbose:
                print(f"step {belief.step}: {self.paths[-1]}")
        self._log_image(figure_array(fig))
        return True

    def _log_image(self, array: np.ndarray) -> None:
        # ``logger.record`` keeps one value per key until the next dump (every ``n_steps`` real steps), so the
        # pictures of several chosen steps would collapse into the last one: each goes out at its own step.
        image = Image(array, "HWC")
        for output in self.logger.output_formats:
            if isinstance(output, TensorBoardOutputFormat):
                output.write({BELIEF_KEY: image}, {BELIEF_KEY: BELIEF_EXCLUDE}, self.num_timesteps)


# ----------------------------------------------------------------------------------------------------------
# Runs with the experiments' settings, and the command line


def _learn(
    env_id: str,
    dynamics: str,
    seed: int,
    steps: int,
    callback: BaseCallback,
    tensorboard_log: str | None = None,
    **method_kwargs: Any,
) -> BAEPPO:
    env = make_vec_env(env_id, n_envs=1, seed=seed)
    model = make_bae(env, env_id, dynamics, seed, tensorboard_log=tensorboard_log, **method_kwargs)
    model.learn(steps, callback=callback)
    return model


def profile_run(
    env_id: str = "sb3_bae/Unichain-v0",
    dynamics: str = "deep_kernel",
    seed: int = 0,
    steps: int = 60,
    every: int = 5,
    verbose: int = 0,
    stride: int = 3,
    **method_kwargs: Any,
) -> list[ChainProfile]:
    """
    Run BAEPPO with the experiments' settings on a Unichain and record its profiles.

    :param env_id: a Unichain env id
    :param dynamics: dynamics model name
    :param seed: seed of the env and the agent
    :param steps: real steps (the run does not stop at the goal)
    :param every: record every this many real steps
    :param verbose: 1 prints each profile
    :param stride: state sub-sampling of the printed profiles
    :param method_kwargs: BAEPPO keyword arguments overriding the experiments' settings
    :return: the profiles
    """
    callback = ChainProfileCallback(every, verbose, stride)
    _learn(env_id, dynamics, seed, steps, callback, **method_kwargs)
    return callback.profiles


def belief_run(
    env_id: str = "sb3_bae/MountainCarSparse-v0",
    dynamics: str = "svgp",
    seed: int = 0,
    steps: int = 300,
    callback: BeliefMapCallback | None = None,
    tensorboard_log: str | None = None,
    **method_kwargs: Any,
) -> BeliefMapCallback:
    """
    Run BAEPPO with the experiments' settings and draw what it believes.

    :param env_id: a registered env id
    :param dynamics: dynamics model name
    :param seed: seed of the env and the agent
    :param steps: real steps
    :param callback: the pictures to draw; None for ``BeliefMapCallback()`` (every 50 steps, dims 0 and 1)
    :param tensorboard_log: TensorBoard folder of the run (the images ``bae/belief``), None for none
    :param method_kwargs: BAEPPO keyword arguments overriding the experiments' settings
    :return: the callback, with its ``maps`` and the ``paths`` of its PNGs
    """
    callback = callback if callback is not None else BeliefMapCallback()
    _learn(env_id, dynamics, seed, steps, callback, tensorboard_log, **method_kwargs)
    return callback


def _whole_observation(fixed: Sequence[float] | None, dims: Sequence[int], obs_dim: int) -> np.ndarray | None:
    """``--fixed`` as a whole observation: given for the other dimensions only, the chosen ones are filled with 0
    (the grid sets them)."""
    if fixed is None or len(fixed) == obs_dim:
        return None if fixed is None else np.array(fixed, dtype=np.float32)
    others = [dim for dim in range(obs_dim) if dim not in set(dims)]
    if len(fixed) != len(others):
        raise ValueError(
            f"--fixed takes the values of the other dimensions {others} or a whole observation of {obs_dim}, got {list(fixed)}"
        )
    whole = np.zeros(obs_dim, dtype=np.float32)
    whole[others] = fixed
    return whole


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point (see the module docstring).

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    parser = argparse.ArgumentParser(
        description="Show what a BAE agent believes: text profiles along the Unichain, and pictures of the "
        "information gain over a 1-d or 2-d slice of any env's state space (with --out)."
    )
    parser.add_argument("--env", default="sb3_bae/Unichain-v0", help="a registered env id")
    parser.add_argument("--dynamics", default="deep_kernel", help="dynamics model name")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=60, help="real steps")
    parser.add_argument("--every", type=int, default=5, help="record every this many real steps")
    parser.add_argument("--stride", type=int, default=3, help="Unichain text: print every this many states")
    parser.add_argument("--method-kwargs", type=json.loads, default={}, help="BAEPPO kwargs as JSON")
    pictures = parser.add_argument_group("pictures (with --out)")
    pictures.add_argument("--out", default=None, help="folder of the PNGs; pictures are drawn only with it")
    pictures.add_argument("--at", type=int, nargs="+", default=None, help="real steps to draw at (else --every)")
    pictures.add_argument("--dims", type=int, nargs="+", default=[0, 1], help="one or two state dimensions")
    pictures.add_argument(
        "--ranges", type=float, nargs="+", default=None, metavar="LOW HIGH", help="grid range per chosen dimension"
    )
    pictures.add_argument("--resolution", type=int, default=50, help="grid points per chosen dimension")
    pictures.add_argument(
        "--fixed",
        type=float,
        nargs="+",
        default=None,
        help="the other dimensions' values, in order (or a whole observation); default: the current state",
    )
    pictures.add_argument("--dim-names", nargs="+", default=None, help="axis names of the chosen dimensions")
    pictures.add_argument("--action-names", nargs="+", default=None, help="a name per action")
    pictures.add_argument("--tensorboard-log", default=None, help="TensorBoard folder (images bae/belief)")
    args = parser.parse_args(argv)
    if args.ranges is not None and len(args.ranges) % 2:
        parser.error(f"--ranges takes LOW HIGH per chosen dimension, got {args.ranges}")
    probe = gym.make(args.env)
    chain = isinstance(probe.unwrapped, UnichainEnv)
    observation_space, action_space = probe.observation_space, probe.action_space
    probe.close()
    if not chain and args.out is None:
        parser.error(f"{args.env} is not a Unichain: give --out to draw pictures")
    fixed = None
    if args.out is not None:
        try:
            chosen = _check_picture_options(
                observation_space, action_space, args.dims, None, None, args.action_names, args.dim_names
            )
            fixed = _whole_observation(args.fixed, chosen, int(observation_space.shape[0]))  # type: ignore[index]
        except ValueError as error:
            parser.error(str(error))
        late = [step for step in args.at or [] if step > args.steps]
        if late:
            parser.error(f"--at {late}: after the run's last step (--steps {args.steps})")

    callbacks: list[BaseCallback] = [ChainProfileCallback(args.every, 1, args.stride)] if chain else []
    if args.out is not None:
        try:
            pictures_callback = BeliefMapCallback(
                args.at,
                args.every,
                args.dims,
                None if args.ranges is None else list(zip(args.ranges[::2], args.ranges[1::2])),
                args.resolution,
                fixed,
                action_names=args.action_names,
                dim_names=args.dim_names,
                folder=args.out,
                title=f"{args.env}, BAE {args.dynamics}, seed {args.seed}",
                verbose=1,
            )
        except ValueError as error:
            parser.error(str(error))
        callbacks.append(pictures_callback)
    th.set_num_threads(1)
    _learn(args.env, args.dynamics, args.seed, args.steps, CallbackList(callbacks), args.tensorboard_log, **args.method_kwargs)


if __name__ == "__main__":
    main()
