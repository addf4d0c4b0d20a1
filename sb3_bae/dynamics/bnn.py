"""Bayes-by-backprop neural network dynamics (Blundell et al., 2015), the model behind VIME (Houthooft et al., 2016)."""

import itertools
import math

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_bae.dynamics.base import DynamicsModel
from sb3_bae.dynamics.data import check_finite
from sb3_bae.exploration.information_gain import gaussian_kl_divergence

__all__ = ["BNNDynamics"]

# Per layer: (weight mean, weight std, bias mean, bias std); weights (..., in, out), biases (..., 1, out).
_Layer = tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]


def _inverse_softplus(x: float) -> float:
    return x + math.log(-math.expm1(-x))


class BNNDynamics(DynamicsModel):
    """
    A Bayesian MLP with a factorised Gaussian posterior ``q(theta) = N(mu, softplus(rho)^2)`` over every weight
    and bias, a Gaussian prior ``N(0, prior_std^2)``, trained by Bayes-by-backprop on the ELBO
    ``E_q[-log p(targets | inputs, theta)] / N + KL(q || prior) / N`` per data point, with the local
    reparametrisation trick (Kingma et al., 2015). The observation noise is homoscedastic per output dimension,
    learned (point estimate) or fixed.

    ``predict`` gives the epistemic variance as the variance of the network output over ``n_samples`` weight
    draws and the aleatoric variance as the noise variance. ``transition_information_gain`` is VIME's
    information gain ``KL(q_new || q_old)`` of a real transition.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate for ``fit``
    :param hidden_sizes: hidden units
    :param batch_size: minibatch size per gradient step
    :param prior_std: standard deviation of the Gaussian prior on every weight and bias
    :param init_std: initial posterior standard deviation of every weight and bias
    :param noise_std: observation-noise standard deviation in normalised units; None learns it
    :param kl_weight: weight of the KL term in the ELBO (1 is the true ELBO)
    :param n_samples: weight draws per input in ``predict`` (and per transition in the information gain)
    :param update_step_size: step size lambda of VIME's second-order update on one transition
    :param activation: hidden activation (module class)
    """

    noise_std_buffer: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        learning_rate: float = 1e-2,
        hidden_sizes: tuple[int, ...] = (32, 32),
        batch_size: int = 64,
        prior_std: float = 1.0,
        init_std: float = 1e-2,
        noise_std: float | None = None,
        kl_weight: float = 1.0,
        n_samples: int = 16,
        update_step_size: float = 1e-2,
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__(observation_space, action_space, learning_rate=learning_rate)
        for name, value in (("prior_std", prior_std), ("init_std", init_std), ("update_step_size", update_step_size)):
            if value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if noise_std is not None and noise_std <= 0:
            raise ValueError(f"noise_std must be positive or None, got {noise_std}")
        if n_samples < 2:
            raise ValueError(f"n_samples must be at least 2 (a variance needs two draws), got {n_samples}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.hidden_sizes = tuple(hidden_sizes)
        self.batch_size = batch_size
        self.prior_std = prior_std
        self.kl_weight = kl_weight
        self.n_samples = n_samples
        self.update_step_size = update_step_size
        self.activation = activation()

        sizes = [self.input_dim, *self.hidden_sizes, self.obs_dim]
        rho = _inverse_softplus(init_std)
        self.weight_mu, self.weight_rho = nn.ParameterList(), nn.ParameterList()
        self.bias_mu, self.bias_rho = nn.ParameterList(), nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            self.weight_mu.append(nn.Parameter(th.empty(fan_in, fan_out).uniform_(-bound, bound)))
            self.weight_rho.append(nn.Parameter(th.full((fan_in, fan_out), rho)))
            self.bias_mu.append(nn.Parameter(th.empty(1, fan_out).uniform_(-bound, bound)))
            self.bias_rho.append(nn.Parameter(th.full((1, fan_out), rho)))
        self.learn_noise = noise_std is None
        if self.learn_noise:
            self.noise_rho = nn.Parameter(th.full((self.obs_dim,), _inverse_softplus(0.5)))
        else:
            self.register_buffer("noise_std_buffer", th.full((self.obs_dim,), float(noise_std)))
        self._build_optimizer()

    @property
    def noise_std(self) -> th.Tensor:
        """Observation-noise standard deviation per output dimension, normalised units, ``(obs_dim,)``."""
        return nn.functional.softplus(self.noise_rho) + 1e-4 if self.learn_noise else self.noise_std_buffer

    def _posterior_mu_rho(self) -> list[th.Tensor]:
        """The variational parameters in a fixed order: all means, then all rhos."""
        return [*self.weight_mu, *self.bias_mu, *self.weight_rho, *self.bias_rho]

    @staticmethod
    def _layers(mus: list[th.Tensor], stds: list[th.Tensor]) -> list[_Layer]:
        n_layers = len(mus) // 2
        return [(mus[i], stds[i], mus[n_layers + i], stds[n_layers + i]) for i in range(n_layers)]

    def _sample_output(self, layers: list[_Layer], x: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """
        One network output per row of ``x`` under an independent weight draw, by local reparametrisation: the
        pre-activation of a row is exactly Gaussian given the previous layer, with mean ``x mu_W + mu_b`` and
        variance ``x^2 sigma_W^2 + sigma_b^2``.

        :param layers: per layer ``(weight mean, weight std, bias mean, bias std)``, weights ``(..., in, out)``
        :param x: inputs ``(..., rows, in)``, leading dimensions matching the weights'
        :param generator: torch generator for the weight noise
        :return: ``(..., rows, obs_dim)``
        """
        for i, (w_mu, w_std, b_mu, b_std) in enumerate(layers):
            mean = x @ w_mu + b_mu
            var = x.pow(2) @ w_std.pow(2) + b_std.pow(2)
            noise = th.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            x = mean + var.sqrt() * noise
            if i < len(layers) - 1:
                x = self.activation(x)
        return x

    def _posterior(self) -> tuple[list[th.Tensor], list[th.Tensor]]:
        """Means and standard deviations of ``q``, in the order of ``_posterior_mu_rho``."""
        mus, rhos = self._split(self._posterior_mu_rho())
        return mus, [nn.functional.softplus(rho) for rho in rhos]

    def _kl_to_prior(self, mus: list[th.Tensor], stds: list[th.Tensor]) -> th.Tensor:
        prior_var = th.tensor(self.prior_std**2, dtype=self.dtype, device=self.device)
        total = th.zeros((), dtype=self.dtype, device=self.device)
        for mu, std in zip(mus, stds):
            total = total + gaussian_kl_divergence(mu, std.pow(2), th.zeros_like(mu), prior_var.expand_as(mu))
        return total

    @staticmethod
    def _split(params: list[th.Tensor]) -> tuple[list[th.Tensor], list[th.Tensor]]:
        half = len(params) // 2
        return params[:half], params[half:]

    def _negative_log_likelihood(self, outputs: th.Tensor, targets: th.Tensor) -> th.Tensor:
        """Gaussian NLL per row, summed over output dimensions, ``outputs.shape[:-1]``."""
        noise_var = self.noise_std.pow(2)
        return 0.5 * ((targets - outputs).pow(2) / noise_var + th.log(2 * math.pi * noise_var)).sum(dim=-1)

    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        assert self.optimizer is not None
        n = inputs.shape[0]
        batch_size = min(self.batch_size, n)
        order = th.randperm(n, device=self.device)
        position = 0
        total = 0.0
        for _ in range(n_steps):
            if position + batch_size > n:
                order, position = th.randperm(n, device=self.device), 0
            index = order[position : position + batch_size]
            position += batch_size
            mus, stds = self._posterior()
            outputs = self._sample_output(self._layers(mus, stds), inputs[index])
            # The ELBO per data point: the KL is spread over all N transitions (Blundell et al., 2015, eq. 8).
            nll = self._negative_log_likelihood(outputs, targets[index]).mean()
            loss = nll + self.kl_weight * self._kl_to_prior(mus, stds) / n
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            total += float(loss.detach())
        return total / max(n_steps, 1)

    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        outputs = self._sample_output(self._layers(*self._posterior()), inputs.expand(self.n_samples, *inputs.shape))
        aleatoric = self.noise_std.pow(2).expand(inputs.shape[0], self.obs_dim)
        return outputs.mean(dim=0), outputs.var(dim=0), aleatoric

    @th.no_grad()
    def transition_information_gain(
        self,
        obs: th.Tensor,
        actions: th.Tensor,
        next_obs: th.Tensor,
        n_updates: int = 1,
        generator: th.Generator | None = None,
    ) -> th.Tensor:
        """
        VIME's information gain of each real transition: ``KL(q_new || q_old)``, where ``q_new`` is the
        posterior after ``n_updates`` updates on that transition alone (Houthooft et al., 2016, eqs. 12-17).

        Each update minimises ``E_q[-log p(s'|s,a,theta)] + KL(q || q_old)`` with VIME's second-order step
        ``Delta = -lambda H^-1 grad``, ``H`` the diagonal Hessian of ``KL(q || q_old)`` at ``q_old``:
        ``1 / sigma^2`` for ``mu`` and ``2 sigmoid(rho)^2 / sigma^2`` for ``rho``. All transitions are updated
        at once on per-transition copies of the variational parameters, so the model's parameters and its
        optimiser state are left exactly as they were (the real fit happens in ``fit``).

        :param obs: ``(batch, obs_dim)``
        :param actions: ``(batch,)`` / ``(batch, 1)`` for Discrete, ``(batch, act_dim)`` for Box
        :param next_obs: ``(batch, obs_dim)``
        :param n_updates: number of update steps per transition
        :param generator: torch generator for the weight draws of the expected log-likelihood
        :return: information gain per transition, ``(batch,)``
        """
        if n_updates < 1:
            raise ValueError(f"n_updates must be at least 1, got {n_updates}")
        obs = th.as_tensor(obs, device=self.device).reshape(-1, self.obs_dim).to(self.dtype)
        next_obs = th.as_tensor(next_obs, device=self.device).reshape(-1, self.obs_dim).to(self.dtype)
        check_finite("next observations", next_obs)
        inputs = self.encode(obs, actions)
        targets = self.target_normalizer(next_obs - obs)
        batch = inputs.shape[0]
        # One copy of the posterior per transition, (batch, *shape); S weight draws per transition as rows.
        x = inputs.unsqueeze(1).expand(batch, self.n_samples, self.input_dim)
        y = targets.unsqueeze(1)
        old = [p.detach().unsqueeze(0).expand(batch, *p.shape) for p in self._posterior_mu_rho()]
        old_mus, old_rhos = self._split(old)
        old_vars = [nn.functional.softplus(rho).pow(2) for rho in old_rhos]
        inverse_hessian = old_vars + [var / (2 * th.sigmoid(rho).pow(2)) for var, rho in zip(old_vars, old_rhos)]
        params = [p.clone() for p in old]
        for _ in range(n_updates):
            with th.enable_grad():
                params = [p.requires_grad_() for p in params]
                mus, rhos = self._split(params)
                stds = [nn.functional.softplus(rho) for rho in rhos]
                outputs = self._sample_output(self._layers(mus, stds), x, generator)
                nll = self._negative_log_likelihood(outputs, y).mean(dim=1).sum()
                kl = sum(
                    gaussian_kl_divergence(mu, std.pow(2), mu_old, var_old)
                    for mu, std, mu_old, var_old in zip(mus, stds, old_mus, old_vars)
                )
                # Rows are independent copies, so the gradient of the sum is every transition's own gradient.
                grads = th.autograd.grad(nll + kl, params)
            params = [p.detach() - self.update_step_size * h * g for p, h, g in zip(params, inverse_hessian, grads)]
        new_mus, new_rhos = self._split(params)
        # In float64: the KL of a small update is a sum of many tiny terms that cancel in float32.
        gain = th.zeros(batch, dtype=th.float64, device=self.device)
        kl_per_row = th.vmap(gaussian_kl_divergence)
        for mu, rho, mu_old, rho_old in zip(new_mus, new_rhos, old_mus, old_rhos):
            var, var_old = (nn.functional.softplus(r.double()).pow(2) for r in (rho, rho_old))
            gain = gain + kl_per_row(mu.double(), var, mu_old.double(), var_old)
        # A KL is never negative; clamp what float64 rounding may leave below zero.
        return gain.clamp_min(0.0).to(self.dtype)
