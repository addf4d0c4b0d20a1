"""Batched imagined trajectories from the posterior predictive, written into an SB3 ``RolloutBuffer``.

Each column of the buffer is one imagined trajectory (``n_imagined`` per real env), so SB3's GAE never mixes
trajectories, and the value of the state reached at the horizon bootstraps each return.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_bae.dynamics.base import DynamicsModel

__all__ = ["ImaginationStats", "ImaginedRewardFn", "NonFiniteImaginationError", "TerminationFn", "imagine"]

# (obs, action, next_obs) -> reward (batch,) / terminated (batch,) bool, all torch tensors
ImaginedRewardFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]
TerminationFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]


class NonFiniteImaginationError(RuntimeError):
    """Raised when the dynamics model produces NaN or inf while imagining, despite the bounds."""


@dataclass
class ImaginationStats:
    """
    Summary of one imagination phase.

    :param eig_mean: mean information gain per imagined transition
    :param eig_max: largest information gain of an imagined transition
    :param imagined_return: mean undiscounted imagined return per trajectory
    :param n_transitions: number of imagined transitions
    """

    eig_mean: float
    eig_max: float
    imagined_return: float
    n_transitions: int


def imagine(
    policy: ActorCriticPolicy,
    dynamics: DynamicsModel,
    buffer: RolloutBuffer,
    start_obs: th.Tensor,
    obs_low: th.Tensor,
    obs_high: th.Tensor,
    eig_coef: float = 1.0,
    reward_fn: ImaginedRewardFn | None = None,
    termination_fn: TerminationFn | None = None,
    reward_bound: float = 1e3,
    real_step: int = 0,
    aleatoric: bool = True,
) -> ImaginationStats:
    """
    Fill ``buffer`` with ``buffer.n_envs`` imagined trajectories of ``buffer.buffer_size`` steps.

    All trajectories advance together: one policy forward pass and one dynamics prediction per imagined step.
    Actions come from the current policy, next states are draws from the posterior predictive, and each
    transition is rewarded ``eig_coef * EIG(s, a) + reward_fn(s, a, s')``. A trajectory that
    ``termination_fn`` ends restarts from its real start state (marked as an episode start, so GAE stops
    there). Imagined states are clipped to ``[obs_low, obs_high]`` and rewards to ``+-reward_bound`` so a policy
    cannot exploit an untrained model's extrapolation; a NaN or inf that appears anyway raises.

    :param policy: the actor-critic whose actions and values are used
    :param dynamics: the fitted dynamics model
    :param buffer: rollout buffer with ``n_envs`` = number of trajectories, ``buffer_size`` = horizon
    :param start_obs: start state of every trajectory, ``(n_trajectories, obs_dim)``
    :param obs_low: lower bound on imagined states, ``(obs_dim,)``
    :param obs_high: upper bound on imagined states, ``(obs_dim,)``
    :param eig_coef: weight of the information gain in the imagined reward
    :param reward_fn: extrinsic reward of imagined transitions, or None for none
    :param termination_fn: termination of imagined transitions, or None for never
    :param reward_bound: imagined rewards are clipped to ``[-reward_bound, reward_bound]``
    :param real_step: the real timestep, named in errors
    :param aleatoric: draw next states from the posterior predictive (True) or from the posterior of the latent
        dynamics only, without observation noise (False)
    :return: statistics of the imagined batch
    """
    n_trajectories, horizon = buffer.n_envs, buffer.buffer_size
    if start_obs.shape[0] != n_trajectories:
        raise ValueError(f"start_obs has {start_obs.shape[0]} rows but the buffer has {n_trajectories} columns")
    device = policy.device
    discrete = isinstance(buffer.action_space, spaces.Discrete)
    action_space = buffer.action_space
    buffer.reset()
    policy.set_training_mode(False)

    action_low = action_high = None
    if isinstance(action_space, spaces.Box):
        action_low = th.as_tensor(action_space.low, device=device)
        action_high = th.as_tensor(action_space.high, device=device)
    obs = start_obs.to(device=device, dtype=th.float32)
    episode_starts = np.ones(n_trajectories, dtype=np.float32)
    eig_sum, eig_max, reward_sum = 0.0, 0.0, th.zeros(n_trajectories, device=device)
    terminated = th.zeros(n_trajectories, dtype=th.bool, device=device)
    with th.no_grad(), dynamics.frozen():
        for step in range(horizon):
            actions, values, log_probs = policy(obs)
            model_actions = actions
            if action_low is not None and policy.squash_output:
                # torch version of ``policy.unscale_action``: from [-1, 1] to the action bounds
                model_actions = action_low + 0.5 * (actions + 1.0) * (action_high - action_low)
            elif action_low is not None:
                model_actions = actions.clamp(action_low, action_high)
            next_obs, information_gain = dynamics.step(
                obs.to(dynamics.device), model_actions.to(dynamics.device), aleatoric=aleatoric
            )
            next_obs, information_gain = next_obs.to(device, th.float32), information_gain.to(device, th.float32)
            if not (bool(th.isfinite(next_obs).all()) and bool(th.isfinite(information_gain).all())):
                raise NonFiniteImaginationError(
                    f"The dynamics model produced NaN/inf at imagined step {step} of real step {real_step}: "
                    "the model has diverged (check its training loss and inputs)."
                )
            next_obs = th.maximum(th.minimum(next_obs, obs_high), obs_low)
            rewards = eig_coef * information_gain
            if reward_fn is not None:
                rewards = rewards + reward_fn(obs, model_actions, next_obs).to(device, th.float32).reshape(-1)
            if not bool(th.isfinite(rewards).all()):
                raise NonFiniteImaginationError(
                    f"Non-finite imagined reward at imagined step {step} of real step {real_step}."
                )
            rewards = rewards.clamp(-reward_bound, reward_bound)
            terminated = (
                termination_fn(obs, model_actions, next_obs).to(device).reshape(-1).bool()
                if termination_fn is not None
                else th.zeros_like(terminated)
            )
            stored_actions = actions.cpu().numpy()
            if discrete:
                stored_actions = stored_actions.reshape(-1, 1)
            buffer.add(obs.cpu().numpy(), stored_actions, rewards.cpu().numpy(), episode_starts, values, log_probs)

            eig_sum += float(information_gain.sum())
            eig_max = max(eig_max, float(information_gain.max()))
            reward_sum += rewards
            episode_starts = terminated.cpu().numpy().astype(np.float32)
            obs = th.where(terminated.unsqueeze(-1), start_obs.to(device, th.float32), next_obs)
        last_values = policy.predict_values(obs)
    # A trajectory that terminated on its last step must not bootstrap from the restart state's value.
    buffer.compute_returns_and_advantage(last_values=last_values, dones=terminated.cpu().numpy())
    n_transitions = horizon * n_trajectories
    return ImaginationStats(
        eig_mean=eig_sum / n_transitions,
        eig_max=eig_max,
        imagined_return=float(reward_sum.mean()),
        n_transitions=n_transitions,
    )
