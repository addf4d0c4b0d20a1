"""Titsias' collapsed bound with its hand-written gradient: the bound, its gradient, and the fit that steps on it."""

import pytest
import torch as th
from torch import nn

from sb3_bae.dynamics.collapsed import collapsed_bound
from sb3_bae.dynamics.svgp import VariationalGPHead, fit_variational_head


def random_problem(kernel: str, seed: int = 0, n: int = 17, input_dim: int = 3, n_outputs: int = 2):
    """A float64 head with perturbed inducing points and lengthscales, and inputs that require a gradient."""
    generator = th.Generator().manual_seed(seed)
    head = VariationalGPHead(input_dim, n_outputs, n_inducing=6, kernel=kernel, noise=0.2).double()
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
def test_collapsed_elbo_and_its_gradient_are_the_elbo_at_the_optimal_q(kernel: str, beta: float) -> None:
    # Envelope theorem: at the closed-form q, the ELBO's gradient with q held fixed is the collapsed bound's.
    head, x, y = random_problem(kernel)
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


def _fitted(collapsed: bool, n: int, batch_size: int, n_steps: int = 6) -> tuple[VariationalGPHead, float]:
    head, x, y = random_problem("rbf", seed=1, n=n)
    head.train_variational_parameters(False)
    optimizer = th.optim.Adam([p for p in head.parameters() if p.requires_grad], lr=0.05)
    th.manual_seed(0)  # the minibatches
    loss = fit_variational_head(
        head, nn.Identity(), optimizer, x.detach(), y, n_steps, batch_size, closed_form=True, collapsed=collapsed
    )
    return head, loss


@pytest.mark.parametrize("n, batch_size", [(17, 256), (40, 16)])
def test_collapsed_fit_takes_the_steps_of_the_closed_form_fit(n: int, batch_size: int) -> None:
    # All the data in one batch: the same steps up to round-off; minibatches: the collapsed option does not apply.
    (fast, fast_loss), (reference, reference_loss) = _fitted(True, n, batch_size), _fitted(False, n, batch_size)
    assert fast_loss == pytest.approx(reference_loss, rel=1e-9)
    for (name, got), want in zip(fast.state_dict().items(), reference.state_dict().values(), strict=True):
        th.testing.assert_close(got, want, rtol=1e-7, atol=1e-9, msg=name)


def test_collapsed_elbo_rejects_a_non_positive_beta() -> None:
    head, x, y = random_problem("rbf")
    with pytest.raises(ValueError, match="beta"):
        head.collapsed_elbo(x, y, beta=0.0)
