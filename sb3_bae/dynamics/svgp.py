"""Stochastic variational GP dynamics (Titsias, 2009; Hensman et al., 2013, 2015; the paper's section 4).

The variational GP with its Gaussian likelihood is a head, ``VariationalGPHead``, that takes any inputs
(normalised state-action pairs here, learned features in ``deep_kernel.py``).
"""

import math
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Literal

import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn import functional as F

from sb3_bae.dynamics.base import DynamicsModel
from sb3_bae.dynamics.collapsed import collapsed_bound
from sb3_bae.dynamics.kernels import cholesky_with_jitter, inverse_softplus, make_kernel

__all__ = ["SVGPDynamics", "VariationalGPHead", "check_variational", "fit_variational_head", "kmeans"]


def check_variational(variational: str, beta: float) -> None:
    """A ``ValueError`` for a ``variational`` setting or KL weight ``beta`` that the GP models do not support."""
    if variational not in ("closed_form", "gradient"):
        raise ValueError(f"variational must be 'closed_form' or 'gradient', got {variational!r}")
    if beta < 0 or (variational == "closed_form" and beta == 0):
        raise ValueError(f"beta must be positive (non-negative with variational='gradient'), got {beta}")


def kmeans(points: th.Tensor, k: int, n_iterations: int = 20, generator: th.Generator | None = None) -> th.Tensor:
    """
    Lloyd's k-means with k-means++ seeding (Arthur and Vassilvitskii, 2007).

    :param points: ``(n, d)`` with ``n >= k``
    :param k: number of centres
    :param n_iterations: Lloyd iterations
    :param generator: torch generator for the seeding (the global one if None)
    :return: centres ``(k, d)``; a centre whose cluster empties keeps its previous position
    """
    n = points.shape[0]
    if n < k:
        raise ValueError(f"k-means needs at least k={k} points, got {n}")
    first = int(th.randint(n, (1,), generator=generator))
    centres = [points[first]]
    sq_dist = (points - points[first]).pow(2).sum(-1)
    for _ in range(1, k):
        weights = sq_dist.clamp_min(0.0)
        # All remaining points coincide with a centre: any choice is as good.
        weights = weights if float(weights.sum()) > 0 else th.ones_like(weights)
        index = int(th.multinomial(weights.cpu(), 1, generator=generator))
        centres.append(points[index])
        sq_dist = th.minimum(sq_dist, (points - points[index]).pow(2).sum(-1))
    centres_t = th.stack(centres)
    for _ in range(n_iterations):
        assignment = th.cdist(points, centres_t).argmin(dim=1)
        sums = th.zeros_like(centres_t).index_add_(0, assignment, points)
        counts = th.bincount(assignment, minlength=k).to(points.dtype)
        updated = th.where(counts[:, None] > 0, sums / counts.clamp_min(1.0)[:, None], centres_t)
        if th.equal(updated, centres_t):
            break
        centres_t = updated
    return centres_t


class VariationalGPHead(nn.Module):
    """
    Whitened sparse variational GP with a Gaussian likelihood, one independent GP per output.

    Each output ``d`` has its own ``n_inducing`` inducing inputs ``Z_d``, kernel hyperparameters and noise
    variance, all batched. The inducing values are whitened, ``u = L v`` with ``L = chol(K_zz)``, and
    ``q(v) = N(m, S S^T)`` with ``S`` lower triangular with a positive diagonal; the prior is
    ``p(v) = N(0, I)``, so at initialisation (``m = 0``, ``S = I``) the head predicts the GP prior. The
    marginal ``q(f(x)) = N(a^T m, k(x, x) - a^T a + a^T S S^T a)`` with ``a = L^{-1} k(Z, x)``.

    Training maximises the ELBO of eq. (4) (Hensman et al., 2013):
    ``N / |B| sum_{i in B} E_q[log N(y_i | f_i, sigma^2)] - beta KL(q(v) || p(v))``, where ``N`` is the real
    number of data points and ``B`` a minibatch, an unbiased estimate of the full-data ELBO.

    :param input_dim: number of input features
    :param n_outputs: number of independent GPs (output dimensions)
    :param n_inducing: number of inducing points per output (the paper and its reference code: 20)
    :param kernel: ``"rbf"`` or ``"matern52"``
    :param lengthscale: initial lengthscale
    :param outputscale: initial outputscale
    :param noise: initial noise variance
    :param min_noise: floor added to the noise variance
    :param jitter: constant added to the diagonal of ``K_zz`` (more is added only if a factorisation fails)
    :param max_lengthscale: upper bound on the lengthscales, ``None`` for none (``Kernel``)
    """

    initialized: th.Tensor

    def __init__(
        self,
        input_dim: int,
        n_outputs: int,
        n_inducing: int = 20,
        kernel: str = "rbf",
        lengthscale: float = 1.0,
        outputscale: float = 1.0,
        noise: float = 0.1,
        min_noise: float = 1e-6,
        jitter: float = 1e-6,
        max_lengthscale: float | None = None,
    ) -> None:
        super().__init__()
        if n_inducing < 1:
            raise ValueError(f"n_inducing must be positive, got {n_inducing}")
        if min_noise < 0 or noise <= min_noise:
            raise ValueError(f"Need 0 <= min_noise < noise, got min_noise={min_noise}, noise={noise}")
        self.input_dim = input_dim
        self.n_outputs = n_outputs
        self.n_inducing = n_inducing
        self.min_noise = min_noise
        self.jitter = jitter
        self.kernel = make_kernel(
            kernel, input_dim, (n_outputs,), lengthscale=lengthscale, outputscale=outputscale, max_lengthscale=max_lengthscale
        )
        self.raw_noise = nn.Parameter(inverse_softplus(th.full((n_outputs,), noise - min_noise)))
        # Placeholder positions until ``initialize_inducing`` sees data; the prior prediction does not depend on them.
        self.inducing_points = nn.Parameter(th.linspace(-1.0, 1.0, n_inducing)[:, None].repeat(n_outputs, 1, input_dim))
        self.variational_mean = nn.Parameter(th.zeros(n_outputs, n_inducing))
        # Strict lower triangle used as is, diagonal through softplus, upper triangle unused.
        raw_scale = th.zeros(n_outputs, n_inducing, n_inducing)
        raw_scale.diagonal(dim1=-2, dim2=-1).fill_(float(inverse_softplus(1.0)))
        self.raw_variational_scale = nn.Parameter(raw_scale)
        self.register_buffer("initialized", th.tensor(False))
        self._caching = False
        self._cached_factor: th.Tensor | None = None
        self._frozen_terms: dict[str, th.Tensor] | None = None

    @property
    def noise(self) -> th.Tensor:
        """Observation-noise variance per output, ``(n_outputs,)``."""
        return F.softplus(self.raw_noise) + self.min_noise

    def train_variational_parameters(self, trainable: bool) -> None:
        """Whether ``q(v)``'s parameters take gradient steps (False: they are set in closed form)."""
        self.variational_mean.requires_grad_(trainable)
        self.raw_variational_scale.requires_grad_(trainable)

    def noise_variance(self) -> th.Tensor:
        """``noise``, precomputed inside ``cached_factor()``."""
        return self._frozen_terms["noise"] if self._frozen_terms is not None else self.noise

    @property
    def variational_scale(self) -> th.Tensor:
        """Lower-triangular ``S`` of ``q(v) = N(m, S S^T)``, ``(n_outputs, n_inducing, n_inducing)``."""
        raw = self.raw_variational_scale
        return th.tril(raw, diagonal=-1) + th.diag_embed(F.softplus(raw.diagonal(dim1=-2, dim2=-1)))

    @th.no_grad()
    def set_variational_distribution(self, mean: th.Tensor, scale_tril: th.Tensor) -> None:
        """
        Set ``q(v) = N(mean, scale_tril scale_tril^T)`` in whitened coordinates.

        :param mean: ``(n_outputs, n_inducing)``
        :param scale_tril: lower triangular with a positive diagonal, ``(n_outputs, n_inducing, n_inducing)``
        """
        scale_tril = th.as_tensor(scale_tril).to(self.raw_variational_scale)
        if bool((scale_tril.diagonal(dim1=-2, dim2=-1) <= 0).any()):
            raise ValueError("scale_tril needs a positive diagonal")
        raw = th.tril(scale_tril, diagonal=-1)
        raw.diagonal(dim1=-2, dim2=-1).copy_(inverse_softplus(scale_tril.diagonal(dim1=-2, dim2=-1)))
        self.variational_mean.copy_(th.as_tensor(mean).to(self.variational_mean))
        self.raw_variational_scale.copy_(raw)

    @th.no_grad()
    def set_optimal_variational_distribution(self, inputs: th.Tensor, targets: th.Tensor, beta: float = 1.0) -> None:
        """
        Set ``q(v)`` to the maximiser of the full-data ELBO for the current kernel, inducing points and noise
        (Titsias, 2009), in closed form: with ``A = L^{-1} K_zx`` over all ``n`` points,
        ``Sigma = (I + A A^T / (beta sigma^2))^{-1}`` and ``m = Sigma A y / (beta sigma^2)``. At this ``q`` the
        ELBO equals Titsias' collapsed bound, and its gradient with respect to the other parameters (``q``
        held fixed) is the collapsed bound's gradient. Computed in float64: ``A A^T`` grows with ``n``.

        :param inputs: all inputs ``(n, input_dim)``
        :param targets: all targets ``(n, n_outputs)``
        :param beta: weight of the KL term of the ELBO
        """
        if beta <= 0:
            raise ValueError(f"The closed-form q(v) needs beta > 0, got {beta}")
        factor = self._inducing_factor().double()
        cross = self.kernel(self.inducing_points, inputs.detach().to(self.inducing_points)).double()
        projection = th.linalg.solve_triangular(factor, cross, upper=False)  # (n_outputs, m, n)
        weight = 1.0 / (beta * self.noise.double())[:, None, None]
        eye = th.eye(self.n_inducing, dtype=th.float64, device=factor.device)
        precision_factor = th.linalg.cholesky(eye + weight * projection @ projection.mT)
        covariance = th.cholesky_inverse(precision_factor)
        weighted = weight * projection @ targets.detach().mT.double().unsqueeze(-1)  # (n_outputs, m, 1)
        mean = (covariance @ weighted).squeeze(-1)
        self.set_variational_distribution(mean.to(self.variational_mean), th.linalg.cholesky(covariance))

    @th.no_grad()
    def initialize_inducing(self, inputs: th.Tensor, max_points: int = 4096) -> None:
        """
        Place the inducing points on the data: k-means centres of ``inputs`` (the same for every output; they
        are learned separately afterwards). With fewer points than ``n_inducing``, every point is used and the
        rest are copies of them shifted by a little noise.

        :param inputs: ``(n, input_dim)``
        :param max_points: k-means runs on a random subset of at most this many points
        """
        inputs = inputs.detach().to(self.inducing_points)
        n = inputs.shape[0]
        if n == 0:
            raise ValueError("Cannot initialise inducing points without data.")
        if n > max_points:
            inputs = inputs[th.randperm(n, device=inputs.device)[:max_points]]
            n = max_points
        if n >= self.n_inducing:
            centres = kmeans(inputs, self.n_inducing)
        else:
            repeats = inputs[th.arange(self.n_inducing, device=inputs.device) % n]
            # One point has no spread (and torch warns about its std): the floor alone shifts the copies.
            spread = (inputs.std(dim=0, keepdim=True) if n > 1 else th.zeros_like(inputs[:1])).clamp_min(1e-2)
            centres = repeats + 0.05 * spread * th.randn_like(repeats)
            centres[:n] = inputs
        self.inducing_points.copy_(centres.expand_as(self.inducing_points))
        self.initialized.fill_(True)

    @contextmanager
    def cached_factor(self) -> Iterator[None]:
        """
        Inside the block everything that depends on the parameters only (``L = chol(K_zz)``, ``S``, the scaled
        inducing points, the noise) is computed once and every forward pass reuses it, for inference loops
        (imagination) in which the parameters do not change. Use it under ``torch.no_grad()``.
        """
        self._caching = True
        try:
            lengthscale = self.kernel.lengthscale
            scaled_inducing = self.inducing_points / lengthscale
            self._frozen_terms = {
                "lengthscale": lengthscale,
                "scaled_inducing": scaled_inducing,
                "inducing_sq_norm": scaled_inducing.pow(2).sum(-1, keepdim=True),
                "outputscale": self.kernel.outputscale[:, None],
                "factor": self._inducing_factor(),
                "scale_t": self.variational_scale.mT,
                "mean": self.variational_mean.unsqueeze(-1),
                "noise": self.noise,
            }
            yield
        finally:
            self._caching, self._cached_factor, self._frozen_terms = False, None, None

    def _frozen_forward(self, inputs: th.Tensor, terms: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        # ``forward`` with the parameter-only terms precomputed: the same operations on the same values.
        scaled = inputs / terms["lengthscale"]
        sq_dist = terms["inducing_sq_norm"] + scaled.pow(2).sum(-1).unsqueeze(-2) - 2.0 * terms["scaled_inducing"] @ scaled.mT
        cross = terms["outputscale"].unsqueeze(-1) * self.kernel.profile(sq_dist.clamp_min(0.0))
        projection = th.linalg.solve_triangular(terms["factor"], cross, upper=False)
        mean = (projection * terms["mean"]).sum(-2)
        variance = terms["outputscale"] - projection.pow(2).sum(-2) + (terms["scale_t"] @ projection).pow(2).sum(-2)
        return mean, variance.clamp_min(0.0)

    def _inducing_factor(self) -> th.Tensor:
        if self._cached_factor is not None:
            return self._cached_factor
        z = self.inducing_points
        eye = th.eye(self.n_inducing, dtype=z.dtype, device=z.device)
        factor = cholesky_with_jitter(self.kernel(z, z) + self.jitter * eye)
        if self._caching:
            self._cached_factor = factor
        return factor

    def _projection(self, inputs: th.Tensor) -> th.Tensor:
        """``a = L^{-1} k(Z, x)`` for every output, ``(n_outputs, n_inducing, batch)``."""
        return th.linalg.solve_triangular(self._inducing_factor(), self.kernel(self.inducing_points, inputs), upper=False)

    def forward(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Marginals of ``q(f(x))``.

        :param inputs: ``(batch, input_dim)``
        :return: ``(mean, variance)``, each ``(n_outputs, batch)``
        """
        if self._frozen_terms is not None:
            return self._frozen_forward(inputs, self._frozen_terms)
        projection = self._projection(inputs)
        mean = (projection * self.variational_mean.unsqueeze(-1)).sum(-2)
        scaled = self.variational_scale.mT @ projection
        variance = self.kernel.diag(inputs) - projection.pow(2).sum(-2) + scaled.pow(2).sum(-2)
        return mean, variance.clamp_min(0.0)

    def kl_divergence(self) -> th.Tensor:
        """``KL(q(v) || N(0, I))`` per output, ``(n_outputs,)``."""
        scale = self.variational_scale
        trace = scale.pow(2).sum(dim=(-2, -1))
        log_det = 2.0 * scale.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        return 0.5 * (trace + self.variational_mean.pow(2).sum(-1) - self.n_inducing - log_det)

    def expected_log_likelihood(self, inputs: th.Tensor, targets: th.Tensor) -> th.Tensor:
        """
        ``sum_i E_{q(f_i)}[log N(y_i | f_i, sigma^2)]`` per output, in closed form.

        :param inputs: ``(batch, input_dim)``
        :param targets: ``(batch, n_outputs)``
        :return: ``(n_outputs,)``
        """
        mean, variance = self(inputs)
        noise = self.noise[:, None]
        residual = (targets.mT - mean).pow(2) + variance
        return (-0.5 * (math.log(2.0 * math.pi) + noise.log() + residual / noise)).sum(-1)

    def elbo(self, inputs: th.Tensor, targets: th.Tensor, n_data: int, beta: float = 1.0) -> th.Tensor:
        """
        ELBO of eq. (4) per output, estimated from a minibatch of a dataset of ``n_data`` points.

        :param inputs: minibatch inputs ``(batch, input_dim)``
        :param targets: minibatch targets ``(batch, n_outputs)``
        :param n_data: size of the whole dataset (the likelihood term is scaled by ``n_data / batch``)
        :param beta: weight of the KL term
        :return: ``(n_outputs,)``
        """
        scale = n_data / inputs.shape[0]
        return scale * self.expected_log_likelihood(inputs, targets) - beta * self.kl_divergence()

    def loss(self, inputs: th.Tensor, targets: th.Tensor, n_data: int, beta: float = 1.0) -> th.Tensor:
        """Negative ELBO summed over outputs and divided by ``n_data`` (a per-point scale for Adam)."""
        return -self.elbo(inputs, targets, n_data, beta).sum() / n_data

    def collapsed_elbo(self, inputs: th.Tensor, targets: th.Tensor, beta: float = 1.0) -> th.Tensor:
        """
        The full-data ELBO at the ``q(v)`` that ``set_optimal_variational_distribution`` would set, per output,
        as a function of the kernel, inducing points and noise only (Titsias' collapsed bound, with the noise
        ``beta sigma^2`` and the constant that the KL weight ``beta`` adds), without setting ``q(v)``. Its gradient
        is the ELBO's gradient with ``q(v)`` held at that optimum, computed in closed form (``collapsed_bound``).

        :param inputs: all inputs ``(n, input_dim)``
        :param targets: all targets ``(n, n_outputs)``
        :param beta: weight of the KL term, positive
        :return: ``(n_outputs,)``
        """
        if beta <= 0:
            raise ValueError(f"The collapsed bound needs beta > 0, got {beta}")
        noise = self.noise
        scaled_noise = beta * noise
        targets = targets.detach().mT.to(self.inducing_points)
        bound = collapsed_bound(self.kernel, self.inducing_points, inputs, scaled_noise, targets, self.jitter)
        if beta == 1.0:
            return bound
        # E_q[log N(y | f, sigma^2)] = beta E_q[log N(y | f, beta sigma^2)] + this, per point.
        n = inputs.shape[0]
        log_two_pi = math.log(2.0 * math.pi)
        return beta * bound + 0.5 * n * (beta * (log_two_pi + scaled_noise.log()) - (log_two_pi + noise.log()))


def fit_variational_head(
    head: VariationalGPHead,
    features: Callable[[th.Tensor], th.Tensor],
    optimizer: th.optim.Optimizer,
    inputs: th.Tensor,
    targets: th.Tensor,
    n_steps: int,
    batch_size: int,
    beta: float = 1.0,
    closed_form: bool = False,
    collapsed: bool = False,
) -> float:
    """
    Adam steps on the minibatch ELBO of a variational head on top of ``features`` (end to end when
    ``features`` has parameters in ``optimizer``).

    With ``closed_form``, ``q(v)`` is not in the optimiser: before every step and after the last it is set to its
    optimum on all the data (``set_optimal_variational_distribution``), so each step follows the gradient of
    Titsias' collapsed bound with respect to the kernel, inducing points, noise and features. (Set only around
    the steps, the stale ``q`` pulled the features of a deep kernel to a worse bound than Adam on everything.)

    :param head: the variational GP head
    :param features: map from model inputs to the head's inputs (identity for a plain SVGP)
    :param optimizer: optimiser over every trained parameter
    :param inputs: all normalised inputs ``(n, input_dim)``
    :param targets: all normalised targets ``(n, n_outputs)``
    :param n_steps: number of gradient steps; with 0 the full-data loss is evaluated
    :param batch_size: minibatch size (the whole dataset when smaller)
    :param beta: weight of the KL term
    :param closed_form: set ``q(v)`` in closed form at every step instead of training it
    :param collapsed: with ``closed_form`` and all the data in one batch, step on the collapsed bound
        (``VariationalGPHead.collapsed_elbo``) instead: the same gradient, without autograd through the
        factorisations, and ``q(v)`` is set once, after the last step. Only for deterministic ``features``: the
        closed-form ``q(v)`` is computed on the features in eval mode, the bound on them in training mode.
    :return: mean loss over the steps
    """
    n = inputs.shape[0]
    on_bound = collapsed and closed_form and n <= batch_size

    def set_optimal_q() -> None:
        # For the features predictions will use: a network's eval mode (no dropout).
        was_training = isinstance(features, nn.Module) and features.training
        if was_training:
            features.eval()  # type: ignore[union-attr]
        with th.no_grad():
            head.set_optimal_variational_distribution(features(inputs), targets, beta)
        if was_training:
            features.train()  # type: ignore[union-attr]

    if closed_form and (n_steps == 0 or not on_bound):
        set_optimal_q()
    if n_steps == 0:
        with th.no_grad():
            return float(head.loss(features(inputs), targets, n, beta))
    total = 0.0
    for step in range(n_steps):
        if on_bound:
            loss = -head.collapsed_elbo(features(inputs), targets, beta).sum() / n
        else:
            if closed_form and step > 0:
                set_optimal_q()
            if n > batch_size:
                index = th.randperm(n, device=inputs.device)[:batch_size]
                batch_inputs, batch_targets = inputs[index], targets[index]
            else:
                batch_inputs, batch_targets = inputs, targets
            loss = head.loss(features(batch_inputs), batch_targets, n, beta)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        total += float(loss.detach())
    if closed_form:
        set_optimal_q()
    return total / n_steps


class SVGPDynamics(DynamicsModel):
    """
    SVGP dynamics model: a ``VariationalGPHead`` on the normalised inputs ``[s, enc(a)]``.

    Inducing points are initialised by k-means on the data at the first ``fit`` and learned afterwards; every
    ``fit`` continues from the current parameters and optimiser state. Each gradient step uses a random
    minibatch of ``batch_size`` transitions (all of them when fewer) with the ``N / |B|`` scaling, so one
    step costs ``O(|B| m^2 + m^3)`` whatever the number of transitions. The epistemic variance is the
    variance of ``q(f(x))``, the aleatoric variance the learned noise.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate
    :param n_inducing: number of inducing points per output dimension
    :param kernel: ``"rbf"`` or ``"matern52"``
    :param batch_size: minibatch size of each gradient step
    :param beta: weight of the KL term of the ELBO (eq. 4)
    :param lengthscale: initial lengthscale (normalised input units)
    :param outputscale: initial outputscale (normalised target units)
    :param noise: initial noise variance (normalised target units)
    :param min_noise: floor added to the noise variance
    :param jitter: constant added to the diagonal of ``K_zz``
    :param variational: ``"closed_form"``: ``q(v)`` is set to its ELBO optimum around every fit (Titsias, 2009)
        and the gradient steps train the kernel, the inducing points and the noise only; ``"gradient"``: ``q(v)``
        is trained with them by Adam (the minibatch SVGP of Hensman et al., 2013)
    :param max_lengthscale: upper bound on the lengthscales (normalised input units), ``None`` for none
    :param collapsed_fit: with ``"closed_form"``, a fit on at most ``batch_size`` transitions steps on Titsias'
        collapsed bound with its closed-form gradient (``VariationalGPHead.collapsed_elbo``): the gradient of the
        ELBO at the optimal ``q(v)``, in float64 and several times cheaper than autograd; False: autograd through
        the float32 ELBO at that ``q(v)``, mathematically the same step (results before this option used it)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        learning_rate: float = 1e-2,
        n_inducing: int = 20,
        kernel: str = "rbf",
        batch_size: int = 256,
        beta: float = 1.0,
        lengthscale: float = 1.0,
        outputscale: float = 1.0,
        noise: float = 0.1,
        min_noise: float = 1e-6,
        jitter: float = 1e-6,
        variational: Literal["closed_form", "gradient"] = "closed_form",
        max_lengthscale: float | None = None,
        collapsed_fit: bool = True,
    ) -> None:
        super().__init__(observation_space, action_space, learning_rate)
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        check_variational(variational, beta)
        self.batch_size = batch_size
        self.beta = beta
        self.variational = variational
        self.collapsed_fit = collapsed_fit
        self.head = VariationalGPHead(
            self.input_dim,
            self.obs_dim,
            n_inducing=n_inducing,
            kernel=kernel,
            lengthscale=lengthscale,
            outputscale=outputscale,
            noise=noise,
            min_noise=min_noise,
            jitter=jitter,
            max_lengthscale=max_lengthscale,
        )
        self.head.train_variational_parameters(variational == "gradient")
        self._build_optimizer()  # also switches to eval mode: deterministic predictions until ``fit``

    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        if not bool(self.head.initialized):
            self.head.initialize_inducing(inputs)
        assert self.optimizer is not None
        closed_form = self.variational == "closed_form"
        return fit_variational_head(
            self.head,
            nn.Identity(),
            self.optimizer,
            inputs,
            targets,
            n_steps,
            self.batch_size,
            self.beta,
            closed_form,
            collapsed=self.collapsed_fit,
        )

    def _frozen_contexts(self) -> list[AbstractContextManager]:
        return [self.head.cached_factor()]

    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        mean, variance = self.head(inputs)
        return mean.mT, variance.mT, self.head.noise_variance().expand(inputs.shape[0], self.obs_dim)
