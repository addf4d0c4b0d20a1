"""SVGPDynamics and its variational head: the Titsias bound against the exact GP, ELBO scaling, behaviour."""

import io

import numpy as np
import pytest
import torch as th
from conftest import gap_dataset, query_line
from gymnasium import spaces
from scipy import linalg, stats
from test_kernels import reference_kernel

from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.svgp import SVGPDynamics, VariationalGPHead, kmeans


def random_head(kernel: str, input_dim: int, n_outputs: int, n_inducing: int, seed: int) -> VariationalGPHead:
    gen = th.Generator().manual_seed(seed)
    head = VariationalGPHead(input_dim, n_outputs, n_inducing=n_inducing, kernel=kernel, jitter=0.0).double()
    with th.no_grad():
        head.kernel.set_hyperparameters(
            0.4 + 0.8 * th.rand(n_outputs, 1, input_dim, generator=gen, dtype=th.float64),
            0.5 + 2.0 * th.rand(n_outputs, generator=gen, dtype=th.float64),
        )
        head.raw_noise.copy_(th.randn(n_outputs, generator=gen, dtype=th.float64) - 2.0)
    return head


def hyperparameters(head: VariationalGPHead) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        head.kernel.lengthscale.detach().numpy(),
        head.kernel.outputscale.detach().numpy(),
        head.noise.detach().numpy(),
    )


def exact_reference(head: VariationalGPHead, kernel: str, x: np.ndarray, y: np.ndarray, xs: np.ndarray):
    """Exact GP posterior mean, latent variance and log marginal likelihood per output (scipy)."""
    lengthscale, outputscale, noise = hyperparameters(head)
    means, variances, mlls = [], [], []
    for d in range(y.shape[1]):
        k = reference_kernel(kernel, x, x, lengthscale[d, 0], outputscale[d]) + noise[d] * np.eye(len(x))
        ks = reference_kernel(kernel, x, xs, lengthscale[d, 0], outputscale[d])
        means.append(ks.T @ linalg.solve(k, y[:, d], assume_a="pos"))
        variances.append(outputscale[d] - np.einsum("ij,ij->j", ks, linalg.solve(k, ks, assume_a="pos")))
        mlls.append(stats.multivariate_normal(np.zeros(len(x)), k).logpdf(y[:, d]))
    return np.stack(means), np.stack(variances), np.array(mlls)


def titsias_optimum(head: VariationalGPHead, kernel: str, z: np.ndarray, x: np.ndarray, y: np.ndarray):
    """Optimal whitened q(v) = N(mu, Sigma) (Titsias, 2009) per output: Sigma = (I + A A^T / s2)^-1, mu = Sigma A y / s2."""
    lengthscale, outputscale, noise = hyperparameters(head)
    mus, scales = [], []
    for d in range(y.shape[1]):
        chol = linalg.cholesky(reference_kernel(kernel, z, z, lengthscale[d, 0], outputscale[d]), lower=True)
        a = linalg.solve_triangular(chol, reference_kernel(kernel, z, x, lengthscale[d, 0], outputscale[d]), lower=True)
        sigma = np.linalg.inv(np.eye(len(z)) + a @ a.T / noise[d])
        mus.append(sigma @ a @ y[:, d] / noise[d])
        scales.append(linalg.cholesky(sigma, lower=True))
    return th.as_tensor(np.stack(mus)), th.as_tensor(np.stack(scales))


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_inducing_at_data_with_optimal_q_is_the_exact_gp(kernel: str) -> None:
    rng = np.random.default_rng(0)
    x, xs = rng.normal(size=(20, 3)), rng.normal(size=(9, 3)) * 1.5
    y = np.cos(x[:, :2]) + 0.1 * rng.normal(size=(20, 2))
    head = random_head(kernel, 3, 2, 20, seed=1)
    with th.no_grad():
        head.inducing_points.copy_(th.as_tensor(x).expand(2, 20, 3))
    head.set_variational_distribution(*titsias_optimum(head, kernel, x, x, y))
    with th.no_grad():
        mean, var = head(th.as_tensor(xs))
        elbo = head.elbo(th.as_tensor(x), th.as_tensor(y), n_data=20)
    ref_mean, ref_var, ref_mll = exact_reference(head, kernel, x, y, xs)
    np.testing.assert_allclose(mean.numpy(), ref_mean, atol=1e-6)
    np.testing.assert_allclose(var.numpy(), ref_var, atol=1e-6)
    np.testing.assert_allclose(elbo.numpy(), ref_mll, atol=1e-6)  # the bound is tight at Z = X


@pytest.mark.parametrize("seed", range(5))
def test_elbo_never_exceeds_the_exact_log_marginal_likelihood(seed: int) -> None:
    rng = np.random.default_rng(seed)
    kernel = ["rbf", "matern52"][seed % 2]
    n, m = 30, 3 + 2 * seed
    x, y = rng.normal(size=(n, 2)), rng.normal(size=(n, 3))
    head = random_head(kernel, 2, 3, m, seed=seed)
    with th.no_grad():
        head.inducing_points.copy_(th.as_tensor(rng.normal(size=(3, m, 2))))
    random_scale = np.tril(rng.normal(size=(3, m, m)) * 0.3, -1) + np.eye(m) * rng.uniform(0.2, 1.5, size=(3, 1, m))
    head.set_variational_distribution(th.as_tensor(rng.normal(size=(3, m))), th.as_tensor(random_scale))
    _, _, mll = exact_reference(head, kernel, x, y, x[:1])
    with th.no_grad():
        random_elbo = head.elbo(th.as_tensor(x), th.as_tensor(y), n_data=n).numpy()
        head.set_variational_distribution(*titsias_optimum(head, kernel, head.inducing_points[0].numpy(), x, y))
        optimal_elbo = head.elbo(th.as_tensor(x), th.as_tensor(y), n_data=n).numpy()
    assert (random_elbo <= mll + 1e-9).all()
    assert (optimal_elbo <= mll + 1e-9).all()
    assert (optimal_elbo >= random_elbo).all()  # the optimum is an optimum


def test_kl_matches_the_unwhitened_gaussian_kl() -> None:
    rng = np.random.default_rng(7)
    m = 6
    head = random_head("rbf", 2, 1, m, seed=7)
    z = rng.normal(size=(m, 2))
    with th.no_grad():
        head.inducing_points.copy_(th.as_tensor(z)[None])
    assert head.kl_divergence().abs().max() < 1e-12  # q = prior at initialisation
    mu = rng.normal(size=(1, m))
    scale = np.tril(rng.normal(size=(1, m, m)) * 0.5, -1) + np.eye(m) * 0.7
    head.set_variational_distribution(th.as_tensor(mu), th.as_tensor(scale))
    lengthscale, outputscale, _ = hyperparameters(head)
    kzz = reference_kernel("rbf", z, z, lengthscale[0, 0], outputscale[0])
    chol = linalg.cholesky(kzz, lower=True)
    # u = L v: q(u) = N(L mu, L S S^T L^T), p(u) = N(0, Kzz).
    mean_u, cov_u = chol @ mu[0], chol @ scale[0] @ scale[0].T @ chol.T
    kzz_inv = np.linalg.inv(kzz)
    expected = 0.5 * (
        np.trace(kzz_inv @ cov_u) + mean_u @ kzz_inv @ mean_u - m + np.linalg.slogdet(kzz)[1] - np.linalg.slogdet(cov_u)[1]
    )
    np.testing.assert_allclose(head.kl_divergence().item(), expected, rtol=1e-7)


def test_minibatch_elbo_is_scaled_by_the_dataset_size() -> None:
    rng = np.random.default_rng(8)
    x, y = th.as_tensor(rng.normal(size=(40, 2))), th.as_tensor(rng.normal(size=(40, 2)))
    head = random_head("rbf", 2, 2, 5, seed=8)
    head.set_variational_distribution(th.as_tensor(rng.normal(size=(2, 5))), th.eye(5, dtype=th.float64).expand(2, 5, 5) * 0.5)
    with th.no_grad():
        full = head.elbo(x, y, n_data=40, beta=0.3)
        batches = th.stack([head.elbo(x[i : i + 10], y[i : i + 10], n_data=40, beta=0.3) for i in range(0, 40, 10)])
    # The average over a partition into minibatches is the full-data ELBO (an unbiased estimate).
    th.testing.assert_close(batches.mean(0), full)
    assert not th.allclose(batches[0], batches[1])


def test_fit_passes_the_real_dataset_size_and_minibatches(line_spaces, monkeypatch) -> None:
    model = SVGPDynamics(*line_spaces, batch_size=16)
    seen = []
    original = model.head.loss

    def spy(inputs: th.Tensor, targets: th.Tensor, n_data: int, beta: float = 1.0) -> th.Tensor:
        seen.append((inputs.shape[0], n_data))
        return original(inputs, targets, n_data, beta)

    monkeypatch.setattr(model.head, "loss", spy)
    model._fit_normalized(th.randn(100, 2), th.randn(100, 1), 3)
    assert seen == [(16, 100)] * 3


def test_kmeans_finds_separated_clusters() -> None:
    centres = th.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    points = (centres[:, None] + 0.1 * th.randn(3, 50, 2)).reshape(-1, 2)
    found = kmeans(points, 3)
    distance = th.cdist(found, centres)
    assert (distance.min(dim=0).values < 0.1).all()


def test_inducing_points_initialise_once_from_the_data(line_spaces) -> None:
    model = SVGPDynamics(*line_spaces, n_inducing=8)
    inputs = th.rand(50, 2) * 4 + 10
    model._fit_normalized(inputs, th.randn(50, 1), 0)
    assert bool(model.head.initialized)
    z = model.head.inducing_points.detach().clone()
    assert (z >= 10).all() and (z <= 14).all()
    model._fit_normalized(th.randn(50, 2), th.randn(50, 1), 0)  # warm start: no re-initialisation
    assert th.equal(model.head.inducing_points, z)
    few = SVGPDynamics(*line_spaces, n_inducing=8)
    few._fit_normalized(inputs[:3], th.randn(3, 1), 0)  # fewer points than inducing points
    assert th.isfinite(few.head.inducing_points).all()
    assert th.equal(few.head.inducing_points[0, :3], inputs[:3])


def test_prediction_before_fit_is_the_prior(line_spaces) -> None:
    model = SVGPDynamics(*line_spaces, outputscale=2.0)
    with th.no_grad():
        mean, var, _ = model._predict_normalized(th.randn(4, 2))
    assert th.allclose(mean, th.zeros(4, 1), atol=1e-6) and th.allclose(var, th.full((4, 1), 2.0), atol=1e-5)


def test_epistemic_variance_is_higher_in_the_gap(gap_data, line_spaces) -> None:
    model = make_dynamics("svgp", *line_spaces, learning_rate=0.03)
    model.fit(gap_dataset(model, gap_data), 300)
    inside = model.predict(*query_line(np.linspace(-0.5, 0.5, 11))).epistemic_var
    on_data = model.predict(*query_line(gap_data.x)).epistemic_var
    # The ratio depends on where the inducing points settle: 2.7x to 6.1x over torch seeds 0-5.
    assert inside.min() > 2 * on_data.max()


def test_information_gain_shrinks_as_data_accumulate(line_spaces) -> None:
    rng = np.random.default_rng(9)
    model = make_dynamics("svgp", *line_spaces, learning_rate=0.03)
    dataset = model.make_dataset()
    far = rng.uniform(2.0, 3.0, size=(20, 1))
    dataset.add(far, np.zeros_like(far), far + 0.1 * rng.normal(size=far.shape))
    model.fit(dataset, 100)
    before = model.information_gain(*query_line(np.array([-2.0]))).item()
    near = rng.uniform(-2.5, -1.5, size=(60, 1))
    dataset.add(near, np.zeros_like(near), near + 0.1 * rng.normal(size=near.shape))
    model.fit(dataset, 200)
    after = model.information_gain(*query_line(np.array([-2.0]))).item()
    assert after < 0.5 * before


def test_noisy_dense_region_has_less_information_gain_than_an_unvisited_one(line_spaces) -> None:
    rng = np.random.default_rng(10)
    model = make_dynamics("svgp", *line_spaces, learning_rate=0.05)
    dataset = model.make_dataset()
    x = rng.uniform(-3.0, -1.0, size=(200, 1))
    dataset.add(x, np.zeros_like(x), x + np.sin(2 * x) + rng.normal(size=x.shape))  # noise as large as the signal
    model.fit(dataset, 200)
    noisy = model.information_gain(*query_line(np.linspace(-2.5, -1.5, 5)))
    unvisited = model.information_gain(*query_line(np.array([3.0])))
    assert noisy.max() < unvisited.min()


def test_nan_inputs_raise_and_duplicate_inducing_points_recover(line_spaces) -> None:
    model = SVGPDynamics(*line_spaces, jitter=0.0)
    with pytest.raises(ValueError, match="NaN"):
        model.predict(th.tensor([[float("nan")]]), th.zeros(1, 1))
    with th.no_grad():
        model.head.inducing_points.fill_(0.3)  # K_zz has rank one
    model.head.initialized.fill_(True)
    loss = model._fit_normalized(th.randn(30, 2), th.randn(30, 1), 2)
    with th.no_grad():
        mean, var, _ = model._predict_normalized(th.randn(5, 2))
    assert np.isfinite(loss) and th.isfinite(mean).all() and th.isfinite(var).all()


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,))], ids=["discrete", "box"])
def test_make_dynamics_and_state_dict_round_trip(action_space: spaces.Space) -> None:
    obs_space = spaces.Box(-1.0, 1.0, (2,))
    model = make_dynamics("svgp", obs_space, action_space, n_inducing=10)
    assert isinstance(model, SVGPDynamics)
    dataset = model.make_dataset()
    obs = np.random.default_rng(11).uniform(-1, 1, size=(40, 2))
    actions = np.array([action_space.sample() for _ in range(40)])
    dataset.add(obs, actions, obs + 0.1 * obs**2)
    model.fit(dataset, 5)
    buffer = io.BytesIO()
    th.save(model.state_dict(), buffer)
    buffer.seek(0)
    fresh = make_dynamics("svgp", obs_space, action_space, n_inducing=10)
    fresh.load_state_dict(th.load(buffer))
    assert bool(fresh.head.initialized)
    query_obs, query_actions = th.as_tensor(obs[:7], dtype=th.float32), th.as_tensor(actions[:7])
    for a, b in zip(model.predict(query_obs, query_actions), fresh.predict(query_obs, query_actions), strict=True):
        assert th.equal(a, b)


@pytest.mark.parametrize("name", ["svgp", "deep_kernel", "exact_gp", "ensemble"])
def test_frozen_block_predicts_as_outside_and_caches_only_inside(name: str, gap_data, line_spaces, monkeypatch) -> None:
    model = make_dynamics(name, *line_spaces)
    model.fit(gap_dataset(model, gap_data), n_steps=20)
    obs, actions = query_line(np.linspace(-4.0, 4.0, 17))
    outside = model.predict(obs, actions)

    import sb3_bae.dynamics.svgp as svgp_module

    calls = []
    original = svgp_module.cholesky_with_jitter
    monkeypatch.setattr(svgp_module, "cholesky_with_jitter", lambda matrix: calls.append(1) or original(matrix))
    with model.frozen():
        inside = [model.predict(obs, actions) for _ in range(3)]
    for prediction in inside:
        for a, b in zip(prediction, outside, strict=True):
            th.testing.assert_close(a, b)
    if name in ("svgp", "deep_kernel"):
        assert len(calls) == 1  # one factorisation for the whole block
        assert model.head._cached_factor is None  # and nothing kept after it
        model.predict(obs, actions)
        assert len(calls) == 2


def _fixed_head(n: int = 30, seed: int = 0):
    """A float64 head with set hyperparameters and inducing points, and data from a noisy sine."""
    generator = th.Generator().manual_seed(seed)
    head = VariationalGPHead(1, 2, n_inducing=6, lengthscale=0.7, outputscale=1.3, noise=0.05).double()
    x = th.rand(n, 1, generator=generator, dtype=th.float64) * 4 - 2
    y = th.cat([th.sin(2 * x), th.cos(x)], dim=1) + 0.2 * th.randn(n, 2, generator=generator, dtype=th.float64)
    head.initialize_inducing(x)  # k-means on torch's global generator
    return head, x, y


def _collapsed_bound(head: VariationalGPHead, x: th.Tensor, y: th.Tensor) -> th.Tensor:
    """Titsias (2009): log N(y | 0, Q + s2 I) - tr(K - Q) / (2 s2), Q = K_xz K_zz^-1 K_zx, per output."""
    z = head.inducing_points
    k_zz = head.kernel(z, z) + head.jitter * th.eye(head.n_inducing, dtype=x.dtype)
    k_zx = head.kernel(z, x)
    q = k_zx.mT @ th.linalg.solve(k_zz, k_zx)
    noise = head.noise[:, None, None]
    covariance = q + noise * th.eye(x.shape[0], dtype=x.dtype)
    normal = th.distributions.MultivariateNormal(th.zeros_like(y.mT), covariance_matrix=covariance)
    trace = (head.kernel.diag(x) - q.diagonal(dim1=-2, dim2=-1)).sum(-1)
    return normal.log_prob(y.mT) - trace / (2 * head.noise)


def test_closed_form_q_attains_titsias_collapsed_bound() -> None:
    head, x, y = _fixed_head()
    head.set_optimal_variational_distribution(x, y)
    with th.no_grad():
        th.testing.assert_close(head.elbo(x, y, x.shape[0]), _collapsed_bound(head, x, y), rtol=1e-8, atol=1e-8)


def test_closed_form_q_is_the_elbo_maximiser() -> None:
    head, x, y = _fixed_head()
    head.set_optimal_variational_distribution(x, y)
    with th.no_grad():
        best = head.elbo(x, y, x.shape[0])
        mean, scale = head.variational_mean.clone(), head.variational_scale.clone()
        for seed in range(5):
            generator = th.Generator().manual_seed(seed)
            noise = 0.05 * th.randn(mean.shape, generator=generator, dtype=mean.dtype)
            head.set_variational_distribution(mean + noise, scale * (1 + 0.05 * seed))
            assert (head.elbo(x, y, x.shape[0]) < best).all()


def test_gradient_trained_q_converges_to_the_closed_form_predictive() -> None:
    # Same hyperparameters, q trained by Adam on the full-data ELBO (the "gradient" path) against the closed form.
    trained, x, y = _fixed_head()
    exact, _, _ = _fixed_head()
    exact.load_state_dict(trained.state_dict())  # the same inducing points
    exact.set_optimal_variational_distribution(x, y)
    optimizer = th.optim.Adam([trained.variational_mean, trained.raw_variational_scale], lr=0.05)
    for _ in range(3000):
        loss = trained.loss(x, y, x.shape[0])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    query = th.linspace(-3, 3, 25, dtype=th.float64)[:, None]
    with th.no_grad():
        (mean_t, var_t), (mean_e, var_e) = trained(query), exact(query)
    th.testing.assert_close(mean_t, mean_e, rtol=0, atol=1e-3)
    th.testing.assert_close(var_t, var_e, rtol=0, atol=1e-3)


def test_closed_form_fit_keeps_q_out_of_the_optimiser(line_spaces, gap_data) -> None:
    closed = make_dynamics("svgp", *line_spaces)
    gradient = make_dynamics("svgp", *line_spaces, variational="gradient")
    q_params = {id(closed.head.variational_mean), id(closed.head.raw_variational_scale)}
    optimised = {id(p) for group in closed.optimizer.param_groups for p in group["params"]}
    assert not q_params & optimised
    assert {id(gradient.head.variational_mean)} <= {id(p) for g in gradient.optimizer.param_groups for p in g["params"]}
    dataset = gap_dataset(closed, gap_data)
    closed.fit(dataset, 3)
    inputs, targets = closed.normalized_data(dataset)
    fitted_mean = closed.head.variational_mean.clone()
    closed.head.set_optimal_variational_distribution(inputs, targets)
    th.testing.assert_close(closed.head.variational_mean, fitted_mean)  # the fit left q at its optimum
    with pytest.raises(ValueError, match="variational"):
        make_dynamics("svgp", *line_spaces, variational="exact")


def test_max_lengthscale_bounds_the_learned_lengthscales():
    # Targets that do not depend on the second input: unbounded, its lengthscale grows; bounded, it cannot.
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (200, 1))
    actions = rng.uniform(-1, 1, (200, 1))
    lengthscales = {}
    for bound in (None, 1.5):
        th.manual_seed(0)
        model = SVGPDynamics(spaces.Box(-2, 2, (1,)), spaces.Box(-1, 1, (1,)), learning_rate=5e-2, max_lengthscale=bound)
        dataset = model.make_dataset()
        dataset.add(obs, actions, obs + np.sin(3 * obs))
        model.fit(dataset, 300)
        lengthscales[bound] = model.head.kernel.lengthscale.detach()[0, 0]
    assert float(lengthscales[None][1]) > 1.5
    assert bool((lengthscales[1.5] < 1.5).all())


def _small_changes(rng: np.random.Generator, obs_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """200 states in [-1, 1], binary actions, and a noiseless change driven by the first state dimension and the
    action, as small as Mountain Car's velocity change (standard deviation about 5e-4)."""
    obs = rng.uniform(-1, 1, (200, obs_dim))
    actions = rng.integers(2, size=200)
    return obs, actions, 4e-4 * (np.sin(3 * obs[:, 0]) + 2 * actions - 1)


@pytest.mark.parametrize("name", ["svgp", "deep_kernel", "ensemble", "bnn", "exact_gp"])
def test_small_state_changes_are_scaled_and_constant_ones_are_not(name: str) -> None:
    # Mountain Car's velocity changes by at most 0.0035 a step (standard deviation about 0.001): such a target must
    # be scaled to unit variance like any other, while a state dimension that never changes stays unscaled.
    rng = np.random.default_rng(0)
    obs, actions, change = _small_changes(rng, obs_dim=2)
    next_obs = obs + np.stack([change, np.zeros(200)], axis=1)
    model = make_dynamics(name, spaces.Box(-1, 1, (2,)), spaces.Discrete(2))
    dataset = model.make_dataset()
    dataset.add(obs, actions, next_obs)
    model.fit(dataset, 0)  # sets the statistics
    _, targets = model.normalized_data(dataset)
    np.testing.assert_allclose(model.target_normalizer.std[0].item(), change.std(), rtol=1e-3)  # float32 states
    assert model.target_normalizer.std[1].item() == 1.0
    np.testing.assert_allclose(targets[:, 0].std(unbiased=False).item(), 1.0, rtol=1e-5)
    # A state dimension at 100 whose change is a few float32 steps of it (std about 3e-5, above TARGET_MIN_STD)
    # stays unscaled as well; the same change next to states of magnitude 1 is scaled.
    for level, scaled in ((100.0, False), (1.0, True)):
        jitter = (level + rng.choice([-4e-5, 0.0, 4e-5], size=(200, 1))).astype(np.float32)
        model = make_dynamics(name, spaces.Box(-1000, 1000, (1,)), spaces.Discrete(2))
        dataset = model.make_dataset()
        dataset.add(np.full((200, 1), level, dtype=np.float32), actions, jitter)
        model.fit(dataset, 0)
        assert (model.target_normalizer.std[0].item() != 1.0) == scaled, (level, model.target_normalizer.std)


def test_small_noiseless_state_changes_are_not_read_as_noise() -> None:
    # In raw units the change would sit below the GP's noise floor (1e-6 in normalised units, a standard deviation
    # of 0.001): the model would predict noise of the size of the whole signal, and imagined trajectories in such a
    # dimension become random walks (BAE DK on Mountain Car, docs/results/mountain_car/README.md).
    th.manual_seed(0)
    obs, actions, change = _small_changes(np.random.default_rng(0), obs_dim=1)
    model = SVGPDynamics(spaces.Box(-1, 1, (1,)), spaces.Discrete(2), n_inducing=32)
    dataset = model.make_dataset()
    dataset.add(obs, actions, obs + change[:, None])
    model.fit(dataset, 300)
    query = th.as_tensor(obs[:50], dtype=th.float32)
    prediction = model.predict(query, th.as_tensor(actions[:50]))
    error = (prediction.mean[:, 0] - query[:, 0]).numpy() - change[:50]
    assert float(np.abs(error).max()) < 0.2 * change.std()
    assert float(prediction.aleatoric_var.sqrt().max()) < 0.2 * change.std()
