"""Titsias' collapsed bound with its hand-written gradient: the bound, its gradient, and the fit that steps on it."""

import pytest
import torch as th
from conftest import gap_dataset
from torch import nn

from sb3_bae.dynamics import make_dynamics
from sb3_bae.dynamics.collapsed import collapsed_bound
from sb3_bae.dynamics.svgp import VariationalGPHead, fit_variational_head


def random_problem(
    kernel: str, seed: int = 0, n: int = 17, input_dim: int = 3, n_outputs: int = 2, max_lengthscale: float | None = None
):
    """A float64 head with perturbed inducing points and lengthscales, and inputs that require a gradient."""
    generator = th.Generator().manual_seed(seed)
    head = VariationalGPHead(
        input_dim, n_outputs, n_inducing=6, kernel=kernel, noise=0.2, lengthscale=0.9, max_lengthscale=max_lengthscale
    ).double()
    x = th.randn(n, input_dim, generator=generator, dtype=th.float64)
    y = th.randn(n, n_outputs, generator=generator, dtype=th.float64)

    def noise(*shape: int) -> th.Tensor:
        return th.randn(*shape, generator=generator, dtype=th.float64)

    with th.no_grad():
        head.inducing_points.copy_(x[:6] + 0.1 * noise(*head.inducing_points.shape))
        head.kernel.raw_lengthscale.add_(0.3 * noise(*head.kernel.raw_lengthscale.shape))
        head.raw_noise.add_(noise(n_outputs))
    return head, x.requires_grad_(), y


def differentiated(head: VariationalGPHead, x: th.Tensor) -> list[th.Tensor]:
    return [head.kernel.raw_lengthscale, head.kernel.raw_outputscale, head.inducing_points, head.raw_noise, x]


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
@pytest.mark.parametrize("beta", [1.0, 0.4])
@pytest.mark.parametrize("max_lengthscale", [None, 2.0])
def test_collapsed_elbo_and_its_gradient_are_the_elbo_at_the_optimal_q(
    kernel: str, beta: float, max_lengthscale: float | None
) -> None:
    # Envelope theorem: at the closed-form q, the ELBO's gradient with q held fixed is the collapsed bound's.
    head, x, y = random_problem(kernel, max_lengthscale=max_lengthscale)
    head.set_optimal_variational_distribution(x, y, beta)
    head.train_variational_parameters(False)
    elbo = head.elbo(x, y, x.shape[0], beta)
    expected = th.autograd.grad(elbo.sum(), differentiated(head, x))
    collapsed = head.collapsed_elbo(x, y, beta)
    th.testing.assert_close(collapsed, elbo.detach(), rtol=1e-10, atol=1e-10)
    for got, want in zip(th.autograd.grad(collapsed.sum(), differentiated(head, x)), expected, strict=True):
        th.testing.assert_close(got, want, rtol=1e-8, atol=1e-10)


def test_collapsed_bound_gradient_weights_each_output_by_its_own_incoming_gradient() -> None:
    head, x, y = random_problem("rbf")
    weights = th.tensor([0.3, -2.0], dtype=th.float64)
    bound = collapsed_bound(head.kernel, head.inducing_points, x, head.noise, y.mT)
    got = th.autograd.grad((weights * bound).sum(), differentiated(head, x))
    expected = [th.zeros_like(p) for p in differentiated(head, x)]
    for d in range(2):
        single = collapsed_bound(head.kernel, head.inducing_points, x, head.noise, y.mT)[d]
        for total, grad in zip(expected, th.autograd.grad(weights[d] * single, differentiated(head, x)), strict=True):
            total += grad
    for g, e in zip(got, expected, strict=True):
        th.testing.assert_close(g, e, rtol=1e-10, atol=1e-12)


def test_collapsed_bound_matches_finite_differences_in_the_inputs() -> None:
    head, x, y = random_problem("matern52", seed=3)

    def value(points: th.Tensor) -> th.Tensor:
        return collapsed_bound(head.kernel, head.inducing_points, points, head.noise, y.mT).sum()

    (grad,) = th.autograd.grad(value(x), [x])
    direction, step = th.randn_like(x), 1e-6
    with th.no_grad():
        numeric = (value(x + step * direction) - value(x - step * direction)) / (2 * step)
    th.testing.assert_close((grad * direction).sum(), numeric, rtol=1e-6, atol=1e-8)


def test_float32_head_gets_float32_gradients_close_to_the_float64_ones() -> None:
    head, x, y = random_problem("rbf")
    single = VariationalGPHead(3, 2, n_inducing=6, noise=0.2)
    single.load_state_dict(head.state_dict())  # cast to float32
    x32 = x.detach().float().requires_grad_()
    params64, params32 = differentiated(head, x), differentiated(single, x32)
    grads64 = th.autograd.grad(head.collapsed_elbo(x, y).sum(), params64)
    bound32 = single.collapsed_elbo(x32, y.float())
    assert bound32.dtype == th.float32
    for g32, g64 in zip(th.autograd.grad(bound32.sum(), params32), grads64, strict=True):
        assert g32.dtype == th.float32
        th.testing.assert_close(g32.double(), g64, rtol=1e-4, atol=1e-5)


def test_no_grad_gives_the_same_bound_and_second_derivatives_raise() -> None:
    head, x, y = random_problem("rbf")
    bound = head.collapsed_elbo(x, y)
    with th.no_grad():
        th.testing.assert_close(head.collapsed_elbo(x, y), bound.detach(), rtol=0, atol=0)
    (grad,) = th.autograd.grad(bound.sum(), [x], create_graph=True)
    with pytest.raises(RuntimeError):
        grad.pow(2).sum().backward()
    with pytest.raises(ValueError, match="targets"):
        collapsed_bound(head.kernel, head.inducing_points, x, head.noise, y.mT.clone().requires_grad_())


def _fitted(collapsed: bool, n: int, batch_size: int, n_steps: int = 6, beta: float = 1.0):
    head, x, y = random_problem("rbf", seed=1, n=n)
    head.train_variational_parameters(False)
    optimizer = th.optim.Adam([p for p in head.parameters() if p.requires_grad], lr=0.05)
    th.manual_seed(0)  # the minibatches
    loss = fit_variational_head(
        head, nn.Identity(), optimizer, x.detach(), y, n_steps, batch_size, beta, closed_form=True, collapsed=collapsed
    )
    return head, loss


@pytest.mark.parametrize(
    "n, batch_size, n_steps, beta", [(17, 256, 6, 1.0), (17, 256, 6, 0.4), (17, 256, 0, 1.0), (40, 16, 6, 1.0)]
)
def test_collapsed_fit_takes_the_steps_of_the_closed_form_fit(n: int, batch_size: int, n_steps: int, beta: float) -> None:
    # All the data in one batch: the same steps up to round-off, q set at the end; minibatches (the last case):
    # the collapsed option does not apply, and the fit is the closed-form one.
    fast, fast_loss = _fitted(True, n, batch_size, n_steps, beta)
    reference, reference_loss = _fitted(False, n, batch_size, n_steps, beta)
    assert fast_loss == pytest.approx(reference_loss, rel=1e-9)
    for (name, got), want in zip(fast.state_dict().items(), reference.state_dict().values(), strict=True):
        th.testing.assert_close(got, want, rtol=1e-7, atol=1e-9, msg=name)


def test_collapsed_elbo_rejects_a_non_positive_beta() -> None:
    head, x, y = random_problem("rbf")
    with pytest.raises(ValueError, match="beta"):
        head.collapsed_elbo(x, y, beta=0.0)


@pytest.mark.parametrize("collapsed_fit", [True, False])
def test_svgp_dynamics_steps_on_the_collapsed_bound_only_when_asked_and_the_data_fit_one_batch(
    collapsed_fit: bool, line_spaces, gap_data, monkeypatch
) -> None:
    calls = []
    original = VariationalGPHead.collapsed_elbo

    def counting(self, *args, **kwargs):
        calls.append(args[0].shape[0])
        return original(self, *args, **kwargs)

    monkeypatch.setattr(VariationalGPHead, "collapsed_elbo", counting)
    model = make_dynamics("svgp", *line_spaces, collapsed_fit=collapsed_fit, batch_size=64)
    dataset = gap_dataset(model, gap_data)
    n = len(dataset)
    assert n > 4
    model.fit(dataset, 3)
    assert len(calls) == (3 if collapsed_fit and n <= 64 else 0)
    small = make_dynamics("svgp", *line_spaces, collapsed_fit=collapsed_fit, batch_size=n - 1)
    calls.clear()
    small.fit(dataset, 3)
    assert calls == []
