"""Information measures that BAE maximises and the reactive baselines reward.

All functions work on the last dimension as the output (state) dimension and broadcast over the rest.
"""

import math

import torch as th

__all__ = [
    "MIXTURE_INFORMATION_MEASURES",
    "gaussian_information_gain",
    "gaussian_kl_divergence",
    "jensen_renyi_divergence",
    "mixture_information",
    "moment_matched_information",
    "pairwise_distance_information",
]

#: The information measures of a Gaussian mixture's members that ``mixture_information`` computes.
MIXTURE_INFORMATION_MEASURES = (
    "jensen_renyi",
    "jensen_renyi_clipped",
    "pairwise_kl",
    "pairwise_bhattacharyya",
    "moment_matched",
)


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


def pairwise_distance_information(means: th.Tensor, variances: th.Tensor, distance: str = "kl") -> th.Tensor:
    """
    Mutual information between a draw from a uniform Gaussian mixture and the index of its member, estimated
    from pairwise distances between the members (Kolchinsky and Tracey, 2017).

    ``I = -1/M sum_i log(1/M sum_j exp(-D(N_i, N_j)))``. With the Kullback-Leibler divergence as ``D`` the
    estimate is an upper bound on the true mutual information, with the Bhattacharyya distance a lower bound;
    both lie in ``[0, log M]``, vanish for identical members and reach ``log M`` for members far apart. For an
    ensemble this is the expected information gain about the model (which member is right) from observing
    ``s'``, the quantity that the order-2 Jensen-Renyi divergence stands in for. Unlike that divergence it is
    never negative: the Renyi entropy of order 2 is not concave, so the divergence drops below zero where the
    members agree on the mean and differ in their variances. Computed in float64.

    :param means: member means, shape ``(n_members, ..., obs_dim)``
    :param variances: member variances (diagonal covariances), same shape
    :param distance: ``"kl"`` (upper bound) or ``"bhattacharyya"`` (lower bound)
    :return: estimate per transition, shape ``(...)``
    """
    out_dtype = means.dtype
    mu = means.double()
    var = variances.double().clamp_min(1e-30)
    n_members = mu.shape[0]
    # Index [i, j] pairs member i (dim 0) with member j (dim 1): shape (M, M, ..., D), reduced over D.
    var_i, var_j = var.unsqueeze(1), var.unsqueeze(0)
    squared_diff = (mu.unsqueeze(1) - mu.unsqueeze(0)).pow(2)
    if distance == "kl":
        pair_distance = _gaussian_kl_terms(var_i, var_j, squared_diff).sum(dim=-1)
    elif distance == "bhattacharyya":
        mean_var = 0.5 * (var_i + var_j)
        log_ratio = th.log(mean_var) - 0.5 * (th.log(var_i) + th.log(var_j))
        pair_distance = (0.125 * squared_diff / mean_var + 0.5 * log_ratio).sum(dim=-1)
    else:
        raise ValueError(f"distance must be 'kl' or 'bhattacharyya', got {distance!r}")
    log_mean_affinity = th.logsumexp(-pair_distance, dim=1) - math.log(n_members)
    return (-log_mean_affinity.mean(dim=0)).to(out_dtype)


def moment_matched_information(means: th.Tensor, variances: th.Tensor) -> th.Tensor:
    """
    The information gain of the Gaussian that matches the moments of a uniform mixture: ``eq. 3`` with the
    variance of the members' means as the epistemic variance and their mean variance as the aleatoric one
    (law of total variance), ``1/2 sum_d log(1 + Var_i[mu_i,d] / E_i[var_i,d])``.

    It is the formula the Gaussian-process models' gain uses, applied to the ensemble's first two moments: never
    negative, zero for identical means whatever the variances (members that agree on the prediction and differ
    only in their noise estimates carry no information about the mean dynamics), and, unlike the
    pairwise-distance estimates, not bounded by ``log M``, so it keeps ranking transitions where the members are
    far apart (an unvisited region against a wall the ensemble fits badly).

    Computed in the inputs' dtype (no log-sum-exp, so nothing to lose in float32).

    :param means: member means, shape ``(n_members, ..., obs_dim)``
    :param variances: member variances, same shape
    :return: value per transition, shape ``(...)``
    """
    return gaussian_information_gain(means.var(dim=0, unbiased=False), variances.mean(dim=0))


def mixture_information(means: th.Tensor, variances: th.Tensor, measure: str = "jensen_renyi") -> th.Tensor:
    """
    The information measure ``measure`` (one of ``MIXTURE_INFORMATION_MEASURES``) of Gaussian mixture members.

    :param means: member means, shape ``(n_members, ..., obs_dim)``
    :param variances: member variances, same shape
    :param measure: ``"jensen_renyi"`` (MAX, the paper), ``"jensen_renyi_clipped"`` (the divergence where it is
        positive, 0 where it is negative: there the members agree on the mean and differ only in their variances,
        which says nothing about where the next state lies, yet a negative reward would wall the agent off from
        whatever lies behind such transitions, e.g. at the frontier of a noiseless chain), ``"pairwise_kl"`` and
        ``"pairwise_bhattacharyya"`` (``pairwise_distance_information``), or ``"moment_matched"``
        (``moment_matched_information``)
    :return: value per transition, shape ``(...)``
    """
    if measure == "jensen_renyi":
        return jensen_renyi_divergence(means, variances)
    if measure == "jensen_renyi_clipped":
        return jensen_renyi_divergence(means, variances).clamp_min(0.0)
    if measure == "pairwise_kl":
        return pairwise_distance_information(means, variances, "kl")
    if measure == "pairwise_bhattacharyya":
        return pairwise_distance_information(means, variances, "bhattacharyya")
    if measure == "moment_matched":
        return moment_matched_information(means, variances)
    raise ValueError(f"measure must be one of {MIXTURE_INFORMATION_MEASURES}, got {measure!r}")


def gaussian_kl_divergence(mean_q: th.Tensor, var_q: th.Tensor, mean_p: th.Tensor, var_p: th.Tensor) -> th.Tensor:
    """
    ``KL(q || p)`` between factorised Gaussians, summed over every element.

    :param mean_q: mean of q
    :param var_q: variance of q
    :param mean_p: mean of p
    :param var_p: variance of p
    :return: a scalar tensor
    """
    return _gaussian_kl_terms(var_q, var_p, (mean_q - mean_p).pow(2)).sum()


def _gaussian_kl_terms(var_q: th.Tensor, var_p: th.Tensor, squared_mean_diff: th.Tensor) -> th.Tensor:
    """Elementwise ``KL(N(m_q, var_q) || N(m_p, var_p))`` of 1-d Gaussians, from ``(m_q - m_p)^2``."""
    return 0.5 * (th.log(var_p / var_q) + (var_q + squared_mean_diff) / var_p - 1.0)
