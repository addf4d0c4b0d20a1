"""Kernels and the jittered Cholesky, against numpy/scipy closed forms."""

import numpy as np
import pytest
import torch as th
from scipy.spatial.distance import cdist

from sb3_bae.dynamics.kernels import Matern52Kernel, RBFKernel, cholesky_with_jitter, inverse_softplus, make_kernel


def reference_kernel(name: str, x1: np.ndarray, x2: np.ndarray, lengthscale: np.ndarray, outputscale: float) -> np.ndarray:
    r = cdist(x1 / lengthscale, x2 / lengthscale)
    if name == "rbf":
        return outputscale * np.exp(-0.5 * r**2)
    s = np.sqrt(5.0) * r
    return outputscale * (1.0 + s + s**2 / 3.0) * np.exp(-s)


@pytest.mark.parametrize("name", ["rbf", "matern52"])
def test_batched_kernel_matches_closed_form(name: str) -> None:
    rng = np.random.default_rng(1)
    x1, x2 = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    lengthscale = rng.uniform(0.3, 2.0, size=(4, 1, 3))
    outputscale = rng.uniform(0.5, 3.0, size=4)
    kernel = make_kernel(name, 3, (4,)).double()
    kernel.set_hyperparameters(th.as_tensor(lengthscale), th.as_tensor(outputscale))
    with th.no_grad():
        value = kernel(th.as_tensor(x1), th.as_tensor(x2)).numpy()
        diag = kernel.diag(th.as_tensor(x1)).numpy()
    assert value.shape == (4, 7, 5)
    for d in range(4):
        np.testing.assert_allclose(
            value[d], reference_kernel(name, x1, x2, lengthscale[d, 0], outputscale[d]), rtol=1e-10, atol=1e-12
        )
        np.testing.assert_allclose(diag[d], outputscale[d])


@pytest.mark.parametrize("kernel_class", [RBFKernel, Matern52Kernel])
def test_kernel_is_positive_semidefinite_with_finite_gradients_at_zero_distance(kernel_class: type) -> None:
    kernel = kernel_class(2, (3,)).double()
    x = th.randn(20, 2, dtype=th.float64)
    x = th.cat([x, x[:5]])  # duplicated points: r = 0
    matrix = kernel(x, x)
    assert th.linalg.eigvalsh(matrix.detach()).min() > -1e-10
    matrix.sum().backward()
    assert th.isfinite(kernel.raw_lengthscale.grad).all() and th.isfinite(kernel.raw_outputscale.grad).all()


def test_hyperparameters_stay_positive_and_round_trip() -> None:
    kernel = RBFKernel(2, (2,))
    with th.no_grad():
        kernel.raw_lengthscale.fill_(-50.0)
    assert (kernel.lengthscale > 0).all()
    kernel.set_hyperparameters(lengthscale=th.tensor([[[0.5, 2.0]], [[1.5, 3.0]]]), outputscale=th.tensor([0.7, 4.0]))
    th.testing.assert_close(kernel.lengthscale, th.tensor([[[0.5, 2.0]], [[1.5, 3.0]]]))
    th.testing.assert_close(kernel.outputscale, th.tensor([0.7, 4.0]))
    th.testing.assert_close(
        th.nn.functional.softplus(inverse_softplus(th.tensor([1e-4, 1.0, 30.0]))), th.tensor([1e-4, 1.0, 30.0])
    )
    with pytest.raises(ValueError, match="Unknown kernel"):
        make_kernel("periodic", 2)


def test_cholesky_without_failure_is_the_plain_factor() -> None:
    a = th.randn(3, 6, 6, dtype=th.float64)
    matrix = a @ a.mT + th.eye(6, dtype=th.float64)
    th.testing.assert_close(cholesky_with_jitter(matrix), th.linalg.cholesky(matrix))


def test_cholesky_jitter_recovers_a_singular_matrix_and_leaves_the_others_alone() -> None:
    x = th.randn(10, 2)
    x = th.cat([x, x])  # duplicated inputs: rank at most 10 out of 20
    singular = RBFKernel(2)(x, x).detach()
    assert th.linalg.cholesky_ex(singular).info > 0
    a = th.randn(20, 20)
    healthy = a @ a.mT + 20 * th.eye(20)
    batch = th.stack([healthy, singular])
    factor = cholesky_with_jitter(batch)
    assert th.isfinite(factor).all()
    th.testing.assert_close(factor[0], th.linalg.cholesky(healthy))
    error = (factor[1] @ factor[1].mT - singular).abs().max()
    assert error < 1e-1 * singular.diagonal().mean()  # at most the largest jitter was added


def test_cholesky_gradient_through_the_jitter_path_is_finite() -> None:
    x = th.randn(6, 1)
    x = th.cat([x, x])
    kernel = RBFKernel(1, (2,))
    factor = cholesky_with_jitter(kernel(x, x))
    factor.diagonal(dim1=-2, dim2=-1).log().sum().backward()
    assert th.isfinite(kernel.raw_lengthscale.grad).all()


def test_cholesky_clear_errors() -> None:
    with pytest.raises(ValueError, match="NaN or inf"):
        cholesky_with_jitter(th.full((3, 3), float("nan")))
    with pytest.raises(RuntimeError, match="not positive definite"):
        cholesky_with_jitter(-th.eye(3))


def test_bounded_lengthscales_stay_below_the_bound_and_round_trip() -> None:
    kernel = RBFKernel(2, (2,), lengthscale=1.0, max_lengthscale=2.0).double()
    th.testing.assert_close(kernel.lengthscale, th.ones(2, 1, 2, dtype=th.float64))
    with th.no_grad():
        kernel.raw_lengthscale.fill_(50.0)  # as far as an optimiser could push it
    assert bool((kernel.lengthscale <= 2.0).all()) and bool((kernel.lengthscale > 1.99).all())
    value = th.tensor([[[0.5, 1.9]], [[0.8, 1.2]]], dtype=th.float64)
    kernel.set_hyperparameters(lengthscale=value)
    th.testing.assert_close(kernel.lengthscale, value)
    x = th.randn(6, 2, dtype=th.float64)
    with th.no_grad():
        np.testing.assert_allclose(
            kernel(x, x)[1].numpy(),
            reference_kernel("rbf", x.numpy(), x.numpy(), value[1, 0].numpy(), 1.0),
            rtol=1e-8,
            atol=1e-12,
        )
    kernel(x, x).sum().backward()
    assert th.isfinite(kernel.raw_lengthscale.grad).all()
    with pytest.raises(ValueError, match="max_lengthscale"):
        kernel.set_hyperparameters(lengthscale=2.5)
    with pytest.raises(ValueError, match="max_lengthscale"):
        RBFKernel(2, lengthscale=1.0, max_lengthscale=1.0)
