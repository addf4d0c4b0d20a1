"""Stationary covariance functions for the Gaussian-process dynamics models, and a robust Cholesky.

Kernels carry a batch shape (one independent GP per output dimension, appendix C.1.1): with
``batch_shape=(obs_dim,)`` the outputscale has shape ``(obs_dim,)`` and the ARD lengthscales
``(obs_dim, 1, input_dim)``, so ``kernel(x1, x2)`` evaluates all ``obs_dim`` covariance matrices in one call.
Positive hyperparameters are stored unconstrained and mapped through softplus (the lengthscales through a
scaled sigmoid instead when they have an upper bound).
"""

import math
from abc import ABC, abstractmethod

import torch as th
from torch import nn
from torch.nn import functional as F

__all__ = [
    "DEFAULT_JITTERS",
    "KERNELS",
    "Kernel",
    "Matern52Kernel",
    "RBFKernel",
    "cholesky_with_jitter",
    "inverse_softplus",
    "make_kernel",
    "squared_distances",
]

# Jitter levels tried in turn, relative to the mean diagonal of the matrix.
DEFAULT_JITTERS: tuple[float, ...] = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)


def inverse_softplus(value: th.Tensor | float) -> th.Tensor:
    """
    The unconstrained value whose softplus is ``value`` (``value > 0``), computed stably.

    :param value: positive tensor or float
    """
    value = th.as_tensor(value, dtype=th.get_default_dtype()) if not isinstance(value, th.Tensor) else value
    # log(exp(x) - 1) = x + log(1 - exp(-x)), exact for large x too.
    return value + th.log(-th.expm1(-value))


def squared_distances(a: th.Tensor, b: th.Tensor) -> th.Tensor:
    """
    Pairwise squared Euclidean distances ``|a_i - b_j|^2``, non-negative.

    :param a: ``(..., n1, d)``
    :param b: ``(..., n2, d)``
    :return: ``(..., n1, n2)``
    """
    # |a|^2 + |b|^2 - 2 a.b: a matrix product instead of an (n1, n2, d) difference tensor.
    return (a.pow(2).sum(-1, keepdim=True) + b.pow(2).sum(-1).unsqueeze(-2) - 2.0 * a @ b.mT).clamp_min(0.0)


def cholesky_with_jitter(matrix: th.Tensor, jitters: tuple[float, ...] = DEFAULT_JITTERS) -> th.Tensor:
    """
    Lower Cholesky factor of a (batch of) symmetric positive (semi-)definite matrices.

    When a factorisation fails (duplicated inputs, tiny noise, float32 round-off), jitter ``j * mean(diag)``
    is added to the diagonal of the failing matrices only, with ``j`` escalating through ``jitters``. The
    factorisation stays differentiable.

    :param matrix: ``(..., n, n)``
    :param jitters: relative jitter levels, tried in increasing order
    :return: ``L`` with ``L @ L.mT ~= matrix``, ``(..., n, n)``
    :raises ValueError: when the matrix holds NaN or inf
    :raises RuntimeError: when every jitter level fails
    """
    if not bool(th.isfinite(matrix).all()):
        raise ValueError("Kernel matrix contains NaN or inf values; check the model inputs and hyperparameters.")
    factor, info = th.linalg.cholesky_ex(matrix)
    if not bool((info != 0).any()):
        return factor
    scale = matrix.detach().diagonal(dim1=-2, dim2=-1).abs().mean(dim=-1).clamp_min(th.finfo(matrix.dtype).tiny)
    eye = th.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)
    shift = th.zeros_like(scale)
    for jitter in jitters:
        # Only the matrices that still fail get more jitter; the factor returned comes from one call that
        # succeeded everywhere, so its backward pass never touches a failed factorisation.
        shift = th.where(info != 0, jitter * scale, shift)
        factor, info = th.linalg.cholesky_ex(matrix + shift[..., None, None] * eye)
        if not bool((info != 0).any()):
            return factor
    raise RuntimeError(
        f"Cholesky decomposition failed even with jitter {jitters[-1]:g} x mean diagonal: the kernel matrix is not "
        "positive definite (degenerate hyperparameters?)."
    )


class Kernel(nn.Module, ABC):
    """
    Base class of stationary ARD kernels ``k(x, x') = outputscale * g(r)`` with
    ``r^2 = sum_i (x_i - x'_i)^2 / lengthscale_i^2``.

    :param input_dim: number of input features
    :param batch_shape: batch of independent kernels (e.g. ``(obs_dim,)``), one hyperparameter set each
    :param lengthscale: initial lengthscale (all dimensions)
    :param outputscale: initial outputscale (prior variance of the latent function)
    :param max_lengthscale: upper bound on every lengthscale (``lengthscale = max * sigmoid(raw)``), ``None`` for
        none; a bound keeps the function from being learned flat along inputs the data barely varies it with
    """

    def __init__(
        self,
        input_dim: int,
        batch_shape: tuple[int, ...] = (),
        lengthscale: float = 1.0,
        outputscale: float = 1.0,
        max_lengthscale: float | None = None,
    ) -> None:
        super().__init__()
        if input_dim < 1:
            raise ValueError(f"input_dim must be positive, got {input_dim}")
        if lengthscale <= 0 or outputscale <= 0:
            raise ValueError(f"lengthscale and outputscale must be positive, got {lengthscale}, {outputscale}")
        self.input_dim = input_dim
        self.batch_shape = tuple(batch_shape)
        self.max_lengthscale = max_lengthscale
        self.raw_lengthscale = nn.Parameter(
            self._raw_lengthscale(th.full((*self.batch_shape, 1, input_dim), float(lengthscale)))
        )
        self.raw_outputscale = nn.Parameter(inverse_softplus(th.full(self.batch_shape, float(outputscale))))

    @property
    def lengthscale(self) -> th.Tensor:
        """ARD lengthscales, ``(*batch_shape, 1, input_dim)``."""
        if self.max_lengthscale is None:
            return F.softplus(self.raw_lengthscale)
        return self.max_lengthscale * th.sigmoid(self.raw_lengthscale)

    def _raw_lengthscale(self, value: th.Tensor) -> th.Tensor:
        """The unconstrained value of lengthscales ``value`` (the inverse of ``lengthscale``)."""
        if self.max_lengthscale is None:
            return inverse_softplus(value)
        if bool((value >= self.max_lengthscale).any()):
            raise ValueError(f"lengthscales must be below max_lengthscale ({self.max_lengthscale}), got {value.max():g}")
        return th.logit(value / self.max_lengthscale)

    @property
    def outputscale(self) -> th.Tensor:
        """Prior variance of the latent function, ``(*batch_shape,)``."""
        return F.softplus(self.raw_outputscale)

    @th.no_grad()
    def set_hyperparameters(
        self, lengthscale: th.Tensor | float | None = None, outputscale: th.Tensor | float | None = None
    ) -> None:
        """
        Set the (positive) hyperparameters; values broadcast to the parameter shapes.

        :param lengthscale: new lengthscales, broadcastable to ``(*batch_shape, 1, input_dim)``
        :param outputscale: new outputscales, broadcastable to ``(*batch_shape,)``
        """
        if lengthscale is not None:
            value = th.as_tensor(lengthscale, dtype=self.raw_lengthscale.dtype, device=self.raw_lengthscale.device)
            self.raw_lengthscale.copy_(self._raw_lengthscale(value).expand_as(self.raw_lengthscale))
        if outputscale is not None:
            value = th.as_tensor(outputscale, dtype=self.raw_outputscale.dtype, device=self.raw_outputscale.device)
            self.raw_outputscale.copy_(inverse_softplus(value).expand_as(self.raw_outputscale))

    def scaled_sq_dist(self, x1: th.Tensor, x2: th.Tensor) -> th.Tensor:
        """
        Squared lengthscale-scaled distances.

        :param x1: ``(..., n1, input_dim)``, broadcastable against the batch shape
        :param x2: ``(..., n2, input_dim)``
        :return: ``(*batch, n1, n2)``, non-negative
        """
        lengthscale = self.lengthscale
        return squared_distances(x1 / lengthscale, x2 / lengthscale)

    def forward(self, x1: th.Tensor, x2: th.Tensor) -> th.Tensor:
        """
        Covariance matrices ``k(x1, x2)``.

        :param x1: ``(..., n1, input_dim)``
        :param x2: ``(..., n2, input_dim)``
        :return: ``(*batch, n1, n2)``
        """
        return self.outputscale[..., None, None] * self.profile(self.scaled_sq_dist(x1, x2))

    def diag(self, x: th.Tensor) -> th.Tensor:
        """
        Prior variances ``k(x, x)`` (the outputscale, for a stationary kernel).

        :param x: ``(..., n, input_dim)``
        :return: ``(*batch, n)``
        """
        batch = th.broadcast_shapes(x.shape[:-2], self.batch_shape)
        return self.outputscale[..., None].expand(*batch, x.shape[-2])

    @abstractmethod
    def profile(self, sq_dist: th.Tensor) -> th.Tensor:
        """The correlation ``g`` as a function of the squared scaled distance ``r^2``."""

    @abstractmethod
    def profile_derivative(self, sq_dist: th.Tensor, profile: th.Tensor) -> th.Tensor:
        """``dg / d(r^2)`` at ``sq_dist``, given ``profile = g(sq_dist)`` (for hand-written gradients)."""


class RBFKernel(Kernel):
    """ARD squared-exponential kernel ``outputscale * exp(-r^2 / 2)``, the paper's choice (appendix C.1.1)."""

    def profile(self, sq_dist: th.Tensor) -> th.Tensor:
        return th.exp(-0.5 * sq_dist)

    def profile_derivative(self, sq_dist: th.Tensor, profile: th.Tensor) -> th.Tensor:
        return -0.5 * profile


class Matern52Kernel(Kernel):
    """ARD Matern 5/2 kernel ``outputscale * (1 + sqrt(5) r + 5/3 r^2) exp(-sqrt(5) r)`` (Prop. 4.2)."""

    def profile(self, sq_dist: th.Tensor) -> th.Tensor:
        # The clamp keeps the gradient of sqrt finite at r = 0, where the kernel's own derivative is zero.
        r = math.sqrt(5.0) * sq_dist.clamp_min(1e-30).sqrt()
        return (1.0 + r + r.pow(2) / 3.0) * th.exp(-r)

    def profile_derivative(self, sq_dist: th.Tensor, profile: th.Tensor) -> th.Tensor:
        # d/d(r^2) of (1 + s + s^2 / 3) exp(-s) with s = sqrt(5 r^2): -(5 / 6) (1 + s) exp(-s), finite at r = 0.
        r = math.sqrt(5.0) * sq_dist.clamp_min(0.0).sqrt()
        return -(5.0 / 6.0) * (1.0 + r) * th.exp(-r)


KERNELS: dict[str, type[Kernel]] = {"rbf": RBFKernel, "matern52": Matern52Kernel}


def make_kernel(name: str, input_dim: int, batch_shape: tuple[int, ...] = (), **kwargs: float | None) -> Kernel:
    """
    Build a kernel by name.

    :param name: ``"rbf"`` or ``"matern52"``
    :param input_dim: number of input features
    :param batch_shape: batch of independent kernels
    :param kwargs: ``lengthscale`` and ``outputscale`` initial values, ``max_lengthscale``
    """
    if name not in KERNELS:
        raise ValueError(f"Unknown kernel {name!r}; choose one of {sorted(KERNELS)}")
    return KERNELS[name](input_dim, batch_shape, **kwargs)
