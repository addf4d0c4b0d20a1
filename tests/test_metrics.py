import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger

import sb3_bae  # noqa: F401
from sb3_bae.common.info_keys import EXTRINSIC_REWARD, IS_SUCCESS
from sb3_bae.envs import MAZE_MAPS
from sb3_bae.metrics import (
    ChainCoverage,
    CoverageCallback,
    MazeCoverage,
    PositionCoverage,
    make_coverage_tracker,
)


def test_chain_coverage_hand_made_trajectory():
    tracker = ChainCoverage(5)
    tracker.observe_reset({"state": 2})
    for state in [3, 3, 2, 1]:
        tracker.observe_step({"state": state, "is_success": False})
    assert not tracker.solved and tracker.steps_to_goal is None
    tracker.observe_step({"state": 4, "is_success": True})
    tracker.observe_step({"state": 4, "is_success": True})
    assert tracker.coverage == pytest.approx([2 / 5, 2 / 5, 2 / 5, 3 / 5, 4 / 5, 4 / 5])
    assert tracker.steps_to_goal == 5 and tracker.solved and tracker.n_steps == 6
    assert tracker.final_coverage == pytest.approx(0.8)
    with pytest.raises(ValueError, match="state"):
        tracker.observe_step({"state": 5})
    tracker.reset()
    assert tracker.coverage == [] and tracker.final_coverage == 0.0 and not tracker.solved


def test_position_coverage_bins_match_numpy():
    tracker = PositionCoverage(n_bins=50)
    positions = np.random.default_rng(0).uniform(-1.2, 0.6, size=300)
    positions[:3] = [-1.2, 0.6, 0.5]
    tracker.observe_reset({"position": -0.5})
    for position in positions:
        tracker.observe_step({"position": position})
    edges = np.linspace(-1.2, 0.6, 51)
    bins = np.clip(np.digitize(np.append(positions, -0.5), edges) - 1, 0, 49)
    assert tracker.n_visited == len(np.unique(bins))
    assert tracker.cell({"position": 0.6}) == 49 and tracker.cell({"position": -1.2}) == 0
    assert tracker.cell({"position": -1.2 + 1.8 / 50 * 7.5}) == 7
    expected = [len(np.unique(np.append(bins[:k], bins[-1]))) / 50 for k in range(1, 301)]
    assert tracker.coverage == pytest.approx(expected)


@pytest.mark.parametrize(("name", "free_cells"), [("umaze", 7), ("medium", 26)])
def test_maze_coverage_counts_free_sub_cells(name, free_cells):
    maze_map = MAZE_MAPS[name]
    assert sum(cell != 1 for row in maze_map for cell in row) == free_cells
    assert MazeCoverage(maze_map, resolution=4).n_cells == free_cells * 16
    assert MazeCoverage(maze_map, resolution=1).n_cells == free_cells


def test_maze_cells_agree_with_gymnasium_robotics():
    env = gym.make("sb3_bae/PointMediumMaze-v0")
    base = env.unwrapped
    reference = base._maze_env.maze  # gymnasium-robotics' own xy -> cell conversion
    points = np.random.default_rng(1).uniform(-3.99, 3.99, size=(200, 2))
    for xy in points:
        assert base.xy_to_cell(xy) == tuple(int(v) for v in reference.cell_xy_to_rowcol(xy))
    env.close()
    # Sub-cells: the centre cell (1, 1) of the medium map spans x in [-3, -2], y in [2, 3]
    tracker = MazeCoverage(MAZE_MAPS["medium"], resolution=4)
    tracker.observe_reset({"xy": np.array([-2.9, 2.9])})  # top-left sub-cell of cell (1, 1)
    tracker.observe_step({"xy": np.array([-2.8, 2.8])})  # same sub-cell
    tracker.observe_step({"xy": np.array([-2.6, 2.9])})  # one sub-cell to the right
    tracker.observe_step({"xy": np.array([-2.1, 2.1]), "is_success": True})  # bottom-right sub-cell
    assert tracker.coverage == pytest.approx([1 / 416, 2 / 416, 3 / 416])
    assert tracker.steps_to_goal == 3


def test_make_coverage_tracker():
    chain = make_coverage_tracker("sb3_bae/Unichain100-v0")
    assert isinstance(chain, ChainCoverage) and chain.n_cells == 100
    assert make_coverage_tracker("sb3_bae/Unichain-v0", env_kwargs={"n_states": 7}).n_cells == 7
    car = make_coverage_tracker(gym.make("sb3_bae/MountainCarSparse-v0"), n_bins=20)
    assert isinstance(car, PositionCoverage) and car.n_cells == 20
    maze = make_coverage_tracker(make_vec_env("sb3_bae/PointUMaze-v0", n_envs=1))
    assert isinstance(maze, MazeCoverage) and maze.n_cells == 112
    with pytest.raises(ValueError, match="CartPoleEnv"):
        make_coverage_tracker("CartPole-v1")


class _Recorder(BaseCallback):
    """Independent record of what the envs reported, to check the coverage callback against."""

    def _on_training_start(self) -> None:
        self.visited = {int(info["state"]) for info in self.training_env.reset_infos}
        self.curve, self.episode_returns = [], []

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals["infos"]):
            self.visited.add(int(info["state"]))
            self.curve.append(len(self.visited))
            if self.locals["dones"][i]:
                self.visited.add(int(self.training_env.reset_infos[i]["state"]))
                self.episode_returns.append(info["episode"]["r"])
        return True


class _MemoryWriter(KVWriter):
    def __init__(self) -> None:
        self.dumps = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append(dict(key_values))


@pytest.mark.parametrize("n_envs", [1, 2])
def test_callback_with_ppo(n_envs):
    n_states = 10
    env = make_vec_env(
        "sb3_bae/Unichain-v0", n_envs=n_envs, seed=0, env_kwargs={"n_states": n_states, "max_episode_steps": 25}
    )
    model = PPO("MlpPolicy", env, n_steps=64 // n_envs, batch_size=32, n_epochs=1, seed=0)
    writer = _MemoryWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    coverage, recorder = CoverageCallback(), _Recorder()
    model.learn(192, callback=CallbackList([recorder, coverage]))

    assert model.num_timesteps == 192
    assert coverage.timesteps == list(range(1, 193))
    assert coverage.coverage == pytest.approx(np.array(recorder.curve) / n_states)
    assert np.all(np.diff(coverage.coverage) >= 0)
    # Episode returns agree with Monitor's (extrinsic reward = env reward here)
    assert len(coverage.episode_returns) == len(recorder.episode_returns) >= 192 // 25 - 1
    assert coverage.episode_returns == pytest.approx(recorder.episode_returns, abs=1e-5)
    assert coverage.cumulative_return[-1] >= sum(coverage.episode_returns) - 1e-6
    logged = [dump for dump in writer.dumps if "exploration/coverage" in dump]
    assert len(logged) == 3  # one per PPO iteration
    assert logged[-1]["exploration/coverage"] == pytest.approx(coverage.coverage[-1])
    assert logged[-1]["exploration/solved"] == float(coverage.solved)


class _BonusWrapper(gym.Wrapper):
    """An intrinsic-reward wrapper in the house convention: the original reward goes to info."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward + 10.0, terminated, truncated, {**info, EXTRINSIC_REWARD: reward}


def test_callback_reads_extrinsic_reward_and_steps_to_goal():
    env = make_vec_env(
        "sb3_bae/Unichain-v0",
        n_envs=1,
        seed=0,
        env_kwargs={"n_states": 3, "start_state": 1, "noise_var": 0.0},
        wrapper_class=_BonusWrapper,
    )
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    callback = CoverageCallback()
    model.learn(32, callback=callback)
    # Rewards are 0.001 in the trap state 0, 1 at the goal state 2, never the +10 bonus
    increments = np.diff([0.0, *callback.cumulative_return])
    assert np.all(np.isin(np.round(increments, 6), [0.0, 0.001, 1.0]))
    assert callback.solved and callback.coverage[-1] == 1.0
    assert increments[callback.steps_to_goal - 1] == pytest.approx(1.0)
    assert np.all(increments[: callback.steps_to_goal - 1] < 1.0)


def test_tracker_reads_the_shared_success_key():
    tracker = ChainCoverage(3)
    tracker.observe_reset({"state": 1})
    tracker.observe_step({"state": 2, IS_SUCCESS: False})
    tracker.observe_step({"state": 1, IS_SUCCESS: True})
    assert tracker.steps_to_goal == 2 and tracker.solved


def test_callback_reads_reset_infos_through_sb3_vec_wrappers():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_bae.metrics import CoverageCallback

    venv = VecNormalize(make_vec_env("sb3_bae/Unichain-v0", n_envs=2, seed=0))
    callback = CoverageCallback()
    PPO("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0).learn(32, callback=callback)
    assert len(callback.coverage) == 32
    assert callback.coverage[0] >= 1 / 50  # the spawn state counted although VecNormalize hides reset_infos


def test_a_callback_reused_across_learn_calls_counts_the_start_once():
    # No episode ends within 40 steps (the goal is 47 states away): every observed state is the start or a step's.
    env = make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=0)
    model = PPO("MlpPolicy", env, n_steps=10, batch_size=10, n_epochs=1, seed=0)
    coverage = CoverageCallback()
    model.learn(20, callback=coverage)
    model.learn(20, callback=coverage, reset_num_timesteps=False)
    assert coverage.tracker.n_steps == 40
    assert int(coverage.tracker.visit_counts.sum()) == 40 + 1


def test_a_callback_reused_after_a_reset_counts_the_new_start():
    # set_env forces a reset at the next learn, even with reset_num_timesteps=False: that start is visited too.
    model = PPO("MlpPolicy", make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=0), n_steps=10, batch_size=10, n_epochs=1)
    coverage = CoverageCallback()
    model.learn(20, callback=coverage)
    model.set_env(make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=1))
    model.learn(20, callback=coverage, reset_num_timesteps=False)
    assert int(coverage.tracker.visit_counts.sum()) == 40 + 2
