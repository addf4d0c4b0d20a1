"""Tests of the reactive bonus wrappers: PredictionErrorBonus (l2 / ICM) and VIMEBonus."""

import copy
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD
from sb3_bae.wrappers import IntrinsicRewardLogger, PredictionErrorBonus, VIMEBonus, find_bonus_wrapper

START = np.array([0.5, -0.3], dtype=np.float32)
END = np.array([1.0, 0.2], dtype=np.float32)

WRAPPERS = {
    "l2": (PredictionErrorBonus, {}),
    "icm": (PredictionErrorBonus, {"features": "icm"}),
    "vime": (VIMEBonus, {}),
}


class OneStepEnv(gym.Env):
    """
    Every episode is one transition from ``START``: to ``END`` (deterministic) or to a standard normal draw
    (``noise=True``, a "noisy TV"), with reward 0.5.
    """

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def __init__(self, noise: bool = False, continuous: bool = False) -> None:
        self.noise = noise
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32) if continuous else spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return START.copy(), {"spawn": 0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        next_obs = self.np_random.standard_normal(2).astype(np.float32) if self.noise else END.copy()
        return next_obs, 0.5, True, False, {}


def make_venv(noise: bool = False, n_envs: int = 1, continuous: bool = False) -> DummyVecEnv:
    venv = DummyVecEnv([lambda: Monitor(OneStepEnv(noise, continuous)) for _ in range(n_envs)])
    venv.seed(0)
    return venv


def run_constant_action(wrapper, n_steps: int, action: int = 1) -> tuple[np.ndarray, list[list[dict]]]:
    """Step a wrapper ``n_steps`` times with the same action; returns the rewards and the infos."""
    wrapper.reset()
    rewards, infos = [], []
    for _ in range(n_steps):
        wrapper.step_async(np.full(wrapper.num_envs, action))
        _, reward, _, info = wrapper.step_wait()
        rewards.append(reward)
        infos.append(info)
    return np.array(rewards), infos


def info_series(infos: list[list[dict]], key: str) -> np.ndarray:
    return np.array([[info[key] for info in step] for step in infos]).mean(axis=1)


@pytest.mark.parametrize("name", ["l2", "icm"])
def test_prediction_error_falls_on_repeated_transitions(name: str) -> None:
    cls, kwargs = WRAPPERS[name]
    wrapper = cls(make_venv(), learning_starts=8, seed=0, **kwargs)
    _, infos = run_constant_action(wrapper, 150)
    bonus = info_series(infos, "intrinsic_reward")
    assert np.all(bonus[:8] == 0.0)  # no bonus before the model's first update
    early, late = bonus[8:28].mean(), bonus[-20:].mean()
    assert early > 0
    assert late < 0.01 * early


def test_vime_information_gain_falls_on_repeated_transitions() -> None:
    wrapper = VIMEBonus(make_venv(), learning_starts=8, seed=0)
    _, infos = run_constant_action(wrapper, 100)
    gain = info_series(infos, "information_gain")
    assert np.all(gain >= 0)
    assert gain[-20:].mean() < 0.1 * gain[8:28].mean()


def test_noisy_tv_l2_stays_high_vime_decays() -> None:
    """Section 2.2: on the same (s, a) with a random s', the prediction error cannot fall, the information gain can."""
    l2 = PredictionErrorBonus(make_venv(noise=True), learning_starts=8, seed=0)
    _, infos = run_constant_action(l2, 100)
    error = info_series(infos, "intrinsic_reward")
    # The forward model's best prediction is the mean; the error is then the noise's (normalised) variance.
    assert error[-20:].mean() > 0.5 * error[8:28].mean()
    assert error[-20:].mean() > 0.3

    vime = VIMEBonus(make_venv(noise=True), learning_starts=8, seed=0)
    _, infos = run_constant_action(vime, 100)
    gain = info_series(infos, "information_gain")
    assert gain[-20:].mean() < 0.1 * gain[8:28].mean()


@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_extrinsic_reward_passes_through(name: str) -> None:
    cls, kwargs = WRAPPERS[name]
    wrapper = cls(make_venv(n_envs=2), learning_starts=4, seed=0, **kwargs)
    rewards, infos = run_constant_action(wrapper, 12)
    extrinsic = np.array([[info["extrinsic_reward"] for info in step] for step in infos])
    intrinsic = np.array([[info["intrinsic_reward"] for info in step] for step in infos])
    np.testing.assert_array_equal(extrinsic, 0.5)
    np.testing.assert_allclose(rewards, extrinsic + intrinsic, rtol=1e-6)
    assert intrinsic[-1].min() > 0  # the bonus is on after learning_starts
    # Monitor sits inside: its episode returns are extrinsic.
    episode_returns = [info["episode"]["r"] for step in infos for info in step if "episode" in info]
    assert len(episode_returns) == 24
    np.testing.assert_allclose(episode_returns, 0.5)
    assert wrapper.bonus_mean == pytest.approx(intrinsic[-1].mean(), rel=1e-6)


def test_reset_infos_are_forwarded() -> None:
    """The coverage callback reads ``training_env.reset_infos``; VecEnvWrapper alone would hide them."""
    wrapper = PredictionErrorBonus(make_venv(n_envs=2), seed=0)
    wrapper.reset()
    assert wrapper.reset_infos == [{"spawn": 0}, {"spawn": 0}]


def test_stacked_wrappers_keep_the_innermost_reward() -> None:
    inner = PredictionErrorBonus(make_venv(), learning_starts=2, seed=0)
    outer = VIMEBonus(inner, learning_starts=2, seed=0)
    rewards, infos = run_constant_action(outer, 6)
    info = infos[-1][0]
    assert info["extrinsic_reward"] == 0.5
    assert info["intrinsic_reward"] == pytest.approx(inner.last_bonus[0] + outer.last_bonus[0], rel=1e-6)
    assert rewards[-1][0] == pytest.approx(0.5 + info["intrinsic_reward"], rel=1e-6)
    assert find_bonus_wrapper(outer) is outer


def test_evaluate_policy_reports_extrinsic_returns() -> None:
    wrapper = PredictionErrorBonus(make_venv(), learning_starts=1, seed=0)
    model = PPO("MlpPolicy", wrapper, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    assert wrapper.n_model_updates > 0
    mean_return, _ = evaluate_policy(model, wrapper, n_eval_episodes=5)
    assert mean_return == pytest.approx(0.5)


def test_terminal_observation_is_the_next_state() -> None:
    wrapper = PredictionErrorBonus(make_venv(n_envs=2), seed=0)
    run_constant_action(wrapper, 3)
    buffer = wrapper.replay_buffer
    # Every episode ends after one step: s' must be END (the terminal observation), never the reset state.
    np.testing.assert_array_equal(buffer.observations[:3], np.broadcast_to(START, (3, 2, 2)))
    np.testing.assert_array_equal(buffer.next_observations[:3], np.broadcast_to(END, (3, 2, 2)))


def test_l2_bonus_matches_independent_formula() -> None:
    """eta / 2 ||f(s_hat, a) - s_hat'||^2 with s_hat = clip((s - mean) / max(std, 1e-3), +-clip_obs), in numpy."""
    eta = 0.7
    wrapper = PredictionErrorBonus(make_venv(noise=True), eta=eta, learning_starts=4, seed=1, clip_obs=3.0)
    run_constant_action(wrapper, 30)
    obs = np.array([[0.2, -1.0]], dtype=np.float32)
    next_obs = np.array([[2.5, 0.4]], dtype=np.float32)
    action = 2
    # observe() first adds both states to the running statistics, then scores with the current network.
    rms = copy.deepcopy(wrapper.obs_rms)
    rms.update(np.concatenate([obs, next_obs]).astype(np.float64))
    network = copy.deepcopy(wrapper.forward_model)
    mean, std = rms.mean, np.maximum(np.sqrt(rms.var), 1e-3)
    s_hat = np.clip((obs - mean) / std, -3.0, 3.0)
    next_hat = np.clip((next_obs - mean) / std, -3.0, 3.0)
    bonus = wrapper.observe(obs, np.array([action]), next_obs)
    x = np.concatenate([s_hat, np.eye(3)[[action]]], axis=1)
    linears = [m for m in network if isinstance(m, th.nn.Linear)]
    for i, layer in enumerate(linears):
        x = x @ layer.weight.detach().double().numpy().T + layer.bias.detach().double().numpy()
        if i < len(linears) - 1:
            x = np.maximum(x, 0.0)
    expected = eta / 2 * np.sum((s_hat + x - next_hat) ** 2)
    assert bonus[0] == pytest.approx(expected, rel=1e-4)


def test_eta_scales_the_bonus_linearly() -> None:
    bonuses = []
    for eta in (1.0, 3.0):
        wrapper = PredictionErrorBonus(make_venv(noise=True), eta=eta, learning_starts=4, seed=0)
        np.random.seed(0)  # the replay buffer samples with numpy's global generator
        _, infos = run_constant_action(wrapper, 20)
        bonuses.append(info_series(infos, "intrinsic_reward"))
    np.testing.assert_allclose(bonuses[1], 3.0 * bonuses[0], rtol=1e-5)
    assert bonuses[0][-1] > 0


def test_vime_bonus_is_kl_over_median() -> None:
    wrapper = VIMEBonus(make_venv(n_envs=3, noise=True), eta=2.0, kl_window=16, learning_starts=3, seed=0)
    _, infos = run_constant_action(wrapper, 12)
    recent = np.array(wrapper.recent_kl)
    assert len(recent) == 16
    gain = np.array([info["information_gain"] for info in infos[-1]])
    np.testing.assert_allclose(recent[-3:], gain, rtol=1e-6)
    expected = 2.0 * gain / np.median(recent)
    np.testing.assert_allclose([info["intrinsic_reward"] for info in infos[-1]], expected, rtol=1e-5)


@pytest.mark.parametrize("n_envs", [1, 3])
@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_ppo_learns_with_wrapper(name: str, n_envs: int, tmp_path) -> None:
    cls, kwargs = WRAPPERS[name]
    venv = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1")) for _ in range(n_envs)])
    wrapper = cls(venv, learning_starts=16, batch_size=32, seed=0, **kwargs)
    model = PPO("MlpPolicy", wrapper, n_steps=32, batch_size=32, n_epochs=2, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(96, callback=IntrinsicRewardLogger())
    assert find_bonus_wrapper(model.get_env()) is wrapper
    assert wrapper.num_timesteps >= 96
    assert wrapper.n_model_updates > 0
    assert np.isfinite(wrapper.model_loss)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    logged = [float(row["intrinsic/bonus_mean"]) for row in rows if row.get("intrinsic/bonus_mean")]
    assert logged and all(np.isfinite(logged)) and max(logged) > 0
    # CartPole pays 1 per step: the episode statistics stay extrinsic, so every return is an integer.
    for info in model.ep_info_buffer:
        assert float(info["r"]) == int(info["l"])


def test_box_actions_with_icm() -> None:
    venv = DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1")) for _ in range(2)])
    wrapper = PredictionErrorBonus(venv, features="icm", learning_starts=8, seed=0)
    model = PPO("MlpPolicy", wrapper, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert np.isfinite(wrapper.inverse_loss) and np.isfinite(wrapper.model_loss)
    assert wrapper.bonus_mean > 0


@pytest.mark.parametrize("name", sorted(WRAPPERS))
def test_save_load_round_trip(name: str, tmp_path) -> None:
    cls, kwargs = WRAPPERS[name]
    trained = cls(make_venv(noise=True), learning_starts=4, seed=0, **kwargs)
    run_constant_action(trained, 20)
    path = tmp_path / "bonus.pt"
    trained.save(str(path))
    fresh = cls(make_venv(noise=True), learning_starts=4, seed=123, **kwargs)
    run_constant_action(fresh, 20)  # the same transitions (same env seed), from another initialisation
    model_name = "dynamics" if name == "vime" else "networks"
    before = {k: v.clone() for k, v in fresh._state_modules()[model_name].state_dict().items()}
    fresh.load(str(path))
    trained_state = trained._state_modules()[model_name].state_dict()
    loaded_state = fresh._state_modules()[model_name].state_dict()
    assert any(not th.equal(before[k], trained_state[k]) for k in before)  # the load did something
    for key, value in trained_state.items():
        th.testing.assert_close(loaded_state[key], value, rtol=0, atol=0)
    np.testing.assert_array_equal(fresh.obs_rms.mean, trained.obs_rms.mean)
    assert fresh.n_model_updates == trained.n_model_updates and fresh.num_timesteps == trained.num_timesteps
    obs, action, next_obs = START[None], np.array([1]), np.array([[0.3, 0.9]], dtype=np.float32)
    if name == "vime":
        assert list(fresh.recent_kl) == list(trained.recent_kl)
        for wrapper in (trained, fresh):
            wrapper.generator.manual_seed(7)
    else:
        for wrapper in (trained, fresh):
            wrapper.obs_normalizer.update(wrapper.obs_rms)
    np.testing.assert_allclose(
        fresh._intrinsic_reward(obs, action, next_obs), trained._intrinsic_reward(obs, action, next_obs)
    )
    # The optimiser state travels too: one identical update on both keeps them identical.
    np.random.seed(0)
    th.manual_seed(0)
    trained._train(1)
    np.random.seed(0)
    th.manual_seed(0)
    fresh._train(1)
    for key, value in trained._state_modules()[model_name].state_dict().items():
        th.testing.assert_close(fresh._state_modules()[model_name].state_dict()[key], value)


@pytest.mark.parametrize("cls", [PredictionErrorBonus, VIMEBonus])
@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"eta": -0.1}, "eta"),
        ({"eta": float("nan")}, "eta"),
        ({"batch_size": 0}, "batch_size"),
        ({"buffer_size": 0}, "buffer_size"),
        ({"train_freq": 0}, "train_freq"),
        ({"gradient_steps": -1}, "gradient_steps"),
        ({"learning_starts": -1}, "learning_starts"),
        ({"learning_rate": 0.0}, "learning_rate"),
        # Issue 11: bools, infinities, strings and fractions of counts were accepted or failed later
        ({"eta": True}, "eta"),
        ({"eta": float("inf")}, "eta"),
        ({"eta": "1"}, "eta"),
        ({"learning_rate": float("inf")}, "learning_rate"),
        ({"learning_rate": float("nan")}, "learning_rate"),
        ({"learning_rate": -1e-3}, "learning_rate"),
        ({"batch_size": 2.5}, "batch_size"),
        ({"batch_size": True}, "batch_size"),
        ({"buffer_size": "100"}, "buffer_size"),
        ({"train_freq": 1.0}, "train_freq"),
        ({"learning_starts": 0.5}, "learning_starts"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"device": "no-such-device"}, "device"),
    ],
)
def test_bad_arguments_raise(cls, kwargs: dict, argument: str) -> None:
    with pytest.raises(ValueError, match=argument):
        cls(make_venv(), **kwargs)


@pytest.mark.parametrize(
    ("cls", "kwargs", "argument"),
    [
        (PredictionErrorBonus, {"features": "pixels"}, "features"),
        (PredictionErrorBonus, {"feature_dim": 0}, "feature_dim"),
        (PredictionErrorBonus, {"features": ["raw"]}, "features"),
        (PredictionErrorBonus, {"feature_dim": 3.5}, "feature_dim"),
        (PredictionErrorBonus, {"net_arch": (64, 0)}, "net_arch"),
        (PredictionErrorBonus, {"net_arch": 64}, "net_arch"),
        (PredictionErrorBonus, {"net_arch": (True,)}, "net_arch"),
        (PredictionErrorBonus, {"clip_obs": 0.0}, "clip_obs"),
        (PredictionErrorBonus, {"clip_obs": float("nan")}, "clip_obs"),
        (PredictionErrorBonus, {"clip_obs": "10"}, "clip_obs"),
        (VIMEBonus, {"kl_window": 0}, "kl_window"),
        (VIMEBonus, {"kl_window": 1.5}, "kl_window"),
        (VIMEBonus, {"n_updates": 0}, "n_updates"),
        (VIMEBonus, {"bnn_kwargs": [("prior_std", 1.0)]}, "bnn_kwargs"),
        (VIMEBonus, {"bnn_kwargs": {"prior_sd": 1.0}}, "prior_sd"),
        (VIMEBonus, {"bnn_kwargs": {"learning_rate": 1.0}}, "learning_rate"),
    ],
)
def test_bad_own_arguments_raise(cls, kwargs: dict, argument: str) -> None:
    with pytest.raises(ValueError, match=argument):
        cls(make_venv(), **kwargs)


class DictObsEnv(OneStepEnv):
    observation_space = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (2,), np.float32)})


class MultiDiscreteEnv(OneStepEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = spaces.MultiDiscrete([2, 2])


@pytest.mark.parametrize("cls", [PredictionErrorBonus, VIMEBonus])
def test_unsupported_spaces_raise(cls) -> None:
    with pytest.raises(ValueError, match="observation_space"):
        cls(DummyVecEnv([DictObsEnv]))
    with pytest.raises(ValueError, match="action_space"):
        cls(DummyVecEnv([MultiDiscreteEnv]))
    with pytest.raises(ValueError, match="venv"):
        cls(OneStepEnv())


def test_good_arguments_of_other_types_are_accepted() -> None:
    # numpy scalars and +inf clipping are fine
    wrapper = PredictionErrorBonus(make_venv(), eta=np.float32(0.5), batch_size=np.int64(4), clip_obs=float("inf"))
    assert wrapper.batch_size == 4 and wrapper.eta == 0.5 and wrapper.clip_obs == float("inf")
    assert VIMEBonus(make_venv(), bnn_kwargs={"prior_std": 1.0}).bnn_kwargs["prior_std"] == 1.0


class NaNAtStepEnv(OneStepEnv):
    """Returns a NaN observation at its ``bad_step``-th call to ``step`` (1-based), counted over episodes."""

    def __init__(self, bad_step: int, terminal: bool = True) -> None:
        super().__init__(noise=True)
        self.bad_step, self.terminal, self.n_steps = bad_step, terminal, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        self.n_steps += 1
        if self.n_steps == self.bad_step:
            obs = np.array([np.nan, 0.0], dtype=np.float32)
        return obs, reward, terminated and self.terminal, truncated, info


@pytest.mark.parametrize("cls", [PredictionErrorBonus, VIMEBonus])
@pytest.mark.parametrize("terminal", [True, False])
def test_nan_observation_from_the_env_names_the_step(cls, terminal: bool) -> None:
    # Issue 11: a NaN from the env surfaced later as "transition targets contains NaN or inf values"
    venv = DummyVecEnv([lambda: NaNAtStepEnv(bad_step=3, terminal=terminal), lambda: OneStepEnv(noise=True)])
    wrapper = cls(venv, learning_starts=4, batch_size=4)
    wrapper.reset()
    actions = np.array([1, 1])
    for _ in range(2):
        wrapper.step(actions)
    kind = "terminal observation" if terminal else "observation"
    with pytest.raises(ValueError, match=rf"environment returned a non-finite {kind} at real step 6 \(env index 0\)"):
        wrapper.step(actions)
    assert wrapper.num_timesteps == 4  # nothing of the bad step was stored


def test_inf_observation_at_reset_and_in_observe() -> None:
    class InfAtReset(OneStepEnv):
        def reset(self, *, seed=None, options=None):
            _, info = super().reset(seed=seed)
            return np.array([np.inf, 0.0], dtype=np.float32), info

    with pytest.raises(ValueError, match="environment returned a non-finite observation at reset"):
        PredictionErrorBonus(DummyVecEnv([InfAtReset])).reset()
    wrapper = PredictionErrorBonus(make_venv())
    with pytest.raises(ValueError, match="next_obs holds NaN or inf"):
        wrapper.observe(START[None], np.array([0]), np.array([[np.nan, 0.0]]))


def test_info_keys_are_the_shared_constants() -> None:
    _, infos = run_constant_action(PredictionErrorBonus(make_venv(), learning_starts=1, batch_size=1), 3)
    assert all(EXTRINSIC_REWARD in info and INTRINSIC_REWARD in info for step in infos for info in step)


@pytest.mark.parametrize("bonus", [PredictionErrorBonus, VIMEBonus])
def test_an_unseeded_bonus_model_takes_the_algorithms_seed(bonus):
    def weights(wrapper) -> list[th.Tensor]:
        return [
            p.detach().clone()
            for module in wrapper._state_modules().values()
            if isinstance(module, th.nn.Module)
            for p in module.parameters()
        ]

    runs = []
    for global_seed in (1, 2):
        th.manual_seed(global_seed)  # what the wrapper would otherwise be built from
        wrapper = bonus(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
        PPO("MlpPolicy", wrapper, seed=3, n_steps=8, batch_size=8)
        runs.append(weights(wrapper))
    for first, second in zip(*runs, strict=True):
        th.testing.assert_close(first, second, rtol=0, atol=0)
    # A wrapper with its own seed keeps it.
    own = bonus(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), seed=5)
    expected = weights(own)
    PPO("MlpPolicy", own, seed=3, n_steps=8, batch_size=8)
    for before, after in zip(expected, weights(own), strict=True):
        th.testing.assert_close(before, after, rtol=0, atol=0)
