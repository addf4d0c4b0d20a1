"""Bayes-by-backprop dynamics and VIME's information gain of real transitions."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.bnn import BNNDynamics

# A 1-D regression with a gap (paper, Figure 4): the input is the action, the observation is held at zero, so
# the target s' - s is y.
OBS_1D = spaces.Box(-10.0, 10.0, (1,))
ACT_1D = spaces.Box(-5.0, 5.0, (1,))
OBS_2D = spaces.Box(-10.0, 10.0, (2,))
ACT_BOX = spaces.Box(-1.0, 1.0, (1,))


def _gap_data(seed: int = 0, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-3, -1, n // 2), rng.uniform(1, 3, n - n // 2)])
    return x, np.sin(x) + 0.1 * rng.standard_normal(n)


def _at(x: np.ndarray | th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    actions = th.as_tensor(x, dtype=th.float32).reshape(-1, 1)
    return th.zeros(len(actions), 1), actions


def _fitted_model(n_steps: int = 300, seed: int = 0, **kwargs) -> tuple[BNNDynamics, tuple[th.Tensor, th.Tensor, th.Tensor]]:
    """A 2-d state model fitted on smooth random dynamics; returns it and a few held-out transitions."""
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = BNNDynamics(OBS_2D, ACT_BOX, **kwargs)
    obs = rng.uniform(-1, 1, (216, 2))
    actions = rng.uniform(-1, 1, (216, 1))
    next_obs = obs + 0.1 * np.tanh(obs * actions) + 0.01 * rng.standard_normal((216, 2))
    dataset = model.make_dataset()
    dataset.add(obs[:200], actions[:200], next_obs[:200])
    model.fit(dataset, n_steps)
    held_out = tuple(th.tensor(a[200:], dtype=th.float32) for a in (obs, actions, next_obs))
    return model, held_out


def test_fits_the_gap_data_with_more_epistemic_variance_in_the_gap():
    th.manual_seed(0)
    model = BNNDynamics(OBS_1D, ACT_1D, n_samples=64)
    x, y = _gap_data()
    dataset = model.make_dataset()
    dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
    model.fit(dataset, 1000)
    th.manual_seed(1)
    on_data = model.predict(*_at(x))
    on_gap = model.predict(*_at(th.linspace(-0.5, 0.5, 11)))
    rmse = (on_data.mean[:, 0] - th.tensor(np.sin(x), dtype=th.float32)).pow(2).mean().sqrt()
    assert rmse < 0.15
    assert on_gap.epistemic_var.mean() > 1.3 * on_data.epistemic_var.mean()
    # The learned noise is close to the true 0.1 standard deviation (within a factor of two).
    assert 0.05 < on_data.aleatoric_var[0, 0].sqrt() < 0.2


def test_elbo_decreases_with_training_and_warm_starts():
    model, _ = _fitted_model(n_steps=0)
    rng = np.random.default_rng(1)
    dataset = model.make_dataset()
    obs, actions = rng.uniform(-1, 1, (100, 2)), rng.uniform(-1, 1, (100, 1))
    dataset.add(obs, actions, obs + 0.1 * np.tanh(obs * actions))
    first = model.fit(dataset, 100)
    second = model.fit(dataset, 100)
    third = model.fit(dataset, 100)
    assert second < first and third < second


def test_fixed_noise_gives_the_aleatoric_variance():
    model, (obs, actions, _) = _fitted_model(n_steps=20, noise_std=0.3)
    assert not any(name.startswith("noise") for name, _ in model.named_parameters())
    prediction = model.predict(obs, actions)
    expected = (0.3 * model.target_normalizer.std).pow(2).expand_as(prediction.aleatoric_var)
    th.testing.assert_close(prediction.aleatoric_var, expected)
    assert bool((prediction.epistemic_var > 0).all())


def test_information_gain_is_non_negative_and_keeps_parameters_and_optimizer_state():
    model, (obs, actions, next_obs) = _fitted_model()
    state = {key: value.clone() for key, value in model.state_dict().items()}
    optimizer_state = model.optimizer.state_dict()
    optimizer_tensors = {(i, k): v.clone() for i, s in optimizer_state["state"].items() for k, v in s.items()}
    assert optimizer_tensors  # after a fit there is Adam state to protect
    grads = [None if p.grad is None else p.grad.clone() for p in model.parameters()]
    for n_updates in (1, 3):
        gain = model.transition_information_gain(obs, actions, next_obs, n_updates=n_updates)
        assert gain.shape == (16,)
        assert bool((gain >= 0).all()) and bool(th.isfinite(gain).all())
    for key, value in model.state_dict().items():
        assert th.equal(value, state[key]), key
    for (i, k), value in optimizer_tensors.items():
        assert th.equal(model.optimizer.state_dict()["state"][i][k], value)
    for parameter, grad in zip(model.parameters(), grads):
        assert (parameter.grad is None and grad is None) or th.equal(parameter.grad, grad)


def test_one_update_matches_vime_second_order_approximation():
    # For one step Delta = -lambda H^-1 g, KL(q_new || q_old) ~ lambda^2 / 2 g^T H^-1 g (VIME, eq. 17); exact for the
    # means, second order for the rhos.
    model, (obs, actions, next_obs) = _fitted_model()
    obs, actions, next_obs = obs[:1], actions[:1], next_obs[:1] + 0.5
    gain = model.transition_information_gain(obs, actions, next_obs, generator=th.Generator().manual_seed(7))
    # Independent gradient of the expected NLL with the same weight noise (same generator, same draw shapes).
    inputs = model.encode(obs, actions).unsqueeze(1).expand(1, model.n_samples, model.input_dim)
    targets = model.target_normalizer(next_obs - obs).unsqueeze(1)
    generator = th.Generator().manual_seed(7)
    x = inputs
    n_layers = len(model.weight_mu)
    for i in range(n_layers):
        w_std, b_std = (nn.functional.softplus(r) for r in (model.weight_rho[i], model.bias_rho[i]))
        mean = x @ model.weight_mu[i] + model.bias_mu[i]
        std = (x.pow(2) @ w_std.pow(2) + b_std.pow(2)).sqrt()
        x = mean + std * th.randn(mean.shape, generator=generator)
        x = th.relu(x) if i < n_layers - 1 else x
    noise_var = model.noise_std.pow(2)
    nll = (0.5 * (targets - x).pow(2) / noise_var).sum(dim=-1).mean()
    mus = [*model.weight_mu, *model.bias_mu]
    rhos = [*model.weight_rho, *model.bias_rho]
    grads = th.autograd.grad(nll, mus + rhos)
    quadratic = 0.0
    for rho, g_mu, g_rho in zip(rhos, grads[: len(mus)], grads[len(mus) :]):
        var = nn.functional.softplus(rho.detach()).pow(2)
        quadratic += float((var * g_mu.pow(2)).sum() + (var / (2 * th.sigmoid(rho.detach()).pow(2)) * g_rho.pow(2)).sum())
    expected = 0.5 * model.update_step_size**2 * quadratic
    assert gain.item() == pytest.approx(expected, rel=0.05)
    assert gain.item() > 0


def test_information_gain_falls_once_the_transition_is_learned():
    model, _ = _fitted_model()
    transition = (th.tensor([[3.0, -3.0]]), th.tensor([[0.9]]), th.tensor([[3.5, -2.0]]))
    before = model.transition_information_gain(*transition, generator=th.Generator().manual_seed(0))
    dataset = model.make_dataset()
    rng = np.random.default_rng(0)
    obs, actions = rng.uniform(-1, 1, (200, 2)), rng.uniform(-1, 1, (200, 1))
    dataset.add(obs, actions, obs + 0.1 * np.tanh(obs * actions))
    dataset.add(*(t.repeat(100, 1) for t in transition))
    model.fit(dataset, 300)
    after = model.transition_information_gain(*transition, generator=th.Generator().manual_seed(0))
    assert after.item() < 0.01 * before.item()
    # More updates on the same surprising transition move the posterior further.
    fresh, _ = _fitted_model()
    one = fresh.transition_information_gain(*transition, n_updates=1, generator=th.Generator().manual_seed(0))
    three = fresh.transition_information_gain(*transition, n_updates=3, generator=th.Generator().manual_seed(0))
    assert three.item() > one.item()


def test_information_gain_decays_on_a_pure_noise_stream():
    # The same (s, a) with s' drawn at random: nothing but aleatoric noise, so the gain must fade as data accrue
    # (no "noisy TV").
    th.manual_seed(0)
    rng = np.random.default_rng(0)
    model = BNNDynamics(OBS_2D, ACT_BOX)
    dataset = model.make_dataset()
    s0, a0 = np.array([[0.5, -0.5]]), np.array([[0.2]])
    probe = (th.tensor(s0, dtype=th.float32).repeat(32, 1), th.tensor(a0, dtype=th.float32).repeat(32, 1))
    probe_next = th.tensor(s0 + rng.standard_normal((32, 2)), dtype=th.float32)
    gains = []
    for total in (16, 128, 1024):
        k = total - len(dataset)
        dataset.add(np.repeat(s0, k, 0), np.repeat(a0, k, 0), s0 + rng.standard_normal((k, 2)))
        model.fit(dataset, 300)
        gains.append(model.transition_information_gain(*probe, probe_next, generator=th.Generator().manual_seed(0)).mean())
    assert gains[1] < 0.7 * gains[0] and gains[2] < 0.7 * gains[1]


def test_state_dict_round_trip_gives_identical_predictions():
    model, (obs, actions, next_obs) = _fitted_model(n_steps=50)
    restored = BNNDynamics(OBS_2D, ACT_BOX)
    restored.load_state_dict(model.state_dict())
    restored.optimizer.load_state_dict(model.optimizer.state_dict())
    restored.eval()

    def outputs(fitted: BNNDynamics):
        th.manual_seed(3)  # the same weight draws for both
        return fitted.predict(obs, actions), fitted.transition_information_gain(obs, actions, next_obs)

    (prediction, gain), (restored_prediction, restored_gain) = outputs(model), outputs(restored)
    for field, restored_field in zip(prediction, restored_prediction):
        assert th.equal(field, restored_field)
    assert th.equal(gain, restored_gain)


def test_nan_inputs_raise():
    model, (obs, actions, next_obs) = _fitted_model(n_steps=1)
    bad = obs.clone()
    bad[0, 1] = float("nan")
    with pytest.raises(ValueError):
        model.predict(bad, actions)
    with pytest.raises(ValueError):
        model.information_gain(bad, actions)
    bad_next = next_obs.clone()
    bad_next[2, 0] = float("inf")
    with pytest.raises(ValueError):
        model.transition_information_gain(obs, actions, bad_next)
    with pytest.raises(ValueError):
        model.transition_information_gain(obs, actions, next_obs, n_updates=0)


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,))])
def test_make_dynamics_with_discrete_and_box_actions(action_space):
    th.manual_seed(0)
    model = make_dynamics("bnn", OBS_2D, action_space, hidden_sizes=(16, 16), batch_size=16)
    assert isinstance(model, BNNDynamics)
    action_space.seed(0)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(40, 2)).astype(np.float32)
    actions = np.stack([action_space.sample() for _ in range(40)])
    next_obs = obs + 0.1 * rng.normal(size=(40, 2)).astype(np.float32)
    dataset = model.make_dataset()
    dataset.add(obs, actions, next_obs)
    assert math.isfinite(model.fit(dataset, 20))
    prediction = model.predict(obs, th.as_tensor(actions))
    assert prediction.mean.shape == prediction.epistemic_var.shape == prediction.aleatoric_var.shape == (40, 2)
    sampled, eig = model.step(obs, th.as_tensor(actions), th.Generator().manual_seed(1))
    assert sampled.shape == (40, 2) and eig.shape == (40,) and bool((eig >= 0).all())
    gain = model.transition_information_gain(obs[:4], th.as_tensor(actions[:4]), next_obs[:4])
    assert gain.shape == (4,) and bool((gain >= 0).all())


def test_invalid_arguments_raise():
    with pytest.raises(ValueError):
        BNNDynamics(OBS_2D, ACT_BOX, prior_std=0.0)
    with pytest.raises(ValueError):
        BNNDynamics(OBS_2D, ACT_BOX, n_samples=1)
    with pytest.raises(ValueError):
        BNNDynamics(OBS_2D, ACT_BOX, noise_std=-1.0)


def test_vime_bonus_stays_finite_after_fitting_on_a_constant_feature() -> None:
    # Issue 11's repro: two envs that never reset, the same action; after the first fit the BNN's inputs had
    # constant features, and a new value of one used to be divided by the 1e-3 floor: inf gain, NaN reward.
    from stable_baselines3.common.vec_env import DummyVecEnv
    from test_wrappers import OneStepEnv

    from sb3_bae.wrappers import VIMEBonus

    class NeverEnds(OneStepEnv):
        def step(self, action):
            obs, reward, _, truncated, info = super().step(action)
            return obs, reward, False, truncated, info

    venv = DummyVecEnv([NeverEnds, NeverEnds])
    venv.seed(0)
    bonus = VIMEBonus(venv, learning_starts=2, batch_size=2)
    bonus.reset()
    for _ in range(3):
        _, rewards, _, _ = bonus.step(np.array([1, 1]))
        assert np.isfinite(rewards).all() and np.isfinite(bonus.last_information_gain).all()
