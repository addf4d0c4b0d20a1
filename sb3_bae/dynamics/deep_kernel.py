"""Stochastic variational deep-kernel dynamics (SV-DKL; van Amersfoort et al., 2021, "DUE"; appendix C.1.2).

Three small pieces: a spectrally normalised residual feature extractor (``ResidualFeatureExtractor``), the
variational GP head of ``svgp.py`` on its features, and the initialisation from the data
(k-means on features for the inducing points, ``initial_lengthscale`` from feature distances).
"""

import itertools
from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Literal

import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn.utils import parametrize

from sb3_bae.dynamics.base import DynamicsModel
from sb3_bae.dynamics.svgp import VariationalGPHead, check_variational, fit_variational_head

__all__ = [
    "DeepKernelDynamics",
    "InputSkip",
    "ResidualFeatureExtractor",
    "SpectralNormLimit",
    "StateFeaturesWithAction",
    "initial_lengthscale",
    "spectral_norm_limit",
]


class SpectralNormLimit(nn.Module):
    """
    Weight parametrisation ``W / max(1, sigma(W) / coefficient)``: spectral norm at most ``coefficient``
    (Behrmann et al., 2019; van Amersfoort et al., 2021), ``sigma(W)`` estimated by power iteration.

    Unlike plain spectral normalisation (``W / sigma(W)``) a weight already inside the ball is left alone.
    In training mode every access runs ``n_power_iterations`` iterations (the singular vectors persist as
    buffers, so the estimate keeps improving); in eval mode the stored vectors are used as they are.

    :param weight: the weight it will parametrise, ``(out_features, in_features)``
    :param coefficient: bound on the spectral norm
    :param n_power_iterations: power iterations per training-mode access
    :param eps: numerical floor of the vector norms
    """

    u: th.Tensor
    v: th.Tensor

    def __init__(self, weight: th.Tensor, coefficient: float = 0.95, n_power_iterations: int = 1, eps: float = 1e-12) -> None:
        super().__init__()
        if weight.ndim != 2:
            raise ValueError(f"SpectralNormLimit expects a 2-d weight, got shape {tuple(weight.shape)}")
        if coefficient <= 0 or n_power_iterations < 1:
            raise ValueError(f"Need coefficient > 0 and n_power_iterations >= 1, got {coefficient}, {n_power_iterations}")
        self.coefficient = coefficient
        self.n_power_iterations = n_power_iterations
        self.eps = eps
        out_features, in_features = weight.shape
        self.register_buffer("u", nn.functional.normalize(weight.new_empty(out_features).normal_(), dim=0, eps=eps))
        self.register_buffer("v", nn.functional.normalize(weight.new_empty(in_features).normal_(), dim=0, eps=eps))
        # A good estimate from the start, as the first forward pass already relies on it.
        self._power_iteration(weight.detach(), 15)

    @th.no_grad()
    def _power_iteration(self, weight: th.Tensor, n_iterations: int) -> None:
        for _ in range(n_iterations):
            self.v.copy_(nn.functional.normalize(weight.mT @ self.u, dim=0, eps=self.eps))
            self.u.copy_(nn.functional.normalize(weight @ self.v, dim=0, eps=self.eps))

    def forward(self, weight: th.Tensor) -> th.Tensor:
        if self.training:
            self._power_iteration(weight.detach(), self.n_power_iterations)
        # Clones: the buffers change in place at the next access, before this graph's backward pass.
        sigma = th.dot(self.u.clone(), weight @ self.v.clone())
        return weight * (self.coefficient / sigma).clamp(max=1.0)


def spectral_norm_limit(module: nn.Linear, coefficient: float = 0.95, n_power_iterations: int = 1) -> nn.Linear:
    """
    Constrain ``module.weight`` to spectral norm at most ``coefficient`` (see ``SpectralNormLimit``).

    :param module: a linear layer
    :param coefficient: bound on the spectral norm
    :param n_power_iterations: power iterations per training-mode forward pass
    :return: the same module, parametrised
    """
    parametrize.register_parametrization(module, "weight", SpectralNormLimit(module.weight, coefficient, n_power_iterations))
    return module


class ResidualFeatureExtractor(nn.Module):
    """
    Fully connected ResNet with spectrally normalised layers and dropout (DUE's feature extractor).

    ``h = W_0 x``, then per further hidden size ``h <- P h + dropout(act(W h))`` with ``P`` the identity
    (or a spectrally normalised projection when the width changes). With ``||W|| <= c < 1`` each residual
    block is bi-Lipschitz, so distances in input space survive in feature space and the GP on top keeps
    its uncertainty away from the data (no feature collapse).

    :param input_dim: number of input features
    :param hidden_sizes: widths of the hidden layers; the last one is the feature dimension
    :param spectral_coefficient: bound on the spectral norm of every layer
    :param n_power_iterations: power iterations per training-mode forward pass
    :param dropout: dropout probability in the residual branches
    :param activation_fn: activation of the residual branches
    """

    def __init__(
        self,
        input_dim: int,
        hidden_sizes: Sequence[int] = (32, 32),
        spectral_coefficient: float = 0.95,
        n_power_iterations: int = 1,
        dropout: float = 0.05,
        activation_fn: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        hidden_sizes = list(hidden_sizes)
        if len(hidden_sizes) == 0 or min(hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be a non-empty list of positive widths, got {hidden_sizes}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")

        def constrained(in_features: int, out_features: int, bias: bool = True) -> nn.Linear:
            return spectral_norm_limit(
                nn.Linear(in_features, out_features, bias=bias), spectral_coefficient, n_power_iterations
            )

        self.feature_dim = hidden_sizes[-1]
        self.first = constrained(input_dim, hidden_sizes[0])
        self.residuals = nn.ModuleList(constrained(a, b) for a, b in itertools.pairwise(hidden_sizes))
        self.shortcuts = nn.ModuleList(
            nn.Identity() if a == b else constrained(a, b, bias=False) for a, b in itertools.pairwise(hidden_sizes)
        )
        self.activation = activation_fn()
        self.dropout = nn.Dropout(dropout)

    def spectral_layers(self) -> list[nn.Linear]:
        """Every spectrally normalised linear layer."""
        return [m for m in self.modules() if isinstance(m, nn.Linear) and parametrize.is_parametrized(m, "weight")]

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """
        :param inputs: ``(batch, input_dim)``
        :return: features ``(batch, feature_dim)``
        """
        hidden = self.first(inputs)
        for residual, shortcut in zip(self.residuals, self.shortcuts, strict=True):
            hidden = shortcut(hidden) + self.dropout(self.activation(residual(hidden)))
        return hidden


class InputSkip(nn.Module):
    """
    A feature network's inputs next to its features, ``[x, f(x)]``.

    Distances between feature vectors are then at least the distances between the inputs, whatever the network
    does: its spectrally normalised layers are bounded from above only, so on their own they may shrink an input
    direction the training data do not need (measured on Mountain Car, issue 13: the position) and leave the GP's
    uncertainty blind to it.

    :param network: the feature network (``ResidualFeatureExtractor``)
    :param input_dim: number of input features
    """

    def __init__(self, network: ResidualFeatureExtractor, input_dim: int) -> None:
        super().__init__()
        self.network = network
        self.feature_dim = input_dim + network.feature_dim

    def spectral_layers(self) -> list[nn.Linear]:
        """Every spectrally normalised linear layer of the network."""
        return self.network.spectral_layers()

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """
        :param inputs: ``(batch, input_dim)``
        :return: ``(batch, input_dim + network.feature_dim)``
        """
        return th.cat([inputs, self.network(inputs)], dim=-1)


class StateFeaturesWithAction(nn.Module):
    """
    Deep-kernel inputs ``[f_h(s), enc(a)]``: the network maps the state only and the action joins the GP input
    (the paper's ``f_h : S -> H`` and ``f_s : H x A -> S``), so the GP's ARD lengthscales keep actions apart
    however the network has bent the state space.

    :param obs_dim: number of state features at the start of each input row
    :param action_dim: number of encoded action features after them
    :param extractor: the feature network for the states (``ResidualFeatureExtractor`` or ``InputSkip``)
    """

    def __init__(self, obs_dim: int, action_dim: int, extractor: nn.Module) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.net = extractor
        self.feature_dim = extractor.feature_dim + action_dim

    def spectral_layers(self) -> list[nn.Linear]:
        """Every spectrally normalised linear layer of the network."""
        return self.net.spectral_layers()

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """
        :param inputs: normalised ``(batch, obs_dim + action_dim)``
        :return: ``(batch, feature_dim)``
        """
        return th.cat([self.net(inputs[:, : self.obs_dim]), inputs[:, self.obs_dim :]], dim=-1)


@th.no_grad()
def initial_lengthscale(features: th.Tensor, ratio: float = 0.5, max_points: int = 1000) -> th.Tensor:
    """
    ``ratio`` times the mean pairwise Euclidean distance between feature vectors. DUE uses the mean distance
    itself (``ratio=1``); half of it fits dynamics that vary within the data cloud in far fewer Adam steps
    (measured on the Figure 4 data: with ``ratio=1`` the ELBO stalls at "everything is noise").

    :param features: ``(n, feature_dim)``
    :param ratio: multiple of the mean distance
    :param max_points: distances are computed on a random subset of at most this many points
    :return: a positive scalar tensor
    """
    if features.shape[0] > max_points:
        features = features[th.randperm(features.shape[0], device=features.device)[:max_points]]
    if features.shape[0] < 2:
        return features.new_tensor(1.0)
    return (ratio * th.pdist(features).mean()).clamp_min(1e-3)


class DeepKernelDynamics(DynamicsModel):
    """
    SV-DKL dynamics model: ``ResidualFeatureExtractor`` features feeding a ``VariationalGPHead`` (one GP per
    output dimension), trained end to end on the minibatch ELBO of eq. (4). By default the network sees the
    state only and the encoded action is appended to its features (``state_features=True``, the paper's
    ``f_h : S -> H``, ``f_s : H x A -> S``); with ``state_features=False`` it maps ``[s, enc(a)]`` jointly.

    At the first ``fit`` the inducing points are k-means centres of the (untrained) features and every
    lengthscale is the mean pairwise feature distance; later fits warm-start. Prediction runs the network in
    eval mode (no dropout, stored power-iteration vectors), so it is deterministic. The epistemic variance
    is the variance of ``q(f(h(x)))``, the aleatoric variance the learned noise.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate of every parameter
    :param hidden_sizes: widths of the feature extractor (the paper: [32, 32])
    :param spectral_coefficient: bound on the spectral norm of every layer
    :param n_power_iterations: power iterations per training-mode forward pass
    :param dropout: dropout probability in the residual branches
    :param activation_fn: activation of the residual branches
    :param n_inducing: number of inducing points per output dimension
    :param kernel: ``"rbf"`` or ``"matern52"``
    :param batch_size: minibatch size of each gradient step
    :param beta: weight of the KL term of the ELBO
    :param lengthscale_ratio: initial lengthscale as a multiple of the mean pairwise feature distance
    :param outputscale: the GP's outputscale (normalised target units), its initial value if ``learn_outputscale``
    :param noise: initial noise variance (normalised target units)
    :param min_noise: floor added to the noise variance
    :param jitter: constant added to the diagonal of ``K_zz``
    :param state_features: the network maps states only and actions join its features (True), or it maps
        state-action inputs (False). Measured on Unichain: with joint features the GP often predicted the
        "right" action to move left in unvisited states, which held imagined trajectories back
    :param learn_outputscale: train the GP's outputscale (prior variance of the latent dynamics) with the rest
        (True), or keep it at ``outputscale`` (False). The targets are normalised to unit variance, so 1 is
        the prior belief that the dynamics may explain all of their variance. Trained end to end with the
        network, the outputscale of one output shrank to 0.02 after 80 noisy-Unichain transitions (the
        chain test in ``tests/test_deep_kernel.py``), which left unvisited states with the information gain
        of visited ones
    :param input_skip: the GP sees the network's normalised inputs next to its features (``InputSkip``; with
        ``state_features``: ``[s, f_h(s), enc(a)]``), so that no input direction can vanish from the features.
        Measured over 20 seeds each (issues 13, 14): BAE DK solved Mountain Car 17/20 with it and 15/20 without (the
        information gain of the stuck seeds did not depend on the position at all), Unichain-v0 20/20 and 17/20,
        Unichain100-v0 with it and 11/20 without
    :param variational: ``"gradient"``: ``q(v)`` is trained by Adam with the network and the GP's
        hyperparameters; ``"closed_form"``: ``q(v)`` is set to its ELBO optimum for the current features before
        every step (``VariationalGPHead.set_optimal_variational_distribution``). Measured on the noisy-chain test
        (``tests/test_deep_kernel.py``): with the closed form the network fitted the collapsed bound so well
        that unvisited states kept only 1.5x the information gain of visited ones (0.31 vs 0.20), against
        more than 3x with ``"gradient"``, so ``"gradient"`` is the default here
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        learning_rate: float = 1e-2,
        hidden_sizes: Sequence[int] = (32, 32),
        spectral_coefficient: float = 0.95,
        n_power_iterations: int = 1,
        dropout: float = 0.05,
        activation_fn: type[nn.Module] = nn.ELU,
        n_inducing: int = 20,
        kernel: str = "rbf",
        batch_size: int = 256,
        beta: float = 1.0,
        lengthscale_ratio: float = 0.5,
        outputscale: float = 1.0,
        noise: float = 0.1,
        min_noise: float = 1e-6,
        jitter: float = 1e-6,
        state_features: bool = True,
        learn_outputscale: bool = False,
        input_skip: bool = True,
        variational: Literal["closed_form", "gradient"] = "gradient",
    ) -> None:
        super().__init__(observation_space, action_space, learning_rate)
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        check_variational(variational, beta)
        self.variational = variational
        if lengthscale_ratio <= 0:
            raise ValueError(f"lengthscale_ratio must be positive, got {lengthscale_ratio}")
        self.batch_size = batch_size
        self.beta = beta
        self.lengthscale_ratio = lengthscale_ratio
        self.state_features = state_features
        self.input_skip = input_skip
        network_input_dim = self.obs_dim if state_features else self.input_dim
        network: nn.Module = ResidualFeatureExtractor(
            network_input_dim, hidden_sizes, spectral_coefficient, n_power_iterations, dropout, activation_fn
        )
        if input_skip:
            network = InputSkip(network, network_input_dim)
        self.feature_extractor: nn.Module = (
            StateFeaturesWithAction(self.obs_dim, self.action_encoder.dim, network) if state_features else network
        )
        self.head = VariationalGPHead(
            self.feature_extractor.feature_dim,
            self.obs_dim,
            n_inducing=n_inducing,
            kernel=kernel,
            outputscale=outputscale,
            noise=noise,
            min_noise=min_noise,
            jitter=jitter,
        )
        self.head.kernel.raw_outputscale.requires_grad_(learn_outputscale)
        self.head.train_variational_parameters(variational == "gradient")
        self._build_optimizer()  # also switches to eval mode: deterministic predictions until ``fit``

    @th.no_grad()
    def _initialize(self, inputs: th.Tensor) -> None:
        was_training = self.feature_extractor.training
        self.feature_extractor.eval()
        features = self.feature_extractor(inputs)
        self.feature_extractor.train(was_training)
        self.head.initialize_inducing(features)
        self.head.kernel.set_hyperparameters(lengthscale=initial_lengthscale(features, self.lengthscale_ratio))

    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        if not bool(self.head.initialized):
            self._initialize(inputs)
        assert self.optimizer is not None
        closed_form = self.variational == "closed_form"
        return fit_variational_head(
            self.head,
            self.feature_extractor,
            self.optimizer,
            inputs,
            targets,
            n_steps,
            self.batch_size,
            self.beta,
            closed_form,
        )

    def _frozen_contexts(self) -> list[AbstractContextManager]:
        # The spectrally normalised weights are computed once per block as well (torch's parametrisation cache).
        return [self.head.cached_factor(), parametrize.cached()]

    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        mean, variance = self.head(self.feature_extractor(inputs))
        return mean.mT, variance.mT, self.head.noise_variance().expand(inputs.shape[0], self.obs_dim)
