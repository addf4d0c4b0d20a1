"""Policies for BAEPPO: SB3's actor-critic on inputs scaled to one range, and the lean batched calls the planning
loop makes with it.

The imagination loop and the planning update call the policy thousands of times per real step on small
batches. For categorical and diagonal-Gaussian action distributions the functions below compute what
``forward`` / ``evaluate_actions`` compute, straight from the network outputs, without building torch
``Distribution`` objects (whose construction and argument checks cost more than the small networks).
Other distributions (gSDE, squashed Gaussians, multi-categorical, Bernoulli) take SB3's own path.
"""

import math

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_bae.common.torch_layers import BoxScalingExtractor

__all__ = [
    "MEAN_SQUASHES",
    "BoundedMean",
    "MlpPolicy",
    "action_bounds",
    "check_scalable",
    "entropy_floor",
    "log_prob_and_values",
    "sample_actions",
    "tempered_actions",
    "to_env_actions",
]


#: The squashing functions ``BoundedMean`` can use, from the real line onto (-1, 1).
MEAN_SQUASHES = ("tanh", "softsign")


class BoundedMean(nn.Module):
    """
    The Gaussian policy's mean kept inside a ``Box``: ``centre + half_width * squash(linear(latent))``.

    The samples are not squashed (their log-probabilities stay SB3's diagonal Gaussian's); only the mean cannot
    leave the bounds, so clipping the samples to the bounds never maps all of them to one corner.

    :param linear: the layer that gave the unbounded mean (SB3's ``action_net``)
    :param low: lower bounds of the action space
    :param high: upper bounds of the action space
    :param squash: ``"tanh"``, or ``"softsign"`` (``x / (1 + |x|)``), whose slope decays as ``1 / x^2`` instead
        of ``e^-2|x|``, so a mean pushed against a bound still gets a gradient that can bring it back
    """

    centre: th.Tensor
    half_width: th.Tensor

    def __init__(self, linear: nn.Linear, low: np.ndarray, high: np.ndarray, squash: str = "tanh") -> None:
        super().__init__()
        if squash not in MEAN_SQUASHES:
            raise ValueError(f"squash must be one of {MEAN_SQUASHES}, got {squash!r}")
        self.linear = linear
        self.squash = squash
        self.register_buffer("centre", th.as_tensor((high + low) / 2.0, dtype=th.float32))
        self.register_buffer("half_width", th.as_tensor((high - low) / 2.0, dtype=th.float32))

    def forward(self, latent: th.Tensor) -> th.Tensor:
        unbounded = self.linear(latent)
        squashed = th.tanh(unbounded) if self.squash == "tanh" else nn.functional.softsign(unbounded)
        return self.centre + self.half_width * squashed


class MlpPolicy(ActorCriticPolicy):
    """
    SB3's ``ActorCriticPolicy`` (``"MlpPolicy"``) whose default feature extractor maps the bounded observation
    dimensions to [-1, 1] (``BoxScalingExtractor``) and whose Gaussian mean stays inside a bounded ``Box`` action
    space (``BoundedMean``); every other argument is ``ActorCriticPolicy``'s.

    Why the bounded mean: without an entropy bonus, SB3's unbounded mean drifts past the bounds (measured on the
    U-maze, issue 15: a mean of (-2.6, -3.0) with std 0.47, every imagined action clipped to the same corner
    force), after which all imagined trajectories are alike, the advantages carry no signal about the action
    and the agent stays pressed against a wall.

    :param args: positional arguments of ``ActorCriticPolicy``
    :param features_extractor_class: the feature extractor (``FlattenExtractor`` gives SB3's unscaled inputs)
    :param bounded_mean: keep the Gaussian mean inside a bounded ``Box`` action space (no effect on other spaces,
        on gSDE or on squashed policies)
    :param mean_squash: how the bounded mean maps onto the box, ``"tanh"`` or ``"softsign"`` (``BoundedMean``)
    :param kwargs: keyword arguments of ``ActorCriticPolicy``
    """

    def __init__(
        self,
        *args,
        features_extractor_class: type[BaseFeaturesExtractor] = BoxScalingExtractor,
        bounded_mean: bool = True,
        mean_squash: str = "tanh",
        **kwargs,
    ) -> None:
        if mean_squash not in MEAN_SQUASHES:
            raise ValueError(f"mean_squash must be one of {MEAN_SQUASHES}, got {mean_squash!r}")
        self.bounded_mean = bounded_mean
        self.mean_squash = mean_squash
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        space = self.action_space
        bounded_box = isinstance(space, spaces.Box) and space.is_bounded("both")
        if (
            self.bounded_mean
            and bounded_box
            and isinstance(self.action_dist, DiagGaussianDistribution)
            and not self.squash_output
        ):
            # The same Linear (already initialised and in the optimiser) inside the bound.
            self.action_net = BoundedMean(self.action_net, space.low, space.high, self.mean_squash)

    def _get_constructor_parameters(self) -> dict:
        return {
            **super()._get_constructor_parameters(),
            "bounded_mean": self.bounded_mean,
            "mean_squash": self.mean_squash,
        }


def _has_lean_path(policy: ActorCriticPolicy) -> bool:
    gaussian = isinstance(policy.action_dist, DiagGaussianDistribution) and not policy.squash_output
    return gaussian or isinstance(policy.action_dist, CategoricalDistribution)


def sample_actions(policy: ActorCriticPolicy, obs: th.Tensor) -> th.Tensor:
    """
    Actions drawn from the policy as ``policy.forward`` draws them (without values or log-probabilities).

    :param policy: the actor-critic
    :param obs: ``(batch, obs_dim)``
    :return: ``(batch,)`` integers for ``Discrete``, ``(batch, act_dim)`` for ``Box``, in policy units
    """
    if not _has_lean_path(policy):
        return policy.get_distribution(obs).get_actions()
    # BaseModel's extract_features runs the actor's extractor alone, shared with the critic or not.
    features = super(ActorCriticPolicy, policy).extract_features(obs, policy.pi_features_extractor)
    output = policy.action_net(policy.mlp_extractor.forward_actor(features))
    if isinstance(policy.action_dist, CategoricalDistribution):
        # Gumbel-max: a categorical draw from the logits in a few element-wise operations.
        uniform = th.rand_like(output).clamp_min(th.finfo(output.dtype).tiny)
        return (output - (-uniform.log()).log()).argmax(dim=-1)
    return output + policy.log_std.exp() * th.randn_like(output)


def check_scalable(policy: ActorCriticPolicy, what: str) -> None:
    """
    Refuse a policy whose randomness ``entropy_floor`` and ``tempered_actions`` cannot scale: they know a
    categorical and an unsquashed diagonal Gaussian (the distributions of the lean path).

    :param policy: the actor-critic
    :param what: what would scale the distribution, for the message
    :raises ValueError: for other action distributions (squashed or state-dependent Gaussians, multi-discrete)
    """
    if not _has_lean_path(policy):
        name = type(policy.action_dist).__name__
        raise ValueError(f"No {what} for a {name} policy (Categorical and Gaussian only)")


def entropy_floor(policy: ActorCriticPolicy, fraction: float) -> float:
    """
    An entropy in nats that keeps ``fraction`` of the untrained policy's randomness: for ``Discrete``, ``fraction``
    times the uniform distribution's ``log n`` (SB3 initialises the action head near zero); for ``Box``, the
    entropy of the initial Gaussian with its standard deviations ``exp(log_std_init)`` scaled by ``fraction``
    (a differential entropy can be zero or negative, so a fraction of it would be no floor).

    :param policy: the actor-critic
    :param fraction: in ``(0, 1]``
    :raises ValueError: for other action distributions (squashed or state-dependent Gaussians, multi-discrete)
    """
    check_scalable(policy, "entropy floor")
    distribution = policy.action_dist
    if isinstance(distribution, CategoricalDistribution):
        return fraction * math.log(distribution.action_dim)
    log_std = float(policy.log_std_init) + math.log(fraction)
    return distribution.action_dim * (0.5 * math.log(2.0 * math.pi * math.e) + log_std)


def tempered_actions(policy: ActorCriticPolicy, obs: th.Tensor, temperature: float) -> th.Tensor:
    """
    Actions drawn from the policy at a temperature: for ``Discrete``, from the probabilities raised to the power
    ``1 / temperature`` and renormalised (its logits divided by the temperature); for a Gaussian, with its standard
    deviations scaled by the temperature. 1 is the policy itself, 0 its mode, and values in between are sharper
    than the policy without being deterministic.

    :param policy: the actor-critic
    :param obs: ``(batch, obs_dim)``
    :param temperature: ``>= 0``
    :return: ``(batch,)`` integers for ``Discrete``, ``(batch, act_dim)`` for ``Box``, in policy units
    :raises ValueError: for other action distributions (squashed or state-dependent Gaussians, multi-discrete)
    """
    check_scalable(policy, "temperature")
    if not temperature >= 0:  # NaN included
        raise ValueError(f"The temperature must be >= 0, got {temperature!r}")
    distribution = policy.get_distribution(obs)
    if temperature == 0:
        return distribution.mode()
    if isinstance(distribution, CategoricalDistribution):
        logits = distribution.distribution.logits
        # Relative to the largest logit, so that a tiny temperature gives the mode (0 / T) rather than -inf everywhere.
        scaled = (logits - logits.amax(dim=-1, keepdim=True)) / temperature
        return th.distributions.Categorical(logits=scaled).sample()
    normal = distribution.distribution
    return normal.mean + temperature * normal.stddev * th.randn_like(normal.mean)


def log_prob_and_values(policy: ActorCriticPolicy, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    Log-probabilities of ``actions`` and the state values, as ``policy.evaluate_actions`` (without the entropy).

    :param policy: the actor-critic
    :param obs: ``(batch, obs_dim)``
    :param actions: ``(batch,)`` or ``(batch, 1)`` integers for ``Discrete``, ``(batch, act_dim)`` for ``Box``
    :return: ``(log_prob (batch,), values (batch,))``
    """
    if not _has_lean_path(policy):
        if isinstance(policy.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        values, log_prob, _ = policy.evaluate_actions(obs, actions)
        return log_prob, values.flatten()
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
    else:
        latent_pi = policy.mlp_extractor.forward_actor(features[0])
        latent_vf = policy.mlp_extractor.forward_critic(features[1])
    output = policy.action_net(latent_pi)
    values = policy.value_net(latent_vf).flatten()
    if isinstance(policy.action_dist, CategoricalDistribution):
        log_prob = th.log_softmax(output, dim=-1).gather(-1, actions.long().reshape(-1, 1)).squeeze(-1)
        return log_prob, values
    log_std = policy.log_std
    z = (actions.reshape(output.shape) - output) * th.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)).sum(-1), values


def action_bounds(policy: ActorCriticPolicy, dtype: th.dtype, device: th.device) -> tuple[th.Tensor, th.Tensor] | None:
    """The ``Box`` bounds of the policy's action space as tensors (None for other spaces), for ``to_env_actions``."""
    space = policy.action_space
    if not isinstance(space, spaces.Box):
        return None
    return th.as_tensor(space.low, dtype=dtype, device=device), th.as_tensor(space.high, dtype=dtype, device=device)


def to_env_actions(
    policy: ActorCriticPolicy, actions: th.Tensor, bounds: tuple[th.Tensor, th.Tensor] | None = None
) -> th.Tensor:
    """
    Policy actions in the environment's units, as SB3's ``collect_rollouts`` sends them to the env: a squashed
    policy's ``[-1, 1]`` rescaled to the ``Box`` bounds, any other ``Box`` action clipped to them, ``Discrete``
    actions unchanged. The one place BAEPPO maps actions, for real steps and imagined ones alike.

    :param policy: the actor-critic (its ``action_space`` gives the bounds)
    :param actions: a batch of policy actions
    :param bounds: ``action_bounds(policy, ...)`` computed once by a caller in a loop; read from the space if None
    :return: the same batch in env units
    """
    if not isinstance(policy.action_space, spaces.Box):
        return actions
    low, high = bounds if bounds is not None else action_bounds(policy, actions.dtype, actions.device)  # type: ignore[misc]
    if policy.squash_output:
        return low + 0.5 * (actions + 1.0) * (high - low)
    return th.maximum(th.minimum(actions, high), low)
