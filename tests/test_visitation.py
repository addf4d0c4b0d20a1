import json

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

import sb3_bae  # noqa: F401
from sb3_bae.common.random_agent import RandomAgent
from sb3_bae.envs import MAZE_MAPS
from sb3_bae.experiments.aggregate import aggregate, plot_visits, pooled_visits, tv_fractions
from sb3_bae.experiments.results import RunResult
from sb3_bae.experiments.runner import run_single
from sb3_bae.metrics import ChainCoverage, CoverageCallback, MazeCoverage, draw_visitation, visitation_image


def test_visit_counts_count_every_observation():
    tracker = ChainCoverage(5)
    tracker.observe_reset({"state": 1})
    for state in (1, 2, 2, 3):
        tracker.observe_step({"state": state})
    assert tracker.visit_counts.tolist() == [0, 2, 2, 1, 0]
    assert tracker.visit_counts.sum() == tracker.n_steps + 1  # the reset state counts once
    tracker.reset()
    assert tracker.visit_counts.sum() == 0


def test_maze_grid_is_the_floor_plan():
    maze = MAZE_MAPS["umaze"]
    tracker = MazeCoverage(maze, resolution=2)
    values = np.arange(tracker.n_cells, dtype=float)
    image = tracker.grid(values)
    assert image.shape == (2 * len(maze), 2 * len(maze[0]))
    walls = np.kron(np.array([[v == 1 for v in row] for row in maze]), np.ones((2, 2), dtype=bool))
    assert np.isnan(image[walls]).all() and not np.isnan(image[~walls]).any()
    assert sorted(image[~walls].tolist()) == values.tolist()
    assert ChainCoverage(4).grid(np.ones(4)).shape == (1, 4)


def test_visitation_pictures():
    tracker = ChainCoverage(6)
    array = visitation_image(tracker, {"a": np.array([5, 1, 0, 0, 0, 0]), "b": np.array([1, 1, 1, 1, 1, 1])})
    assert array.dtype == np.uint8 and array.ndim == 3 and array.shape[2] == 3
    fig = draw_visitation(MazeCoverage(MAZE_MAPS["umaze"]), {"only": np.ones(MazeCoverage(MAZE_MAPS["umaze"]).n_cells)})
    assert len(fig.axes) == 2  # one panel and its colour bar


def test_runs_record_visits_and_the_report_draws_them(tmp_path):
    result = run_single("random", "sb3_bae/UnichainTV-v0", seed=0, total_timesteps=40)
    assert len(result.visits) == 50 and sum(result.visits) == 41  # 40 steps and the reset state
    again = RunResult.from_dict(json.loads(result.to_json()))
    assert again.visits == result.visits and again.key == result.key
    fractions = tv_fractions([result])
    assert fractions[("sb3_bae/UnichainTV-v0", "random")] == pytest.approx(result.visits[4] / 41)
    assert pooled_visits([result, result]).tolist() == [2 * v for v in result.visits]
    paths = aggregate([result], tmp_path)
    assert tmp_path / "sb3_bae-UnichainTV-v0_visits.png" in paths
    assert "fraction of steps in the TV state" in (tmp_path / "results.md").read_text()
    # Results written before visits were recorded get no map
    old = RunResult.from_dict({k: v for k, v in json.loads(result.to_json()).items() if k != "visits"})
    assert old.visits == [] and plot_visits("sb3_bae/UnichainTV-v0", {"random": [old]}, tmp_path / "x.png") is None


def test_callback_logs_the_visitation_map(tmp_path):
    env = make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=0)
    agent = RandomAgent(env, seed=0)
    agent.set_logger(configure(str(tmp_path), ["tensorboard"]))
    callback = CoverageCallback(log_visits_every=10)
    agent.learn(25, callback=callback, log_interval=None)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path))
    events.Reload()
    steps = [event.step for event in events.Images("exploration/visits")]
    assert steps == [10, 20, 25]
    with pytest.raises(ValueError, match="log_visits_every"):
        CoverageCallback(log_visits_every=0)
