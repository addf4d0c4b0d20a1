"""Deep ensemble dynamics: batched forward, training, uncertainty, Jensen-Renyi gain, sampling, save/load."""

import contextlib
import copy
import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_bae.dynamics import ensemble as ensemble_module
from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.ensemble import PRIOR_FOURIER_FEATURES, RESIDUAL_NEIGHBOURS, EnsembleDynamics
from sb3_bae.dynamics.exact_gp import log_marginal_likelihood
from sb3_bae.exploration.information_gain import jensen_renyi_divergence

# A 1-D regression with a gap (paper, Figure 4): the input is the action, the observation is held at zero, so
# the target s' - s is y.
OBS_1D = spaces.Box(-10.0, 10.0, (1,))
ACT_1D = spaces.Box(-5.0, 5.0, (1,))
OBS_2D = spaces.Box(-5.0, 5.0, (2,))
# Small members with a Fourier prior whose lengthscales come from the evidence.
EVIDENCE_PRIOR = {"hidden_sizes": (8,), "prior_scale": 1.0, "prior_function": "fourier", "prior_lengthscale": "evidence"}


def _gap_data(seed: int = 0, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-3, -1, n // 2), rng.uniform(1, 3, n - n // 2)])
    return x, np.sin(x) + 0.1 * rng.standard_normal(n)


def _fitted_gap_model(seed: int = 0, n_steps: int = 500, **kwargs) -> tuple[EnsembleDynamics, np.ndarray]:
    th.manual_seed(seed)
    model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, learning_rate=1e-2, **kwargs)
    x, y = _gap_data(seed)
    dataset = model.make_dataset()
    dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
    model.fit(dataset, n_steps)
    return model, x


def _at(x: np.ndarray | th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    actions = th.as_tensor(x, dtype=th.float32).reshape(-1, 1)
    return th.zeros(len(actions), 1), actions


def _reference_member_forward(model: EnsembleDynamics, member: int, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """One member as an ordinary MLP, written independently of the batched code."""
    x = inputs
    for i in range(len(model.weights)):
        x = x @ model.weights[i][member] + model.biases[i][member][0]
        if i < len(model.weights) - 1:
            x = x * th.sigmoid(x)  # SiLU
    mean, raw = x[:, : model.obs_dim], x[:, model.obs_dim :]
    upper = model.max_log_var - th.log1p(th.exp(model.max_log_var - raw))
    return mean, model.min_log_var + th.log1p(th.exp(upper - model.min_log_var))


def test_batched_forward_equals_per_member_loop():
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=4, hidden_sizes=(8, 6))
    assert model.weights[0].shape == (4, 5, 8) and model.weights[-1].shape == (4, 6, 4)
    inputs = th.randn(7, model.input_dim)
    means, log_vars = model(inputs)
    assert means.shape == log_vars.shape == (4, 7, 2)
    for member in range(4):
        mean, log_var = _reference_member_forward(model, member, inputs)
        th.testing.assert_close(means[member], mean)
        th.testing.assert_close(log_vars[member], log_var)
    # Members are initialised independently, so they disagree.
    assert (means[0] - means[1]).abs().max() > 1e-3
    # Per-member minibatches: member m sees its own rows.
    per_member = th.randn(4, 3, model.input_dim)
    batched_means, _ = model(per_member)
    for member in range(4):
        th.testing.assert_close(batched_means[member], _reference_member_forward(model, member, per_member[member])[0])


def test_nll_decreases_with_training_and_warm_starts():
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=3, learning_rate=1e-2)
    x, y = _gap_data()
    dataset = model.make_dataset()
    dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
    model.fit(dataset, 0)  # sets the normalisers only

    def nll() -> float:
        inputs, targets = model.normalized_data(dataset)
        with th.no_grad():
            mean, log_var = model(inputs)
        return float((0.5 * ((targets - mean).pow(2) * th.exp(-log_var) + log_var + math.log(2 * math.pi))).mean())

    initial = nll()
    model.fit(dataset, 100)
    after_first = nll()
    model.fit(dataset, 200)  # continues from where the first fit stopped
    after_second = nll()
    assert after_first < initial - 0.3
    assert after_second < after_first
    prediction = model.predict(*_at(x))
    rmse = (prediction.mean[:, 0] - th.tensor(np.sin(x), dtype=th.float32)).pow(2).mean().sqrt()
    assert rmse < 0.15


def test_epistemic_variance_and_jrd_higher_in_the_gap():
    model, x = _fitted_gap_model()
    gap = th.linspace(-0.5, 0.5, 11)
    on_gap, on_data = model.predict(*_at(gap)), model.predict(*_at(x))
    assert on_gap.epistemic_var.mean() > 2 * on_data.epistemic_var.mean()
    assert model.information_gain(*_at(gap)).mean() > 2 * model.information_gain(*_at(x)).mean()
    # Far outside the data the members disagree even more.
    far = model.information_gain(*_at(th.tensor([-4.5, 4.5])))
    assert far.min() > model.information_gain(*_at(x)).max()


def test_prediction_is_the_mixture_of_members():
    model, x = _fitted_gap_model(n_steps=50)
    obs, actions = _at(x[:20])
    means, variances = model.predict_members(obs, actions)
    assert means.shape == variances.shape == (5, 20, 1)
    prediction = model.predict(obs, actions)
    th.testing.assert_close(prediction.mean, means.mean(dim=0))
    # Law of total variance over the member index of a uniform mixture.
    mixture_second_moment = (variances + means.pow(2)).mean(dim=0)
    th.testing.assert_close(
        prediction.epistemic_var + prediction.aleatoric_var,
        mixture_second_moment - means.mean(dim=0).pow(2),
        rtol=1e-4,
        atol=1e-6,
    )
    th.testing.assert_close(model.information_gain(obs, actions), jensen_renyi_divergence(means, variances))


def test_log_variance_stays_within_learned_bounds():
    model, _ = _fitted_gap_model(n_steps=100)
    with th.no_grad():
        _, log_var = model(th.randn(50, model.input_dim))
        # Far from the data the raw output is huge and the soft clamp saturates onto the bound (in floating point).
        _, extreme_log_var = model(1e3 * th.randn(50, model.input_dim))
    assert bool((log_var > model.min_log_var).all()) and bool((log_var < model.max_log_var).all())
    # The lower soft clamp, applied second, can lift a value at the upper bound by softplus(min - max) at most.
    upper = model.max_log_var + nn.functional.softplus(model.min_log_var - model.max_log_var) + 1e-5  # float32 rounding
    assert bool((extreme_log_var >= model.min_log_var).all()) and bool((extreme_log_var <= upper).all())
    assert bool(th.isfinite(extreme_log_var).all())
    # The bounds are learned, and stay ordered.
    assert not th.equal(model.max_log_var.detach(), th.full((1,), 0.5))
    assert bool((model.min_log_var < model.max_log_var).all())


def test_weight_decay_shrinks_weights():
    norms = []
    for weight_decay in (0.0, 0.1):
        model, _ = _fitted_gap_model(n_steps=200, weight_decay=weight_decay)
        norms.append(sum(float(w.detach().pow(2).sum()) for w in model.weights))
    assert norms[1] < 0.8 * norms[0]


def test_bootstrap_members_train_on_resampled_data():
    model, x = _fitted_gap_model(n_steps=200, bootstrap=True)
    index = model._member_indices(100)
    assert index.shape == (5, 100)
    # With replacement: some rows appear twice in some member's resample.
    assert any(len(set(row.tolist())) < 100 for row in index)
    assert model.predict(*_at(x)).mean.isfinite().all()


def test_step_draws_a_member_per_row_and_returns_its_jrd():
    model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=3, hidden_sizes=(4,))
    with th.no_grad():
        # Member m predicts a state difference of 10 m with (almost) no noise, whatever the input.
        model.weights[-1].zero_()
        model.biases[-1][:, 0, 0] = th.tensor([0.0, 10.0, 20.0])
        model.biases[-1][:, 0, 1] = -50.0
    obs, actions = th.full((3000, 1), 1.0), th.zeros(3000, 1)
    next_obs, gain = model.step(obs, actions, th.Generator().manual_seed(0))
    assert next_obs.shape == (3000, 1) and gain.shape == (3000,)
    offsets = next_obs[:, 0] - 1.0
    member = th.round(offsets / 10.0)
    assert bool(((offsets - 10.0 * member).abs() < 0.1).all())  # each row is one member's Gaussian, not a blend
    frequencies = th.bincount(member.long(), minlength=3).double() / 3000
    th.testing.assert_close(frequencies, th.full((3,), 1 / 3, dtype=th.float64), atol=0.04, rtol=0)
    th.testing.assert_close(gain, model.information_gain(obs, actions))
    again, _ = model.step(obs, actions, th.Generator().manual_seed(0))
    th.testing.assert_close(again, next_obs)  # reproducible from the generator
    th.testing.assert_close(model.sample(obs, actions, th.Generator().manual_seed(0)), next_obs)


def test_state_dict_round_trip_gives_identical_predictions():
    model, x = _fitted_gap_model(n_steps=50)
    restored = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, learning_rate=1e-2)
    restored.load_state_dict(model.state_dict())
    restored.optimizer.load_state_dict(model.optimizer.state_dict())
    restored.eval()
    obs, actions = _at(x)
    for field, restored_field in zip(model.predict(obs, actions), restored.predict(obs, actions)):
        assert th.equal(field, restored_field)
    assert th.equal(model.information_gain(obs, actions), restored.information_gain(obs, actions))


def test_nan_inputs_raise():
    model, _ = _fitted_gap_model(n_steps=1)
    obs, actions = _at(th.tensor([0.0, 1.0]))
    bad_obs = obs.clone()
    bad_obs[0, 0] = float("nan")
    for method in (model.predict, model.information_gain, model.step, model.predict_members):
        with pytest.raises(ValueError):
            method(bad_obs, actions)
    with pytest.raises(ValueError):
        model.predict(obs, th.tensor([[float("nan")], [0.0]]))


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,))])
def test_make_dynamics_with_discrete_and_box_actions(action_space):
    th.manual_seed(0)
    model = make_dynamics("ensemble", OBS_2D, action_space, n_members=4, hidden_sizes=(16, 16), batch_size=16)
    assert isinstance(model, EnsembleDynamics)
    action_space.seed(0)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(40, 2)).astype(np.float32)
    actions = np.stack([action_space.sample() for _ in range(40)])
    next_obs = obs + 0.1 * rng.normal(size=(40, 2)).astype(np.float32)
    dataset = model.make_dataset()
    dataset.add(obs, actions, next_obs)
    loss = model.fit(dataset, 20)
    assert math.isfinite(loss)
    prediction = model.predict(obs, th.as_tensor(actions))
    assert prediction.mean.shape == prediction.epistemic_var.shape == prediction.aleatoric_var.shape == (40, 2)
    sampled, gain = model.step(obs, th.as_tensor(actions), th.Generator().manual_seed(1))
    assert sampled.shape == (40, 2) and gain.shape == (40,)
    assert bool(th.isfinite(sampled).all()) and bool(th.isfinite(gain).all())


def test_invalid_arguments_raise():
    with pytest.raises(ValueError):
        EnsembleDynamics(OBS_1D, ACT_1D, n_members=0)
    with pytest.raises(ValueError):
        EnsembleDynamics(OBS_1D, ACT_1D, min_log_var=1.0, max_log_var=0.0)
    assert isinstance(EnsembleDynamics(OBS_1D, ACT_1D, activation=nn.Tanh).activation, nn.Tanh)


def test_trajectory_sampling_keeps_each_rows_member_for_a_frozen_block():
    model, _ = _fitted_gap_model(n_steps=50)
    model.member_sampling = "trajectory"
    obs, actions = _at(th.linspace(-4.0, 4.0, 64))  # off the data too, where the members disagree
    generator = th.Generator().manual_seed(0)
    with model.frozen():
        first, _ = model.step(obs, actions, generator, aleatoric=False)
        second, _ = model.step(obs, actions, generator, aleatoric=False)
    th.testing.assert_close(first, second)  # the same member per row, whose mean it returns
    means, _ = model.predict_members(obs, actions)
    assert bool(((means - first.unsqueeze(0)).abs().amax(-1) < 1e-6).any(0).all())
    with model.frozen():
        third, _ = model.step(obs, actions, generator, aleatoric=False)
    assert not th.allclose(first, third)  # a new block draws new members
    model.member_sampling = "step"
    with model.frozen():
        fourth, _ = model.step(obs, actions, generator, aleatoric=False)
        fifth, _ = model.step(obs, actions, generator, aleatoric=False)
    assert not th.allclose(fourth, fifth)


def test_mean_sampling_follows_the_members_mean_prediction():
    model, _ = _fitted_gap_model(n_steps=50)
    model.member_sampling = "mean"
    obs, actions = _at(th.linspace(-4.0, 4.0, 64))  # off the data too, where the members disagree
    means, variances = model.predict_members(obs, actions)
    for frozen in (False, True):
        with model.frozen() if frozen else contextlib.nullcontext():
            consensus, gain = model.step(obs, actions, th.Generator().manual_seed(0), aleatoric=False)
            drawn, _ = model.step(obs, actions, th.Generator().manual_seed(1), aleatoric=True)
        th.testing.assert_close(consensus, means.mean(dim=0))
        th.testing.assert_close(gain, model.information_gain(obs, actions))  # the gain is the members' as ever
        # With aleatoric noise: the members' mean noise around the consensus, from one normal draw per entry.
        noise = th.randn(consensus.shape, generator=th.Generator().manual_seed(1))
        th.testing.assert_close(drawn, consensus + variances.mean(dim=0).sqrt() * noise)
    # Where the members disagree, a member draw lands on one member's guess, the consensus between them.
    model.member_sampling = "step"
    member_draw, _ = model.step(obs, actions, th.Generator().manual_seed(0), aleatoric=False)
    spread = means.std(dim=0).squeeze(-1)
    far = spread > spread.median()
    assert bool(((member_draw - consensus).abs().squeeze(-1)[far] > 0).all())


def test_clipped_divergence_is_the_ensembles_gain_where_positive():
    model, _ = _fitted_gap_model(n_steps=50)
    obs, actions = _at(th.linspace(-4.0, 4.0, 64))
    divergence = model.information_gain(obs, actions)
    model.information_measure = "jensen_renyi_clipped"
    clipped = model.information_gain(obs, actions)
    assert th.equal(clipped, divergence.clamp_min(0.0))
    with model.frozen():
        assert th.equal(model.step(obs, actions, th.Generator().manual_seed(0))[1], clipped)


def test_bad_member_sampling_and_measure_are_named():
    space = spaces.Box(-1.0, 1.0, (1,))
    with pytest.raises(ValueError, match="member_sampling"):
        EnsembleDynamics(space, spaces.Discrete(2), member_sampling="episode")
    with pytest.raises(ValueError, match="information_measure"):
        EnsembleDynamics(space, spaces.Discrete(2), information_measure="renyi")


def test_frozen_block_predicts_and_steps_bit_for_bit_as_outside():
    model, _ = _fitted_gap_model(n_steps=50)
    obs, actions = _at(th.linspace(-4.0, 4.0, 32))
    means, variances = model.predict_members(obs, actions)
    outside = model.step(obs, actions, th.Generator().manual_seed(3))
    with model.frozen():
        assert model._frozen_layers is not None  # the layers are read once for the block
        frozen_means, frozen_variances = model.predict_members(obs, actions)
        inside = model.step(obs, actions, th.Generator().manual_seed(3))
    assert model._frozen_layers is None
    assert th.equal(means, frozen_means) and th.equal(variances, frozen_variances)
    assert th.equal(outside[0], inside[0]) and th.equal(outside[1], inside[1])


def test_residual_variance_floor_is_the_members_training_error():
    # Noiseless data: the learned variances fall towards their floor, below the members' fitting error.
    th.manual_seed(0)
    x = np.linspace(-3.0, 3.0, 60)
    models = {}
    for floor in ("learned", "residual"):
        th.manual_seed(0)
        model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, learning_rate=1e-2, variance_floor=floor)
        dataset = model.make_dataset()
        dataset.add(np.zeros((len(x), 1)), x[:, None], np.sin(x)[:, None])
        model.fit(dataset, 300)
        models[floor] = model
    learned, residual = models["learned"], models["residual"]
    assert th.isinf(learned.residual_log_var).all()  # the default never sets it
    # Training is the same: the floor only enters predictions.
    for a, b in zip(learned.parameters(), residual.parameters()):
        th.testing.assert_close(a, b)
    inputs, targets = residual.normalized_data(dataset)
    with th.no_grad():
        means, raw_log_var = residual(inputs)
    expected = (targets - means).pow(2).mean(dim=(0, 1))
    th.testing.assert_close(residual.residual_log_var.exp(), expected)
    obs, actions = _at(x)
    _, variances = residual.predict_members(obs, actions)
    floor_env_units = expected * residual.target_normalizer.std.pow(2)
    assert bool((variances >= floor_env_units * (1 - 1e-5)).all())
    _, learned_variances = learned.predict_members(obs, actions)
    assert bool((raw_log_var.exp() < expected).any())  # the floor binds somewhere
    assert bool((variances >= learned_variances).all())
    # Where it binds, the members' residual disagreement on the data counts for less.
    assert residual.information_gain(obs, actions).mean() < learned.information_gain(obs, actions).mean()
    # Round trip: the floor is part of the state.
    copy = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, variance_floor="residual")
    copy.load_state_dict(residual.state_dict())
    th.testing.assert_close(copy.predict_members(obs, actions)[1], variances)
    with pytest.raises(ValueError, match="variance_floor"):
        EnsembleDynamics(OBS_1D, ACT_1D, variance_floor="constant")


def test_randomised_prior_is_fixed_and_added_to_every_members_mean():
    th.manual_seed(0)
    plain = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=4, hidden_sizes=(8, 6))
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=4, hidden_sizes=(8, 6), prior_scale=2.5)
    # The default draws no priors, and the trained part starts where the default's does.
    assert plain.n_prior_layers == 0 and not any(name.startswith("prior_") for name in plain.state_dict())
    for a, b in zip(plain.parameters(), model.parameters()):
        assert th.equal(a, b)
    assert model.prior_weight_0.shape == (4, model.input_dim, 8) and model.prior_weight_2.shape == (4, 6, 2)
    inputs = th.randn(7, model.input_dim)
    means, log_vars = model(inputs)
    plain_means, plain_log_vars = plain(inputs)
    # An independent forward of member 1's prior: SiLU MLP of the prior buffers.
    x = inputs
    for i in range(3):
        x = x @ getattr(model, f"prior_weight_{i}")[1] + getattr(model, f"prior_bias_{i}")[1][0]
        if i < 2:
            x = x * th.sigmoid(x)
    th.testing.assert_close(means[1], plain_means[1] + 2.5 * x)
    assert th.equal(log_vars, plain_log_vars)  # the prior moves the means only
    # Members' priors differ, so they disagree where the trained parts agree.
    assert bool((model.prior_mean(inputs).var(dim=0) > 0).all())

    # Fitting never changes the priors (buffers, outside the optimiser), and they survive a save/load.
    priors = {name: buffer.clone() for name, buffer in model.named_buffers() if name.startswith("prior_")}
    rng = np.random.default_rng(0)
    dataset = model.make_dataset()
    dataset.add(rng.uniform(-1, 1, (40, 2)), rng.integers(3, size=40), rng.uniform(-1, 1, (40, 2)))
    model.fit(dataset, 20)
    for name, before in priors.items():
        assert th.equal(getattr(model, name), before)
    optimised = {id(p) for group in model.optimizer.param_groups for p in group["params"]}
    assert not any(id(buffer) in optimised for buffer in priors.values())
    th.manual_seed(1)
    copy = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=4, hidden_sizes=(8, 6), prior_scale=2.5)
    copy.load_state_dict(model.state_dict())
    copy._fit_statistics(dataset)
    obs, actions = th.zeros(3, 2), th.tensor([0, 1, 2])
    th.testing.assert_close(copy.predict_members(obs, actions)[0], model.predict_members(obs, actions)[0])
    with pytest.raises(ValueError, match="prior_scale"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=-1.0)
    with pytest.raises(RuntimeError, match="no prior"):
        plain.prior_mean(inputs)


def test_prediction_floor_bounds_the_variances_and_the_gain_on_data():
    # Trained once, predicted with and without the floor: the same members, only their predicted variances differ
    model, x = _fitted_gap_model(information_measure="pairwise_kl", min_log_var=-12.0)
    floored = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, information_measure="pairwise_kl", prediction_min_log_var=-3.0)
    floored.load_state_dict(model.state_dict())
    _, variances = floored.predict_members(*_at(x))
    assert float(variances.min()) >= math.exp(-3.0) * float(floored.target_normalizer.std.pow(2).min()) * (1 - 1e-5)
    on_data, far = floored.information_gain(*_at(x)), floored.information_gain(*_at(th.tensor([-4.5, 4.5])))
    assert float(on_data.mean()) <= float(model.information_gain(*_at(x)).mean())
    assert float(far.min()) > float(on_data.mean())  # the floor leaves the disagreement far from the data
    with pytest.raises(ValueError, match="prediction_min_log_var"):
        EnsembleDynamics(OBS_1D, ACT_1D, prediction_min_log_var=math.inf)


def test_fourier_prior_is_a_draw_from_the_squared_exponential_kernel():
    th.manual_seed(0)
    model = EnsembleDynamics(
        OBS_2D,
        spaces.Discrete(3),
        n_members=2000,
        hidden_sizes=(8,),
        prior_scale=1.0,
        prior_function="fourier",
        prior_lengthscale=0.7,
    )
    assert model.n_prior_layers == 0 and model.prior_frequencies.shape == (2000, model.input_dim, PRIOR_FOURIER_FEATURES)
    inputs = th.randn(6, model.input_dim)
    draws = model.prior_mean(inputs)[..., 0]  # (members, 6): 2000 draws of the prior at 6 inputs
    empirical = draws.T @ draws / draws.shape[0]

    def kernel(lengthscale: float) -> th.Tensor:
        return th.exp(-th.cdist(inputs, inputs).pow(2) / (2 * lengthscale**2))

    # Closed form: the covariance over members (and features) is the kernel's, and not a neighbouring one's.
    assert float((empirical - kernel(0.7)).abs().max()) < 0.08
    assert float((empirical - kernel(0.9)).abs().max()) > 0.1 and float((empirical - kernel(0.5)).abs().max()) > 0.1
    # The prior is what the forward pass adds to the trained part's means, in and out of a frozen block.
    plain_means = model._members_mlp(inputs, list(zip(model.weights, model.biases))).split(2, dim=-1)[0]
    th.testing.assert_close(model(inputs)[0], plain_means + model.prior_mean(inputs))
    with th.no_grad(), model.frozen():
        th.testing.assert_close(model(inputs)[0], plain_means + model.prior_mean(inputs))
    # The members' disagreement grows with the distance from where they agree.
    near, far = th.zeros(1, model.input_dim), th.full((1, model.input_dim), 3.0)
    difference = (model.prior_mean(near) - model.prior_mean(far)).pow(2).mean()
    assert float(difference) > 1.5  # 2 (1 - k(near, far)), with k nearly 0 at that distance

    # Added to the means like the network prior, fixed by fitting, and saved.
    prior = model.prior_mean(inputs).clone()
    rng = np.random.default_rng(0)
    dataset = model.make_dataset()
    dataset.add(rng.uniform(-1, 1, (40, 2)), rng.integers(3, size=40), rng.uniform(-1, 1, (40, 2)))
    model.fit(dataset, 5)
    th.testing.assert_close(model.prior_mean(inputs), prior)
    assert {"prior_frequencies", "prior_phases", "prior_amplitudes"} <= set(model.state_dict())
    lengthscales = ({"prior_lengthscale": 0.0}, {"prior_lengthscale": math.inf}, {"prior_lengthscale": True})
    bad_arguments = ({"prior_function": "rbf"}, *lengthscales)
    for bad in bad_arguments:
        with pytest.raises(ValueError, match=next(iter(bad))):
            EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, **bad)
    with pytest.raises(ValueError, match="needs prior_scale > 0"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_function="fourier")


def test_fourier_prior_can_be_smoother_along_the_state_than_along_the_action():
    fourier = {"n_members": 2000, "hidden_sizes": (8,), "prior_scale": 1.0, "prior_function": "fourier"}
    th.manual_seed(0)
    unit = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_lengthscale=1.0, **fourier)
    th.manual_seed(0)
    default = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_lengthscale=0.7, **fourier)
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_lengthscale=0.7, prior_state_lengthscale=3.0, **fourier)
    # Without it the draws are the unit draws divided by the lengthscale, as before the option, bit for bit;
    # with it the same draws, rescaled along the state's inputs only
    assert th.equal(default.prior_frequencies, unit.prior_frequencies / 0.7)
    th.testing.assert_close(model.prior_frequencies[:, :2] * 3.0, default.prior_frequencies[:, :2] * 0.7)
    th.testing.assert_close(model.prior_frequencies[:, 2:], default.prior_frequencies[:, 2:], rtol=0, atol=0)
    # Closed form: the covariance over members is the product kernel with the two lengthscales
    inputs = th.randn(6, model.input_dim)
    draws = model.prior_mean(inputs)[..., 0]
    empirical = draws.T @ draws / draws.shape[0]
    state, action = inputs[:, :2], inputs[:, 2:]
    kernel = th.exp(-th.cdist(state, state).pow(2) / (2 * 3.0**2) - th.cdist(action, action).pow(2) / (2 * 0.7**2))
    assert float((empirical - kernel).abs().max()) < 0.08
    # The same action one state-spread away: nearly the same prior value (correlation exp(-1/18) = 0.95)
    here, there = th.zeros(1, model.input_dim), th.zeros(1, model.input_dim)
    there[0, 0] = 1.0
    assert float((model.prior_mean(here) - model.prior_mean(there)).pow(2).mean()) < 0.2  # 2 (1 - 0.95) = 0.11
    for value in (0.0, -1.0, math.inf, True, "evidence"):
        bad = {"prior_state_lengthscale": value}
        with pytest.raises(ValueError, match="prior_state_lengthscale"):
            EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_function="fourier", **bad)
    with pytest.raises(ValueError, match="needs prior_function='fourier'"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_state_lengthscale=2.0)
    with pytest.raises(ValueError, match="needs prior_function='fourier'"):
        evidence = {"prior_function": "fourier", "prior_lengthscale": "evidence"}
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_state_lengthscale=2.0, **evidence)


def _fit_with_floors(x: np.ndarray, y: np.ndarray, floors: tuple[str, ...], n_steps: int):
    """One 1-d ensemble per variance floor, each from the same seed, fitted on ``y(x)``; and their dataset."""
    models = {}
    for floor in floors:
        th.manual_seed(0)
        model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, learning_rate=1e-2, variance_floor=floor)
        dataset = model.make_dataset()
        dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
        model.fit(dataset, n_steps)
        models[floor] = model
    return models, dataset


def test_local_residual_floor_is_the_training_error_of_the_nearest_inputs():
    # Noiseless targets, smooth on one half of the inputs and rough on the other: the members fit the rough half
    # worse, and the local floor there is higher than on the smooth half.
    x = np.linspace(-3.0, 3.0, 80)
    y = np.where(x < 0, 0.5 * x, np.sin(6 * x))
    models, dataset = _fit_with_floors(x, y, ("residual", "local_residual"), 200)
    local = models["local_residual"]
    assert local._residual_errors.shape == (len(x), 1)
    inputs, targets = local.normalized_data(dataset)
    with th.no_grad():
        means, _ = local(inputs)
    errors = (targets - means).pow(2).mean(dim=0)
    th.testing.assert_close(local._residual_errors, errors)
    # Closed form at one query: the mean error of its RESIDUAL_NEIGHBOURS nearest training inputs.
    query = inputs[10:11] + 1e-3
    nearest = (inputs - query).norm(dim=1).argsort()[:RESIDUAL_NEIGHBOURS]
    th.testing.assert_close(local._local_residual(query), errors[nearest].mean(dim=0, keepdim=True))
    # Its mean over the data is the global floor's, and it is higher where the fit is worse.
    th.testing.assert_close(errors.mean(dim=0).log(), models["residual"].residual_log_var)
    obs, actions = _at(x)
    _, variances = local.predict_members(obs, actions)
    local_floor = local._local_residual(inputs)
    smooth, rough = x < 0, x > 0
    assert float(local_floor[rough].mean()) > 10 * float(local_floor[smooth].mean())
    # The floor is the larger of the data's mean error and the local one.
    floor = th.maximum(local_floor, local.residual_log_var.exp()) * local.target_normalizer.std.pow(2)
    assert bool((variances >= floor.unsqueeze(0) * (1 - 1e-5)).all())
    assert bool((floor[smooth] == local.residual_log_var.exp() * local.target_normalizer.std.pow(2)).any())
    assert bool((floor[rough] > local.residual_log_var.exp() * local.target_normalizer.std.pow(2)).any())
    # Not saved: a loaded model has the data's mean floor only until it is fitted.
    copy = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, variance_floor="local_residual")
    copy.load_state_dict(local.state_dict())
    assert copy._residual_inputs is None and "_residual_inputs" not in local.state_dict()
    th.testing.assert_close(copy.residual_log_var, local.residual_log_var)
    # The stored data follow the model's dtype (and device).
    local.double()
    assert local._residual_inputs.dtype == th.float64
    local.predict_members(obs.double(), actions.double())


def test_evidence_prior_takes_its_lengthscales_from_the_data():
    # Each output depends on the action and one state coordinate, not the same one: the evidence GP should find the
    # other coordinate irrelevant for that output (a long lengthscale), and each output's prior is then a draw from a
    # unit squared-exponential kernel with its own ARD lengthscales.
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=2000, **EVIDENCE_PRIOR)
    n_features = 2 * PRIOR_FOURIER_FEATURES
    assert model.prior_frequencies.shape == (2000, model.input_dim, n_features)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-2, 2, (120, 2))
    actions = rng.integers(3, size=120)
    # Output 0 varies along the second coordinate only, output 1 along the first only.
    step = np.stack([np.sin(2 * obs[:, 1]), np.cos(2 * obs[:, 0])], axis=1) * (actions[:, None] - 1)
    dataset = model.make_dataset()
    dataset.add(obs, actions, obs + step)
    inputs, targets = model.normalized_data(dataset)

    def evidence() -> th.Tensor:
        # Closed form: log N(y | 0, K + sigma^2 I), all 120 points (the subset is the whole data in some order).
        kernel, noise = model.prior_kernel, model.prior_noise_variance
        covariance = kernel(inputs, inputs) + noise[:, None, None] * th.eye(len(inputs))
        normal = th.distributions.MultivariateNormal(th.zeros(len(inputs)), covariance.double())
        return normal.log_prob(targets.mT.double()).sum()

    before = evidence()
    prior_before = model.prior_mean(inputs[:4]).clone()
    for _ in range(8):
        model.fit(dataset, 1)
    assert float(evidence()) > float(before) + 10.0
    lengthscale = model.prior_kernel.lengthscale[:, 0]  # (outputs, inputs)
    assert float(lengthscale[0, 0]) > 1.5 * float(lengthscale[0, 1]), lengthscale
    assert float(lengthscale[1, 1]) > 1.5 * float(lengthscale[1, 0]), lengthscale
    # The prior moved with the lengthscales (and nothing else trains it).
    assert not th.allclose(model.prior_mean(inputs[:4]), prior_before)
    optimised = {id(p) for group in model.optimizer.param_groups for p in group["params"]}
    assert not any(id(p) in optimised for p in [*model.prior_kernel.parameters(), model.prior_raw_noise])

    # Each output's prior covariance over the members is the kernel of that output's lengthscales.
    probe = th.randn(6, model.input_dim)
    draws = model.prior_mean(probe)  # (members, 6, outputs)
    for d in range(2):
        empirical = draws[..., d].T @ draws[..., d] / draws.shape[0]
        scaled = probe / lengthscale[d]
        assert float((empirical - th.exp(-th.cdist(scaled, scaled).pow(2) / 2)).abs().max()) < 0.08
    # A loaded copy has the same prior; "evidence" needs the Fourier prior.
    copy = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=2000, **EVIDENCE_PRIOR)
    copy.load_state_dict(model.state_dict())
    th.testing.assert_close(copy.prior_mean(probe), draws)
    with pytest.raises(ValueError, match="needs prior_function='fourier'"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_lengthscale="evidence")
    with pytest.raises(ValueError, match="prior_lengthscale"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_function="fourier", prior_lengthscale="fitted")


def test_evidence_fit_keeps_the_last_hyperparameters_whose_evidence_was_finite(monkeypatch):
    th.manual_seed(0)
    model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), n_members=3, **EVIDENCE_PRIOR)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-2, 2, (60, 2))
    dataset = model.make_dataset()
    dataset.add(obs, rng.integers(3, size=60), obs + 0.1 * np.sin(obs))
    model.fit(dataset, 0)  # sets the normalisers from the data; no training, no evidence fit
    inputs, targets = model.normalized_data(dataset)
    initial = model.prior_kernel.raw_lengthscale.clone()
    # Reference: one evidence step, then the final evaluation.
    reference = copy.deepcopy(model)
    with monkeypatch.context() as patch:
        patch.setattr(ensemble_module, "EVIDENCE_STEPS", 1)
        th.manual_seed(1)
        reference._fit_prior_kernel(inputs, targets)
    assert not th.equal(reference.prior_kernel.raw_lengthscale, initial)
    # The full fit, whose evidence turns non-finite at its third evaluation (after two steps), keeps the values of
    # the second, the last finite one (after one step).
    calls = []

    def failing(factor: th.Tensor, targets: th.Tensor) -> th.Tensor:
        calls.append(1)
        value = log_marginal_likelihood(factor, targets)
        return value if len(calls) < 3 else value * math.nan

    with monkeypatch.context() as patch:
        patch.setattr(ensemble_module, "log_marginal_likelihood", failing)
        th.manual_seed(1)
        model._fit_prior_kernel(inputs, targets)
    assert len(calls) == 3
    th.testing.assert_close(model.prior_kernel.raw_lengthscale, reference.prior_kernel.raw_lengthscale)
    th.testing.assert_close(model.prior_raw_noise, reference.prior_raw_noise)
    # Non-finite hyperparameters (a factorisation of NaN entries) end the fit without an error and change nothing.
    with th.no_grad():
        model.prior_kernel.raw_outputscale.fill_(math.nan)
    before = model.prior_kernel.raw_lengthscale.clone()
    model._fit_prior_kernel(inputs, targets)
    th.testing.assert_close(model.prior_kernel.raw_lengthscale, before)
    with pytest.raises(RuntimeError, match="evidence GP"):
        _ = EnsembleDynamics(OBS_1D, ACT_1D).prior_noise_variance


def test_a_fixed_lower_log_variance_bound_stays_put_and_a_learned_one_is_pulled_up_by_outliers():
    # The learned bound is one number per output: transitions that no member fits (a collision with a wall) pull
    # it up for every input through the NLL's gradient, 0.5 (1 - e^2 / var) per row at the bound.
    def one_step(learn: bool, outliers: bool) -> EnsembleDynamics:
        th.manual_seed(0)
        model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=3, min_log_var=-4.0, learn_min_log_var=learn)
        with th.no_grad():
            # Every member predicts a mean of 0, exact but at the outliers, and a raw log-variance far below the
            # bound, so that every row's variance is the bound's.
            model.weights[-1].zero_()
            model.biases[-1][..., :1].zero_()
            model.biases[-1][..., 1:].fill_(-30.0)
        x = np.linspace(-2.0, 2.0, 64)
        y = np.zeros_like(x)
        if outliers:
            y[:4] = [5.0, -5.0, 5.0, -5.0]  # a target mean of 0, so that the other rows stay exact once normalised
        dataset = model.make_dataset()
        dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
        model.fit(dataset, 1)
        return model

    assert float(one_step(learn=True, outliers=True).min_log_var.detach()) > -4.0
    assert float(one_step(learn=True, outliers=False).min_log_var.detach()) < -4.0
    for outliers in (True, False):
        fixed = one_step(learn=False, outliers=outliers)
        assert float(fixed.min_log_var) == -4.0 and not fixed.min_log_var.requires_grad
        assert all(
            parameter is not fixed.min_log_var for group in fixed.optimizer.param_groups for parameter in group["params"]
        )
    with pytest.raises(ValueError, match="learn_min_log_var"):
        EnsembleDynamics(OBS_1D, ACT_1D, learn_min_log_var=0)


def test_fourier_prior_with_an_additive_part_has_the_additive_kernel():
    fourier = {"n_members": 2000, "hidden_sizes": (8,), "prior_scale": 1.0, "prior_function": "fourier"}
    th.manual_seed(0)
    joint = EnsembleDynamics(OBS_2D, spaces.Discrete(3), **fourier)
    th.manual_seed(0)
    explicit = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_interaction=1.0, **fourier)
    # The default is the joint draw, bit for bit
    for name in ("prior_frequencies", "prior_phases", "prior_amplitudes"):
        assert th.equal(getattr(joint, name), getattr(explicit, name))
    inputs = th.randn(6, joint.input_dim)
    state, action = inputs[:, :2], inputs[:, 2:]
    k_state, k_action = (th.exp(-th.cdist(x, x).pow(2) / 2) for x in (state, action))
    for share in (0.0, 0.3):
        th.manual_seed(0)
        model = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_interaction=share, **fourier)
        draws = model.prior_mean(inputs)[..., 0]
        empirical = draws.T @ draws / draws.shape[0]
        expected = (1 - share) / 2 * (k_state + k_action) + share * k_state * k_action
        assert float((empirical - expected).abs().max()) < 0.08
        assert float((empirical - k_state * k_action).abs().max()) > 0.1  # not the joint kernel
    # Purely additive: two actions differ by the same function at every state, so once an action's effect is
    # pinned at one state it is pinned at all of them
    th.manual_seed(0)
    additive = EnsembleDynamics(OBS_2D, spaces.Discrete(3), prior_interaction=0.0, **fourier)
    states = th.randn(5, 2)
    left, right = (th.cat([states, th.eye(3)[a].expand(5, 3)], dim=-1) for a in (0, 2))
    difference = additive.prior_mean(left) - additive.prior_mean(right)  # (members, 5, obs_dim)
    th.testing.assert_close(difference, difference[:, :1].expand_as(difference), atol=1e-5, rtol=0)
    joint_difference = joint.prior_mean(left) - joint.prior_mean(right)
    assert float((joint_difference - joint_difference[:, :1]).abs().max()) > 0.5
    for value in (-0.1, 1.5, True, "half", 0.001, 0.995):  # the last two would leave a term without a feature
        with pytest.raises(ValueError, match="prior_interaction"):
            EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_function="fourier", prior_interaction=value)
    with pytest.raises(ValueError, match="prior_interaction < 1 needs"):
        EnsembleDynamics(OBS_1D, ACT_1D, prior_scale=1.0, prior_interaction=0.5)


def test_median_residual_floor_is_not_raised_by_a_few_transitions_no_member_fits():
    # A smooth function with a step at a few points (a wall): the members cannot fit the step.
    x = np.linspace(-3.0, 3.0, 80)
    y = 0.5 * x
    y[-4:] = -3.0
    models, dataset = _fit_with_floors(x, y, ("residual", "median_residual"), 300)
    mean_floor, median_floor = models["residual"], models["median_residual"]
    inputs, targets = median_floor.normalized_data(dataset)
    with th.no_grad():
        means, _ = median_floor(inputs)
    per_transition = (targets - means).pow(2).mean(dim=0)  # (n, 1): the members' mean squared error per row
    # Closed form: the floor is the median row's error; training is the same as with the mean's floor
    th.testing.assert_close(median_floor.residual_log_var.exp(), per_transition.median(dim=0).values)
    for a, b in zip(mean_floor.parameters(), median_floor.parameters()):
        th.testing.assert_close(a, b)
    th.testing.assert_close(mean_floor.residual_log_var.exp(), per_transition.mean(dim=0))
    # The four rows of the step dominate the mean, not the median
    assert float(median_floor.residual_log_var.exp()) < 0.2 * float(mean_floor.residual_log_var.exp())
    obs, actions = _at(x[:40])
    _, variances = median_floor.predict_members(obs, actions)
    floor_env_units = median_floor.residual_log_var.exp() * median_floor.target_normalizer.std.pow(2)
    assert bool((variances >= floor_env_units * (1 - 1e-5)).all())


@pytest.mark.parametrize(
    ("bootstrap", "max_rows", "obs_space", "hidden_sizes"),
    [
        (False, 512, OBS_1D, (32, 32)),
        (True, 512, OBS_1D, (32, 32)),
        (False, 25, OBS_1D, (32, 32)),
        (True, 25, OBS_1D, (32, 32)),
        (False, 512, spaces.Box(-10.0, 10.0, (3,)), (16,)),
        (True, 25, spaces.Box(-10.0, 10.0, (3,)), ()),
    ],
)
def test_least_squares_mean_head_solves_the_ridge_regression_on_the_members_features(
    bootstrap, max_rows, obs_space, hidden_sizes, monkeypatch
):
    monkeypatch.setattr(ensemble_module, "MEAN_HEAD_ROWS", max_rows)
    th.manual_seed(0)
    model = EnsembleDynamics(
        obs_space,
        ACT_1D,
        n_members=3,
        hidden_sizes=hidden_sizes,
        bootstrap=bootstrap,
        mean_head="least_squares",
        mean_head_penalty=0.5,
        prior_scale=0.7,
        prior_function="fourier",
    )
    obs_dim = obs_space.shape[0]
    inputs, targets = th.randn(40, obs_dim + 1), th.randn(40, obs_dim)
    weight, bias = model.weights[-1], model.biases[-1]
    start = th.cat([weight[..., :obs_dim], bias[..., :obs_dim]], dim=1).detach().clone()
    variance_head = (weight[..., obs_dim:].detach().clone(), bias[..., obs_dim:].detach().clone())
    th.manual_seed(1)
    model._solve_mean_head(inputs, targets)
    # The same rows per member as the solve drew
    th.manual_seed(1)
    if bootstrap:
        index = model._member_indices(40)[:, :max_rows]
        rows, row_targets = inputs[index], targets[index]
    else:
        subset = th.randperm(40)[:max_rows] if max_rows < 40 else th.arange(40)
        rows, row_targets = inputs[subset].expand(3, -1, -1), targets[subset].expand(3, -1, -1)
    n_rows = rows.shape[1]
    assert n_rows == min(40, max_rows)
    with th.no_grad():
        hidden_layers = list(zip(model.weights, model.biases))[:-1]
        hidden = model.activation(model._members_mlp(rows, hidden_layers)) if hidden_layers else rows
        design = th.cat([hidden, th.ones_like(hidden[..., :1])], dim=-1).double()
        residual = (row_targets - 0.7 * model.prior_mean(rows)).double()
        precision = th.exp(-model(rows)[1]).double()
    solved = th.cat([weight[..., :obs_dim], bias[..., :obs_dim]], dim=1).detach().double()
    # Closed form, per output d: the gradient of mean_i (f_i w_d - y_id)^2 / (2 sigma_id^2) + p |w_d - w_0d|^2 / 2
    # vanishes at the solution
    for d in range(obs_dim):
        column = precision[..., d : d + 1]
        gradient = design.mT @ (column * (design @ solved[..., d : d + 1] - residual[..., d : d + 1])) / n_rows
        gradient = gradient + 0.5 * (solved[..., d : d + 1] - start[..., d : d + 1].double())
        scale = float((design.mT @ (column * design)).abs().max() * solved.abs().max()) / n_rows
        assert float(gradient.abs().max()) < 1e-5 * scale
    assert not th.allclose(solved, start.double())
    # The variance outputs are the steps' alone
    th.testing.assert_close(weight[..., obs_dim:], variance_head[0])
    th.testing.assert_close(bias[..., obs_dim:], variance_head[1])


def test_least_squares_mean_head_fits_noiseless_data_closer_than_the_steps_alone():
    x = np.linspace(-3.0, 3.0, 80)
    y = np.where(x < 0, 0.5 * x, np.sin(2 * x))
    errors = {}
    for head in ("gradient", "least_squares"):
        th.manual_seed(0)
        model = EnsembleDynamics(OBS_1D, ACT_1D, n_members=5, learning_rate=1e-2, mean_head=head, mean_head_penalty=1e-2)
        dataset = model.make_dataset()
        dataset.add(np.zeros((len(x), 1)), x[:, None], y[:, None])
        model.fit(dataset, 300)
        inputs, targets = model.normalized_data(dataset)
        with th.no_grad():
            errors[head] = float((targets - model(inputs)[0]).pow(2).mean())
    assert errors["least_squares"] < 0.5 * errors["gradient"]
    with pytest.raises(ValueError, match="mean_head"):
        EnsembleDynamics(OBS_1D, ACT_1D, mean_head="exact")
    with pytest.raises(ValueError, match="mean_head_penalty"):
        EnsembleDynamics(OBS_1D, ACT_1D, mean_head="least_squares", mean_head_penalty=0.0)


def test_input_noise_jitters_the_state_inputs_only():
    model = EnsembleDynamics(OBS_2D, ACT_1D, n_members=3, input_noise=0.5)
    inputs = th.randn(3, 4000, 3)
    noise_std = model._input_noise_std(th.randn(10, 2))
    assert th.equal(noise_std, th.full((2,), 0.5))
    jittered = model._jittered(inputs, noise_std)
    assert th.equal(jittered[..., 2:], inputs[..., 2:])
    assert float((jittered[..., :2] - inputs[..., :2]).std()) == pytest.approx(0.5, rel=0.05)
    assert model._jittered(inputs, None) is inputs
    assert EnsembleDynamics(OBS_2D, ACT_1D, n_members=3)._input_noise_std(th.randn(10, 2)) is None
    for bad in (-0.1, math.inf, "0.1"):
        with pytest.raises(ValueError, match="input_noise"):
            EnsembleDynamics(OBS_2D, ACT_1D, input_noise=bad)
    with pytest.raises(ValueError, match="input_noise_unit"):
        EnsembleDynamics(OBS_2D, ACT_1D, input_noise=0.1, input_noise_unit="state_std")


def test_input_noise_in_median_steps_is_the_median_change_of_each_state_variable_in_input_units():
    # Unit steps along x, one far jump in ten (a noisy TV's): the median step ignores the jumps that stretch x's spread.
    rng = np.random.default_rng(0)
    n = 201  # odd: numpy's median and torch's agree
    obs = np.stack([np.arange(n, dtype=float), rng.uniform(-1.0, 1.0, n)], axis=1)
    steps = np.stack([np.ones(n), 0.1 * rng.standard_normal(n)], axis=1)
    steps[::10, 0] = 40.0
    model = EnsembleDynamics(OBS_2D, ACT_1D, n_members=2, input_noise=2.0, input_noise_unit="median_step")
    dataset = model.make_dataset()
    dataset.add(obs, np.zeros((n, 1)), obs + steps)
    model.fit(dataset, 0)  # the input and target statistics only
    noise_std = model._input_noise_std(model.normalized_data(dataset)[1])
    expected = 2.0 * np.median(np.abs(steps), axis=0) / obs.std(axis=0)
    np.testing.assert_allclose(noise_std.numpy(), expected, rtol=1e-4)


@pytest.mark.parametrize("directions", ["all", "unspanned"])
def test_input_noise_makes_the_members_agree_just_off_a_curve_the_states_lie_on(directions):
    # States on the curve (t, sin t), as Unichain's observations: without noise nothing ties a member's prediction
    # across the curve, and its GP-draw prior varies there, so the members disagree a little way off it.
    t = np.linspace(0.0, 3.0, 60)
    obs = np.stack([t, np.sin(t)], axis=1)
    next_obs = obs + np.stack([np.full_like(t, 0.1), 0.1 * np.cos(t)], axis=1)
    query_t = np.linspace(0.2, 2.8, 20)
    off_curve = th.as_tensor(np.stack([query_t, np.sin(query_t) + 0.3], axis=1), dtype=th.float32)
    disagreement = {}
    for noise in (0.0, 0.3):
        th.manual_seed(0)
        model = EnsembleDynamics(
            OBS_2D,
            ACT_1D,
            n_members=5,
            learning_rate=1e-2,
            prior_scale=1.0,
            prior_function="fourier",
            input_noise=noise,
            input_noise_directions=directions,
        )
        dataset = model.make_dataset()
        dataset.add(obs, np.zeros((len(t), 1)), next_obs)
        model.fit(dataset, 300)
        means, _ = model.predict_members(off_curve, th.zeros(len(query_t), 1))
        # The noise is the training's alone: predictions at the same inputs do not change.
        assert th.equal(means, model.predict_members(off_curve, th.zeros(len(query_t), 1))[0])
        disagreement[noise] = float(means.var(dim=0).sum(dim=-1).mean())
    assert disagreement[0.3] < 0.25 * disagreement[0.0]


def test_unspanned_input_noise_is_the_full_noise_across_a_line_of_states_and_a_fifth_of_it_along():
    # Dense states on the line y = 0: in units of the noise, a Gaussian window of width h over a uniform density has
    # variance h^2 along the line, so the noise's variance there is 1 / (1 + h^2) of the full noise's; across it, all.
    noise_std = th.tensor([0.3, 0.2])
    states = th.stack([th.linspace(-30.0, 30.0, 501), th.zeros(501)], dim=1) * noise_std  # all of them references
    factors = EnsembleDynamics._unspanned_noise_factors(states, noise_std)
    middle = factors[200:301]  # far from the line's ends
    covariance = middle @ middle.mT
    bandwidth = ensemble_module.INPUT_NOISE_BANDWIDTH
    np.testing.assert_allclose(covariance[:, 1, 1], 0.2**2, rtol=1e-5)
    np.testing.assert_allclose(covariance[:, 0, 0], 0.3**2 / (1 + bandwidth**2), rtol=0.01)
    np.testing.assert_allclose(covariance[:, 0, 1], 0.0, atol=1e-6)
    # A variable without noise gets none, and takes no part in the window.
    factors = EnsembleDynamics._unspanned_noise_factors(states, th.tensor([0.3, 0.0]))
    assert float(factors[:, 1].abs().max()) == 0.0
    with pytest.raises(ValueError, match="input_noise_directions"):
        EnsembleDynamics(OBS_2D, ACT_1D, input_noise=0.1, input_noise_directions="across")


def test_unspanned_input_noise_keeps_the_full_noise_far_from_the_drawn_references():
    # Over INPUT_NOISE_REFERENCES transitions the references are drawn; a transition far from all of them must not
    # take their spread as its own (each transition is among its own references).
    th.manual_seed(0)
    offsets = th.linspace(-5.0, 5.0, 2000)
    clusters = [th.stack([centre + offsets, th.zeros(2000)], dim=1) for centre in (-30.0, 30.0)]
    states = th.cat([th.zeros(1, 2), *clusters])
    factors = EnsembleDynamics._unspanned_noise_factors(states, th.tensor([0.5, 0.5]))
    np.testing.assert_allclose((factors[0] @ factors[0].T).numpy(), 0.25 * np.eye(2), atol=1e-6)
    # In the clusters the noise along them is cut, across them kept.
    covariance = factors[1:] @ factors[1:].mT
    assert float(covariance[:, 0, 0].max()) < 0.5 * 0.25
    np.testing.assert_allclose(covariance[:, 1, 1].numpy(), 0.25, rtol=1e-4)
