import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy import stats
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_bae
import sb3_bae.envs.maze as maze_module
from sb3_bae.envs import ENV_IDS, MAZE_MAPS, MountainCarSparseEnv, PointMazeSparseEnv, UnichainEnv, register_envs


def test_registrations():
    expected = {
        "sb3_bae/Unichain-v0": 200,
        "sb3_bae/Unichain100-v0": 400,
        "sb3_bae/UnichainTV-v0": 200,
        "sb3_bae/MountainCarSparse-v0": 400,
        "sb3_bae/PointUMaze-v0": 4000,
        "sb3_bae/PointUMaze-v1": 4000,
        "sb3_bae/PointMediumMaze-v0": 5000,
        "sb3_bae/PointOpenMediumMaze-v0": 5000,
    }
    assert set(ENV_IDS) == set(expected)
    register_envs()  # idempotent: a second call changes nothing
    for env_id, limit in expected.items():
        assert gym.spec(env_id).max_episode_steps == limit
    # Registration is by entry-point string; the maze module imports gymnasium-robotics only when built
    assert all(isinstance(gym.spec(env_id).entry_point, str) for env_id in expected)
    origins = [getattr(value, "__module__", None) or getattr(value, "__name__", "") for value in vars(maze_module).values()]
    assert not any(str(origin).startswith("gymnasium_robotics") for origin in origins)
    chain = gym.make("sb3_bae/Unichain-v0").unwrapped
    assert (chain.n_states, chain.start_state, chain.noise_var) == (50, 2, 0.01)
    chain = gym.make("sb3_bae/Unichain100-v0").unwrapped
    assert (chain.n_states, chain.start_state, chain.noise_var) == (100, 1, 0.0)
    assert gym.spec("sb3_bae/PointUMaze-v1").kwargs == {"maze_name": "umaze", "maze_size_scaling": 2.0}


@pytest.mark.slow
def test_import_does_not_load_mujoco_envs():
    code = (
        "import sys, sb3_bae, gymnasium as gym; gym.spec('sb3_bae/PointUMaze-v0'); print('gymnasium_robotics' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert sb3_bae.__version__


def test_unichain_spaces_and_encoding():
    env = UnichainEnv(n_states=8, start_state=3)
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.observation_space.shape == (2,) and env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert info["state"] == 3
    np.testing.assert_allclose(obs, [2 * np.pi * 3 / 8, np.sin(2 * np.pi * 3 / 8)], rtol=1e-6)
    assert env.observation_space.contains(obs)
    noisy = UnichainEnv(noise_var=0.01)
    assert np.all(np.isinf(noisy.observation_space.high))


def test_unichain_dynamics_walls_and_rewards():
    env = UnichainEnv(n_states=5, start_state=1)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(1)  # stay
    assert info["state"] == 1 and reward == 0.0 and not terminated and not truncated
    _, reward, terminated, _, info = env.step(0)  # into the trap
    assert info["state"] == 0 and reward == pytest.approx(0.001) and not terminated
    _, reward, _, _, info = env.step(0)  # left wall
    assert info["state"] == 0 and reward == pytest.approx(0.001)
    states, rewards, terminals = [], [], []
    for _ in range(4):
        obs, reward, terminated, _, info = env.step(2)
        states.append(info["state"])
        rewards.append(reward)
        terminals.append(terminated)
    assert states == [1, 2, 3, 4]
    assert rewards == [0.0, 0.0, 0.0, 1.0]
    assert terminals == [False, False, False, True]
    assert info["is_success"]
    np.testing.assert_allclose(obs, env.encode(4))
    _, _, _, _, info = env.step(2)  # right wall
    assert info["state"] == 4


def test_unichain_noise_statistics():
    noise_var = 0.04
    env = UnichainEnv(n_states=10, start_state=4, noise_var=noise_var)
    obs, _ = env.reset(seed=1)
    residuals = [obs - env.encode(4)]
    for _ in range(3000):
        obs, _, _, _, info = env.step(1)
        assert info["state"] == 4  # the noise never moves the state
        residuals.append(obs - env.encode(4))
    residuals = np.asarray(residuals, dtype=np.float64)
    n = len(residuals)
    # Mean within 4 standard errors of 0, variance within the chi-square 99.9% interval, no correlation
    assert np.all(np.abs(residuals.mean(axis=0)) < 4 * np.sqrt(noise_var / n))
    low, high = stats.chi2.ppf([0.0005, 0.9995], df=n - 1) * noise_var / (n - 1)
    variances = residuals.var(axis=0, ddof=1)
    assert np.all((low < variances) & (variances < high))
    assert abs(np.corrcoef(residuals.T)[0, 1]) < 4 / np.sqrt(n)
    # Independent of the dynamics: the noiseless chain gives the exact encoding
    clean = UnichainEnv(n_states=10, start_state=4)
    np.testing.assert_array_equal(clean.reset(seed=1)[0], clean.encode(4))


def test_unichain_truncation_through_time_limit():
    env = gym.make("sb3_bae/Unichain-v0")
    env.reset(seed=0)
    for t in range(1, 201):
        _, _, terminated, truncated, _ = env.step(1)
        assert not terminated
        assert truncated == (t == 200)
    short = gym.make("sb3_bae/Unichain100-v0", max_episode_steps=3)
    short.reset(seed=0)
    assert [short.step(1)[3] for _ in range(3)] == [False, False, True]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_states": 2}, "n_states"),
        ({"n_states": 5, "start_state": 5}, "start_state"),
        ({"start_state": -1}, "start_state"),
        ({"noise_var": -0.1}, "noise_var"),
        ({"n_states": 5, "tv_state": 4}, "tv_state"),
        ({"tv_state": 1.5}, "tv_state"),
    ],
)
def test_unichain_value_errors(kwargs, name):
    with pytest.raises(ValueError, match=name):
        UnichainEnv(**kwargs)
    with pytest.raises(ValueError, match=name):
        gym.make("sb3_bae/Unichain-v0", **kwargs)


def test_mountain_car_matches_gymnasium_physics():
    ours = gym.make("sb3_bae/MountainCarSparse-v0")
    reference = gym.make("MountainCar-v0")
    obs, info = ours.reset(seed=5)
    ref_obs, _ = reference.reset(seed=5)
    np.testing.assert_array_equal(obs, ref_obs)
    assert -0.6 <= info["position"] <= -0.4 and obs[1] == 0.0
    actions = np.random.default_rng(0).integers(0, 3, size=150)
    for action in actions:
        obs, reward, terminated, _, info = ours.step(int(action))
        ref_obs, *_ = reference.step(int(action))
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == -1.0 and not terminated
        assert info["position"] == pytest.approx(obs[0])


def test_mountain_car_goal_reward_and_time_limit():
    env = gym.make("sb3_bae/MountainCarSparse-v0")
    env.reset(seed=0)
    # Just below the goal at full speed: one push crosses 0.5 (not the 0.6 clip limit)
    env.unwrapped.state = np.array([0.45, 0.07])
    obs, reward, terminated, _, info = env.step(2)
    assert 0.5 <= obs[0] < 0.6
    assert reward == 100.0 and terminated and info["is_success"]
    env.reset(seed=0)
    for t in range(1, 401):
        _, reward, terminated, truncated, _ = env.step(1)
        assert reward == -1.0 and not terminated
        assert truncated == (t == 400)


def test_mountain_car_start_range():
    env = MountainCarSparseEnv(start_low=-0.5, start_high=-0.5)
    assert env.reset(seed=0)[1]["position"] == pytest.approx(-0.5)
    starts = [MountainCarSparseEnv().reset(seed=seed)[0][0] for seed in range(200)]
    assert min(starts) >= -0.6 and max(starts) <= -0.4 and np.std(starts) > 0.03
    with pytest.raises(ValueError, match="start_low"):
        MountainCarSparseEnv(start_low=-0.3, start_high=-0.4)


@pytest.fixture(scope="module")
def umaze():
    env = gym.make("sb3_bae/PointUMaze-v0")
    yield env
    env.close()


def _cell_of(maze_map, value):
    return next((i, j) for i, row in enumerate(maze_map) for j, cell in enumerate(row) if cell == value)


def test_maze_start_and_goal_are_fixed(umaze):
    base = umaze.unwrapped
    assert isinstance(base, PointMazeSparseEnv)
    assert umaze.observation_space.shape == (4,) and umaze.action_space.shape == (2,)
    reset_cell, goal_cell = _cell_of(base.maze_map, "r"), _cell_of(base.maze_map, "g")
    assert reset_cell == (3, 1) and goal_cell == (1, 1)  # the two ends of the U
    # Goal: centre of its cell (5 x 5 map centred at the origin, row 0 on top)
    np.testing.assert_allclose(base.goal_xy, [goal_cell[1] + 0.5 - 2.5, 2.5 - goal_cell[0] - 0.5])
    for seed in range(5):
        obs, info = umaze.reset(seed=seed)
        np.testing.assert_allclose(obs[:2], info["xy"], rtol=1e-6)
        assert base.xy_to_cell(info["xy"]) == reset_cell
        np.testing.assert_array_equal(obs[2:], [0.0, 0.0])
        assert not info["is_success"]


def test_maze_goal_reward_and_termination(umaze):
    base = umaze.unwrapped
    umaze.reset(seed=0)
    _, reward, terminated, _, info = umaze.step(np.zeros(2, dtype=np.float32))
    assert reward == 0.0 and not terminated and not info["is_success"]
    # Teleport the ball next to the goal through the MuJoCo state, then step
    base.mujoco_data.qpos[:2] = base.goal_xy + np.array([0.2, 0.0])
    base.mujoco_data.qvel[:] = 0.0
    obs, reward, terminated, _, info = umaze.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(obs[:2], base.goal_xy + np.array([0.2, 0.0]), atol=1e-3)
    assert reward == 1.0 and terminated and info["is_success"]


def test_maze_time_limit_and_names():
    medium = gym.make("sb3_bae/PointMediumMaze-v0", max_episode_steps=2)
    base = medium.unwrapped
    assert base.maze_map == MAZE_MAPS["medium"]
    assert _cell_of(base.maze_map, "r") == (1, 1) and _cell_of(base.maze_map, "g") == (6, 6)
    medium.reset(seed=0)
    assert [medium.step(np.zeros(2, dtype=np.float32))[3] for _ in range(2)] == [False, True]
    medium.close()
    with pytest.raises(ValueError, match="maze_name"):
        gym.make("sb3_bae/PointUMaze-v0", maze_name="large")


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("env_id", ["sb3_bae/Unichain-v0", "sb3_bae/MountainCarSparse-v0", "sb3_bae/PointMediumMaze-v0"])
def test_seeding_reproducibility(env_id):
    def rollout(seed):
        env = gym.make(env_id)
        env.action_space.seed(0)
        observations = [env.reset(seed=seed)[0]]
        for _ in range(30):
            observations.append(env.step(env.action_space.sample())[0])
        env.close()
        return np.asarray(observations)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_unichain_noisy_tv():
    env = UnichainEnv(n_states=10, start_state=2, noise_var=0.0, tv_state=3)
    obs, info = env.reset(seed=0)
    assert info["tv"] is False
    obs, _, _, _, info = env.step(2)
    assert info["state"] == 3 and info["tv"] is False and np.allclose(obs, env.encode(3))
    # Staying in the TV state keeps the true state and shows the encoding of a uniformly drawn state
    shown = []
    for _ in range(2000):
        obs, reward, terminated, _, info = env.step(1)
        assert info["state"] == 3 and info["tv"] is True and reward == 0.0 and not terminated
        matches = [s for s in range(10) if np.allclose(obs, env.encode(s))]
        assert len(matches) == 1
        shown.append(matches[0])
    counts = np.bincount(shown, minlength=10)
    assert stats.chisquare(counts).pvalue > 1e-3  # uniform over the 10 states
    # Leaving the TV shows the true state again; other states and actions are as in the plain chain
    obs, _, _, _, info = env.step(2)
    assert info["state"] == 4 and info["tv"] is False and np.allclose(obs, env.encode(4))
    obs, _, _, _, info = env.step(1)
    assert info["tv"] is False and np.allclose(obs, env.encode(4))
    plain = gym.make("sb3_bae/Unichain-v0").unwrapped
    assert "tv" not in plain.reset(seed=0)[1]
    tv = gym.make("sb3_bae/UnichainTV-v0").unwrapped
    assert (tv.n_states, tv.start_state, tv.noise_var, tv.tv_state) == (50, 2, 0.01, 4)
