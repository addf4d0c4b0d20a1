"""DeepKernelDynamics: spectral normalisation, initialisation from features, end-to-end training, behaviour."""

import io

import numpy as np
import pytest
import torch as th
from conftest import gap_dataset, query_line
from gymnasium import spaces
from scipy.spatial.distance import pdist

from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.deep_kernel import (
    DeepKernelDynamics,
    InputSkip,
    ResidualFeatureExtractor,
    SpectralNormLimit,
    initial_lengthscale,
)
from sb3_bae.envs.unichain import UnichainEnv


def test_spectral_norms_stay_below_the_coefficient_after_training(gap_data, line_spaces) -> None:
    # A large learning rate pushes the raw weights well outside the ball.
    model = DeepKernelDynamics(*line_spaces, learning_rate=0.1, hidden_sizes=(16, 16, 8), spectral_coefficient=0.7)
    model.fit(gap_dataset(model, gap_data), 60)
    layers = model.feature_extractor.spectral_layers()
    assert len(layers) == 4  # first, two residual branches, one projection (16 -> 8)
    raw_norms = [th.linalg.matrix_norm(layer.parametrizations.weight.original.detach(), 2).item() for layer in layers]
    assert max(raw_norms) > 0.7
    for layer in layers:
        assert th.linalg.matrix_norm(layer.weight.detach(), 2).item() <= 0.7 + 1e-3


def test_spectral_limit_leaves_small_weights_alone_and_scales_large_ones() -> None:
    small = th.diag(th.tensor([0.5, 0.2, 0.1]))
    limit = SpectralNormLimit(small, coefficient=0.95)
    th.testing.assert_close(limit(small), small)
    large = th.randn(5, 3) * 10
    limit = SpectralNormLimit(large, coefficient=0.95)
    np.testing.assert_allclose(th.linalg.matrix_norm(limit(large), 2).item(), 0.95, rtol=1e-4)


def test_feature_extractor_is_lipschitz_and_residual_blocks_are_bi_lipschitz() -> None:
    c = 0.9
    net = ResidualFeatureExtractor(4, (8, 8, 8), spectral_coefficient=c, dropout=0.0).eval()
    a, b = th.randn(200, 4), th.randn(200, 4)
    with th.no_grad():
        ratio = (net(a) - net(b)).norm(dim=1) / (a - b).norm(dim=1)
        # ELU is 1-Lipschitz: the first layer contributes c, each residual block 1 + c.
        assert ratio.max() <= c * (1 + c) ** 2 + 1e-4
        h1, h2 = th.randn(200, 8), th.randn(200, 8)
        block = net.residuals[0]
        g1, g2 = h1 + net.activation(block(h1)), h2 + net.activation(block(h2))
        assert ((g1 - g2).norm(dim=1) >= (1 - c) * (h1 - h2).norm(dim=1) - 1e-5).all()


def test_initialisation_uses_k_means_on_features_and_feature_distances(line_spaces) -> None:
    model = DeepKernelDynamics(*line_spaces, n_inducing=6, lengthscale_ratio=0.5)
    inputs = th.randn(60, 2)
    model._fit_normalized(inputs, th.randn(60, 1), 0)
    with th.no_grad():
        features = model.feature_extractor(inputs)
    expected = 0.5 * pdist(features.double().numpy()).mean()
    np.testing.assert_allclose(model.head.kernel.lengthscale.detach().numpy(), expected, rtol=1e-5)
    z = model.head.inducing_points.detach()
    assert z.shape == (1, 6, model.feature_extractor.feature_dim)
    # k-means centres are means of features: inside their bounding box.
    assert (z >= features.min(0).values - 1e-5).all() and (z <= features.max(0).values + 1e-5).all()
    np.testing.assert_allclose(initial_lengthscale(features, ratio=1.0).item(), pdist(features.numpy()).mean(), rtol=1e-5)


def test_training_is_end_to_end(gap_data, line_spaces) -> None:
    model = DeepKernelDynamics(*line_spaces, learning_rate=0.03)
    dataset = gap_dataset(model, gap_data)
    model.fit(dataset, 0)
    first = model.feature_extractor.spectral_layers()[0]
    first_layer = first.parametrizations.weight.original.detach().clone()
    z = model.head.inducing_points.detach().clone()
    loss_before = model.fit(dataset, 0)
    loss_after = model.fit(dataset, 200)
    assert not th.equal(first.parametrizations.weight.original, first_layer)
    assert not th.equal(model.head.inducing_points, z)
    assert model.fit(dataset, 0) < loss_before and loss_after < loss_before


def test_epistemic_variance_is_higher_in_the_gap(gap_data, line_spaces) -> None:
    model = make_dynamics("deep_kernel", *line_spaces, learning_rate=0.03)
    model.fit(gap_dataset(model, gap_data), 300)
    inside = model.predict(*query_line(np.linspace(-0.5, 0.5, 11))).epistemic_var
    on_data = model.predict(*query_line(gap_data.x)).epistemic_var
    assert inside.min() > 5 * on_data.max()


def test_noisy_dense_region_has_less_information_gain_than_an_unvisited_one(line_spaces) -> None:
    rng = np.random.default_rng(12)
    model = make_dynamics("deep_kernel", *line_spaces, learning_rate=0.03)
    dataset = model.make_dataset()
    x = rng.uniform(-3.0, -1.0, size=(200, 1))
    dataset.add(x, np.zeros_like(x), x + np.sin(2 * x) + rng.normal(size=x.shape))  # noise as large as the signal
    model.fit(dataset, 200)
    noisy = model.information_gain(*query_line(np.linspace(-2.5, -1.5, 5)))
    unvisited = model.information_gain(*query_line(np.array([3.0])))
    assert noisy.max() < unvisited.min()


def test_predictions_are_deterministic_and_nan_raises(line_spaces) -> None:
    model = DeepKernelDynamics(*line_spaces, dropout=0.5)
    obs, actions = query_line(np.linspace(-1, 1, 5))
    assert th.equal(model.predict(obs, actions).epistemic_var, model.predict(obs, actions).epistemic_var)
    with pytest.raises(ValueError, match="NaN"):
        model.predict(th.tensor([[float("inf")]]), th.zeros(1, 1))


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,))], ids=["discrete", "box"])
def test_make_dynamics_and_state_dict_round_trip(action_space: spaces.Space) -> None:
    obs_space = spaces.Box(-1.0, 1.0, (2,))
    model = make_dynamics("deep_kernel", obs_space, action_space, n_inducing=10)
    assert isinstance(model, DeepKernelDynamics)
    dataset = model.make_dataset()
    obs = np.random.default_rng(13).uniform(-1, 1, size=(40, 2))
    actions = np.array([action_space.sample() for _ in range(40)])
    dataset.add(obs, actions, obs + 0.1 * obs**2)
    model.fit(dataset, 5)
    buffer = io.BytesIO()
    th.save(model.state_dict(), buffer)
    buffer.seek(0)
    fresh = make_dynamics("deep_kernel", obs_space, action_space, n_inducing=10)
    fresh.load_state_dict(th.load(buffer))
    query_obs, query_actions = th.as_tensor(obs[:7], dtype=th.float32), th.as_tensor(actions[:7])
    for a, b in zip(model.predict(query_obs, query_actions), fresh.predict(query_obs, query_actions), strict=True):
        assert th.equal(a, b)


def test_state_features_keep_the_action_out_of_the_network(line_spaces) -> None:
    joint = DeepKernelDynamics(*line_spaces, state_features=False, input_skip=False)
    split = DeepKernelDynamics(*line_spaces, state_features=True, input_skip=False)
    assert joint.feature_extractor.first.in_features == joint.input_dim
    assert split.feature_extractor.net.first.in_features == split.obs_dim
    inputs = th.randn(5, split.input_dim)
    with th.no_grad():
        features = split.feature_extractor(inputs)
    assert features.shape == (5, split.feature_extractor.net.feature_dim + split.action_encoder.dim)
    # the GP input ends with the (normalised) action columns, untouched by the network
    th.testing.assert_close(features[:, -split.action_encoder.dim :], inputs[:, split.obs_dim :])


def test_outputscale_is_fixed_unless_learned(gap_data, line_spaces) -> None:
    fixed = DeepKernelDynamics(*line_spaces, learning_rate=0.03, outputscale=1.0)
    learned = DeepKernelDynamics(*line_spaces, learning_rate=0.03, outputscale=1.0, learn_outputscale=True)
    assert fixed.optimizer is not None and learned.optimizer is not None
    optimised = {id(p) for group in fixed.optimizer.param_groups for p in group["params"]}
    assert id(fixed.head.kernel.raw_outputscale) not in optimised
    for model in (fixed, learned):
        model.fit(gap_dataset(model, gap_data), 100)
    th.testing.assert_close(fixed.head.kernel.outputscale, th.ones(1))
    assert not th.allclose(learned.head.kernel.outputscale, th.ones(1))


def test_unvisited_chain_states_keep_more_information_gain_than_visited_ones() -> None:
    # The noisy Unichain after 80 steps of a walk that stays left of state 26, fitted as BAEPPO fits
    # (50 warm-started steps per transition). With a learned outputscale this seed's first output shrank
    # to 0.02 and every state, visited or not, ended near the same information gain.
    rng = np.random.default_rng(2)
    th.manual_seed(2)
    env = UnichainEnv(noise_var=0.01)
    obs, _ = env.reset(seed=2)
    model = make_dynamics("deep_kernel", env.observation_space, env.action_space)
    dataset = model.make_dataset()
    for step in range(80):
        action = rng.choice(3, p=[0.25, 0.25, 0.5]) if env.state < 25 else 0
        next_obs, *_ = env.step(action)
        dataset.add(obs, np.array(action), next_obs)
        obs = next_obs
        if step >= 10:
            model.fit(dataset, 50)
    right = th.full((10,), 2)
    visited = model.information_gain(th.as_tensor(env.encode(np.arange(5, 15))), right)
    unvisited = model.information_gain(th.as_tensor(env.encode(np.arange(36, 46))), right)
    assert unvisited.min() > 3 * visited.max()


def test_input_skip_puts_the_inputs_in_the_features(line_spaces) -> None:
    model = DeepKernelDynamics(*line_spaces)  # the default
    extractor = model.feature_extractor
    assert isinstance(extractor.net, InputSkip)
    network = extractor.net.network
    inputs = th.randn(6, model.input_dim)
    with th.no_grad():
        features = extractor(inputs)
        network_features = network(inputs[:, : model.obs_dim])
    assert features.shape == (6, model.obs_dim + network.feature_dim + model.action_encoder.dim)
    th.testing.assert_close(features[:, : model.obs_dim], inputs[:, : model.obs_dim])
    th.testing.assert_close(features[:, model.obs_dim : -model.action_encoder.dim], network_features)
    # so feature distances never fall below state distances, which the network alone does not promise
    states = inputs[:, : model.obs_dim]
    assert (th.pdist(features[:, : -model.action_encoder.dim]) >= th.pdist(states) - 1e-6).all()
    assert extractor.spectral_layers() == network.spectral_layers()
    # joint features: [s, enc(a), f(s, a)]
    joint = DeepKernelDynamics(*line_spaces, state_features=False)
    with th.no_grad():
        th.testing.assert_close(joint.feature_extractor(inputs)[:, : model.input_dim], inputs)
    assert joint.feature_extractor.feature_dim == model.input_dim + joint.feature_extractor.network.feature_dim
