"""BAEPPO's MlpPolicy: the Gaussian mean kept inside a bounded Box action space."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from sb3_bae import BAEPPO
from sb3_bae.bae.policies import BoundedMean, MlpPolicy, log_prob_and_values, sample_actions, tempered_actions


def _policy(action_space: spaces.Space, **kwargs) -> MlpPolicy:
    observation_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    return MlpPolicy(observation_space, action_space, lambda _: 1e-3, **kwargs)


def test_bounded_mean_is_tanh_of_the_linear_layer_between_the_bounds() -> None:
    low, high = np.array([-1.0, 0.0], np.float32), np.array([1.0, 4.0], np.float32)
    layer = nn.Linear(5, 2)
    bounded = BoundedMean(layer, low, high)
    latent = 100.0 * th.randn(64, 5)  # far into tanh's tails
    with th.no_grad():
        mean = bounded(latent)
        expected = th.tensor([0.0, 2.0]) + th.tensor([1.0, 2.0]) * th.tanh(layer(latent))
    th.testing.assert_close(mean, expected)
    assert (mean >= th.as_tensor(low)).all() and (mean <= th.as_tensor(high)).all()


def test_softsign_mean_keeps_a_gradient_where_tanh_has_none() -> None:
    low, high = np.array([-1.0], np.float32), np.array([1.0], np.float32)
    layer = nn.Linear(1, 1)
    with th.no_grad():
        layer.weight.fill_(1.0)
        layer.bias.zero_()
    latent = th.tensor([[20.0]])  # a mean pushed far against the upper bound
    slopes = {}
    for squash in ("tanh", "softsign"):
        bounded = BoundedMean(layer, low, high, squash)
        layer.zero_grad()
        mean = bounded(latent)
        mean.sum().backward()
        assert 0.9 < float(mean.detach()) <= 1.0  # tanh(20) rounds to 1 in float32
        slopes[squash] = float(layer.bias.grad)
    assert slopes["tanh"] < 1e-15  # 1 - tanh(20)^2
    assert slopes["softsign"] == pytest.approx(1 / 21**2, rel=1e-5)
    with pytest.raises(ValueError, match="squash"):
        BoundedMean(layer, low, high, "sigmoid")
    with pytest.raises(ValueError, match="mean_squash"):
        _policy(spaces.Box(-1.0, 1.0, (1,), np.float32), mean_squash="clip")


def test_mean_stays_inside_the_box_whatever_the_weights() -> None:
    policy = _policy(spaces.Box(-2.0, 2.0, (2,), np.float32))
    assert isinstance(policy.action_net, BoundedMean)
    with th.no_grad():
        policy.action_net.linear.weight.fill_(50.0)  # SB3's mean would be hundreds
        obs = th.randn(32, 3) * 10
        mean = policy.get_distribution(obs).distribution.mean
    assert mean.abs().max() <= 2.0
    # the layer is the optimiser's: the wrap adds no parameter and loses none
    optimised = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in policy.parameters()} == optimised


def test_lean_calls_agree_with_sb3_on_the_bounded_mean() -> None:
    policy = _policy(spaces.Box(-1.0, 1.0, (2,), np.float32))
    obs = th.randn(16, 3)
    actions = th.randn(16, 2)
    with th.no_grad():
        values, log_prob, _ = policy.evaluate_actions(obs, actions)
        lean_log_prob, lean_values = log_prob_and_values(policy, obs, actions)
        th.manual_seed(0)
        drawn = sample_actions(policy, obs)
        th.manual_seed(0)
        mean = policy.get_distribution(obs).distribution.mean
    th.testing.assert_close(lean_log_prob, log_prob)
    th.testing.assert_close(lean_values, values.flatten())
    assert drawn.shape == mean.shape


@pytest.mark.parametrize(
    ("action_space", "kwargs"),
    [
        (spaces.Discrete(3), {}),
        (spaces.Box(-np.inf, np.inf, (2,), np.float32), {}),
        (spaces.Box(-1.0, 1.0, (2,), np.float32), {"bounded_mean": False}),
        (spaces.Box(-1.0, 1.0, (2,), np.float32), {"use_sde": True}),
    ],
)
def test_left_as_sb3_builds_it(action_space: spaces.Space, kwargs: dict) -> None:
    assert not isinstance(_policy(action_space, **kwargs).action_net, BoundedMean)


def test_bounded_mean_survives_save_and_load(tmp_path) -> None:
    model = BAEPPO("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=4, n_steps=8, batch_size=8, seed=0,
                   policy_kwargs={"mean_squash": "softsign"})  # fmt: skip
    model.learn(10)
    model.save(tmp_path / "model.zip")
    loaded = BAEPPO.load(tmp_path / "model.zip")
    assert isinstance(loaded.policy.action_net, BoundedMean) and loaded.policy.action_net.squash == "softsign"
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    # SB3's policy class is still accepted and keeps SB3's unbounded mean
    plain = BAEPPO(ActorCriticPolicy, gym.make("Pendulum-v1"), learning_starts=4, n_steps=8, batch_size=8, seed=0)
    assert isinstance(plain.policy.action_net, nn.Linear)


def _model_policy(env_id: str, **policy_kwargs) -> ActorCriticPolicy:
    return BAEPPO("MlpPolicy", env_id, policy_kwargs=policy_kwargs, learning_starts=0, seed=0).policy


def test_tempered_categorical_is_the_powered_probabilities() -> None:
    policy = _model_policy("CartPole-v1")
    with th.no_grad():
        policy.action_net.bias.copy_(th.tensor([0.0, 1.0]))  # p(right) about 0.73 wherever the features are
        obs = th.zeros(1, 4).expand(40_000, -1)
        probs = policy.get_distribution(obs[:1]).distribution.probs[0]
        th.manual_seed(0)
        for temperature in (1.0, 0.5, 0.25):
            expected = probs ** (1 / temperature) / (probs ** (1 / temperature)).sum()
            frequency = tempered_actions(policy, obs, temperature).float().mean()
            # 40,000 draws: the standard error of a frequency is at most 0.0025.
            assert abs(float(frequency) - float(expected[1])) < 0.01
        assert th.equal(tempered_actions(policy, obs[:8], 0.0), th.ones(8, dtype=th.long))


def test_tempered_gaussian_scales_the_standard_deviations() -> None:
    policy = _model_policy("Pendulum-v1", log_std_init=-1.0)
    obs = th.zeros(20_000, 3)
    with th.no_grad():
        mean = policy.get_distribution(obs[:1]).distribution.mean[0]
        th.manual_seed(0)
        for temperature in (1.0, 0.3):
            actions = tempered_actions(policy, obs, temperature)
            assert float(actions.mean()) == pytest.approx(float(mean), abs=0.01)
            assert float(actions.std()) == pytest.approx(temperature * np.exp(-1.0), rel=0.03)
        th.testing.assert_close(tempered_actions(policy, obs[:4], 0.0), mean.expand(4, -1))


def test_temperature_needs_a_distribution_it_can_scale() -> None:
    policy = BAEPPO("MlpPolicy", "Pendulum-v1", use_sde=True, learning_starts=0).policy
    with pytest.raises(ValueError, match="temperature"):
        tempered_actions(policy, th.zeros(2, 3), 0.5)


@pytest.mark.parametrize("temperature", [-0.5, float("nan")])
def test_temperature_must_be_non_negative(temperature: float) -> None:
    with pytest.raises(ValueError, match="temperature"):
        tempered_actions(_model_policy("CartPole-v1"), th.zeros(2, 4), temperature)


def test_a_tiny_temperature_is_the_mode() -> None:
    # Logits divided by 1e-30 overflow; relative to their maximum they give the mode, not NaN.
    policy = _model_policy("CartPole-v1")
    with th.no_grad():
        policy.action_net.bias.copy_(th.tensor([0.0, 1e-3]))
        assert th.equal(tempered_actions(policy, th.zeros(64, 4), 1e-30), th.ones(64, dtype=th.long))
