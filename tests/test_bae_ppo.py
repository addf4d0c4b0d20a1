import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae import BAEPPO
from sb3_bae.bae import NonFiniteImaginationError, imagine
from sb3_bae.bae.imagination import spread_states
from sb3_bae.bae.policies import log_prob_and_values
from sb3_bae.dynamics import DYNAMICS_MODELS, DynamicsModel

# Tiny settings so every dynamics model runs in a few seconds.
TINY = dict(learning_starts=4, horizon=4, n_imagined=2, model_train_steps=3, planning_epochs=1, n_steps=8, batch_size=8)
TINY_DYNAMICS = {
    "exact_gp": {},
    "svgp": {"n_inducing": 8},
    "deep_kernel": {"n_inducing": 8},
    "ensemble": {"n_members": 3},
    "bnn": {},
}


class ScriptedDynamics(DynamicsModel):
    """Next state = state + ``shift``; constant epistemic/aleatoric variance; ``value`` overrides the mean."""

    def __init__(self, observation_space, action_space, value: float | None = None, epistemic: float = 1.0) -> None:
        super().__init__(observation_space, action_space)
        self.value = value
        self.epistemic = epistemic
        self.dummy = th.nn.Parameter(th.zeros(1))
        self._build_optimizer()

    def _fit_normalized(self, inputs, targets, n_steps):
        return 0.0

    def _predict_normalized(self, inputs):
        mean = th.zeros(inputs.shape[0], self.obs_dim, dtype=inputs.dtype)
        if self.value is not None:
            mean = th.full_like(mean, self.value)
        return mean, th.full_like(mean, self.epistemic), th.full_like(mean, 1e-6)


class StepCounter(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0
        self.seen_timesteps: list[int] = []

    def _on_step(self) -> bool:
        self.calls += 1
        self.seen_timesteps.append(self.num_timesteps)
        return True


def test_scripted_dynamics_interface_is_complete():
    # the scripted model must be a valid DynamicsModel, or the tests below would test nothing
    env = gym.make("sb3_bae/Unichain-v0")
    model = ScriptedDynamics(env.observation_space, env.action_space)
    prediction = model.predict(th.zeros(3, 2), th.tensor([0, 1, 2]))
    assert prediction.mean.shape == (3, 2)


@pytest.mark.parametrize("name", sorted(DYNAMICS_MODELS))
def test_every_dynamics_model_on_unichain(name):
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics=name, dynamics_kwargs=TINY_DYNAMICS[name], seed=0, **TINY)
    counter = StepCounter()
    model.learn(13, callback=counter)
    assert model.num_timesteps == 13  # exactly, although n_steps=8 would round up to 16 in PPO
    assert counter.calls == 13
    assert len(model.transition_dataset) == 13
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.parametrize("name", sorted(DYNAMICS_MODELS))
def test_every_dynamics_model_with_box_actions(name):
    model = BAEPPO("MlpPolicy", "Pendulum-v1", dynamics=name, dynamics_kwargs=TINY_DYNAMICS[name], seed=0, **TINY)
    model.learn(7)
    assert model.num_timesteps == 7
    buffer = model.imagined_buffer
    assert (buffer.buffer_size, buffer.n_envs) == (4, 2)
    assert buffer.actions.shape == (4, 2, 1)
    assert np.isfinite(buffer.returns).all()


def test_callbacks_and_episode_stats_see_only_real_steps():
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=1, **TINY)
    counter = StepCounter()
    model.learn(20, callback=counter)
    assert counter.calls == 20
    assert counter.seen_timesteps == list(range(1, 21))
    # 16 imagined planning phases ran, each with 8 imagined transitions: none of them counted
    assert model.n_planning_updates == 16 * TINY["planning_epochs"]
    assert model._n_updates == 0  # SB3's counter is for real-rollout updates only
    assert len(model.ep_info_buffer) == 0  # the real episode (T=200) has not ended


def test_imagined_buffer_shapes_with_several_envs():
    env = make_vec_env("sb3_bae/Unichain-v0", n_envs=2, seed=0)
    model = BAEPPO("MlpPolicy", env, dynamics="svgp", dynamics_kwargs={"n_inducing": 8}, seed=0, **{**TINY, "horizon": 5})
    model.learn(12)
    assert model.num_timesteps == 12
    buffer = model.imagined_buffer
    assert (buffer.buffer_size, buffer.n_envs) == (5, 2 * 2)  # J rows, K x n_envs trajectory columns
    assert buffer.observations.shape == (5, 4, 2)
    assert buffer.actions.shape == (5, 4, 1)
    assert buffer.full


def test_horizon_schedule():
    model = BAEPPO(
        "MlpPolicy",
        "sb3_bae/Unichain-v0",
        dynamics="ensemble",
        dynamics_kwargs={"n_members": 2},
        seed=0,
        **{**TINY, "horizon": lambda progress: 2 + int(4 * progress)},
    )
    horizons = set()

    class RecordHorizon(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.imagined_buffer is not None:
                horizons.add(self.model.imagined_buffer.buffer_size)
            return True

    model.learn(12, callback=RecordHorizon())
    assert horizons <= set(range(2, 7))
    assert len(horizons) >= 2  # the schedule shortened J as training progressed


def _scripted_buffer(n_columns: int, horizon: int, gamma: float = 0.9) -> tuple[RolloutBuffer, gym.Env]:
    env = gym.make("sb3_bae/Unichain-v0")
    buffer = RolloutBuffer(horizon, env.observation_space, env.action_space, gamma=gamma, gae_lambda=1.0, n_envs=n_columns)
    return buffer, env


def test_gae_does_not_cross_imagined_trajectories():
    horizon = 6
    buffer, env = _scripted_buffer(2, horizon)
    model = BAEPPO("MlpPolicy", env, dynamics=ScriptedDynamics(env.observation_space, env.action_space), seed=0)
    start = th.tensor([[1.0, 0.5], [-1.0, -0.5]])
    bounds = (th.full((2,), -10.0), th.full((2,), 10.0))

    def returns_with(scale: float) -> np.ndarray:
        th.manual_seed(0)
        reward_fn = lambda obs, act, nxt: scale * (obs[:, 0] > 0).float()
        imagine(model.policy, model.dynamics, buffer, start, *bounds, eig_coef=0.0, reward_fn=reward_fn)
        return buffer.returns.copy()

    low, high = returns_with(1.0), returns_with(100.0)
    np.testing.assert_allclose(low[:, 1], high[:, 1], rtol=1e-6)  # column 1 never sees column 0's rewards
    assert not np.allclose(low[:, 0], high[:, 0])


@pytest.mark.parametrize("out_of_bounds", ["clip", "stay"])
def test_out_of_bounds_predictions_are_clipped_or_not_taken(out_of_bounds):
    horizon = 3
    buffer, env = _scripted_buffer(1, horizon)
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.6, epistemic=0.0)
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, seed=0)
    # Each step moves both coordinates by +0.6; the second would leave [-1, 1] in its first coordinate only.
    start, low, high = th.tensor([[0.0, -1.0]]), th.tensor([-1.0, -1.0]), th.tensor([1.0, 10.0])
    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, out_of_bounds=out_of_bounds)
    states = buffer.observations[:, 0]
    np.testing.assert_allclose(states[1], [0.6, -0.4], atol=1e-5)
    if out_of_bounds == "clip":  # each dimension on its own: a state no step of the model leads to
        np.testing.assert_allclose(states[2], [1.0, 0.2], atol=1e-5)
    else:  # the whole step is not taken
        np.testing.assert_allclose(states[2], [0.6, -0.4], atol=1e-5)
    with pytest.raises(ValueError, match="out_of_bounds"):
        imagine(model.policy, dynamics, buffer, start, low, high, out_of_bounds="wrap")

    # A prediction with NaN in one dimension and out of bounds in another must still raise, not be "stayed".
    def nan_and_far(inputs):
        mean = th.tensor([[float("nan"), 50.0]]).expand(inputs.shape[0], 2)
        return mean, th.zeros_like(mean), th.full_like(mean, 1e-6)  # a finite information gain

    dynamics._predict_normalized = nan_and_far
    with pytest.raises(NonFiniteImaginationError):
        imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, out_of_bounds=out_of_bounds)
    with pytest.raises(ValueError, match="imagined_out_of_bounds"):
        BAEPPO("MlpPolicy", env, imagined_out_of_bounds="wrap")


def test_imagined_states_stay_within_one_step_of_the_visited_states():
    horizon = 6
    buffer, env = _scripted_buffer(2, horizon)
    # Each step drifts both coordinates by +0.3, as a model's compounding error would.
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.3, epistemic=0.0)
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, seed=0)
    visited = th.tensor([[0.0, 0.0], [0.3, 0.3], [0.6, 0.6]])
    radius = th.tensor([0.35, 0.35])
    start = th.tensor([[0.0, 0.0], [-2.0, 0.0]])  # the second row starts far from every visited state
    low, high = th.full((2,), -10.0), th.full((2,), 10.0)
    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, support=(visited, radius))
    first = buffer.observations[:, 0]
    # Up the visited states and one step past the last of them (0.9), then the step to 1.2 is not taken.
    np.testing.assert_allclose(first[:, 0], [0.0, 0.3, 0.6, 0.9, 0.9, 0.9], atol=1e-5)
    # Off the support from the start: no step brings it within the radius, so it stays where it starts.
    np.testing.assert_allclose(buffer.observations[:, 1], np.tile([-2.0, 0.0], (horizon, 1)), atol=1e-5)
    # Without the support the drift goes on.
    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False)
    np.testing.assert_allclose(buffer.observations[:, 0, 0], 0.3 * np.arange(horizon), atol=1e-5)
    # A dimension with a zero radius (it never changed within a transition) is not constrained.
    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, support=(visited, th.tensor([0.35, 0.0])))
    np.testing.assert_allclose(buffer.observations[:, 0, 1], 0.3 * np.minimum(np.arange(horizon), 3), atol=1e-5)
    with pytest.raises(ValueError, match="visited states"):
        imagine(model.policy, dynamics, buffer, start, low, high, support=(th.zeros(0, 2), radius))
    with pytest.raises(ValueError, match="radius"):
        imagine(model.policy, dynamics, buffer, start, low, high, support=(visited, th.tensor([0.35, -1.0])))


def test_support_radius_is_the_largest_one_step_change_in_the_data():
    def plan_with(radius):
        env = make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=0)
        model = BAEPPO("MlpPolicy", env, dynamics="ensemble", horizon=20, n_imagined=4, learning_starts=6,
                       imagined_support_radius=radius, n_steps=4, batch_size=4, planning_epochs=1, seed=0)  # fmt: skip
        model.learn(8)
        return model

    model = plan_with(0.5)
    dataset = model.transition_dataset
    visited, radius = model._imagined_support(model.planning_dataset())
    step = (dataset.next_observations - dataset.observations).abs().max(0).values
    th.testing.assert_close(dataset.max_step, step)
    th.testing.assert_close(radius, 0.5 * step)
    th.testing.assert_close(visited, th.unique(th.cat([dataset.observations, dataset.next_observations]), dim=0))

    def farthest_from_the_visited_states(model) -> float:
        imagined = th.as_tensor(model.imagined_buffer.observations.reshape(-1, dataset.obs_dim))
        return float(((imagined.unsqueeze(1) - visited.unsqueeze(0)).abs() / radius).amax(-1).amin(1).max())

    # With the support every imagined state lies within the radius of a visited one; without it, on the same
    # data and seed, some do not.
    assert farthest_from_the_visited_states(model) <= 1.0 + 1e-5
    unconstrained = plan_with(None)
    assert unconstrained._imagined_support(unconstrained.planning_dataset()) is None
    assert farthest_from_the_visited_states(unconstrained) > 1.5
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="imagined_support_radius"):
            BAEPPO("MlpPolicy", model.env, imagined_support_radius=bad)


def test_termination_stops_returns_and_restarts_trajectory():
    horizon, gamma = 5, 0.9
    buffer, env = _scripted_buffer(1, horizon, gamma=gamma)
    model = BAEPPO("MlpPolicy", env, dynamics=ScriptedDynamics(env.observation_space, env.action_space), seed=0)
    start = th.tensor([[0.0, 0.0]])
    calls = {"n": 0}

    def terminate_at_step_two(obs, act, nxt):
        calls["n"] += 1
        return th.tensor([calls["n"] == 3])

    imagine(
        model.policy,
        model.dynamics,
        buffer,
        start,
        th.full((2,), -10.0),
        th.full((2,), 10.0),
        eig_coef=0.0,
        reward_fn=lambda obs, act, nxt: th.ones(1),
        termination_fn=terminate_at_step_two,
    )
    # gae_lambda = 1: the return at step 0 is the discounted sum of the three rewards up to the termination
    assert buffer.returns[0, 0] == pytest.approx(1 + gamma + gamma**2, rel=1e-5)
    assert buffer.episode_starts[3, 0] == 1.0
    np.testing.assert_allclose(buffer.observations[3, 0], [0.0, 0.0])  # restarted from the real start state


def test_stop_gain_ends_a_trajectory_after_its_first_unpredictable_transition():
    horizon = 5
    buffer, env = _scripted_buffer(1, horizon)
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.3, epistemic=0.0)

    def unknown_from_half_on(inputs):  # the model knows the states below 0.5 only
        mean = th.full((inputs.shape[0], 2), 0.3)
        return mean, (inputs[:, :1] > 0.5).float().expand(-1, 2), th.full_like(mean, 1e-6)

    dynamics._predict_normalized = unknown_from_half_on
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, seed=0)
    start, low, high = th.zeros(1, 2), th.full((2,), -10.0), th.full((2,), 10.0)
    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False)
    unknown_gain = float(buffer.rewards[2, 0])
    assert unknown_gain > 10 and buffer.rewards[3:, 0].min() == pytest.approx(unknown_gain)  # the planner's lure

    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, stop_gain=1.0)
    # 0 -> 0.3 -> 0.6: the step from 0.6 is unknown, rewarded once, and the trajectory restarts from the start.
    np.testing.assert_allclose(buffer.observations[:, 0, 0], [0.0, 0.3, 0.6, 0.0, 0.3], atol=1e-6)
    np.testing.assert_allclose(buffer.rewards[:, 0], [0.0, 0.0, unknown_gain, 0.0, 0.0], atol=1e-4)
    np.testing.assert_array_equal(buffer.episode_starts[:, 0], [1.0, 0.0, 0.0, 1.0, 0.0])
    # With a termination as well, either one ends the trajectory.
    calls = {"n": 0}

    def terminate_first_step(obs, act, nxt):
        calls["n"] += 1
        return th.tensor([calls["n"] == 1])

    imagine(model.policy, dynamics, buffer, start, low, high, aleatoric=False, stop_gain=1.0,
            termination_fn=terminate_first_step)  # fmt: skip
    np.testing.assert_allclose(buffer.observations[:, 0, 0], [0.0, 0.0, 0.3, 0.6, 0.0], atol=1e-6)
    np.testing.assert_array_equal(buffer.episode_starts[:, 0], [1.0, 1.0, 0.0, 0.0, 1.0])
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="stop_gain"):
            imagine(model.policy, dynamics, buffer, start, low, high, stop_gain=bad)
    for bad in (-1.0, "1", float("inf")):
        with pytest.raises(ValueError, match="imagined_stop_gain"):
            BAEPPO("MlpPolicy", env, imagined_stop_gain=bad)


def test_stop_gain_does_not_hide_a_nan_prediction_behind_a_restart():
    buffer, env = _scripted_buffer(1, 4)
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=float("nan"), epistemic=1.0)
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, seed=0)
    bounds = (th.full((2,), -10.0), th.full((2,), 10.0))
    with pytest.raises(NonFiniteImaginationError, match="imagined step 0"):
        imagine(model.policy, dynamics, buffer, th.zeros(1, 2), *bounds, stop_gain=1e-3)


def test_huge_model_outputs_are_bounded_not_nan():
    env = gym.make("sb3_bae/Unichain-v0")
    broken = ScriptedDynamics(env.observation_space, env.action_space, value=1e30, epistemic=1e30)
    model = BAEPPO("MlpPolicy", env, dynamics=broken, seed=0, **TINY)
    model.learn(10)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
    buffer = model.imagined_buffer
    low, high = model.imagined_obs_bounds()
    assert (buffer.observations <= high.numpy() + 1e-6).all() and (buffer.observations >= low.numpy() - 1e-6).all()
    assert np.abs(buffer.rewards).max() <= model.imagined_reward_bound


def test_nan_model_fails_loudly_naming_the_step():
    env = gym.make("sb3_bae/Unichain-v0")
    broken = ScriptedDynamics(env.observation_space, env.action_space, value=float("nan"))
    model = BAEPPO("MlpPolicy", env, dynamics=broken, seed=0, **TINY)
    with pytest.raises(NonFiniteImaginationError, match="imagined step 0 of real step 4"):
        model.learn(10)


def _policy_params(model: BAEPPO) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


def test_same_seed_same_result():
    runs = []
    for _ in range(2):
        model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="svgp", dynamics_kwargs={"n_inducing": 8}, seed=3, **TINY)
        model.learn(12)
        runs.append((_policy_params(model), model.transition_dataset.observations.clone()))
    for a, b in zip(runs[0][0], runs[1][0]):
        np.testing.assert_array_equal(a, b)
    th.testing.assert_close(runs[0][1], runs[1][1], rtol=0, atol=0)


@pytest.mark.parametrize("name", ["svgp", "ensemble"])
def test_save_load_round_trip(tmp_path, name):
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics=name, dynamics_kwargs=TINY_DYNAMICS[name], seed=0, **TINY)
    model.learn(12)
    path = tmp_path / "bae.zip"
    model.save(path)
    loaded = BAEPPO.load(path)

    obs = th.tensor([[0.3, np.sin(0.3)], [2.0, np.sin(2.0)]], dtype=th.float32)
    actions = th.tensor([0, 2])
    original, restored = model.dynamics.predict(obs, actions), loaded.dynamics.predict(obs, actions)
    for a, b in zip(original, restored):
        th.testing.assert_close(a, b)
    np.testing.assert_array_equal(
        model.predict(obs.numpy(), deterministic=True)[0], loaded.predict(obs.numpy(), deterministic=True)[0]
    )
    for name in ("observations", "actions", "next_observations", "rewards"):
        th.testing.assert_close(getattr(loaded.transition_dataset, name), getattr(model.transition_dataset, name))
    th.testing.assert_close(loaded.transition_dataset.obs_low, model.transition_dataset.obs_low)
    assert loaded.dynamics.optimizer.state_dict()["state"].keys() == model.dynamics.optimizer.state_dict()["state"].keys()

    loaded.set_env(make_vec_env("sb3_bae/Unichain-v0", n_envs=1, seed=1))
    loaded.learn(5, reset_num_timesteps=False)
    assert loaded.num_timesteps == 17
    assert len(loaded.transition_dataset) == 17


def test_learned_and_callable_extrinsic_rewards():
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   extrinsic_reward="learned", **TINY)  # fmt: skip
    model.learn(8)
    assert model.reward_model is not None
    seen = []
    model = BAEPPO(
        "MlpPolicy",
        "sb3_bae/Unichain-v0",
        dynamics="ensemble",
        dynamics_kwargs={"n_members": 2},
        seed=0,
        extrinsic_reward=lambda o, a, n: seen.append(o.shape) or th.zeros(o.shape[0]),
        **TINY,
    )
    model.learn(6)
    assert seen and seen[0] == (2, 2)
    # A reward (and a termination) computed with numpy is taken as well: +1 per imagined step, never ending.
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   eig_coef=0.0, extrinsic_reward=lambda o, a, n: np.ones(len(o)),
                   termination_fn=lambda o, a, n: np.zeros(len(o), dtype=bool), **TINY)  # fmt: skip
    model.learn(6)
    assert np.all(model.imagined_buffer.rewards == 1.0)


def test_real_update_runs_ppo_on_real_rollouts():
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   real_update=True, **{**TINY, "n_epochs": 2})  # fmt: skip
    model.learn(16)
    # 12 planning updates of 1 epoch (bae/*), and 2 real rollouts of n_steps=8 with 2 epochs each (train/*)
    assert model.n_planning_updates == 12
    assert model._n_updates == 2 * 2


def test_progress_bar_and_tensorboard(tmp_path):
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   tensorboard_log=str(tmp_path), **TINY)  # fmt: skip
    model.learn(9, progress_bar=True)
    event_files = list(tmp_path.rglob("events.out.tfevents.*"))
    assert event_files


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": 0}, "horizon"),
        ({"n_imagined": 0}, "n_imagined"),
        ({"plan_freq": 0}, "plan_freq"),
        ({"learning_starts": -1}, "learning_starts"),
        ({"extrinsic_reward": "oracle"}, "extrinsic_reward"),
        ({"dynamics": "gpytorch"}, "Unknown dynamics model"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", **kwargs)


def test_unsupported_observation_space():
    class DictObsEnv(gym.Env):
        observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (2,))})
        action_space = spaces.Discrete(2)

    with pytest.raises(ValueError, match="flat Box observation"):
        BAEPPO("MlpPolicy", DictObsEnv())
    # The same message for an env id: the spaces are checked before SB3's own check (MultiInputPolicy advice).
    gym.register("DictObsForTest-v0", entry_point=lambda: DictObsEnv())
    try:
        with pytest.raises(ValueError, match="Flatten Dict"):
            BAEPPO("MlpPolicy", "DictObsForTest-v0")
    finally:
        gym.registry.pop("DictObsForTest-v0")


def test_warns_when_warm_up_covers_the_run():
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, **TINY)
    with pytest.warns(UserWarning, match="learning_starts"):
        model.learn(3)


@pytest.mark.parametrize(("sampling", "expect_spread"), [("predictive", True), ("epistemic", False)])
def test_imagined_sampling_with_or_without_observation_noise(sampling, expect_spread):
    env = gym.make("sb3_bae/Unichain-v0")

    class NoisyOnly(ScriptedDynamics):
        def _predict_normalized(self, inputs):
            mean = th.zeros(inputs.shape[0], self.obs_dim, dtype=inputs.dtype)
            return mean, th.zeros_like(mean), th.full_like(mean, 0.01)  # no epistemic, only aleatoric variance

    model = BAEPPO("MlpPolicy", env, dynamics=NoisyOnly(env.observation_space, env.action_space), seed=0,
                   imagined_sampling=sampling, **TINY)  # fmt: skip
    model.learn(6)
    # (J steps, K trajectories, obs_dim); all trajectories start from the same state
    observations = model.imagined_buffer.observations
    assert (observations.std(axis=1).max() > 1e-4) == expect_spread


def test_dynamics_step_without_aleatoric_noise():
    from sb3_bae.dynamics import make_dynamics

    env = gym.make("sb3_bae/Unichain-v0")
    obs, actions = th.randn(5, 2), th.tensor([0, 1, 2, 0, 1])
    scripted = ScriptedDynamics(env.observation_space, env.action_space, epistemic=0.0)
    next_obs, _ = scripted.step(obs, actions, aleatoric=False)
    th.testing.assert_close(next_obs, scripted.predict(obs, actions).mean)
    ensemble = make_dynamics("ensemble", env.observation_space, env.action_space, n_members=3)
    next_obs, _ = ensemble.step(obs, actions, generator=th.Generator().manual_seed(0), aleatoric=False)
    means, _ = ensemble.predict_members(obs, actions)
    # every row is exactly one member's mean
    assert all(any(th.allclose(next_obs[i], means[m, i]) for m in range(3)) for i in range(5))


class PlanRecorder(BAEPPO):
    """BAEPPO that records the real step of every planning phase."""

    def plan(self) -> None:
        self.planned_at = getattr(self, "planned_at", [])
        self.planned_at.append(self.num_timesteps)
        super().plan()


def test_plans_before_every_plan_freq_th_step_after_the_warm_up_only():
    model = PlanRecorder("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2},
                         seed=0, **{**TINY, "learning_starts": 5, "plan_freq": 3})  # fmt: skip
    counter = StepCounter()
    model.learn(15, callback=counter)
    assert model.planned_at == [5, 8, 11, 14]  # before real steps 6, 9, 12, 15; none in the warm-up
    assert counter.seen_timesteps == list(range(1, 16))


def _logged_keys(tmp_path, **kwargs) -> set[str]:
    from stable_baselines3.common.logger import configure

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   **{**TINY, **kwargs})  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(16)
    with open(tmp_path / "progress.csv") as file:
        return set(file.readline().strip().split(","))


def test_planning_and_real_updates_are_logged_apart(tmp_path):
    keys = _logged_keys(tmp_path / "plan_only")
    assert {"bae/policy_loss", "bae/value_loss", "bae/approx_kl", "bae/n_planning_updates", "bae/eig_max"} <= keys
    assert not any(key.startswith("train/") for key in keys)
    both = _logged_keys(tmp_path / "both", real_update=True)
    assert {"bae/policy_loss", "train/policy_gradient_loss", "train/n_updates"} <= both


def test_logged_eig_max_is_never_below_the_mean(tmp_path):
    import csv

    from stable_baselines3.common.logger import configure

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="svgp", dynamics_kwargs={"n_inducing": 8}, seed=0, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(16)
    with open(tmp_path / "progress.csv") as file:
        rows = [row for row in csv.DictReader(file) if row["bae/eig_mean"]]
    assert rows and all(float(row["bae/eig_max"]) >= float(row["bae/eig_mean"]) for row in rows)


def test_default_n_steps_dumps_logs_in_a_short_run(tmp_path):
    from stable_baselines3.common.logger import configure

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   learning_starts=4, horizon=3, n_imagined=2, model_train_steps=1, planning_epochs=1)  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(130)
    with open(tmp_path / "progress.csv") as file:
        assert len(file.readlines()) - 1 == -(-130 // model.n_steps)  # a row per n_steps real steps (and the rest)


def test_imagination_bounds_are_in_the_agents_units_under_vec_normalize():
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_reward=False)
    model = BAEPPO("MlpPolicy", env, dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   imagined_obs_margin=0.5, **{**TINY, "learning_starts": 30})  # fmt: skip
    model.learn(40)
    dataset = model.planning_dataset()
    low, high = model.imagined_obs_bounds()
    # The agent saw normalised states outside the raw box [-1, 1] of cos and sin: the bounds must not cut them.
    assert float(dataset.obs_high[:2].max()) > 1.0 or float(dataset.obs_low[:2].min()) < -1.0
    assert (low <= dataset.obs_low).all() and (high >= dataset.obs_high).all()
    assert (high <= env.clip_obs).all() and (low >= -env.clip_obs).all()
    observations = model.imagined_buffer.observations
    assert (observations <= high.numpy() + 1e-6).all() and (observations >= low.numpy() - 1e-6).all()


def test_imagination_bounds_without_vec_normalize_stay_in_the_space():
    model = BAEPPO("MlpPolicy", "Pendulum-v1", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   imagined_obs_margin=0.5, **TINY)  # fmt: skip
    model.learn(10)
    low, high = model.imagined_obs_bounds()
    space = model.observation_space
    assert (low >= th.as_tensor(space.low)).all() and (high <= th.as_tensor(space.high)).all()
    assert (low <= model.transition_dataset.obs_low).all() and (high >= model.transition_dataset.obs_high).all()


class NaNAfter(gym.Wrapper):
    """Returns a NaN observation from its ``at``-th step on."""

    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self.steps = at, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps >= self.at:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


def test_nan_observation_from_the_env_names_the_real_step_and_the_env():
    env = NaNAfter(gym.make("sb3_bae/Unichain-v0"), at=7)
    model = BAEPPO("MlpPolicy", env, dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0, **TINY)
    with pytest.raises(ValueError, match=r"environment returned a non-finite observation at real step 7"):
        model.learn(12)


def test_no_warm_up_warning_when_continuing_past_the_warm_up():
    import warnings

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   **{**TINY, "learning_starts": 10})  # fmt: skip
    model.learn(30)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.learn(5, reset_num_timesteps=False)
    assert model.num_timesteps == 35


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"imagined_obs_margin": -5}, "imagined_obs_margin"),
        ({"imagined_obs_margin": float("nan")}, "imagined_obs_margin"),
        ({"horizon": 2.7}, "horizon"),
        ({"horizon": True}, "horizon"),
        ({"n_imagined": True}, "n_imagined"),
        ({"n_imagined": 2.5}, "n_imagined"),
        ({"eig_coef": float("nan")}, "eig_coef"),
        ({"extrinsic_coef": float("inf")}, "extrinsic_coef"),
        ({"imagined_reward_bound": 0}, "imagined_reward_bound"),
        ({"planning_batch_size": 1}, "planning_batch_size"),
        ({"planning_ent_coef": -0.1}, "planning_ent_coef"),
        ({"planning_ent_coef": float("nan")}, "planning_ent_coef"),
        ({"model_train_steps": -1}, "model_train_steps"),
        ({"planning_epochs": 0}, "planning_epochs"),
        ({"imagined_sampling": "mean"}, "imagined_sampling"),
        ({"termination_fn": 3}, "termination_fn"),
        ({"dynamics": 3}, "dynamics"),
        ({"dynamics_kwargs": [("n_inducing", 4)]}, "dynamics_kwargs"),
    ],
)
def test_more_bad_arguments_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", **kwargs)


def test_lean_policy_calls_match_sb3():
    from sb3_bae.bae.policies import log_prob_and_values, sample_actions, to_env_actions

    for env_id in ("sb3_bae/Unichain-v0", "Pendulum-v1"):
        model = BAEPPO("MlpPolicy", env_id, dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0, **TINY)
        policy = model.policy
        obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(4000)]))
        with th.no_grad():
            actions = sample_actions(policy, obs)
            log_prob, values = log_prob_and_values(policy, obs, actions)
            sb3_values, sb3_log_prob, _ = policy.evaluate_actions(obs, actions)
        th.testing.assert_close(log_prob, sb3_log_prob, rtol=1e-5, atol=1e-5)
        th.testing.assert_close(values, sb3_values.flatten())
        with th.no_grad():
            distribution = policy.get_distribution(obs[:1].expand(4000, -1))
            draws = sample_actions(policy, obs[:1].expand(4000, -1))
        if isinstance(model.action_space, spaces.Discrete):
            frequencies = th.bincount(draws, minlength=3).double() / 4000
            th.testing.assert_close(frequencies, distribution.distribution.probs[0].double(), atol=0.03, rtol=0)
        else:
            mean, std = distribution.distribution.mean[0], distribution.distribution.stddev[0]
            assert abs(float(draws.mean() - mean)) < 4 * float(std) / np.sqrt(4000)
            box = th.tensor([[-5.0], [5.0]])
            th.testing.assert_close(to_env_actions(policy, box), th.tensor([[-2.0], [2.0]]))  # Pendulum: [-2, 2]


@pytest.mark.parametrize("env_id", ["sb3_bae/Unichain-v0", "Pendulum-v1"])
def test_planning_entropy_bonus_keeps_the_planning_policy_stochastic(env_id):
    # Planning on the same model and seed with and without the bonus: with it the policy stays more random.
    entropies = {}
    for coef in (0.0, 1.0):
        env = gym.make(env_id)
        dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.5)
        settings = {**TINY, "planning_epochs": 20, "horizon": 8}
        model = BAEPPO("MlpPolicy", env, dynamics=dynamics, planning_ent_coef=coef, seed=0, **settings)
        model.learn(12)
        obs = th.as_tensor(np.stack([env.observation_space.sample() for _ in range(32)]))
        entropies[coef] = float(model.policy.get_distribution(obs).entropy().mean())
    assert entropies[1.0] > entropies[0.0]


class ModeCheck(BaseCallback):
    """Compares every real action after the warm-up with the policy's mode at the same observation."""

    def __init__(self, learning_starts: int) -> None:
        super().__init__()
        self.learning_starts = learning_starts
        self.matches: list[bool] = []

    def _on_step(self) -> bool:
        if self.num_timesteps > self.learning_starts:
            obs, actions = self.locals["obs_tensor"], self.locals["actions_t"]
            with th.no_grad():
                mode, _, _ = self.model.policy(obs, deterministic=True)
            self.matches.append(bool(th.equal(mode, actions)))
        return True


@pytest.mark.parametrize("deterministic", [False, True])
def test_deterministic_real_actions_take_the_policys_mode(deterministic):
    env = gym.make("Pendulum-v1")
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.5)
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, deterministic_real_actions=deterministic, seed=0, **TINY)
    check = ModeCheck(TINY["learning_starts"])
    model.learn(12, callback=check)
    assert len(check.matches) == 12 - TINY["learning_starts"]
    # Pendulum's actions are continuous: a sample never equals the mode.
    assert all(check.matches) if deterministic else not any(check.matches)


class ActionRecorder(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.actions: list[int] = []

    def _on_step(self) -> bool:
        self.actions.append(int(self.locals["actions"][0]))
        return True


def _real_actions_of(temperature: float, bias: float) -> list[int]:
    """The real actions after the warm-up of a policy that prefers action 1 (by ``bias`` in its logits)."""
    env = gym.make("CartPole-v1")
    dynamics = ScriptedDynamics(env.observation_space, env.action_space, value=0.5)
    settings = {**TINY, "learning_rate": 0.0}  # the planning updates leave the policy as it is built
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, real_action_temperature=temperature, seed=0, **settings)
    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(th.tensor([0.0, bias]))
    recorder = ActionRecorder()
    model.learn(TINY["learning_starts"] + 200, callback=recorder)
    return recorder.actions[TINY["learning_starts"] :]


def test_real_action_temperature_sharpens_the_real_steps():
    # p(1) = sigmoid(1) = 0.73 at temperature 1, sigmoid(4) = 0.98 at 0.25, and always 1 at 0.
    shares = {t: np.mean(_real_actions_of(t, bias=1.0)) for t in (1.0, 0.25, 0.0)}
    assert 0.6 < shares[1.0] < 0.85
    assert shares[0.25] > 0.93
    assert shares[0.0] == 1.0


@pytest.mark.parametrize("temperature", [-0.1, 1.5, "cold", float("nan"), True])
def test_real_action_temperature_must_be_in_the_unit_interval(temperature):
    with pytest.raises(ValueError, match="real_action_temperature"):
        BAEPPO("MlpPolicy", "CartPole-v1", real_action_temperature=temperature, **TINY)


def test_load_checks_the_real_action_temperature(tmp_path):
    model = BAEPPO("MlpPolicy", "CartPole-v1", real_action_temperature=0.5, **TINY)
    model.save(tmp_path / "model")
    assert BAEPPO.load(tmp_path / "model").real_action_temperature == 0.5
    assert BAEPPO.load(tmp_path / "model", real_action_temperature=0.2).real_action_temperature == 0.2
    with pytest.raises(ValueError, match="real_action_temperature"):
        BAEPPO.load(tmp_path / "model", real_action_temperature=5.0)


def test_real_action_temperature_and_the_mode_are_one_choice():
    with pytest.raises(ValueError, match="deterministic_real_actions"):
        BAEPPO("MlpPolicy", "CartPole-v1", deterministic_real_actions=True, real_action_temperature=0.5, **TINY)
    with pytest.raises(ValueError, match="real_action_temperature"):
        BAEPPO("MlpPolicy", "Pendulum-v1", use_sde=True, real_action_temperature=0.5, **TINY)


def test_imagined_starts_from_visited_states():
    env = gym.make("Pendulum-v1")
    dynamics = ScriptedDynamics(env.observation_space, env.action_space)
    settings = {**TINY, "n_imagined": 4}
    model = BAEPPO("MlpPolicy", env, dynamics=dynamics, imagined_start_fraction=0.5, seed=0, **settings)
    model.learn(12)
    starts = th.as_tensor(model.imagined_buffer.observations[0])  # (n_imagined, obs_dim)
    visited = model.transition_dataset.observations.float()
    # The last plan ran before the last real step, from that step's state: the dataset's last row.
    th.testing.assert_close(starts[:2], visited[-1].expand(2, -1))
    for row in starts[2:]:
        assert bool((visited[:-1] == row).all(-1).any())
    assert not th.equal(starts[2], starts[0]) or not th.equal(starts[3], starts[0])


def test_start_fraction_rounds_half_up():
    counts = {}
    for k in (1, 3, 5, 10):
        model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", imagined_start_fraction=0.5, n_imagined=k)
        counts[k] = model.n_imagined_from_data
    assert counts == {1: 1, 3: 2, 5: 3, 10: 5}  # round() would give 0 of 1 and 2 of 5
    assert BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", imagined_start_fraction=0.0).n_imagined_from_data == 0


def test_imagined_start_fraction_is_checked():
    with pytest.raises(ValueError, match="imagined_start_fraction"):
        BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", imagined_start_fraction=1.5)
    with pytest.raises(ValueError, match="imagined_start_sampling"):
        BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", imagined_start_sampling="dense")


def test_spread_states_ignore_density_and_take_the_edges_first():
    th.manual_seed(0)
    # 500 rows at state 0 (where an agent sat) and one row at each of the states 1..27.
    states = th.cat([th.zeros(500, 1), th.arange(1.0, 28.0)[:, None]])
    chosen = spread_states(states, 5)
    assert set(chosen[:3, 0].tolist()) >= {0.0, 27.0}  # both ends of the visited region within the first three
    gaps = chosen[:, 0].sort().values.diff()
    assert gaps.min() >= 5  # spread out: uniform draws would be mostly state 0
    assert bool((chosen[:, None] == states[None]).all(-1).any(-1).all())  # real rows, not averages
    # Per dimension's standard deviation: a dimension with a tiny scale still spreads the choice.
    plane = th.stack([th.linspace(0.0, 1.0, 50).repeat(50), 1e-3 * th.linspace(0.0, 1.0, 50).repeat_interleave(50)], 1)
    corners = spread_states(plane, 4)
    assert set(map(tuple, (corners / th.tensor([1.0, 1e-3])).round().tolist())) == {(0, 0), (0, 1), (1, 0), (1, 1)}
    with pytest.raises(ValueError, match="at least one"):
        spread_states(th.zeros(0, 2), 3)
    with pytest.raises(ValueError, match="n >= 1"):
        spread_states(states, 0)
    # More picks than distinct rows: the distinct rows are used again in turn, not the first row over and over.
    few = spread_states(th.tensor([[0.0], [0.0], [1.0], [2.0], [3.0]]), 10)[:, 0].tolist()
    assert sorted(set(few)) == [0.0, 1.0, 2.0, 3.0] and max(few.count(v) for v in set(few)) == 3


def test_spread_imagined_starts_come_from_spread_states(monkeypatch):
    import sb3_bae.bae.bae_ppo as bae_ppo_module

    calls = []

    def spy(states, n):
        calls.append((states.clone(), n))
        return spread_states(states, n)

    monkeypatch.setattr(bae_ppo_module, "spread_states", spy)
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    dynamics = ScriptedDynamics(env.observation_space, env.action_space)
    settings = {**TINY, "n_imagined": 4}
    model = BAEPPO(
        "MlpPolicy", env, dynamics=dynamics, imagined_start_fraction=0.5, imagined_start_sampling="spread", seed=0, **settings
    )
    model.learn(24)
    assert calls and all(n == 2 * 2 for _, n in calls)  # n_envs x round(0.5 * n_imagined) per plan
    states, _ = calls[-1]
    th.testing.assert_close(states, model.transition_dataset.observations[: len(states)])
    starts = th.as_tensor(model.imagined_buffer.observations[0]).view(2, 4, -1)  # per env: 2 current, 2 spread
    for env_starts in starts:
        assert th.equal(env_starts[0], env_starts[1])
        for row in env_starts[2:]:
            assert bool((states == row).all(-1).any())
    with pytest.warns(UserWarning, match="no effect"):
        BAEPPO("MlpPolicy", "Pendulum-v1", imagined_start_sampling="spread")


class RecordRawObservations(gym.Wrapper):
    """Keeps every observation the env returns, before any VecNormalize sees it."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.seen: list[np.ndarray] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.seen.append(np.array(obs, dtype=np.float32))
        return obs, info

    def step(self, action):
        obs, *rest = self.env.step(action)
        self.seen.append(np.array(obs, dtype=np.float32))
        return (obs, *rest)


def test_under_vec_normalize_the_dataset_keeps_raw_states_and_planning_sees_todays_units():
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0, wrapper_class=RecordRawObservations), norm_reward=False)
    model = BAEPPO("MlpPolicy", env, dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   **{**TINY, "learning_starts": 20})  # fmt: skip
    model.learn(30)
    raw = np.stack(env.venv.envs[0].seen)  # the reset, then one per step (Pendulum does not end within 30)
    dataset = model.transition_dataset
    # Stored in the env's units: row t is (s_t, s_t+1) as the env returned them, whatever the statistics were then.
    np.testing.assert_allclose(dataset.observations.numpy(), raw[:-1], rtol=1e-6)
    np.testing.assert_allclose(dataset.next_observations.numpy(), raw[1:], rtol=1e-6)
    # Planning reads them normalised with the current statistics, every row alike.
    planning = model.planning_dataset()
    np.testing.assert_allclose(planning.observations.numpy(), env.normalize_obs(raw[:-1]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(planning.next_observations.numpy(), env.normalize_obs(raw[1:]), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(planning.actions.numpy(), dataset.actions.numpy())
    assert model.planning_dataset() is not dataset
    plain = BAEPPO("MlpPolicy", "Pendulum-v1", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, **TINY)
    assert plain.planning_dataset() is plain.transition_dataset


def test_transition_dataset_with_states_mapped_maps_states_only():
    dataset = BAEPPO("MlpPolicy", "Pendulum-v1", dynamics="ensemble", **TINY).transition_dataset
    dataset.add(np.ones((3, 3)), np.full((3, 1), 0.5), 2 * np.ones((3, 3)), rewards=np.arange(3.0))
    mapped = dataset.with_states_mapped(lambda states: 10 * states)
    th.testing.assert_close(mapped.observations, 10 * dataset.observations)
    th.testing.assert_close(mapped.next_observations, 10 * dataset.next_observations)
    th.testing.assert_close(mapped.actions, dataset.actions)
    th.testing.assert_close(mapped.rewards, dataset.rewards)
    th.testing.assert_close(mapped.obs_high, th.full((3,), 20.0))
    th.testing.assert_close(mapped.max_step, th.full((3,), 10.0))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_a_policy_with_separate_actor_and_critic_extractors_plans(env_id):
    model = BAEPPO("MlpPolicy", env_id, policy_kwargs={"share_features_extractor": False}, seed=0,
                   dynamics="ensemble", dynamics_kwargs={"n_members": 2}, **TINY)  # fmt: skip
    model.learn(8)
    assert model.n_planning_updates > 0


def test_the_callers_policy_kwargs_are_left_alone():
    from stable_baselines3.common.vec_env import VecNormalize

    policy_kwargs = {"net_arch": [16, 16]}
    BAEPPO("MlpPolicy", VecNormalize(make_vec_env("MountainCar-v0")), policy_kwargs=policy_kwargs, **TINY)
    assert policy_kwargs == {"net_arch": [16, 16]}
    # So a second agent built from the same dict on a raw env still scales its inputs.
    model = BAEPPO("MlpPolicy", "MountainCar-v0", policy_kwargs=policy_kwargs, **TINY)
    assert model.policy.features_extractor.scales


class StopAt(BaseCallback):
    """Counts the transitions the model holds at each step, and stops the run at step ``at``."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at, self.held = at, []

    def _on_step(self) -> bool:
        self.held.append(len(self.model.transition_dataset))
        return self.num_timesteps < self.at


def test_a_callback_sees_the_steps_transition_and_a_stopped_run_goes_on_from_the_right_state():
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2},
                   seed=0, **TINY)  # fmt: skip
    callback = StopAt(5)
    model.learn(10, callback=callback)
    assert callback.held == [1, 2, 3, 4, 5]
    model.learn(5, reset_num_timesteps=False)
    dataset = model.transition_dataset
    assert len(dataset) == 10
    # Consecutive rows chain: each next state is the next row's state (Unichain-v0 does not end in 10 steps).
    th.testing.assert_close(dataset.next_observations[:-1], dataset.observations[1:])


def test_a_dynamics_model_built_for_other_spaces_is_refused_when_the_agent_is_built():
    from sb3_bae.dynamics import make_dynamics

    cartpole = gym.make("CartPole-v1")
    dynamics = make_dynamics("ensemble", cartpole.observation_space, cartpole.action_space, n_members=2)
    with pytest.raises(ValueError, match="dynamics was built for 4-d observations"):
        BAEPPO("MlpPolicy", "Pendulum-v1", dynamics=dynamics, **TINY)
    BAEPPO("MlpPolicy", "CartPole-v1", dynamics=dynamics, **TINY)  # the spaces it was built for


@pytest.mark.parametrize("name", ["real_update", "deterministic_real_actions"])
def test_flags_must_be_booleans(name):
    with pytest.raises(ValueError, match=name):
        BAEPPO("MlpPolicy", "CartPole-v1", **{name: "yes"}, **TINY)


def test_discrete_actions_must_start_at_zero():
    from sb3_bae.dynamics.data import check_spaces

    with pytest.raises(ValueError, match="start at 0"):
        check_spaces(spaces.Box(-1, 1, (2,)), spaces.Discrete(3, start=1))
    with pytest.raises(ValueError, match="Image or matrix"):
        check_spaces(spaces.Box(0, 255, (8, 8, 3)), spaces.Discrete(3))


def test_sb3s_mini_batch_warning_only_when_its_update_runs():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        BAEPPO("MlpPolicy", "CartPole-v1", **{**TINY, "n_steps": 10, "batch_size": 4})
    with pytest.warns(UserWarning, match="mini-batch size"):
        BAEPPO("MlpPolicy", "CartPole-v1", real_update=True, **{**TINY, "n_steps": 10, "batch_size": 4})


@pytest.mark.parametrize("separately", [False, True])
def test_planning_clip_separately_clips_the_critic_and_the_rest_each(separately):
    from sb3_bae.bae.bae_ppo import _critic_and_the_rest

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0,
                   planning_clip_separately=separately, extrinsic_reward=lambda o, a, n: th.full((len(o),), 50.0),
                   **{**TINY, "horizon": 20})  # fmt: skip
    # Imagined returns of hundreds (50 per step) make the value loss's gradient far larger than the policy loss's.
    critic, rest = _critic_and_the_rest(model.policy)
    assert {id(p) for p in critic}.isdisjoint({id(p) for p in rest})
    assert len(critic) + len(rest) == len(list(model.policy.parameters()))
    assert {id(p) for p in model.policy.value_net.parameters()} <= {id(p) for p in critic}
    norms = []
    step = model.policy.optimizer.step

    def recording_step(*args, **kwargs):
        norms.append([float(th.linalg.vector_norm(th.cat([p.grad.flatten() for p in group]))) for group in (critic, rest)])
        return step(*args, **kwargs)

    model.policy.optimizer.step = recording_step
    model.learn(10)
    norms = np.array(norms)
    assert len(norms) > 0 and np.all(np.linalg.norm(norms, axis=1) <= np.sqrt(2) * model.max_grad_norm + 1e-5)
    if separately:
        # Each part is clipped on its own: the actor's gradient keeps its size when the critic's is clipped.
        assert np.all(norms <= model.max_grad_norm + 1e-5)
        assert np.all(norms[:, 0] > 0.99 * model.max_grad_norm) and np.median(norms[:, 1]) > 1e-2
    else:
        # Clipped together, the critic's gradient takes nearly all of the norm and the rest is scaled down with it.
        assert np.all(np.linalg.norm(norms, axis=1) <= model.max_grad_norm + 1e-5)
        assert np.median(norms[:, 1]) < 1e-2


def test_entropy_floor_closed_forms():
    from sb3_bae.bae.policies import entropy_floor

    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", dynamics="ensemble", dynamics_kwargs={"n_members": 2}, **TINY)
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(16)]))
    with th.no_grad():
        entropy = model.policy.get_distribution(obs).entropy()
    # SB3 initialises the action head near zero: the fresh categorical policy is (nearly) uniform.
    th.testing.assert_close(entropy, th.full_like(entropy, np.log(3)), atol=1e-3, rtol=0)
    assert entropy_floor(model.policy, 0.3) == pytest.approx(0.3 * np.log(3))
    # A Gaussian's: its initial standard deviations scaled by the fraction, also where the entropy is negative.
    for log_std_init in (0.0, -2.0):
        model = BAEPPO("MlpPolicy", "Pendulum-v1", policy_kwargs={"log_std_init": log_std_init}, **TINY)
        expected = th.distributions.Normal(0.0, 0.3 * np.exp(log_std_init)).entropy()
        assert entropy_floor(model.policy, 0.3) == pytest.approx(float(expected))


@pytest.mark.parametrize("floor", [0, 1.5, "half", float("nan"), True])
def test_planning_min_entropy_must_be_a_fraction(floor):
    with pytest.raises(ValueError, match="planning_min_entropy"):
        BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", planning_min_entropy=floor)


def test_planning_min_entropy_needs_a_distribution_it_can_scale():
    with pytest.raises(ValueError, match="entropy floor"):
        BAEPPO("MlpPolicy", "Pendulum-v1", use_sde=True, planning_min_entropy=0.5, **TINY)


def _entropy_after_planning_on_one_action(floor: float | None) -> float:
    """Planning phases on a batch in which action 2 always has the higher advantage, each from the last policy."""
    env = gym.make("sb3_bae/Unichain-v0")
    model = BAEPPO(
        "MlpPolicy",
        env,
        planning_min_entropy=floor,
        learning_rate=3e-3,
        planning_epochs=10,
        seed=0,
        **{k: v for k, v in TINY.items() if k != "planning_epochs"},
    )
    model.set_logger(configure_null_logger())
    generator = np.random.default_rng(0)
    env.observation_space.seed(0)
    n = 64
    buffer = RolloutBuffer(n, env.observation_space, env.action_space, device="cpu", n_envs=1)
    buffer.observations[:] = np.stack([env.observation_space.sample() for _ in range(n)])[:, None]
    buffer.actions[:] = generator.integers(3, size=(n, 1, 1))
    buffer.advantages[:] = np.where(buffer.actions[..., 0] == 2, 1.0, -1.0)
    buffer.values[:], buffer.returns[:] = 0.0, 0.0
    obs = th.as_tensor(buffer.observations.reshape(n, -1))
    for _ in range(20):
        with th.no_grad():
            log_prob, _ = log_prob_and_values(model.policy, obs, th.as_tensor(buffer.actions.reshape(n)))
        buffer.log_probs[:] = log_prob.numpy().reshape(n, 1)
        model._planning_update(buffer)
    with th.no_grad():
        return float(model.policy.get_distribution(obs).entropy().mean())


def configure_null_logger():
    from stable_baselines3.common.logger import configure

    return configure(None, [])


def test_planning_min_entropy_keeps_the_policy_from_collapsing():
    without, with_floor = _entropy_after_planning_on_one_action(None), _entropy_after_planning_on_one_action(0.5)
    assert without < 0.2 * np.log(3)  # the collapse the floor is for
    assert with_floor > 0.4 * np.log(3)


def test_planning_min_entropy_needs_its_weight(monkeypatch):
    # Why ENTROPY_FLOOR_WEIGHT is 10: at 1 the penalty's gradient, fading as the policy sharpens, loses.
    monkeypatch.setattr("sb3_bae.bae.bae_ppo.ENTROPY_FLOOR_WEIGHT", 1.0)
    assert _entropy_after_planning_on_one_action(0.5) < 0.1 * np.log(3)


def test_an_observation_wrapper_above_vec_normalize_is_refused_at_construction():
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    env = VecFrameStack(VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0)), n_stack=2)
    with pytest.raises(ValueError, match="VecNormalize"):
        BAEPPO("MlpPolicy", env, **TINY)
    # Inside VecNormalize the stacked observations are the ones it normalises: that works.
    model = BAEPPO("MlpPolicy", VecNormalize(VecFrameStack(make_vec_env("Pendulum-v1", n_envs=1, seed=0), 2)), **TINY)
    model.learn(TINY["learning_starts"] + 2)


def test_the_dataset_keeps_the_envs_rewards_under_vec_normalize():
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env("sb3_bae/MountainCarSparse-v0", n_envs=1, seed=0))  # norm_reward=True
    model = BAEPPO("MlpPolicy", env, dynamics="ensemble", dynamics_kwargs={"n_members": 2}, seed=0, **TINY)
    model.learn(TINY["learning_starts"] + 3)
    np.testing.assert_array_equal(model.transition_dataset.rewards.numpy(), -1.0)  # -1 per step until the goal


class ActionLocals(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def _on_step(self) -> bool:
        self.seen.append((self.locals["actions"], self.locals["clipped_actions"]))
        return True


def test_callbacks_see_the_actions_under_ppos_names():
    callback = ActionLocals()
    # A wide Gaussian (and SB3's unbounded mean) so that the policy's actions leave Pendulum's bounds [-2, 2].
    model = BAEPPO(
        "MlpPolicy",
        "Pendulum-v1",
        dynamics="ensemble",
        dynamics_kwargs={"n_members": 2},
        policy_kwargs={"log_std_init": 2.0, "bounded_mean": False},
        seed=0,
        **{**TINY, "learning_starts": 0},
    )
    model.learn(8, callback=callback)
    assert len(callback.seen) == 8
    actions = np.concatenate([a for a, _ in callback.seen])
    clipped = np.concatenate([c for _, c in callback.seen])
    assert actions.shape == clipped.shape == (8, 1)
    assert np.any(np.abs(actions) > 2.0)
    np.testing.assert_allclose(clipped, np.clip(actions, -2.0, 2.0))
