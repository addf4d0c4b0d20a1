"""Information measures that BAE maximises and the reactive baselines reward.

All functions work on the last dimension as the output (state) dimension and broadcast over the rest.
"""

import math

import torch as th

__all__ = ["gaussian_information_gain", "gaussian_kl_divergence", "jensen_renyi_divergence"]


def gaussian_information_gain(epistemic_var: th.Tensor, aleatoric_var: th.Tensor) -> th.Tensor:
    """
    Expected information gain of a Gaussian predictive model with independent outputs (eq. 3, appendix B.2).

    With ``V[p(s'|s,a)] = v_e + v_a`` and ``V[p(s'|s,a,theta)] = v_a`` per output dimension,
    ``EIG = 1/2 sum_d log(1 + v_e,d / v_a,d)``: the mutual information between the next state and the model,
    never negative and invariant to a rescaling of each output dimension.

    :param epistemic_var: variance of the latent function, shape ``(..., obs_dim)``
    :param aleatoric_var: observation-noise variance, broadcastable to ``epistemic_var``
    :return: EIG per transition, shape ``(...)``
    """
    ratio = epistemic_var.clamp_min(0.0) / aleatoric_var.clamp_min(th.finfo(aleatoric_var.dtype).tiny)
    return 0.5 * th.log1p(ratio).sum(dim=-1)


def jensen_renyi_divergence(means: th.Tensor, variances: th.Tensor) -> th.Tensor:
    """
    Order-2 Jensen-Renyi divergence between the Gaussian members of an ensemble (Shyam et al., 2019).

    ``JRD = H2(1/M sum_i N_i) - 1/M sum_i H2(N_i)`` with diagonal covariances, where
    ``H2(mixture) = -log(1/M^2 sum_ij N(mu_i; mu_j, S_i + S_j))`` and
    ``H2(N(mu, S)) = D/2 log(4 pi) + 1/2 log det S``. Computed with log-sum-exp in float64.

    :param means: member means, shape ``(n_members, ..., obs_dim)``
    :param variances: member variances, same shape
    :return: divergence per transition, shape ``(...)``
    """
    out_dtype = means.dtype
    mu = means.double()
    var = variances.double().clamp_min(1e-30)
    n_members, dim = mu.shape[0], mu.shape[-1]
    # Pairwise N(mu_i; mu_j, S_i + S_j) in log space: shape (M, M, ..., D) reduced over D.
    pair_var = var.unsqueeze(0) + var.unsqueeze(1)
    diff = mu.unsqueeze(0) - mu.unsqueeze(1)
    log_pair = -0.5 * (diff.pow(2) / pair_var + th.log(2 * math.pi * pair_var)).sum(dim=-1)
    log_mixture_power = th.logsumexp(log_pair.flatten(0, 1), dim=0) - 2 * math.log(n_members)
    mixture_entropy = -log_mixture_power
    member_entropy = 0.5 * dim * math.log(4 * math.pi) + 0.5 * th.log(var).sum(dim=-1)
    return (mixture_entropy - member_entropy.mean(dim=0)).to(out_dtype)


def gaussian_kl_divergence(mean_q: th.Tensor, var_q: th.Tensor, mean_p: th.Tensor, var_p: th.Tensor) -> th.Tensor:
    """
    ``KL(q || p)`` between factorised Gaussians, summed over every element.

    :param mean_q: mean of q
    :param var_q: variance of q
    :param mean_p: mean of p
    :param var_p: variance of p
    :return: a scalar tensor
    """
    return 0.5 * (th.log(var_p / var_q) + (var_q + (mean_q - mean_p).pow(2)) / var_p - 1.0).sum()
