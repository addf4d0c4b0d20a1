"""Shared fixtures of the dynamics-model tests."""

from typing import NamedTuple

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

GAP = (-1.0, 1.0)


class GapData(NamedTuple):
    """The 1-D regression of the paper's Figure 4: ``n`` noisy points of ``sin(2x)`` on ``[-3, 3]`` minus a gap."""

    x: np.ndarray
    y: np.ndarray
    gap: tuple[float, float]


def make_gap_data(n: int = 100, noise_std: float = 0.1, seed: int = 0) -> GapData:
    """
    :param n: number of points, half on each side of the gap
    :param noise_std: standard deviation of the observation noise
    :param seed: numpy seed
    """
    rng = np.random.default_rng(seed)
    left = rng.uniform(-3.0, GAP[0], n // 2)
    right = rng.uniform(GAP[1], 3.0, n - n // 2)
    x = np.sort(np.concatenate([left, right]))
    y = np.sin(2.0 * x) + noise_std * rng.standard_normal(n)
    return GapData(x, y, GAP)


@pytest.fixture
def gap_data() -> GapData:
    return make_gap_data()


@pytest.fixture
def line_spaces() -> tuple[spaces.Box, spaces.Box]:
    """A 1-D Box "observation" ``x`` and a 1-D Box action that the regression keeps at 0."""
    return spaces.Box(-5.0, 5.0, (1,), dtype=np.float32), spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


def gap_dataset(model, data: GapData):
    """A transition dataset whose targets ``s' - s`` are the regression targets ``y`` at ``s = x``, ``a = 0``."""
    dataset = model.make_dataset()
    x = data.x[:, None]
    dataset.add(x, np.zeros_like(x), x + data.y[:, None])
    return dataset


def query_line(x: np.ndarray) -> tuple[th.Tensor, th.Tensor]:
    """Observations and zero actions to query the regression at ``x``."""
    obs = th.as_tensor(np.asarray(x, dtype=np.float32)[:, None])
    return obs, th.zeros_like(obs)


@pytest.fixture(autouse=True)
def _seed_and_threads() -> None:
    th.manual_seed(0)
    th.set_num_threads(1)
