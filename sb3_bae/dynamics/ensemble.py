"""Deep ensemble of probabilistic MLPs (Lakshminarayanan et al., 2017), as used by MAX and BAE DeepEns."""

import itertools
import math
import numbers
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_bae.dynamics.base import DynamicsModel
from sb3_bae.dynamics.exact_gp import log_marginal_likelihood, noisy_cholesky
from sb3_bae.dynamics.kernels import RBFKernel, inverse_softplus
from sb3_bae.exploration.information_gain import MIXTURE_INFORMATION_MEASURES, mixture_information

__all__ = [
    "EVIDENCE_LEARNING_RATE",
    "EVIDENCE_MIN_NOISE",
    "EVIDENCE_POINTS",
    "EVIDENCE_STEPS",
    "INPUT_NOISE_BANDWIDTH",
    "INPUT_NOISE_DIRECTIONS",
    "INPUT_NOISE_REFERENCES",
    "INPUT_NOISE_UNITS",
    "MEAN_HEADS",
    "MEAN_HEAD_ROWS",
    "PRIOR_FOURIER_FEATURES",
    "PRIOR_FUNCTIONS",
    "RESIDUAL_NEIGHBOURS",
    "VARIANCE_FLOORS",
    "EnsembleDynamics",
]

INPUT_NOISE_UNITS = ("input_std", "median_step")
INPUT_NOISE_DIRECTIONS = ("all", "unspanned")
# ``input_noise_directions="unspanned"`` reads the data's spread around each transition from at most
# INPUT_NOISE_REFERENCES transitions (drawn afresh at every fit, so that the cost grows only linearly with the data),
# weighted by a Gaussian window INPUT_NOISE_BANDWIDTH noise standard deviations wide.
INPUT_NOISE_REFERENCES = 512
INPUT_NOISE_BANDWIDTH = 2.0
MEAN_HEADS = ("gradient", "least_squares")
# ``mean_head="least_squares"`` solves on at most MEAN_HEAD_ROWS transitions, drawn afresh at every fit, so that a
# solve costs the same in long runs (its cost grows with the rows: 0.18 s a fit at 4000 maze transitions).
MEAN_HEAD_ROWS = 512

VARIANCE_FLOORS = ("learned", "residual", "median_residual", "local_residual")
# Training inputs whose error floors a prediction under ``variance_floor="local_residual"``: a few, so that one
# badly fitted transition does not set the floor around it alone.
RESIDUAL_NEIGHBOURS = 5

PRIOR_FUNCTIONS = ("mlp", "fourier")
# Random features per member of the "fourier" prior. The prior's covariance is the kernel's for any number of
# them; more make each draw closer to a Gaussian process sample, fewer cost less per imagined step.
PRIOR_FOURIER_FEATURES = 128
# ``prior_lengthscale="evidence"``: the prior's GP hyperparameters maximise the exact marginal likelihood of a
# random subset of the data (at most EVIDENCE_POINTS transitions, so a step costs the same in long runs), with
# EVIDENCE_STEPS Adam steps per fit from where the last fit left them. The optimiser starts afresh at every fit,
# so the hyperparameters in the state dict are the whole state of the prior.
EVIDENCE_POINTS = 256
EVIDENCE_STEPS = 10
EVIDENCE_LEARNING_RATE = 0.05
# Least noise variance of the evidence GP (normalised targets): noiseless data would drive it to zero.
EVIDENCE_MIN_NOISE = 1e-4


def _additive_feature_counts(n_features: int, interaction: float) -> tuple[int, int, int]:
    """How many of ``n_features`` random features the state's, the action's and the joint term of the prior get."""
    n_joint = round(n_features * interaction)
    n_state = (n_features - n_joint + 1) // 2
    return n_state, n_features - n_joint - n_state, n_joint


def _is_real(value: object) -> bool:
    """Whether ``value`` is a real number, booleans excluded."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_positive_finite(value: object) -> bool:
    """Whether ``value`` is a real number in (0, inf), booleans excluded."""
    return _is_real(value) and 0 < value < math.inf


class EnsembleDynamics(DynamicsModel):
    """
    An ensemble of ``n_members`` probabilistic MLPs, each predicting a Gaussian over the normalised state
    difference, evaluated as one batched computation (weights stacked as ``(n_members, in, out)``).

    Each member is trained on the Gaussian negative log-likelihood with its own shuffled (optionally
    bootstrapped) minibatches. The log-variance is squashed between a learned soft minimum and maximum, as in
    PETS (Chua et al., 2018) and MAX (Shyam et al., 2019), so that it can neither collapse on the data nor
    explode off it. The posterior predictive is the uniform mixture of the members; its information gain is
    the order-2 Jensen-Renyi divergence between them (paper section 5, BAE DeepEns) or, with
    ``information_measure="pairwise_kl"`` (or ``"pairwise_bhattacharyya"``), the pairwise-distance estimate of the
    mutual information between ``s'`` and the member, which unlike the divergence is never negative
    (``pairwise_distance_information``), or with ``"moment_matched"`` eq. 3 on the mixture's mean and variance.

    :param observation_space: flat Box observation space
    :param action_space: Discrete or Box action space
    :param learning_rate: Adam learning rate for ``fit``
    :param n_members: number of ensemble members M (paper: 10)
    :param hidden_sizes: hidden units of each member (paper: ``(32, 32)``)
    :param batch_size: minibatch size per member and gradient step
    :param weight_decay: coefficient of the L2 penalty on the weights (not the biases)
    :param bootstrap: if True, each member trains on its own bootstrap resample of the data (redrawn at every
        ``fit``); otherwise every member sees all the data in its own shuffled order
    :param min_log_var: initial soft lower bound on the log-variance (normalised units)
    :param max_log_var: initial soft upper bound on the log-variance (normalised units)
    :param log_var_bound_coef: weight of the penalty that keeps the learned bounds tight
    :param learn_min_log_var: whether the soft lower bound on the log-variance is learned (PETS) or stays at
        ``min_log_var``. The learned bound is one number per output, shared by every input, so the penalty pushes it
        up and the NLL of every transition pulls on it: a few transitions that no member fits, such as a collision
        with a wall, pull it up for all inputs, and then no member can predict a small variance anywhere (on the
        U-maze the bound of the x-velocity's log-variance rose from -10 to -0.98 within 1000 steps, a noise standard
        deviation above the median velocity change; ``docs/results/ensemble_variance/README.md``). With a fixed
        bound the members' own variance heads carry the variance, high where they misfit and low elsewhere
    :param activation: hidden activation (module class); SiLU (swish) as in PETS and MAX
    :param information_measure: how the members' disagreement becomes an information gain, one of
        ``MIXTURE_INFORMATION_MEASURES`` (``sb3_bae.exploration.information_gain.mixture_information``):
        ``"jensen_renyi"`` (MAX, the paper), ``"jensen_renyi_clipped"`` (no negative gain), ``"pairwise_kl"``,
        ``"pairwise_bhattacharyya"`` or
        ``"moment_matched"``, the Gaussian gain of eq. 3 on the mixture's moments, as the GP models compute it
    :param member_sampling: which member draws an imagined next state: ``"step"``, a uniformly chosen member at
        every step (the mixture, step by step); ``"trajectory"``, one member per imagined trajectory (row) for a
        whole ``frozen()`` block, as PETS' TS-inf, so that each trajectory follows one consistent model;
        ``"mean"``, no member: the members' mean prediction (with the members' mean noise variance when drawing
        aleatoric noise), so that an imagined trajectory follows what the ensemble agrees on rather than one
        member's guess where they disagree: on noiseless dynamics, per-step member draws add up to a random
        walk away from the states that can occur (e.g. off the curve that every observation lies on), where the
        members disagree most and the imagined gain is the planner's own invention
    :param variance_floor: the least variance a prediction may carry: ``"learned"``, the learned soft minimum
        only; ``"residual"``, also the members' mean squared error on the training data (per output, set at
        every ``fit``), so that on noiseless dynamics the members' residual fitting error, which more data would
        not remove, is not read as disagreement (training is unchanged; only predictions are floored);
        ``"median_residual"``, also the members' squared error (their mean) of the median training transition (per
        output, set at every ``fit``), so that a few transitions that no member fits, such as a wall's, do not raise
        the floor of every prediction, and with it the noise of every imagined draw (on Unichain100-v0 seed 10 at
        step 150 the mean error's floor was 0.043 in ``y`` as a standard deviation, the median transition's 0.019;
        ``docs/results/chain_screens/README.md``, session 35);
        ``"local_residual"``, also the members' mean squared error on the ``RESIDUAL_NEIGHBOURS`` training inputs
        nearest to the predicted one where that is higher (normalised units, set at every ``fit``; not saved, so
        a loaded model has only the data's mean until it is fitted), so that a region the members fit worse than
        the rest (e.g. a rarely taken action) is floored by its own error. The data's mean stays the least floor:
        where the members fit a noiseless region almost exactly, its own error would let a tiny disagreement
        count for a large gain
    :param prediction_min_log_var: a fixed floor on every member's predicted log-variance (normalised units),
        applied to predictions only, on top of ``variance_floor``; ``None``: none. On noiseless dynamics the
        members' learned variances shrink towards ``min_log_var`` and below, and every divergence between them
        grows with the squared difference of their means over those variances, so that members which agree to a
        hundredth of a standard deviation still read as disagreeing (measured on Unichain100-v0, session 27); a
        floor that the fit cannot move sets how small a difference counts. Screened with the pairwise-KL estimate
        at -4 (docs/results/chain_screens/README.md): worse on Unichain100-v0 (1/8 against 4/8), since it mutes
        the disagreement beyond the frontier as well
    :param mean_head: how each member's last layer's mean outputs are fitted: ``"gradient"``, by the Adam steps
        with the rest of the member (the paper's ensemble); ``"least_squares"``, also solved after the steps of every
        ``fit``: the mean weights that minimise the member's Gaussian NLL averaged over the data (at most
        ``MEAN_HEAD_ROWS`` transitions drawn at random; its own bootstrap resample with ``bootstrap``), given its
        hidden layers, variance outputs and prior, plus a Gaussian penalty of weight ``mean_head_penalty`` towards the
        weights the steps left: a weighted ridge regression. The variance outputs and the hidden layers stay the
        steps' alone. A few dozen Adam steps per fit leave the members' means far from noiseless data (on
        Unichain100-v0 a median error of 0.004-0.021 in ``y`` per action against the GP's 0.0005, and imagined draws
        whose noise, floored by that error, is as large as a move along the chain; session 35); the solve fits what
        the features can represent as closely as the member's predicted noise asks, while off the data each member
        keeps its own features, prior and undetermined weights, and so its disagreement
    :param mean_head_penalty: the weight of ``mean_head="least_squares"``'s penalty ``|W - W_0|^2 / 2`` against the
        NLL averaged over the data: small lets the solve follow noisy data closely (on the noisy Unichain-v0 a
        penalty of ``1 / n`` solved 11/20 seeds, 1.0 19/20; docs/results/chain_screens/README.md, session 36)
    :param prior_scale: weight of each member's randomised prior function (Osband et al., 2018): a fixed MLP of the
        members' shape (or a GP draw, see ``prior_function``), drawn at construction and never trained, whose output
        times ``prior_scale`` is added to the member's mean (both in the normalised units of the model's inputs and
        targets, which every ``fit`` resets from the data). The trained part learns the data minus its prior, so on
        the data the members agree as before, while away from it they differ as random networks do: trained networks
        that share an architecture and data tend to extrapolate alike, and then nothing beyond the data looks worth
        learning. 0: no prior (the paper's ensemble); not saved in the state dict, so a model loaded from one must
        be built with the same scale
    :param prior_function: the kind of randomised prior function: ``"mlp"``, a random network of the members' shape
        (Osband et al., 2018); ``"fourier"``, a random Fourier-feature draw from a Gaussian process with a squared-
        exponential kernel of unit variance and lengthscale ``prior_lengthscale`` (Rahimi and Recht, 2007), one per
        member (its outputs share the frequencies and phases, each with its own weights). A random network is close
        to linear at the scale of the data, so a trained part cancels it near the data and the members still
        extrapolate alike just past it; a GP draw decorrelates from its values on the data within about one
        lengthscale, so the members' disagreement rises at the data's edge, as a GP's uncertainty does
    :param prior_lengthscale: lengthscale of the ``"fourier"`` prior, in the normalised units of the model's
        inputs (one standard deviation of the data per observation dimension and continuous action dimension; the
        one-hot codes of discrete actions are not normalised, so two actions lie sqrt(2) apart); unused by
        ``"mlp"``. ``"evidence"``: empirical Bayes, each output's prior a draw from a GP of unit variance whose ARD
        lengthscales maximise, with an outputscale and a noise variance, the marginal likelihood of the data
        (type-II maximum likelihood, refitted at every ``fit``: ``EVIDENCE_STEPS`` Adam steps on at most
        ``EVIDENCE_POINTS`` transitions), as the GP dynamics models learn theirs. The fitted outputscale is not
        used: on noiseless data it grows to 10 or more, and the members then cannot cancel their priors on the
        data within a fit (measured on Unichain100-v0). A fixed lengthscale is the same in every direction (unless
        ``prior_state_lengthscale`` sets the state's apart), so an action never taken in a visited state stays
        uncertain however alike the data say the states are; with the
        evidence's lengthscales the members disagree where a GP fitted to the data would be uncertain
    :param prior_state_lengthscale: the ``"fourier"`` prior's lengthscale along the observation inputs (normalised
        units, as ``prior_lengthscale``), where it should differ from ``prior_lengthscale`` (which then holds along
        the action inputs only); ``None``: the same. Applied to the prior's frequencies when they are drawn, at
        construction (they are saved as a buffer). A move that does not depend on where it is made (a chain's step,
        free motion in a maze) is learned everywhere from a few places, and a prior that decorrelates within one
        standard deviation of the visited states makes every unvisited (state, action) pair read as new instead; a
        longer lengthscale along the state keeps the prior's disagreement for actions never taken near there at all
    :param prior_interaction: the share ``w`` in [0, 1] of the ``"fourier"`` prior's variance that depends on the
        state and the action jointly; the rest is split evenly between a draw over the state alone and one over the
        action alone, an additive kernel (Duvenaud et al., 2011): ``(1 - w) / 2 (k_state + k_action) + w k_state
        k_action``. 1: the joint draw only (the product kernel, as before the option). Below 1 the prior says that
        an action's effect is partly the same wherever it is taken: taken at a few states, it is known at the others,
        while a state never visited stays uncertain under every action, since the state's own term decorrelates
        there as before. With the joint draw only, an action never taken near a visited state reads as new there
        however often the agent has been there (BAE DeepEns's failures on the chains, session 34). Below 1 it needs
        ``prior_function="fourier"`` with a fixed ``prior_lengthscale``, and every term at least one of the
        ``PRIOR_FOURIER_FEATURES`` features
    :param input_noise: standard deviation of the Gaussian noise added to the state inputs of every training
        minibatch (not to predictions), in the unit set by ``input_noise_unit``, the targets unchanged: for small noise
        and a squared error, training with input noise penalises the slope of each member's prediction in its state
        inputs (Bishop, 1995). Where the states seen lie on a curve (Unichain100-v0's noiseless ``(theta, sin
        theta)``), nothing in the data ties a member's prediction across the curve, so the members disagree a little
        way off it and imagined draws that leave the curve earn gain there; with noise each member predicts near the
        curve what it predicts on it. The solve of ``mean_head="least_squares"`` and the variance floors use the clean
        inputs. 0: none (the default)
    :param input_noise_unit: the unit of ``input_noise``, one of ``INPUT_NOISE_UNITS``: ``"input_std"``, the
        normalised inputs' (each state variable's standard deviation over the data); ``"median_step"``, each state
        variable's median absolute one-step change over the data, which a few far jumps (a noisy TV's random
        observations, whose states stretch the data's spread) do not change. On noisy observations that median is
        mostly the noise's; a variable that most transitions leave unchanged has a median step of 0 and gets no noise
    :param input_noise_directions: ``"all"``, the noise in every direction of the state; ``"unspanned"``, less of
        it along the directions in which the nearby data spread (``_unspanned_noise_factors``): where the states seen
        lie on a curve, all of it across the curve and about a fifth of its variance along it, so that the noise
        carries a transition's target less far to its neighbours along the curve; where the data fill the state
        space nearby, about a fifth in every direction
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        learning_rate: float = 1e-3,
        n_members: int = 10,
        hidden_sizes: tuple[int, ...] = (32, 32),
        batch_size: int = 64,
        weight_decay: float = 0.0,
        bootstrap: bool = False,
        min_log_var: float = -10.0,
        max_log_var: float = 0.5,
        log_var_bound_coef: float = 0.01,
        learn_min_log_var: bool = True,
        activation: type[nn.Module] = nn.SiLU,
        information_measure: str = "jensen_renyi",
        member_sampling: str = "step",
        variance_floor: str = "learned",
        mean_head: str = "gradient",
        mean_head_penalty: float = 1.0,
        prior_scale: float = 0.0,
        prediction_min_log_var: float | None = None,
        prior_function: str = "mlp",
        prior_lengthscale: float | str = 1.0,
        prior_state_lengthscale: float | None = None,
        prior_interaction: float = 1.0,
        input_noise: float = 0.0,
        input_noise_unit: str = "input_std",
        input_noise_directions: str = "all",
    ) -> None:
        super().__init__(observation_space, action_space, learning_rate=learning_rate)
        if n_members < 1:
            raise ValueError(f"n_members must be at least 1, got {n_members}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        if weight_decay < 0:
            raise ValueError(f"weight_decay must be non-negative, got {weight_decay}")
        if not isinstance(learn_min_log_var, bool):
            raise ValueError(f"learn_min_log_var must be True or False, got {learn_min_log_var!r}")
        if not min_log_var < max_log_var:
            raise ValueError(f"min_log_var ({min_log_var}) must be below max_log_var ({max_log_var})")
        if information_measure not in MIXTURE_INFORMATION_MEASURES:
            raise ValueError(f"information_measure must be one of {MIXTURE_INFORMATION_MEASURES}, got {information_measure!r}")
        if member_sampling not in ("step", "trajectory", "mean"):
            raise ValueError(f"member_sampling must be 'step', 'trajectory' or 'mean', got {member_sampling!r}")
        if variance_floor not in VARIANCE_FLOORS:
            raise ValueError(f"variance_floor must be one of {VARIANCE_FLOORS}, got {variance_floor!r}")
        if mean_head not in MEAN_HEADS:
            raise ValueError(f"mean_head must be one of {MEAN_HEADS}, got {mean_head!r}")
        if not _is_positive_finite(mean_head_penalty):
            raise ValueError(f"mean_head_penalty must be a finite positive number, got {mean_head_penalty!r}")
        if prediction_min_log_var is not None and not math.isfinite(prediction_min_log_var):
            raise ValueError(f"prediction_min_log_var must be a finite number or None, got {prediction_min_log_var!r}")
        if not _is_real(prior_scale) or not 0 <= prior_scale < math.inf:
            raise ValueError(f"prior_scale must be a finite number >= 0, got {prior_scale!r}")
        if not _is_real(input_noise) or not 0 <= input_noise < math.inf:
            raise ValueError(f"input_noise must be a finite number >= 0, got {input_noise!r}")
        if input_noise_unit not in INPUT_NOISE_UNITS:
            raise ValueError(f"input_noise_unit must be one of {INPUT_NOISE_UNITS}, got {input_noise_unit!r}")
        if input_noise_directions not in INPUT_NOISE_DIRECTIONS:
            raise ValueError(f"input_noise_directions must be one of {INPUT_NOISE_DIRECTIONS}, got {input_noise_directions!r}")
        if prior_function not in PRIOR_FUNCTIONS:
            raise ValueError(f"prior_function must be one of {PRIOR_FUNCTIONS}, got {prior_function!r}")
        evidence = prior_lengthscale == "evidence"
        if not evidence and not _is_positive_finite(prior_lengthscale):
            raise ValueError(f"prior_lengthscale must be a finite positive number or 'evidence', got {prior_lengthscale!r}")
        if evidence and prior_function != "fourier":
            raise ValueError("prior_lengthscale='evidence' needs prior_function='fourier'")
        if prior_state_lengthscale is not None and not _is_positive_finite(prior_state_lengthscale):
            raise ValueError(
                f"prior_state_lengthscale must be a finite positive number or None, got {prior_state_lengthscale!r}"
            )
        if not _is_real(prior_interaction) or not 0 <= prior_interaction <= 1:
            raise ValueError(f"prior_interaction must be a number in [0, 1], got {prior_interaction!r}")
        # Options that reshape the fixed Fourier prior's draws
        for option, used in (
            ("prior_state_lengthscale", prior_state_lengthscale is not None),
            ("prior_interaction < 1", prior_interaction < 1),
        ):
            if used and (prior_function != "fourier" or evidence):
                raise ValueError(f"{option} needs prior_function='fourier' and a fixed prior_lengthscale")
        feature_counts = _additive_feature_counts(PRIOR_FOURIER_FEATURES, prior_interaction)
        _, n_action, n_joint = feature_counts
        if prior_interaction < 1 and (n_action == 0 or (prior_interaction > 0 and n_joint == 0)):
            # A term with a share of the variance but no feature would lose that share.
            raise ValueError(
                f"prior_interaction must be 0, 1 or leave every term at least one of the {PRIOR_FOURIER_FEATURES} "
                f"features (between {0.5 / PRIOR_FOURIER_FEATURES:.4f} and {1 - 1.5 / PRIOR_FOURIER_FEATURES:.4f}), "
                f"got {prior_interaction!r}"
            )
        if prior_function != "mlp" and prior_scale == 0:
            raise ValueError(f"prior_function={prior_function!r} needs prior_scale > 0 (0: no prior at all)")
        self.n_members = n_members
        self.information_measure = information_measure
        self.member_sampling = member_sampling
        self.variance_floor = variance_floor
        self.mean_head = mean_head
        self.mean_head_penalty = float(mean_head_penalty)
        self.input_noise = float(input_noise)
        self.input_noise_unit = input_noise_unit
        self.input_noise_directions = input_noise_directions
        self.prediction_min_log_var = None if prediction_min_log_var is None else float(prediction_min_log_var)
        self.prior_scale = float(prior_scale)
        self.prior_function = prior_function
        self.prior_lengthscale: float | str = "evidence" if evidence else float(prior_lengthscale)
        self.prior_state_lengthscale = None if prior_state_lengthscale is None else float(prior_state_lengthscale)
        self.prior_interaction = float(prior_interaction)
        # The member of each imagined trajectory, drawn at the first step of a frozen block (trajectory sampling).
        self._trajectory_members: th.Tensor | None = None
        # ``(weight, bias)`` per layer, read out of the parameter lists once per frozen block (the imagined step).
        self._frozen_layers: list[tuple[th.Tensor, th.Tensor]] | None = None
        self.hidden_sizes = tuple(hidden_sizes)
        self.batch_size = batch_size
        self.weight_decay = weight_decay
        self.bootstrap = bootstrap
        self.log_var_bound_coef = log_var_bound_coef
        self.activation = activation()

        sizes = [self.input_dim, *self.hidden_sizes, 2 * self.obs_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            weight, bias = self._initial_layer(fan_in, fan_out)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))
        # The randomised priors are buffers (saved, never trained), drawn only when used so that the default
        # ensemble's initialisation consumes the same random numbers as without the option.
        self.n_prior_layers = len(sizes) - 1 if prior_scale > 0 and prior_function == "mlp" else 0
        prior_sizes = [self.input_dim, *self.hidden_sizes, self.obs_dim]
        for i, (fan_in, fan_out) in enumerate(itertools.pairwise(prior_sizes[: self.n_prior_layers + 1])):
            weight, bias = self._initial_layer(fan_in, fan_out)
            self.register_buffer(f"prior_weight_{i}", weight)
            self.register_buffer(f"prior_bias_{i}", bias)
        if prior_function == "fourier":  # prior_scale > 0, checked above
            # f(x) = sqrt(2 / F) sum_f w_f cos(omega_f . x + b_f), omega ~ N(0, I / l^2), b ~ U[0, 2 pi), w ~ N(0, 1):
            # E[f(x) f(x')] tends to exp(-|x - x'|^2 / (2 l^2)) as F grows.
            if not evidence:
                shape = (self.n_members, self.input_dim, PRIOR_FOURIER_FEATURES)
                self.register_buffer("prior_frequencies", th.randn(shape) / self._prior_lengthscales()[:, None])
                self.register_buffer("prior_phases", 2 * math.pi * th.rand(self.n_members, 1, PRIOR_FOURIER_FEATURES))
                amplitudes = th.randn(self.n_members, PRIOR_FOURIER_FEATURES, self.obs_dim)
                if self.prior_interaction == 1.0:
                    amplitudes = amplitudes * math.sqrt(2 / PRIOR_FOURIER_FEATURES)
                else:
                    amplitudes = self._split_into_additive_terms(self.prior_frequencies, amplitudes, feature_counts)
                self.register_buffer("prior_amplitudes", amplitudes)
            else:
                # One block of features per output, each with its own ARD lengthscales: unit frequencies here,
                # divided by the evidence GP's lengthscales in ``prior_mean``; the amplitudes are block-diagonal
                # (output d reads only its block).
                n_features = self.obs_dim * PRIOR_FOURIER_FEATURES
                self.register_buffer("prior_frequencies", th.randn(self.n_members, self.input_dim, n_features))
                self.register_buffer("prior_phases", 2 * math.pi * th.rand(self.n_members, 1, n_features))
                blocks = th.randn(self.n_members, self.obs_dim, PRIOR_FOURIER_FEATURES) * math.sqrt(2 / PRIOR_FOURIER_FEATURES)
                amplitudes = th.zeros(self.n_members, n_features, self.obs_dim)
                for d in range(self.obs_dim):
                    amplitudes[:, d * PRIOR_FOURIER_FEATURES : (d + 1) * PRIOR_FOURIER_FEATURES, d] = blocks[:, d]
                self.register_buffer("prior_amplitudes", amplitudes)
        # The evidence GP: one ARD squared-exponential kernel and noise per output. Its hyperparameters are fixed
        # parameters (saved, outside the members' optimiser); only ``_fit_prior_kernel`` moves them.
        self.prior_kernel: RBFKernel | None = None
        if evidence:
            self.prior_kernel = RBFKernel(self.input_dim, (self.obs_dim,))
            self.prior_raw_noise = nn.Parameter(inverse_softplus(th.full((self.obs_dim,), 0.1)))
            for parameter in [*self.prior_kernel.parameters(), self.prior_raw_noise]:
                parameter.requires_grad_(False)
        self.max_log_var = nn.Parameter(th.full((self.obs_dim,), float(max_log_var)))
        self.min_log_var = nn.Parameter(th.full((self.obs_dim,), float(min_log_var)), requires_grad=learn_min_log_var)
        self.learn_min_log_var = learn_min_log_var
        # log of the members' mean squared training error per output (normalised units); -inf: no floor yet.
        self.register_buffer("residual_log_var", th.full((self.obs_dim,), -math.inf))
        # "local_residual": the normalised training inputs and the members' mean squared error at each, (N, .);
        # buffers so that they follow the model's device and dtype, not saved since every fit sets them.
        self._residual_inputs: th.Tensor | None
        self._residual_errors: th.Tensor | None
        self.register_buffer("_residual_inputs", None, persistent=False)
        self.register_buffer("_residual_errors", None, persistent=False)
        self._build_optimizer()

    def forward(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Every member's Gaussian over the normalised state difference, in one batched pass.

        :param inputs: normalised inputs, ``(batch, input_dim)`` (shared by all members) or
            ``(n_members, batch, input_dim)`` (one minibatch per member)
        :return: ``(means, log_variances)``, each ``(n_members, batch, obs_dim)``
        """
        layers = self._frozen_layers or list(zip(self.weights, self.biases))
        mean, raw_log_var = self._members_mlp(inputs, layers).split(self.obs_dim, dim=-1)
        if self.prior_scale > 0:
            mean = mean + self.prior_scale * self.prior_mean(inputs)
        return mean, self._bounded_log_var(raw_log_var)

    def _bounded_log_var(self, raw_log_var: th.Tensor) -> th.Tensor:
        """
        The soft clamp between the learned bounds (PETS, appendix A.1): smooth, so gradients never vanish. The
        result lies in [min, max + softplus(min - max)], the excess (e^-(max - min)) being negligible.
        """
        log_var = self.max_log_var - nn.functional.softplus(self.max_log_var - raw_log_var)
        return self.min_log_var + nn.functional.softplus(log_var - self.min_log_var)

    def _prior_lengthscales(self) -> th.Tensor:
        """The fixed Fourier prior's lengthscale per input, ``(input_dim,)``: the state's, then the action's."""
        assert isinstance(self.prior_lengthscale, float)
        lengthscales = th.full((self.input_dim,), self.prior_lengthscale)
        if self.prior_state_lengthscale is not None:
            lengthscales[: self.obs_dim] = self.prior_state_lengthscale
        return lengthscales

    def _split_into_additive_terms(
        self, frequencies: th.Tensor, amplitudes: th.Tensor, feature_counts: tuple[int, int, int]
    ) -> th.Tensor:
        """
        Give the Fourier prior the kernel ``(1 - w) / 2 k_state + (1 - w) / 2 k_action + w k_state k_action`` with
        ``w = prior_interaction``: the first features see the state's inputs only (their action frequencies are set
        to 0 in place), the next ones the action's only, the rest both; each term's amplitudes carry its share of
        the unit variance. ``feature_counts``: the state's, the action's and the joint term's (``_additive_feature_counts``).
        Returns the scaled amplitudes.
        """
        n_state, n_action, n_joint = feature_counts
        frequencies[:, self.obs_dim :, :n_state] = 0.0
        frequencies[:, : self.obs_dim, n_state : n_state + n_action] = 0.0
        shares = ((1 - self.prior_interaction) / 2, (1 - self.prior_interaction) / 2, self.prior_interaction)
        scale = th.cat(
            [th.full((n,), math.sqrt(2 * share / n) if n else 0.0) for n, share in zip((n_state, n_action, n_joint), shares)]
        )
        return amplitudes * scale[:, None]

    def prior_mean(self, inputs: th.Tensor) -> th.Tensor:
        """
        Every member's randomised prior function (see ``prior_scale``), unscaled.

        :param inputs: normalised inputs as in ``forward``
        :return: ``(n_members, batch, obs_dim)``
        """
        if self.prior_function == "fourier":
            frequencies = self.prior_frequencies
            if self.prior_kernel is not None:
                # (obs_dim, 1, input_dim) lengthscales -> (input_dim, obs_dim * F), one column block per output.
                lengthscale = self.prior_kernel.lengthscale[:, 0].mT.repeat_interleave(PRIOR_FOURIER_FEATURES, dim=1)
                frequencies = frequencies / lengthscale
            features = th.cos(th.baddbmm(self.prior_phases, self._per_member(inputs), frequencies))
            return th.bmm(features, self.prior_amplitudes)
        if not self.n_prior_layers:
            raise RuntimeError("this ensemble has no prior functions (prior_scale=0)")
        layers = [(getattr(self, f"prior_weight_{i}"), getattr(self, f"prior_bias_{i}")) for i in range(self.n_prior_layers)]
        return self._members_mlp(inputs, layers)

    @property
    def prior_noise_variance(self) -> th.Tensor:
        """The evidence GP's noise variance per output (normalised units), ``(obs_dim,)``."""
        if self.prior_kernel is None:
            raise RuntimeError("only an ensemble with prior_lengthscale='evidence' has an evidence GP")
        return self._noise_variance(self.prior_raw_noise)

    @staticmethod
    def _noise_variance(raw_noise: th.Tensor) -> th.Tensor:
        return nn.functional.softplus(raw_noise) + EVIDENCE_MIN_NOISE

    @th.no_grad()
    def _fit_prior_kernel(self, inputs: th.Tensor, targets: th.Tensor) -> None:
        """Move the evidence GP's hyperparameters up its log marginal likelihood on a random subset of the data."""
        assert self.prior_kernel is not None
        subset = th.randperm(inputs.shape[0], device=self.device)[:EVIDENCE_POINTS]
        # In float64: noiseless data push the noise to its floor, where float32 factorisations break down.
        inputs, targets = inputs[subset].double(), targets[subset].double()
        parameters = {name: value.double() for name, value in self.prior_kernel.named_parameters()}
        parameters["raw_noise"] = self.prior_raw_noise.double()
        leaves = {name: value.clone().requires_grad_(True) for name, value in parameters.items()}
        optimizer = th.optim.Adam(leaves.values(), lr=EVIDENCE_LEARNING_RATE)
        kernel_names = [name for name in parameters if name != "raw_noise"]
        with th.enable_grad():
            for step in range(EVIDENCE_STEPS + 1):
                covariance = th.func.functional_call(
                    self.prior_kernel, {name: leaves[name] for name in kernel_names}, (inputs, inputs)
                )
                noise = self._noise_variance(leaves["raw_noise"])
                try:
                    loss = -log_marginal_likelihood(noisy_cholesky(covariance, noise), targets).sum() / inputs.shape[0]
                except (RuntimeError, ValueError):  # no factorisation even with jitter, or non-finite entries
                    break
                if not bool(th.isfinite(loss)):
                    break
                # The last values whose evidence could be computed are the ones kept.
                parameters = {name: leaf.detach().clone() for name, leaf in leaves.items()}
                if step == EVIDENCE_STEPS:
                    break
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if not all(bool(th.isfinite(leaf.grad).all()) for leaf in leaves.values() if leaf.grad is not None):
                    break  # a step along a non-finite gradient would leave non-finite values
                optimizer.step()
        for name, value in self.prior_kernel.named_parameters():
            value.copy_(parameters[name])
        self.prior_raw_noise.copy_(parameters["raw_noise"])

    def _initial_layer(self, fan_in: int, fan_out: int) -> tuple[th.Tensor, th.Tensor]:
        """
        ``(weight (n_members, fan_in, fan_out), bias (n_members, 1, fan_out))`` with nn.Linear's default
        initialisation, drawn independently per member: the diversity between members at initialisation is what
        makes them disagree away from the data.
        """
        bound = 1.0 / math.sqrt(fan_in)
        weight = th.empty(self.n_members, fan_in, fan_out).uniform_(-bound, bound)
        return weight, th.empty(self.n_members, 1, fan_out).uniform_(-bound, bound)

    def _per_member(self, inputs: th.Tensor) -> th.Tensor:
        """``(n_members, batch, input_dim)``: shared inputs repeated for every member (a view), or as given."""
        return inputs.expand(self.n_members, *inputs.shape) if inputs.dim() == 2 else inputs

    def _members_mlp(self, inputs: th.Tensor, layers: list[tuple[th.Tensor, th.Tensor]]) -> th.Tensor:
        """Every member's MLP of ``(weight, bias)`` layers (``activation`` between them), in one batched pass."""
        x = self._per_member(inputs)
        for i, (weight, bias) in enumerate(layers):
            x = th.baddbmm(bias, x, weight)
            if i < len(layers) - 1:
                x = self.activation(x)
        return x

    def _member_indices(self, n: int) -> th.Tensor:
        """One ordering of the data per member, ``(n_members, n)``: a bootstrap resample or a permutation."""
        if self.bootstrap:
            return th.randint(n, (self.n_members, n), device=self.device)
        return th.argsort(th.rand(self.n_members, n, device=self.device), dim=1)

    def _fit_normalized(self, inputs: th.Tensor, targets: th.Tensor, n_steps: int) -> float:
        assert self.optimizer is not None
        if self.prior_kernel is not None and n_steps > 0:
            self._fit_prior_kernel(inputs, targets)  # before the members, which learn the data minus the prior
        n = inputs.shape[0]
        batch_size = min(self.batch_size, n)
        noise_std = self._input_noise_std(targets)
        noise_factors = None
        if noise_std is not None and self.input_noise_directions == "unspanned":
            noise_factors = self._unspanned_noise_factors(inputs[:, : self.obs_dim], noise_std)
        order = self._member_indices(n)
        position = 0
        total = 0.0
        for _ in range(n_steps):
            if position + batch_size > n:
                order, position = self._member_indices(n), 0
            index = order[:, position : position + batch_size]
            position += batch_size
            factors = None if noise_factors is None else noise_factors[index]
            mean, log_var = self(self._jittered(inputs[index], noise_std, factors))
            target = targets[index]
            # Gaussian NLL (constant dropped), averaged over rows and outputs, summed over members so that each
            # member's gradient does not depend on the ensemble size.
            nll = 0.5 * ((target - mean).pow(2) * th.exp(-log_var) + log_var).mean(dim=(1, 2)).sum()
            loss = nll + self.log_var_bound_coef * (self.max_log_var.sum() - self.min_log_var.sum())
            if self.weight_decay > 0:
                loss = loss + 0.5 * self.weight_decay * sum(weight.pow(2).sum() for weight in self.weights)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            total += float(nll.detach()) / self.n_members
        if self.mean_head == "least_squares" and n_steps > 0:
            self._solve_mean_head(inputs, targets)
        if self.variance_floor != "learned":
            with th.no_grad():
                means, _ = self(inputs)
                squared_errors = (targets - means).pow(2)
                if self.variance_floor == "median_residual":
                    # The typical transition's error: a few that no member fits (a wall) do not set it.
                    per_transition = squared_errors.mean(dim=0)
                    self.residual_log_var.copy_(per_transition.median(dim=0).values.log())
                else:
                    self.residual_log_var.copy_(squared_errors.mean(dim=(0, 1)).log())
                if self.variance_floor == "local_residual":
                    self._residual_inputs = inputs.detach().clone()
                    self._residual_errors = squared_errors.mean(dim=0)
        return total / max(n_steps, 1)

    def _input_noise_std(self, targets: th.Tensor) -> th.Tensor | None:
        """
        The standard deviation of the noise on each state input (normalised units), ``(obs_dim,)``, for a fit on
        ``targets`` (normalised state differences); ``None`` without noise.
        """
        if self.input_noise == 0:
            return None
        if self.input_noise_unit == "input_std":
            return th.full((self.obs_dim,), self.input_noise, dtype=targets.dtype, device=targets.device)
        # The median transition's change of each state variable (the targets are centred: undone first), in the inputs' units.
        median_step = self.target_normalizer.inverse(targets).abs().median(dim=0).values
        return self.input_noise * median_step / self.input_normalizer.std[: self.obs_dim].to(targets)

    @staticmethod
    def _unspanned_noise_factors(states: th.Tensor, noise_std: th.Tensor) -> th.Tensor:
        """
        A factor ``F`` per transition, ``(n, obs_dim, obs_dim)``, of the noise covariance ``F F^T = S (I + C)^-1 S``
        (``input_noise_directions="unspanned"``), with ``S = diag(noise_std)`` and ``C`` the covariance of the
        states near the transition's, in units of ``noise_std``, weighted by a Gaussian window
        ``INPUT_NOISE_BANDWIDTH`` wide: along an eigenvector of ``C`` whose eigenvalue (a variance in units of
        ``S^2``) is ``lambda`` the noise keeps ``1 / (1 + lambda)`` of its variance, all of it where the data do not
        spread. Dense data give ``lambda`` about ``INPUT_NOISE_BANDWIDTH^2``. Over ``INPUT_NOISE_REFERENCES``
        transitions the window reads a random subset of them and the transition itself, which makes ``C`` vary from
        fit to fit and, with fewer references in each window, keeps somewhat more of the noise along dense data.
        """
        # A variable without noise (a median step of 0) takes no part in the window and gets none.
        noisy = noise_std > 0
        scaled = th.where(noisy, states / th.where(noisy, noise_std, th.ones_like(noise_std)), th.zeros_like(states))
        n = scaled.shape[0]
        if n <= INPUT_NOISE_REFERENCES:
            # Every transition is a reference, each its own among them.
            weights = th.softmax(-th.cdist(scaled, scaled).pow(2) / (2 * INPUT_NOISE_BANDWIDTH**2), dim=1)
            local_mean = weights @ scaled
            second_moment = th.einsum("nm,md,me->nde", weights, scaled, scaled)
        else:
            # A drawn subset, and each transition itself among its references: one far from every drawn transition
            # keeps the full noise instead of the spread of whichever drawn ones are nearest.
            references = scaled[th.randperm(n, device=scaled.device)[:INPUT_NOISE_REFERENCES]]
            logits = -th.cdist(scaled, references).pow(2) / (2 * INPUT_NOISE_BANDWIDTH**2)
            weights = th.softmax(th.cat([logits, th.zeros_like(logits[:, :1])], dim=1), dim=1)
            to_references, to_itself = weights[:, :-1], weights[:, -1:]
            local_mean = to_references @ references + to_itself * scaled
            outer = (references.unsqueeze(-1) * references.unsqueeze(-2)).reshape(len(references), -1)
            second_moment = (to_references @ outer).reshape(n, scaled.shape[1], scaled.shape[1])
            second_moment = second_moment + to_itself.unsqueeze(-1) * scaled.unsqueeze(-1) * scaled.unsqueeze(-2)
        local_cov = second_moment - local_mean.unsqueeze(-1) * local_mean.unsqueeze(-2)
        spread, directions = th.linalg.eigh(local_cov.double())
        factors = directions * (1.0 + spread.clamp_min(0.0)).rsqrt().unsqueeze(-2)
        return noise_std.unsqueeze(-1) * factors.to(states.dtype)

    def _jittered(self, inputs: th.Tensor, noise_std: th.Tensor | None, factors: th.Tensor | None = None) -> th.Tensor:
        """
        A training minibatch with Gaussian noise on its state inputs: of ``noise_std`` on each, or with ``factors``
        (one per row, ``_unspanned_noise_factors``) the correlated noise they define; as given for ``None``.
        """
        if noise_std is None:
            return inputs
        state, action = inputs.split([self.obs_dim, inputs.shape[-1] - self.obs_dim], dim=-1)
        if factors is None:
            noise = noise_std * th.randn_like(state)
        else:
            noise = (factors @ th.randn_like(state).unsqueeze(-1)).squeeze(-1)
        return th.cat([state + noise, action], dim=-1)

    @th.no_grad()
    def _solve_mean_head(self, inputs: th.Tensor, targets: th.Tensor) -> None:
        """
        Set every member's last-layer mean weights and biases to the minimiser of its Gaussian NLL averaged over the
        data, given its hidden layers and variance outputs, plus ``p |W - W_0|^2 / 2`` with ``p = mean_head_penalty``
        (``mean_head="least_squares"``): the weighted ridge regression ``W = (F^T D F + n p I)^-1 (F^T D Y + n p W_0)``,
        with ``F`` the last hidden features of the ``n`` rows and a column of ones, ``D`` the member's predicted
        precisions, ``Y`` the targets minus its prior and ``W_0`` the weights the steps left. Where the member
        predicts little noise the data decide the fit; where it predicts much, the fit keeps closer to ``W_0``
        instead of following the noise.
        """
        layers = list(zip(self.weights, self.biases))
        n = inputs.shape[0]
        if self.bootstrap:
            index = self._member_indices(n)[:, :MEAN_HEAD_ROWS]
            inputs, targets = inputs[index], targets[index]
        else:
            if n > MEAN_HEAD_ROWS:
                subset = th.randperm(n, device=self.device)[:MEAN_HEAD_ROWS]
                inputs, targets = inputs[subset], targets[subset]
            targets = targets.expand(self.n_members, *targets.shape)
        features = self._per_member(inputs)
        if len(layers) > 1:
            features = self.activation(self._members_mlp(inputs, layers[:-1]))
        weight, bias = layers[-1]
        log_var = self._bounded_log_var(th.baddbmm(bias[..., self.obs_dim :], features, weight[..., self.obs_dim :]))
        if self.prior_scale > 0:
            targets = targets - self.prior_scale * self.prior_mean(inputs)
        # In float64: precisions of noiseless data reach e^10, and the normal equations square the condition number.
        # One regression per member and output, (n_members * obs_dim, n, features), its rows scaled by the square
        # roots of their precisions: the normal equations of the weighted least squares are then those of this one.
        design = th.cat([features, th.ones_like(features[..., :1])], dim=-1).double()
        n_rows, n_features = design.shape[-2:]
        root_precision = (-0.5 * log_var).double().exp().mT.unsqueeze(-1)  # (n_members, obs_dim, n, 1)
        scaled = (design.unsqueeze(1) * root_precision).reshape(-1, n_rows, n_features)
        scaled_targets = (targets.double().mT.unsqueeze(-1) * root_precision).reshape(-1, n_rows, 1)
        current = th.cat([weight[..., : self.obs_dim], bias[..., : self.obs_dim]], dim=1).double()
        current = current.mT.reshape(-1, n_features, 1)
        # The NLL averaged over the rows (the steps' loss also averages over outputs and adds weight decay; each
        # output's solve here is its own), so that the penalty weighs against the data as a whole whatever their number.
        penalty = self.mean_head_penalty * n_rows
        gram = th.baddbmm(
            th.eye(n_features, dtype=th.float64, device=design.device), scaled.mT, scaled, alpha=1.0, beta=penalty
        )
        solved = th.linalg.solve(gram, th.baddbmm(current, scaled.mT, scaled_targets, beta=penalty))
        solved = solved.reshape(self.n_members, self.obs_dim, n_features).mT.to(weight.dtype)
        weight[..., : self.obs_dim] = solved[:, :-1]
        bias[..., : self.obs_dim] = solved[:, -1:]

    def _predictive(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``forward`` with the log-variances raised to ``variance_floor`` and ``prediction_min_log_var`` (not in training)."""
        means, log_var = self(inputs)
        if self.variance_floor != "learned":
            log_var = th.maximum(log_var, self.residual_log_var)
        if self.variance_floor == "local_residual" and self._residual_inputs is not None:
            log_var = th.maximum(log_var, self._local_residual(inputs).log())
        if self.prediction_min_log_var is not None:
            log_var = log_var.clamp_min(self.prediction_min_log_var)
        return means, log_var

    def _local_residual(self, inputs: th.Tensor) -> th.Tensor:
        """The members' mean squared training error near each of ``inputs (batch, input_dim)``, ``(batch, obs_dim)``."""
        assert self._residual_inputs is not None and self._residual_errors is not None
        if inputs.dim() != 2:
            raise ValueError(f"the local residual floor needs inputs of shape (batch, input_dim), got {tuple(inputs.shape)}")
        k = min(RESIDUAL_NEIGHBOURS, self._residual_inputs.shape[0])
        nearest = th.cdist(inputs, self._residual_inputs).topk(k, dim=1, largest=False).indices
        return self._residual_errors[nearest].mean(dim=1)

    def _predict_normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        means, log_var = self._predictive(inputs)
        # Moments of the uniform mixture: law of total variance over the member index.
        return means.mean(dim=0), means.var(dim=0, unbiased=False), log_var.exp().mean(dim=0)

    @th.no_grad()
    def predict_members(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Every member's Gaussian over ``s'``, in the environment's units.

        :param obs: ``(batch, obs_dim)``
        :param actions: ``(batch,)`` / ``(batch, 1)`` for Discrete, ``(batch, act_dim)`` for Box
        :return: ``(means, variances)``, each ``(n_members, batch, obs_dim)``
        """
        obs, inputs = self._prepare(obs, actions)
        means, log_var = self._predictive(inputs)
        units = self._frozen_units
        if units is None:
            return obs + self.target_normalizer.inverse(means), log_var.exp() * self.target_normalizer.std.pow(2)
        return obs + (means * units.target_std + units.target_mean), log_var.exp() * units.target_var

    @th.no_grad()
    def information_gain(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        The members' disagreement as ``information_measure``, ``(batch,)``: by default the order-2
        Jensen-Renyi divergence (MAX; paper section 5).

        Both the means and the variances are in the environment's units (mixing normalised and unnormalised
        moments is one of the reference code's defects).

        :param obs: ``(batch, obs_dim)``
        :param actions: actions as in ``predict``
        """
        return mixture_information(*self.predict_members(obs, actions), self.information_measure)

    @contextmanager
    def _frozen_block(self) -> Iterator[None]:
        self._frozen_layers = list(zip(self.weights, self.biases))
        try:
            yield
        finally:
            self._trajectory_members, self._frozen_layers = None, None

    def _frozen_contexts(self) -> list[AbstractContextManager]:
        return [self._frozen_block()]

    def _members_for(self, batch: int, generator: th.Generator | None) -> th.Tensor:
        """The member that draws each row's next state (see ``member_sampling``)."""
        if self.member_sampling == "step" or self._frozen_units is None:
            return th.randint(self.n_members, (batch,), generator=generator, device=self.device)
        if self._trajectory_members is None or self._trajectory_members.shape[0] != batch:
            self._trajectory_members = th.randint(self.n_members, (batch,), generator=generator, device=self.device)
        return self._trajectory_members

    @th.no_grad()
    def step(
        self, obs: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None, aleatoric: bool = True
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        One imagined step from a single forward pass: a draw from the mixture (a member per row, chosen as
        ``member_sampling`` says, then its Gaussian), or from the members' mean prediction
        (``member_sampling="mean"``), and the information gain of ``(s, a)``
        (``information_measure``).

        :param obs: ``(batch, obs_dim)``
        :param actions: actions as in ``predict``
        :param generator: torch generator for reproducible draws
        :param aleatoric: sample the chosen member's Gaussian (True) or take its mean (False)
        :return: ``(next_obs (batch, obs_dim), information_gain (batch,))``
        """
        means, variances = self.predict_members(obs, actions)
        gain = mixture_information(means, variances, self.information_measure)
        if self.member_sampling == "mean":
            next_obs = means.mean(dim=0)
            if aleatoric:
                noise = th.randn(next_obs.shape, generator=generator, dtype=means.dtype, device=means.device)
                next_obs = next_obs + variances.mean(dim=0).sqrt() * noise
            return next_obs, gain
        batch = means.shape[1]
        member = self._members_for(batch, generator)
        rows = th.arange(batch, device=means.device)
        noise = th.randn(means.shape[1:], generator=generator, dtype=means.dtype, device=means.device)
        next_obs = means[member, rows]
        if aleatoric:
            next_obs = next_obs + variances[member, rows].sqrt() * noise
        return next_obs, gain
