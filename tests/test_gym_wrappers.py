"""Tests of the reactive bonuses as gymnasium wrappers, and of the bonus model they share with the VecEnv wrappers."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD
from sb3_bae.wrappers import (
    BonusWrapper,
    IntrinsicRewardLogger,
    PredictionErrorBonus,
    PredictionErrorBonusWrapper,
    PredictionErrorModel,
    VIMEBonus,
    VIMEBonusWrapper,
)

START = np.array([0.5, -0.3], dtype=np.float32)
END = np.array([1.0, 0.2], dtype=np.float32)

# name: (gymnasium wrapper, VecEnv wrapper, arguments)
WRAPPERS = {
    "l2": (PredictionErrorBonusWrapper, PredictionErrorBonus, {}),
    "icm": (PredictionErrorBonusWrapper, PredictionErrorBonus, {"features": "icm"}),
    "vime": (VIMEBonusWrapper, VIMEBonus, {}),
}


class OneStepEnv(gym.Env):
    """Every episode is one transition from ``START`` to ``END``, with reward 0.5."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return START.copy(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        return END.copy(), 0.5, True, False, {}


class WalkEnv(gym.Env):
    """A noisy 2-d walk of ``length`` steps (truncated), pushed by the action; reward -|x|."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def __init__(self, continuous: bool = False, length: int = 5) -> None:
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32) if continuous else spaces.Discrete(3)
        self.length = length

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.t = 0
        return self.state.copy(), {}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        push = np.asarray(action, dtype=np.float32) if self.action_space.shape else np.float32(int(action) - 1)
        self.state = (self.state + 0.3 * push + 0.05 * self.np_random.standard_normal(2)).astype(np.float32)
        self.t += 1
        return self.state.copy(), -float(np.abs(self.state).sum()), False, self.t >= self.length, {}


def gym_loop(env: gym.Env, n_steps: int, seed: int = 0) -> tuple[list[float], list[dict]]:
    """A hand-written loop: random actions, reset at episode ends; returns the rewards and the infos."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    rewards, infos = [], []
    for _ in range(n_steps):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            env.reset()
    return rewards, infos


@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_hand_written_loop(name: str) -> None:
    gym_cls, _, kwargs = WRAPPERS[name]
    runs = {}
    for eta in (1.0, 2.5):
        env = gym_cls(OneStepEnv(), eta=eta, learning_starts=8, seed=0, **kwargs)
        np.random.seed(0)  # the replay buffer samples with numpy's global generator
        th.manual_seed(0)
        rewards, infos = gym_loop(env, 120)
        assert all(isinstance(reward, float) for reward in rewards)
        extrinsic = np.array([info[EXTRINSIC_REWARD] for info in infos])
        bonus = np.array([info[INTRINSIC_REWARD] for info in infos])
        np.testing.assert_array_equal(extrinsic, 0.5)
        np.testing.assert_allclose(rewards, extrinsic + bonus, rtol=1e-6)
        assert np.all(bonus[:8] == 0.0)  # no bonus before the model's first update
        assert env.n_model_updates == 120 - 7 and np.isfinite(env.model_loss)
        assert env.num_timesteps == 120 and env.bonus_mean == pytest.approx(bonus[-1], rel=1e-6)
        runs[eta] = (bonus, infos)
    np.testing.assert_allclose(runs[2.5][0], 2.5 * runs[1.0][0], rtol=1e-5)
    bonus, infos = runs[1.0]
    # Every transition is START -> END: the model learns it, and the bonus (or information gain) falls.
    series = np.array([info["information_gain"] for info in infos]) if name == "vime" else bonus
    early, late = series[8:28].mean(), series[-20:].mean()
    assert early > 0 and late < 0.1 * early


@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_ppo_on_gym_wrapped_envs(name: str, tmp_path) -> None:
    gym_cls, _, kwargs = WRAPPERS[name]
    # make_vec_env puts Monitor inside wrapper_class: the episode statistics stay extrinsic.
    venv = make_vec_env(
        "CartPole-v1",
        n_envs=2,
        seed=0,
        wrapper_class=gym_cls,
        wrapper_kwargs={"learning_starts": 16, "batch_size": 16, "seed": 0, **kwargs},
    )
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(128, callback=IntrinsicRewardLogger())
    # One model per env, each trained on its own env's 64 transitions.
    assert venv.get_attr("num_timesteps") == [64, 64]
    assert all(n > 0 for n in venv.get_attr("n_model_updates"))
    assert all(isinstance(wrapper, BonusWrapper) for wrapper in venv.envs)
    for info in model.ep_info_buffer:
        assert float(info["r"]) == int(info["l"])  # CartPole pays 1 per step
    with open(tmp_path / "progress.csv") as file:
        logged = [float(row["intrinsic/bonus_mean"]) for row in csv.DictReader(file) if row.get("intrinsic/bonus_mean")]
    assert logged and max(logged) > 0


# The checker's advice about wrapped and unbounded envs does not apply here.
@pytest.mark.filterwarnings("ignore:.*(unwrapped version|infinity).*:UserWarning")
@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_check_env(name: str) -> None:
    gym_cls, _, kwargs = WRAPPERS[name]
    # With the default learning_starts the model does not train during the checks, whose step-determinism
    # test compares the rewards of two seeded steps (a training model makes them differ, by design).
    check_env(gym_cls(WalkEnv(), **kwargs), skip_render_check=True)
    check_env(gym_cls(WalkEnv(continuous=True), **kwargs), skip_render_check=True)


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_gym_and_vec_env_wrappers_give_the_same_bonuses(name: str, continuous: bool) -> None:
    """One bonus model behind both: same seed, same transitions (episode ends included), same bonuses."""
    gym_cls, vec_cls, kwargs = WRAPPERS[name]
    kwargs = {"learning_starts": 6, "batch_size": 8, "seed": 3, **kwargs}
    n_steps = 40
    action_space = WalkEnv(continuous).action_space
    action_space.seed(0)
    actions = [action_space.sample() for _ in range(n_steps)]

    np.random.seed(0)
    th.manual_seed(0)
    env = gym_cls(WalkEnv(continuous), **kwargs)
    env.reset(seed=0)
    gym_bonus, gym_obs = [], []
    for action in actions:
        obs, _, terminated, truncated, info = env.step(action)
        gym_bonus.append(info[INTRINSIC_REWARD])
        gym_obs.append(obs)
        if terminated or truncated:
            env.reset()

    np.random.seed(0)
    th.manual_seed(0)
    venv = vec_cls(DummyVecEnv([lambda: WalkEnv(continuous)]), **kwargs)
    venv.seed(0)
    venv.reset()
    vec_bonus, vec_obs = [], []
    for action in actions:
        obs, _, dones, infos = venv.step(np.asarray(action)[None])
        vec_bonus.append(infos[0][INTRINSIC_REWARD])
        vec_obs.append(infos[0]["terminal_observation"] if dones[0] else obs[0])

    np.testing.assert_array_equal(gym_obs, vec_obs)
    assert np.count_nonzero(gym_bonus) > n_steps // 2
    np.testing.assert_allclose(gym_bonus, vec_bonus, rtol=1e-6, atol=1e-12)
    assert env.n_model_updates == venv.n_model_updates and env.model_loss == pytest.approx(venv.model_loss, rel=1e-6)


@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_save_load_between_gym_and_vec_env_wrappers(name: str, tmp_path) -> None:
    gym_cls, vec_cls, kwargs = WRAPPERS[name]
    trained = gym_cls(WalkEnv(), learning_starts=4, batch_size=4, seed=0, **kwargs)
    gym_loop(trained, 20)
    trained.save(str(tmp_path / "bonus.pt"))
    fresh = vec_cls(DummyVecEnv([WalkEnv]), learning_starts=4, batch_size=4, seed=1, **kwargs)
    fresh.load(str(tmp_path / "bonus.pt"))
    assert fresh.n_model_updates == trained.n_model_updates and fresh.num_timesteps == trained.num_timesteps
    for key, module in trained.bonus_model._state_modules().items():
        if isinstance(module, th.nn.Module):
            loaded = fresh.bonus_model._state_modules()[key].state_dict()
            for parameter, value in module.state_dict().items():
                th.testing.assert_close(loaded[parameter], value, rtol=0, atol=0)


def test_stacked_gym_wrappers_keep_the_innermost_reward() -> None:
    inner = PredictionErrorBonusWrapper(OneStepEnv(), learning_starts=2, seed=0)
    outer = VIMEBonusWrapper(inner, learning_starts=2, seed=0)
    rewards, infos = gym_loop(outer, 6)
    assert infos[-1][EXTRINSIC_REWARD] == 0.5
    assert infos[-1][INTRINSIC_REWARD] == pytest.approx(inner.last_bonus[0] + outer.last_bonus[0], rel=1e-6)
    assert rewards[-1] == pytest.approx(0.5 + infos[-1][INTRINSIC_REWARD], rel=1e-6)


def test_attributes_read_and_write_through_to_the_model() -> None:
    env = PredictionErrorBonusWrapper(Monitor(OneStepEnv()), eta=0.5)
    env.eta = 2.0
    assert env.bonus_model.eta == 2.0 and "eta" not in vars(env)
    assert env.forward_model is env.bonus_model.forward_model
    with pytest.raises(AttributeError, match="no_such_attribute"):
        _ = env.no_such_attribute


class NaNAtStepEnv(OneStepEnv):
    def step(self, action):
        _, reward, terminated, truncated, info = super().step(action)
        return np.array([np.nan, 0.0], dtype=np.float32), reward, terminated, truncated, info


def test_nan_observation_and_step_before_reset_raise() -> None:
    env = PredictionErrorBonusWrapper(NaNAtStepEnv())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"non-finite observation at real step 1"):
        env.step(0)
    assert env.num_timesteps == 0  # nothing of the bad step was stored


class DictObsEnv(OneStepEnv):
    observation_space = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (2,), np.float32)})


@pytest.mark.parametrize(
    ("make", "argument"),
    [
        (lambda: PredictionErrorBonusWrapper(DummyVecEnv([OneStepEnv])), "env"),
        (lambda: PredictionErrorBonusWrapper(OneStepEnv(), eta=-1.0), "eta"),
        (lambda: PredictionErrorBonusWrapper(OneStepEnv(), features="pixels"), "features"),
        (lambda: VIMEBonusWrapper(OneStepEnv(), kl_window=0), "kl_window"),
        (lambda: VIMEBonusWrapper(OneStepEnv(), n_envs=2), "n_envs"),
        (lambda: BonusWrapper(OneStepEnv(), bonus_model=None), "bonus_model"),
        (
            lambda: BonusWrapper(
                OneStepEnv(), PredictionErrorModel(WalkEnv(continuous=True).observation_space, spaces.Discrete(2))
            ),
            "spaces",
        ),
        (lambda: PredictionErrorBonusWrapper(DictObsEnv()), "PredictionErrorBonusWrapper needs a flat Box observation_space"),
    ],
)
def test_bad_arguments_raise(make, argument: str) -> None:
    with pytest.raises(ValueError, match=argument):
        make()
