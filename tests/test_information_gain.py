"""Information measures against Monte Carlo estimates, slow references and closed forms."""

import itertools
import math

import numpy as np
import pytest
import torch as th
from scipy import integrate, stats

from sb3_bae.exploration.information_gain import (
    gaussian_information_gain,
    gaussian_kl_divergence,
    jensen_renyi_divergence,
    mixture_information,
    moment_matched_information,
    pairwise_distance_information,
)


def test_gaussian_eig_matches_monte_carlo_mutual_information():
    # EIG = E_{theta, s'}[log p(s'|theta) - log p(s')] with theta ~ N(mu, v_e), s' ~ N(theta, v_a), p(s') = N(mu, v_e + v_a).
    rng = np.random.default_rng(0)
    mu = np.array([0.3, -1.0, 2.0])
    v_e = np.array([0.5, 2.0, 0.01])
    v_a = np.array([0.2, 0.1, 1.0])
    n = 400_000
    theta = mu + np.sqrt(v_e) * rng.standard_normal((n, 3))
    s_next = theta + np.sqrt(v_a) * rng.standard_normal((n, 3))
    log_lik = stats.norm.logpdf(s_next, theta, np.sqrt(v_a)).sum(axis=1)
    log_marginal = stats.norm.logpdf(s_next, mu, np.sqrt(v_e + v_a)).sum(axis=1)
    samples = log_lik - log_marginal
    estimate, standard_error = samples.mean(), samples.std() / math.sqrt(n)
    eig = gaussian_information_gain(th.tensor(v_e), th.tensor(v_a)).item()
    assert abs(eig - estimate) < 5 * standard_error
    assert standard_error < 0.01  # the check above is tight enough to catch a wrong factor


def test_gaussian_eig_closed_form_and_shapes():
    v_e = th.tensor([[1.0, 3.0], [0.0, 0.0]])
    v_a = th.tensor([[1.0, 1.0], [0.5, 2.0]])
    eig = gaussian_information_gain(v_e, v_a)
    assert eig.shape == (2,)
    assert eig[0].item() == pytest.approx(0.5 * (math.log(2.0) + math.log(4.0)), rel=1e-6)
    assert eig[1].item() == 0.0  # no epistemic variance: nothing to learn


def test_gaussian_eig_never_negative_and_scale_invariant():
    generator = th.Generator().manual_seed(0)
    v_e = th.rand(64, 4, generator=generator, dtype=th.float64) * 10.0 ** th.randint(-6, 3, (64, 4), generator=generator)
    v_a = th.rand(64, 4, generator=generator, dtype=th.float64) * 10.0 ** th.randint(-6, 3, (64, 4), generator=generator)
    eig = gaussian_information_gain(v_e, v_a)
    assert bool((eig >= 0).all())
    # Rescaling output dimension d by c_d multiplies both variances by c_d^2 and must not change the EIG.
    scale = th.tensor([1e-3, 0.5, 7.0, 1e3], dtype=th.float64).pow(2)
    th.testing.assert_close(gaussian_information_gain(v_e * scale, v_a * scale), eig)
    # More epistemic variance, more to learn; more noise, less.
    assert bool((gaussian_information_gain(2 * v_e, v_a) > eig).all())
    assert bool((gaussian_information_gain(v_e, 2 * v_a) < eig).all())


def _jrd_reference(means: np.ndarray, variances: np.ndarray) -> float:
    """Order-2 Jensen-Renyi divergence of one transition by explicit double loop over members, float64."""
    n_members, dim = means.shape
    power = 0.0  # integral of the squared mixture density
    for i, j in itertools.product(range(n_members), range(n_members)):
        power += stats.multivariate_normal.pdf(means[i], mean=means[j], cov=np.diag(variances[i] + variances[j]))
    mixture_entropy = -math.log(power / n_members**2)
    member_entropies = [0.5 * dim * math.log(4 * math.pi) + 0.5 * np.log(variances[i]).sum() for i in range(n_members)]
    return mixture_entropy - float(np.mean(member_entropies))


def test_jensen_renyi_matches_double_loop_reference():
    rng = np.random.default_rng(1)
    n_members, batch, dim = 5, 7, 3
    means = rng.normal(size=(n_members, batch, dim))
    variances = rng.uniform(0.05, 2.0, size=(n_members, batch, dim))
    jrd = jensen_renyi_divergence(th.tensor(means), th.tensor(variances))
    assert jrd.shape == (batch,)
    expected = [_jrd_reference(means[:, b], variances[:, b]) for b in range(batch)]
    np.testing.assert_allclose(jrd.numpy(), expected, rtol=1e-9, atol=1e-12)


def test_jensen_renyi_single_member_entropy_matches_numerical_integration():
    # With one member the mixture is that member, so H2(mixture) must equal the member's closed-form H2.
    mean, var = 0.4, 0.3
    power, _ = integrate.quad(lambda x: stats.norm.pdf(x, mean, math.sqrt(var)) ** 2, -20, 20)
    h2 = -math.log(power)
    assert h2 == pytest.approx(0.5 * math.log(4 * math.pi) + 0.5 * math.log(var), rel=1e-8)
    jrd = jensen_renyi_divergence(th.tensor([[[mean]]]), th.tensor([[[var]]]))
    assert abs(jrd.item()) < 1e-12


def test_jensen_renyi_zero_for_identical_members_positive_otherwise():
    mean = th.tensor([[0.5, -1.0], [2.0, 0.0]])
    var = th.tensor([[0.1, 0.2], [1.0, 3.0]])
    identical = jensen_renyi_divergence(mean.expand(6, 2, 2), var.expand(6, 2, 2))
    th.testing.assert_close(identical, th.zeros(2), atol=1e-6, rtol=0)
    spread = th.linspace(-1, 1, 6).view(6, 1, 1)
    jrd = jensen_renyi_divergence(mean + spread, var.expand(6, 2, 2))
    assert bool((jrd > 0.1).all())
    # Further apart members disagree more.
    assert bool((jensen_renyi_divergence(mean + 3 * spread, var.expand(6, 2, 2)) > jrd).all())


def test_jensen_renyi_invariant_to_affine_change_of_units():
    rng = np.random.default_rng(2)
    means = th.tensor(rng.normal(size=(4, 5, 2)))
    variances = th.tensor(rng.uniform(0.1, 1.0, size=(4, 5, 2)))
    scale, shift = th.tensor([100.0, 0.01], dtype=th.float64), th.tensor([3.0, -7.0], dtype=th.float64)
    th.testing.assert_close(
        jensen_renyi_divergence(means * scale + shift, variances * scale.pow(2)), jensen_renyi_divergence(means, variances)
    )


def test_jensen_renyi_stable_for_far_apart_members_in_float32():
    # Pairwise densities underflow in a naive float32 sum; the log-sum-exp in float64 must keep it finite.
    means = th.tensor([[[0.0]], [[1e3]]], dtype=th.float32)
    variances = th.full((2, 1, 1), 1e-4, dtype=th.float32)
    jrd = jensen_renyi_divergence(means, variances)
    assert jrd.dtype == th.float32
    # Two well separated members: the mixture's H2 is log 2 above each member's.
    assert jrd.item() == pytest.approx(math.log(2.0), rel=1e-5)


def test_gaussian_kl_matches_numerical_integration():
    mean_q, var_q, mean_p, var_p = 0.3, 0.5, -0.4, 1.7

    def integrand(x: float) -> float:
        log_q = stats.norm.logpdf(x, mean_q, math.sqrt(var_q))
        return math.exp(log_q) * (log_q - stats.norm.logpdf(x, mean_p, math.sqrt(var_p)))

    expected, _ = integrate.quad(integrand, -30, 30)
    kl = gaussian_kl_divergence(*(th.tensor(v, dtype=th.float64) for v in (mean_q, var_q, mean_p, var_p)))
    assert kl.item() == pytest.approx(expected, rel=1e-8)


def test_gaussian_kl_sums_elements_and_matches_torch_distributions():
    generator = th.Generator().manual_seed(3)
    mean_q, mean_p = (
        th.randn(4, 3, generator=generator, dtype=th.float64),
        th.randn(4, 3, generator=generator, dtype=th.float64),
    )
    var_q = th.rand(4, 3, generator=generator, dtype=th.float64) + 0.1
    var_p = th.rand(4, 3, generator=generator, dtype=th.float64) + 0.1
    kl = gaussian_kl_divergence(mean_q, var_q, mean_p, var_p)
    assert kl.shape == ()
    q = th.distributions.Normal(mean_q, var_q.sqrt())
    p = th.distributions.Normal(mean_p, var_p.sqrt())
    th.testing.assert_close(kl, th.distributions.kl_divergence(q, p).sum())
    assert gaussian_kl_divergence(mean_q, var_q, mean_q, var_q).item() == pytest.approx(0.0, abs=1e-12)
    # Not symmetric in general.
    assert abs(kl.item() - gaussian_kl_divergence(mean_p, var_p, mean_q, var_q).item()) > 1e-3


def _mixture_member_information(means: np.ndarray, variances: np.ndarray) -> float:
    """I(x; member) of a uniform 1-d Gaussian mixture by numerical integration: H(mixture) - mean H(member)."""
    scales = np.sqrt(variances)

    def mixture_density(x: float) -> float:
        return float(np.mean(stats.norm.pdf(x, means, scales)))

    def integrand(x: float) -> float:
        density = mixture_density(x)
        return -density * math.log(density) if density > 0 else 0.0

    low, high = float(np.min(means - 12 * scales)), float(np.max(means + 12 * scales))
    mixture_entropy, _ = integrate.quad(integrand, low, high, limit=400, points=list(means))
    return mixture_entropy - float(np.mean(0.5 * np.log(2 * math.pi * math.e * variances)))


@pytest.mark.parametrize(
    ("means", "variances"),
    [
        ([0.0, 0.5, -0.3], [1.0, 0.4, 2.0]),
        ([0.0, 0.0, 0.0, 0.0], [0.05, 0.5, 1.0, 3.0]),  # equal means, different variances
        ([0.0, 4.0], [0.1, 0.1]),  # far apart
        ([0.2, 0.1, 0.0, -0.1, -0.2], [0.3, 0.3, 0.3, 0.3, 0.3]),
    ],
)
def test_pairwise_estimates_bracket_the_mutual_information(means, variances):
    # Kolchinsky and Tracey (2017): the Bhattacharyya estimate is a lower bound, the KL estimate an upper bound.
    means, variances = np.array(means), np.array(variances)
    exact = _mixture_member_information(means, variances)
    args = th.tensor(means).view(-1, 1, 1), th.tensor(variances).view(-1, 1, 1)
    lower = pairwise_distance_information(*args, "bhattacharyya").item()
    upper = pairwise_distance_information(*args, "kl").item()
    assert lower - 1e-9 <= exact <= upper + 1e-9
    assert lower >= 0.0 and upper <= math.log(len(means)) + 1e-12


def test_pairwise_kl_closed_form_for_two_members():
    # M = 2: I = -1/2 [log((1 + e^-KL12) / 2) + log((1 + e^-KL21) / 2)] with the 1-d Gaussian KL.
    m1, v1, m2, v2 = 0.3, 0.5, -0.4, 1.7
    kl12 = 0.5 * (math.log(v2 / v1) + (v1 + (m1 - m2) ** 2) / v2 - 1)
    kl21 = 0.5 * (math.log(v1 / v2) + (v2 + (m1 - m2) ** 2) / v1 - 1)
    expected = -0.5 * (math.log((1 + math.exp(-kl12)) / 2) + math.log((1 + math.exp(-kl21)) / 2))
    means = th.tensor([[[m1]], [[m2]]], dtype=th.float64)
    got = pairwise_distance_information(means, th.tensor([[[v1]], [[v2]]], dtype=th.float64), "kl")
    assert got.item() == pytest.approx(expected, rel=1e-12)


def test_pairwise_information_never_negative_where_jensen_renyi_is():
    # Members that agree on the mean and differ in the variance: the order-2 divergence goes below zero (the
    # order-2 Renyi entropy is not concave), the mutual information and both of its pairwise estimates do not.
    means = th.zeros(10, 1, 2, dtype=th.float64)
    variances = th.logspace(-3, 1, 10, dtype=th.float64).view(10, 1, 1).expand(10, 1, 2)
    assert jensen_renyi_divergence(means, variances).item() < 0
    for measure in ("pairwise_kl", "pairwise_bhattacharyya"):
        value = mixture_information(means, variances, measure)
        assert 0 < value.item() <= math.log(10)
    generator = th.Generator().manual_seed(3)
    random_means = th.randn(10, 64, 3, generator=generator, dtype=th.float64)
    random_variances = 10.0 ** (3 * th.rand(10, 64, 3, generator=generator, dtype=th.float64) - 2)
    for distance in ("kl", "bhattacharyya"):
        value = pairwise_distance_information(random_means, random_variances, distance)
        assert value.shape == (64,) and bool((value >= 0).all()) and bool((value <= math.log(10) + 1e-12).all())


def test_clipped_jensen_renyi_is_the_divergence_where_positive_and_zero_elsewhere():
    # The same members as above, where the divergence is negative, and far-apart members, where it is positive.
    agree = (th.zeros(10, 1, 2, dtype=th.float64), th.logspace(-3, 1, 10, dtype=th.float64).view(10, 1, 1).expand(10, 1, 2))
    apart = (10.0 * th.arange(10.0, dtype=th.float64).view(10, 1, 1).expand(10, 1, 2), th.ones(10, 1, 2, dtype=th.float64))
    means, variances = (th.cat(pair, dim=1) for pair in zip(agree, apart))
    divergence = jensen_renyi_divergence(means, variances)
    assert divergence[0] < 0 < divergence[1]
    clipped = mixture_information(means, variances, "jensen_renyi_clipped")
    assert clipped[0].item() == 0.0 and clipped[1].item() == divergence[1].item()


def test_pairwise_information_zero_for_identical_members_log_m_far_apart():
    var = th.tensor([[0.1, 0.2], [1.0, 3.0]])
    mean = th.tensor([[0.5, -1.0], [2.0, 0.0]])
    for measure in ("pairwise_kl", "pairwise_bhattacharyya"):
        identical = mixture_information(mean.expand(6, 2, 2), var.expand(6, 2, 2), measure)
        th.testing.assert_close(identical, th.zeros(2), atol=1e-6, rtol=0)
        far = mixture_information(mean + 1e3 * th.arange(6.0).view(6, 1, 1), var.expand(6, 2, 2), measure)
        th.testing.assert_close(far, th.full((2,), math.log(6)), atol=1e-5, rtol=0)


def test_moment_matched_information_closed_form_and_properties():
    # Two members, one output: Var of the means = ((m1 - m2) / 2)^2, mean variance = (v1 + v2) / 2.
    m1, m2, v1, v2 = 0.3, 1.1, 0.2, 0.6
    means = th.tensor([[[m1]], [[m2]]], dtype=th.float64)
    variances = th.tensor([[[v1]], [[v2]]], dtype=th.float64)
    expected = 0.5 * math.log(1 + ((m1 - m2) / 2) ** 2 / ((v1 + v2) / 2))
    assert moment_matched_information(means, variances).item() == pytest.approx(expected, rel=1e-12)
    assert mixture_information(means, variances, "moment_matched").item() == pytest.approx(expected, rel=1e-12)
    # Members that agree on the mean carry no information, whatever their variances (where the order-2
    # divergence goes negative).
    agree = moment_matched_information(th.zeros(10, 1, 2), th.logspace(-3, 1, 10).view(10, 1, 1).expand(10, 1, 2))
    assert agree.item() == 0.0
    # Not bounded by log M: far-apart members keep ranking transitions.
    spread = th.arange(6.0).view(6, 1, 1)
    near, far = (moment_matched_information(scale * spread, th.ones(6, 1, 1)) for scale in (1e2, 1e3))
    assert far.item() > near.item() > math.log(6)
    # Invariant to a rescaling of each output dimension, like eq. 3.
    generator = th.Generator().manual_seed(4)
    random_means = th.randn(5, 8, 3, generator=generator, dtype=th.float64)
    random_variances = th.rand(5, 8, 3, generator=generator, dtype=th.float64) + 0.1
    scale = th.tensor([0.1, 2.0, 30.0], dtype=th.float64)
    th.testing.assert_close(
        moment_matched_information(random_means * scale, random_variances * scale**2),
        moment_matched_information(random_means, random_variances),
    )
    assert bool((moment_matched_information(random_means, random_variances) >= 0).all())


def test_mixture_information_rejects_unknown_measures():
    with pytest.raises(ValueError, match="measure must be one of"):
        mixture_information(th.zeros(2, 1, 1), th.ones(2, 1, 1), "renyi")
    with pytest.raises(ValueError, match="distance must be"):
        pairwise_distance_information(th.zeros(2, 1, 1), th.ones(2, 1, 1), "hellinger")
