"""Exact Gaussian-process dynamics: one zero-mean GP per state dimension, type-II maximum likelihood."""

import math

import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn import functional as F

from sb3_bae.dynamics.base import DynamicsModel
from sb3_bae.dynamics.kernels import cholesky_with_jitter, inverse_softplus, make_kernel

__all__ = ["ExactGPDynamics", "farthest_point_indices", "log_marginal_likelihood", "noisy_cholesky"]


def farthest_point_indices(points: th.Tensor, k: int, reference: th.Tensor | None = None, chunk: int = 256) -> th.Tensor:
    """
    Greedy farthest-point selection: each new point is the one farthest (Euclidean) from every point chosen so
    far and from ``reference``. Deterministic; ``O(n k)`` time, ``O(n)`` memory besides the reference pass.

    :param points: candidates ``(n, d)``
    :param k: number of points to choose (at most ``n``)
    :param reference: points already kept ``(r, d)``; the selection covers what they do not
    :param chunk: reference rows processed at once when computing distances to ``reference``
    :return: indices into ``points``, ``(min(k, n),)``
    """
    n = points.shape[0]
    k = min(k, n)
    min_dist = th.full((n,), math.inf, dtype=points.dtype, device=points.device)
    if reference is not None:
        for start in range(0, reference.shape[0], chunk):
            block = th.cdist(points, reference[start : start + chunk])
            min_dist = th.minimum(min_dist, block.min(dim=1).values)
    chosen = th.empty(k, dtype=th.long, device=points.device)
    for i in range(k):
        index = th.argmax(min_dist)
        chosen[i] = index
        min_dist = th.minimum(min_dist, (points - points[index]).pow(2).sum(-1).sqrt())
        min_dist[index] = -1.0
    return chosen


def log_marginal_likelihood(factor: th.Tensor, targets: th.Tensor) -> th.Tensor:
    """
    Exact log marginal likelihood ``log N(y_d | 0, K_d + sigma_d^2 I)`` of zero-mean GPs, one per target column.

    :param factor: lower Cholesky factor of each ``K_d + sigma_d^2 I``, ``(d, n, n)``
    :param targets: ``(n, d)``
    :return: ``(d,)``
    """
    y = targets.mT.unsqueeze(-1)
    alpha = th.cholesky_solve(y, factor)
    quadratic = (y * alpha).sum(dim=(-2, -1))
    log_det = 2.0 * factor.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    return -0.5 * (quadratic + log_det + targets.shape[0] * math.log(2.0 * math.pi))


def noisy_cholesky(covariance: th.Tensor, noise: th.Tensor) -> th.Tensor:
    """
    Cholesky factor of ``K + sigma^2 I`` for a batch of kernel matrices.

    :param covariance: ``(d, n, n)``
    :param noise: noise variance of each, ``(d,)``
    :return: lower-triangular ``(d, n, n)``
    """
    eye = th.eye(covariance.shape[-1], dtype=covariance.dtype, device=covariance.device)
    return cholesky_with_jitter(covariance + noise[:, None, None] * eye)


class ExactGPDynamics(DynamicsModel):
    """
    Exact GP dynamics model (Rasmussen and Williams, 2006; the paper's appendix C.1.1).

    One zero-mean GP per output dimension, all evaluated in one batched computation, on normalised inputs
    ``[s, enc(a)]`` and normalised targets ``s' - s``. Outputscale, ARD lengthscales and the Gaussian noise
    variance are learned by type-II maximum likelihood: Adam on the exact log marginal likelihood
    ``log N(y | 0, K + sigma^2 I)`` (divided by the number of points, so the learning rate does not depend
    on it). The epistemic variance is the variance of the latent function, the aleatoric variance the noise.

    Long runs: an exact GP costs ``O(n^3)`` per step, so at most ``max_points`` transitions are kept. When
    the data exceed the cap, the most recent ``recent_fraction * max_points`` transitions are kept (the
    policy's current neighbourhood) plus a greedy farthest-point subset of the older ones, chosen to cover
    the input space that the recent points leave uncovered, so that regions visited long ago stay known
    and their information gain does not come back.

    The Cholesky factor of the kernel matrix is cached after each ``fit`` and reused by every prediction
    until the next one. The training set is stored in buffers that are resized on ``load_state_dict``, so a
    state dict saved after training loads into a freshly built model.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate of the hyperparameters
    :param kernel: ``"rbf"`` (ARD squared exponential) or ``"matern52"``
    :param max_points: largest number of transitions the GP conditions on
    :param recent_fraction: share of ``max_points`` reserved for the most recent transitions
    :param lengthscale: initial lengthscale (normalised input units)
    :param outputscale: initial outputscale (normalised target units)
    :param noise: initial noise variance (normalised target units)
    :param min_noise: floor added to the noise variance
    """

    train_inputs: th.Tensor
    train_targets: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        learning_rate: float = 1e-2,
        kernel: str = "rbf",
        max_points: int = 1000,
        recent_fraction: float = 0.5,
        lengthscale: float = 1.0,
        outputscale: float = 1.0,
        noise: float = 0.1,
        min_noise: float = 1e-6,
    ) -> None:
        super().__init__(observation_space, action_space, learning_rate)
        if max_points < 1:
            raise ValueError(f"max_points must be positive, got {max_points}")
        if not 0.0 <= recent_fraction <= 1.0:
            raise ValueError(f"recent_fraction must be in [0, 1], got {recent_fraction}")
        if min_noise < 0 or noise <= min_noise:
            raise ValueError(f"Need 0 <= min_noise < noise, got min_noise={min_noise}, noise={noise}")
        self.max_points = max_points
        self.recent_fraction = recent_fraction
        self.min_noise = min_noise
        self.kernel = make_kernel(kernel, self.input_dim, (self.obs_dim,), lengthscale=lengthscale, outputscale=outputscale)
        self.raw_noise = nn.Parameter(inverse_softplus(th.full((self.obs_dim,), noise - min_noise)))
        self.register_buffer("train_inputs", th.zeros(0, self.input_dim))
        self.register_buffer("train_targets", th.zeros(0, self.obs_dim))
        self._cache: tuple[th.Tensor, th.Tensor] | None = None
        self._build_optimizer()  # also switches to eval mode: deterministic predictions until ``fit``

    @property
    def noise(self) -> th.Tensor:
        """Observation-noise variance per output dimension (normalised units), ``(obs_dim,)``."""
        return F.softplus(self.raw_noise) + self.min_noise

    def select_points(self, inputs: th.Tensor) -> th.Tensor:
        """
        Indices of the transitions the GP conditions on (all of them up to ``max_points``; see the class doc).

        :param inputs: normalised inputs in the order they were collected, ``(n, input_dim)``
        :return: sorted indices ``(min(n, max_points),)``
        """
        n = inputs.shape[0]
        if n <= self.max_points:
            return th.arange(n, device=inputs.device)
        n_recent = min(self.max_points, round(self.recent_fraction * self.max_points))
        split = n - n_recent
        recent = th.arange(split, n, device=inputs.device)
        older = farthest_point_indices(inputs[:split], self.max_points - n_recent, reference=inputs[split:])
        return th.cat([older.sort().values, recent])

    def log_marginal_likelihood(self, inputs: th.Tensor, targets: th.Tensor) -> th.Tensor:
        """
        Exact log marginal likelihood ``log N(y_d | 0, K_d + sigma_d^2 I)`` of each output dimension.

        :param inputs: normalised inputs ``(n, input_dim)``
        :param targets: normalised targets ``(n, obs_dim)``
        :return: ``(obs_dim,)``
        """
        return log_marginal_likelihood(self._cholesky(inputs), targets)

    def _cholesky(self, inputs: th.Tensor) -> th.Tensor:
        return noisy_cholesky(self.kernel(inputs, inputs), self.noise)

    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        index = self.select_points(inputs)
        self.train_inputs = inputs[index].detach().clone()
        self.train_targets = targets[index].detach().clone()
        self._cache = None
        n = self.train_inputs.shape[0]
        if n_steps == 0:
            with th.no_grad():
                return float(-self.log_marginal_likelihood(self.train_inputs, self.train_targets).sum() / n)
        assert self.optimizer is not None
        total = 0.0
        for _ in range(n_steps):
            loss = -self.log_marginal_likelihood(self.train_inputs, self.train_targets).sum() / n
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += float(loss.detach())
        return total / n_steps

    def _posterior(self) -> tuple[th.Tensor, th.Tensor]:
        """``(L, alpha)`` with ``L L^T = K + sigma^2 I`` and ``alpha = (K + sigma^2 I)^{-1} y``, cached."""
        if self._cache is not None and not th.is_grad_enabled():
            return self._cache
        factor = self._cholesky(self.train_inputs)
        alpha = th.cholesky_solve(self.train_targets.mT.unsqueeze(-1), factor)
        if not th.is_grad_enabled():
            self._cache = (factor, alpha)
        return factor, alpha

    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        batch = inputs.shape[0]
        noise = self.noise.expand(batch, self.obs_dim)
        prior_var = self.kernel.diag(inputs)
        if self.train_inputs.shape[0] == 0:
            # Before the first fit: the prior.
            return inputs.new_zeros(batch, self.obs_dim), prior_var.mT, noise
        factor, alpha = self._posterior()
        cross = self.kernel(self.train_inputs, inputs)
        mean = (cross * alpha).sum(-2)
        projected = th.linalg.solve_triangular(factor, cross, upper=False)
        variance = (prior_var - projected.pow(2).sum(-2)).clamp_min(0.0)
        return mean.mT, variance.mT, noise

    def _apply(self, fn, *args, **kwargs):
        # Moving or casting the model invalidates the cached factor.
        self._cache = None
        return super()._apply(fn, *args, **kwargs)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # The training set's size depends on the data: resize the buffers before torch copies into them.
        for name in ("train_inputs", "train_targets"):
            key = prefix + name
            if key in state_dict:
                setattr(self, name, getattr(self, name).new_zeros(state_dict[key].shape))
        self._cache = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
