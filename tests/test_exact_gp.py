"""ExactGPDynamics against independent numpy/scipy closed forms, and its behaviour as a dynamics model."""

import io
import itertools

import numpy as np
import pytest
import torch as th
from conftest import gap_dataset, query_line
from gymnasium import spaces
from scipy import linalg, stats
from test_kernels import reference_kernel

from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.exact_gp import ExactGPDynamics, farthest_point_indices


def random_model(kernel: str, obs_dim: int = 3, act_dim: int = 2, seed: int = 0) -> ExactGPDynamics:
    """A float64 model with random (non-default) hyperparameters per output."""
    obs_space = spaces.Box(-1.0, 1.0, (obs_dim,))
    act_space = spaces.Box(-1.0, 1.0, (act_dim,))
    model = ExactGPDynamics(obs_space, act_space, kernel=kernel).double()
    gen = th.Generator().manual_seed(seed)
    with th.no_grad():
        model.kernel.set_hyperparameters(
            0.5 + 1.5 * th.rand(obs_dim, 1, obs_dim + act_dim, generator=gen, dtype=th.float64),
            0.5 + 2.0 * th.rand(obs_dim, generator=gen, dtype=th.float64),
        )
        model.raw_noise.copy_(th.randn(obs_dim, generator=gen, dtype=th.float64) - 2.0)
    return model


def reference_posterior(model: ExactGPDynamics, x: np.ndarray, y: np.ndarray, xs: np.ndarray, kernel: str):
    """Posterior mean and latent variance per output with scipy, RW (2006) eqs. 2.25-2.26."""
    lengthscale = model.kernel.lengthscale.detach().numpy()
    outputscale = model.kernel.outputscale.detach().numpy()
    noise = model.noise.detach().numpy()
    means, variances, log_likelihoods = [], [], []
    for d in range(y.shape[1]):
        k = reference_kernel(kernel, x, x, lengthscale[d, 0], outputscale[d]) + noise[d] * np.eye(len(x))
        ks = reference_kernel(kernel, x, xs, lengthscale[d, 0], outputscale[d])
        means.append(ks.T @ linalg.solve(k, y[:, d], assume_a="pos"))
        variances.append(outputscale[d] - np.einsum("ij,ij->j", ks, linalg.solve(k, ks, assume_a="pos")))
        log_likelihoods.append(stats.multivariate_normal(np.zeros(len(x)), k).logpdf(y[:, d]))
    return np.stack(means, 1), np.stack(variances, 1), np.array(log_likelihoods)


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_predictive_matches_closed_form(kernel: str) -> None:
    rng = np.random.default_rng(0)
    x, xs = rng.normal(size=(40, 5)), rng.normal(size=(15, 5)) * 1.5
    y = np.sin(x[:, :3]) + 0.1 * rng.normal(size=(40, 3))
    model = random_model(kernel)
    model._fit_normalized(th.as_tensor(x), th.as_tensor(y), 0)
    with th.no_grad():
        mean, var, noise = model._predict_normalized(th.as_tensor(xs))
    ref_mean, ref_var, ref_mll = reference_posterior(model, x, y, xs, kernel)
    np.testing.assert_allclose(mean.numpy(), ref_mean, atol=1e-6)
    np.testing.assert_allclose(var.numpy(), ref_var, atol=1e-6)
    np.testing.assert_allclose(noise.numpy(), np.broadcast_to(model.noise.detach().numpy(), (15, 3)))
    np.testing.assert_allclose(
        model.log_marginal_likelihood(th.as_tensor(x), th.as_tensor(y)).detach().numpy(), ref_mll, rtol=1e-9
    )
    # The cached factor is used from the second prediction on and gives the same answer.
    assert model._cache is not None
    with th.no_grad():
        th.testing.assert_close(model._predict_normalized(th.as_tensor(xs))[1], var)


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_marginal_likelihood_gradient_matches_finite_differences(kernel: str) -> None:
    rng = np.random.default_rng(1)
    x, y = th.as_tensor(rng.normal(size=(12, 3))), th.as_tensor(rng.normal(size=(12, 2)))
    model = random_model(kernel, obs_dim=2, act_dim=1)
    mll = model.log_marginal_likelihood(x, y).sum()
    mll.backward()
    eps = 1e-6
    for param in (model.kernel.raw_lengthscale, model.kernel.raw_outputscale, model.raw_noise):
        flat, grad = param.data.view(-1), param.grad.view(-1)
        for i in range(flat.numel()):
            original = flat[i].item()
            with th.no_grad():
                flat[i] = original + eps
                upper = model.log_marginal_likelihood(x, y).sum().item()
                flat[i] = original - eps
                lower = model.log_marginal_likelihood(x, y).sum().item()
                flat[i] = original
            assert abs((upper - lower) / (2 * eps) - grad[i].item()) < 1e-6 * max(1.0, abs(grad[i].item()))


def test_training_learns_the_noise_and_improves_the_likelihood() -> None:
    rng = np.random.default_rng(2)
    obs_space, act_space = spaces.Box(-3.0, 3.0, (1,)), spaces.Box(-1.0, 1.0, (1,))
    model = ExactGPDynamics(obs_space, act_space, learning_rate=0.05)
    dataset = model.make_dataset()
    x = rng.uniform(-3, 3, size=(150, 1))
    dataset.add(x, np.zeros_like(x), x + np.sin(2 * x) + 0.2 * rng.normal(size=x.shape))
    first = model.fit(dataset, 1)
    last = model.fit(dataset, 150)
    assert last < first
    # Learned aleatoric variance in environment units, true value 0.04.
    noise = model.predict(*query_line(np.zeros(1))).aleatoric_var.item()
    assert 0.02 < noise < 0.08
    assert model.optimizer.state[model.raw_noise]["step"] == 151  # warm start: one optimiser across fits


def test_epistemic_variance_is_higher_in_the_gap(gap_data, line_spaces) -> None:
    model = make_dynamics("exact_gp", *line_spaces, learning_rate=0.03)
    model.fit(gap_dataset(model, gap_data), 100)
    inside = model.predict(*query_line(np.linspace(-0.5, 0.5, 11))).epistemic_var
    on_data = model.predict(*query_line(gap_data.x)).epistemic_var
    assert inside.min() > 10 * on_data.max()
    assert model.information_gain(*query_line(np.zeros(1))) > model.information_gain(*query_line(gap_data.x)).max()


def test_information_gain_shrinks_as_data_accumulate(line_spaces) -> None:
    rng = np.random.default_rng(3)
    model = make_dynamics("exact_gp", *line_spaces)
    dataset = model.make_dataset()
    gains = []
    for _ in range(4):
        x = rng.uniform(-0.5, 0.5, size=(10, 1))
        dataset.add(x, np.zeros_like(x), x + 0.1 * rng.normal(size=x.shape))
        model.fit(dataset, 0)  # fixed hyperparameters: the posterior variance can only shrink
        gains.append(model.information_gain(*query_line(np.zeros(1))).item())
    assert all(b < a for a, b in itertools.pairwise(gains))
    assert gains[-1] < 0.5 * gains[0]


def test_noisy_dense_region_has_less_information_gain_than_an_unvisited_one(line_spaces) -> None:
    rng = np.random.default_rng(4)
    model = make_dynamics("exact_gp", *line_spaces, learning_rate=0.05)
    dataset = model.make_dataset()
    x = rng.uniform(-3.0, -1.0, size=(200, 1))
    dataset.add(x, np.zeros_like(x), x + np.sin(2 * x) + rng.normal(size=x.shape))  # noise as large as the signal
    model.fit(dataset, 100)
    noisy = model.information_gain(*query_line(np.linspace(-2.5, -1.5, 5)))
    unvisited = model.information_gain(*query_line(np.array([3.0])))
    assert model.predict(*query_line(np.array([-2.0]))).aleatoric_var.item() > 0.5  # the noise is explained as noise
    assert noisy.max() < unvisited.min()


def test_nan_inputs_raise_a_clear_error(line_spaces) -> None:
    model = make_dynamics("exact_gp", *line_spaces)
    with pytest.raises(ValueError, match="NaN"):
        model.predict(th.tensor([[float("nan")]]), th.zeros(1, 1))
    with pytest.raises(ValueError, match="NaN"):
        model._fit_normalized(th.tensor([[0.0, 0.0], [float("nan"), 0.0]]), th.zeros(2, 1), 1)


def test_duplicated_inputs_with_tiny_noise_recover_through_jitter(line_spaces) -> None:
    model = ExactGPDynamics(*line_spaces, min_noise=0.0, noise=1e-3)
    with th.no_grad():
        model.raw_noise.fill_(-40.0)  # noise variance ~ 4e-18
    x = th.randn(30, 2)
    x = th.cat([x, x, x])
    y = th.randn(90, 1)
    matrix = model.kernel(x, x) + model.noise[:, None, None] * th.eye(90)
    assert th.linalg.cholesky_ex(matrix.detach()).info.item() > 0
    loss = model._fit_normalized(x, y, 2)
    with th.no_grad():
        mean, var, _ = model._predict_normalized(th.randn(5, 2))
    assert np.isfinite(loss) and th.isfinite(mean).all() and th.isfinite(var).all()


def test_max_points_keeps_recent_and_far_old_points() -> None:
    obs_space, act_space = spaces.Box(-10.0, 10.0, (1,)), spaces.Discrete(2)
    model = ExactGPDynamics(obs_space, act_space, max_points=60, recent_fraction=0.5)
    inputs = th.randn(300, 3) * 0.1
    inputs[7] = th.tensor([5.0, 0.0, 0.0])  # an old, isolated transition
    index = model.select_points(inputs)
    assert len(index) == 60 and len(set(index.tolist())) == 60
    assert set(range(270, 300)) <= set(index.tolist())
    assert 7 in index.tolist()
    model._fit_normalized(inputs, th.zeros(300, 1), 0)
    assert model.train_inputs.shape == (60, 3)


def test_farthest_point_indices_match_a_numpy_greedy() -> None:
    rng = np.random.default_rng(5)
    points, reference = rng.normal(size=(50, 2)), rng.normal(size=(4, 2))
    expected, dist = [], np.min(np.linalg.norm(points[:, None] - reference[None], axis=-1), axis=1)
    for _ in range(8):
        i = int(np.argmax(dist))
        expected.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=-1))
        dist[i] = -1
    chosen = farthest_point_indices(th.as_tensor(points), 8, th.as_tensor(reference))
    assert chosen.tolist() == expected


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,))], ids=["discrete", "box"])
def test_make_dynamics_and_state_dict_round_trip(action_space: spaces.Space) -> None:
    obs_space = spaces.Box(-1.0, 1.0, (2,))
    model = make_dynamics("exact_gp", obs_space, action_space)
    assert isinstance(model, ExactGPDynamics)
    dataset = model.make_dataset()
    obs = np.random.default_rng(6).uniform(-1, 1, size=(25, 2))
    actions = np.array([action_space.sample() for _ in range(25)])
    dataset.add(obs, actions, obs + 0.1)
    model.fit(dataset, 3)
    buffer = io.BytesIO()
    th.save(model.state_dict(), buffer)
    buffer.seek(0)
    fresh = make_dynamics("exact_gp", obs_space, action_space)
    fresh.load_state_dict(th.load(buffer))
    query_obs, query_actions = th.as_tensor(obs[:7], dtype=th.float32), th.as_tensor(actions[:7])
    expected, got = model.predict(query_obs, query_actions), fresh.predict(query_obs, query_actions)
    for a, b in zip(expected, got, strict=True):
        assert th.equal(a, b)
