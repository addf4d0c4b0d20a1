import gymnasium as gym
import numpy as np
from scipy import stats
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401
from sb3_bae.common import RandomAgent
from sb3_bae.metrics import CoverageCallback


class _ActionLog(BaseCallback):
    def _on_training_start(self) -> None:
        self.actions, self.calls = [], 0

    def _on_step(self) -> bool:
        self.calls += 1
        self.actions.append(np.array(self.locals["actions"]))
        return True


def test_learn_counts_real_steps_and_calls_callbacks():
    env = make_vec_env("sb3_bae/Unichain-v0", n_envs=2, seed=0)
    log = _ActionLog()
    agent = RandomAgent(env, seed=0).learn(100, callback=log, log_interval=None)
    assert agent.num_timesteps == 100
    assert log.calls == 50
    actions = np.concatenate(log.actions)
    assert actions.shape == (100,) and set(actions.tolist()) <= {0, 1, 2}


def test_seeded_and_uniform():
    def run(seed):
        callback = CoverageCallback()
        RandomAgent(make_vec_env("sb3_bae/Unichain100-v0", n_envs=1, seed=seed), seed=seed).learn(
            300, callback=callback, log_interval=None
        )
        return callback.coverage

    assert run(1) == run(1)
    assert run(1) != run(2)
    agent = RandomAgent(make_vec_env("sb3_bae/Unichain-v0", n_envs=1), seed=0)
    actions, _ = agent.predict(np.zeros((3000, 2), dtype=np.float32))
    counts = np.bincount(actions, minlength=3)
    assert stats.chisquare(counts).pvalue > 1e-3


def test_predict_shapes_box_actions():
    agent = RandomAgent("Pendulum-v1", seed=0)
    single, state = agent.predict(np.zeros(3, dtype=np.float32))
    assert single.shape == (1,) and state is None and agent.action_space.contains(single.astype(np.float32))
    batch, _ = agent.predict(np.zeros((5, 3), dtype=np.float32))
    assert batch.shape == (5, 1) and np.all(np.abs(batch) <= 2.0)


def test_logs_and_save_load(tmp_path):
    env = make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=0, env_kwargs={"max_episode_steps": 10})
    agent = RandomAgent(env, seed=3, tensorboard_log=None).learn(40, log_interval=20)
    assert agent.ep_info_buffer is not None and len(agent.ep_info_buffer) == 4
    agent.save(tmp_path / "random")
    loaded = RandomAgent.load(tmp_path / "random", env=env)
    assert loaded.num_timesteps == 40 and loaded.seed == 3
    assert loaded.observation_space == agent.observation_space and loaded.action_space == agent.action_space
    loaded.learn(20, reset_num_timesteps=False, log_interval=None)
    assert loaded.num_timesteps == 60
    action, _ = loaded.predict(env.reset())
    assert action.shape == (1,)


def test_gym_env_is_wrapped():
    agent = RandomAgent(gym.make("sb3_bae/MountainCarSparse-v0"), seed=0)
    assert agent.n_envs == 1
    agent.learn(5, log_interval=None)
    assert agent.num_timesteps == 5
