"""Batched imagined trajectories from the posterior predictive, written into an SB3 ``RolloutBuffer``.

Each column of the buffer is one imagined trajectory (``n_imagined`` per real env), so SB3's GAE never mixes
trajectories, and the value of the state reached at the horizon bootstraps each return.

The loop keeps everything on torch tensors: one action draw and one dynamics step per imagined step, written
into preallocated ``(horizon, n_trajectories, ...)`` tensors. Values and log-probabilities, which the next
state does not depend on, are computed afterwards in one batched pass, and the buffer is filled once.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_bae.bae.policies import action_bounds, log_prob_and_values, sample_actions, to_env_actions
from sb3_bae.dynamics.base import DynamicsModel

__all__ = [
    "ImaginationStats",
    "ImaginedRewardFn",
    "NonFiniteImaginationError",
    "TerminationFn",
    "imagine",
    "spread_states",
]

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


def spread_states(states: th.Tensor, n: int, max_candidates: int = 2048) -> th.Tensor:
    """
    ``n`` rows of ``states`` spread over the region they cover, whatever their density: greedy farthest-point
    selection (a random first row, then each time the row farthest from those chosen) in units of each
    dimension's standard deviation, over a random subset of at most ``max_candidates`` rows. A region where the
    agent spent many steps weighs no more than one it passed once, and the rows at the edges of the visited
    region (its frontier) come first. Uses torch's global random state.

    :param states: ``(N, obs_dim)`` with ``N >= 1``
    :param n: number of rows to return, at least 1; once every distinct candidate is chosen, the chosen rows
        are used again in the order they were chosen
    :param max_candidates: the selection is ``O(n * max_candidates)``
    :return: ``(n, obs_dim)``
    """
    if len(states) == 0:
        raise ValueError("spread_states needs at least one state")
    if n < 1:
        raise ValueError(f"spread_states needs n >= 1, got {n}")
    candidates = states[th.randperm(len(states))[:max_candidates]] if len(states) > max_candidates else states
    scaled = candidates / candidates.std(dim=0, unbiased=False).clamp_min(1e-8)
    chosen = [int(th.randint(len(candidates), ()))]
    distance = (scaled - scaled[chosen[0]]).pow(2).sum(-1)
    while len(chosen) < n and bool(distance.max() > 0):
        chosen.append(int(distance.argmax()))
        distance = th.minimum(distance, (scaled - scaled[chosen[-1]]).pow(2).sum(-1))
    distinct = len(chosen)
    chosen += [chosen[i % distinct] for i in range(n - distinct)]
    return candidates[th.tensor(chosen)]


def _off_support(states: th.Tensor, visited: th.Tensor, inverse_radius: th.Tensor) -> th.Tensor:
    """``(batch, 1)``: whether each state lies farther than the radius, in some dimension, from every visited one."""
    distance = ((states.unsqueeze(1) - visited.unsqueeze(0)).abs() * inverse_radius).amax(dim=-1)
    return (distance.amin(dim=1) > 1.0).unsqueeze(-1)


def _first_false(flags: th.Tensor) -> int:
    return int(th.nonzero(~flags)[0, 0])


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
    out_of_bounds: Literal["clip", "stay"] = "clip",
    stop_gain: float | None = None,
    support: tuple[th.Tensor, th.Tensor] | None = None,
) -> ImaginationStats:
    """
    Fill ``buffer`` with ``buffer.n_envs`` imagined trajectories of ``buffer.buffer_size`` steps.

    All trajectories advance together: one action draw and one dynamics prediction per imagined step.
    Actions come from the current policy, next states are draws from the posterior predictive, and each
    transition is rewarded ``eig_coef * EIG(s, a) + reward_fn(s, a, s')``. A trajectory that
    ``termination_fn`` ends restarts from its real start state (marked as an episode start, so GAE stops
    there). Imagined states are kept within ``[obs_low, obs_high]`` (see ``out_of_bounds``) and rewards within
    ``+-reward_bound`` so a policy
    cannot exploit an untrained model's extrapolation; a NaN or inf that appears anyway raises, naming the
    first imagined step it appeared at.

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
    :param out_of_bounds: what happens to a predicted next state outside ``[obs_low, obs_high]``: ``"clip"``,
        each dimension is clipped to its bound; ``"stay"``, the trajectory stays at its current state (the
        transition is still rewarded with its information gain). Clipping dimensions one by one can make a
        state that no real state resembles (e.g. off a curve that the observations lie on), where a model
        disagrees with itself at its maximum; staying keeps the imagined states among those the model knows
    :param stop_gain: a transition whose information gain exceeds this many nats ends its trajectory, which is
        rewarded for that transition and restarts from its start state, as ``termination_fn`` ends one: what lies past
        a transition the model cannot predict is the model's own invention, and a planner that could keep
        collecting gain there learns to wander in it (e.g. off the set of states that the dynamics can reach)
        instead of going to where the unknown begins. ``None``: never
    :param support: ``(visited_states (N, obs_dim), radius (obs_dim,))``: a predicted next state that lies
        farther than ``radius`` (in some dimension) from every visited state is not taken, the trajectory
        staying at its current state (the transition is still rewarded with its gain); a dimension whose radius
        is 0 (it never changed within a transition) is not constrained. With the largest one-step
        change seen as the radius, imagination reaches one step past the visited states and no further: a
        model's small errors, compounded step after step, cannot carry a trajectory to states that no real one
        resembles (e.g. off the curve that the observations lie on), where the model is most uncertain and
        the planner would be rewarded for its own invention. ``None``: no such constraint
    :return: statistics of the imagined batch
    """
    if out_of_bounds not in ("clip", "stay"):
        raise ValueError(f"out_of_bounds must be 'clip' or 'stay', got {out_of_bounds!r}")
    if stop_gain is not None and not stop_gain > 0:
        raise ValueError(f"stop_gain must be positive or None, got {stop_gain!r}")
    n_trajectories, horizon = buffer.n_envs, buffer.buffer_size
    if start_obs.shape[0] != n_trajectories:
        raise ValueError(f"start_obs has {start_obs.shape[0]} rows but the buffer has {n_trajectories} columns")
    device = policy.device
    buffer.reset()
    policy.set_training_mode(False)

    start_obs = start_obs.to(device=device, dtype=th.float32)
    obs_low, obs_high = obs_low.to(device, th.float32), obs_high.to(device, th.float32)
    states = th.empty((horizon, *start_obs.shape), device=device)
    actions_seen: list[th.Tensor] = []
    rewards = th.empty((horizon, n_trajectories), device=device)
    information_gain = th.empty((horizon, n_trajectories), device=device)
    model_finite = th.empty(horizon, dtype=th.bool, device=device)
    episode_starts = th.zeros((horizon, n_trajectories), device=device)
    episode_starts[0] = 1.0
    terminated = th.zeros(n_trajectories, dtype=th.bool, device=device)
    obs = start_obs
    model_device = dynamics.device
    # Hoisted out of the loop: the action bounds do not change while imagining.
    bounds = action_bounds(policy, th.float32, device)
    if support is not None:
        visited, radius = support[0].to(device, th.float32), support[1].to(device, th.float32)
        obs_dim = start_obs.shape[1]
        if visited.ndim != 2 or visited.shape[0] == 0 or visited.shape[1] != obs_dim:
            raise ValueError(f"support needs visited states of shape (N >= 1, {obs_dim}), got {tuple(visited.shape)}")
        if radius.shape != (obs_dim,) or not bool((radius >= 0).all()):
            raise ValueError(f"support needs a non-negative radius of shape ({obs_dim},), got {radius}")
        inverse_radius = th.where(radius > 0, 1.0 / radius, th.zeros_like(radius))
    # Whether trajectories can end before the horizon (and restart from their start state).
    ending = termination_fn is not None or stop_gain is not None
    with th.no_grad(), dynamics.frozen():
        for step in range(horizon):
            states[step] = obs
            actions = sample_actions(policy, obs)
            model_actions = to_env_actions(policy, actions, bounds)
            next_obs, gain = dynamics.step(obs.to(model_device), model_actions.to(model_device), aleatoric=aleatoric)
            next_obs, gain = next_obs.to(device, th.float32), gain.to(device, th.float32)
            # Rows whose predicted step is not taken: the trajectory stays at its current state.
            rejected = None
            if out_of_bounds == "clip":
                next_obs = th.maximum(th.minimum(next_obs, obs_high), obs_low)
            else:
                rejected = ((next_obs < obs_low) | (next_obs > obs_high)).any(dim=-1, keepdim=True)
            if support is not None:
                off_support = _off_support(next_obs, visited, inverse_radius)
                rejected = off_support if rejected is None else rejected | off_support
            if rejected is not None:
                # A non-finite prediction is kept, so that the checks after the loop name it.
                rejected &= th.isfinite(next_obs).all(dim=-1, keepdim=True)
                next_obs = th.where(rejected, obs, next_obs)
            # Checked after the loop (a check here would synchronise at every step), on the bounded state as in
            # the stored states: NaN survives the bounds, an infinite prediction does not. Without endings it
            # shows in the next stored state; a restart would hide it, so then it is recorded here.
            if ending:
                model_finite[step] = th.isfinite(next_obs).all()
            reward = eig_coef * gain
            if reward_fn is not None:
                extrinsic = reward_fn(obs, model_actions, next_obs)
                reward = reward + th.as_tensor(extrinsic, dtype=th.float32, device=device).reshape(-1)
            actions_seen.append(actions)
            rewards[step] = reward
            information_gain[step] = gain
            if ending:
                if termination_fn is not None:
                    terminated = th.as_tensor(termination_fn(obs, model_actions, next_obs), device=device).reshape(-1).bool()
                    if stop_gain is not None:
                        terminated = terminated | (gain > stop_gain)
                else:
                    terminated = gain > stop_gain
                if step + 1 < horizon:
                    episode_starts[step + 1] = terminated.float()
                next_obs = th.where(terminated.unsqueeze(-1), start_obs, next_obs)
            obs = next_obs

        if not ending:
            reached = th.cat([states[1:], obs.unsqueeze(0)])
            model_finite = th.isfinite(reached).flatten(1).all(dim=1)
        model_finite &= th.isfinite(information_gain).all(dim=1)
        if not bool(model_finite.all()):
            raise NonFiniteImaginationError(
                f"The dynamics model produced NaN/inf at imagined step {_first_false(model_finite)} of real step "
                f"{real_step}: the model has diverged (check its training loss and inputs)."
            )
        rewards_finite = th.isfinite(rewards).all(dim=1)
        if not bool(rewards_finite.all()):
            raise NonFiniteImaginationError(
                f"Non-finite imagined reward at imagined step {_first_false(rewards_finite)} of real step {real_step}."
            )
        rewards = rewards.clamp(-reward_bound, reward_bound)
        flat_actions = th.cat(actions_seen)
        log_probs, values = log_prob_and_values(policy, states.reshape(horizon * n_trajectories, -1), flat_actions)
        last_values = policy.predict_values(obs)

    discrete = isinstance(buffer.action_space, spaces.Discrete)
    buffer.observations[:] = states.cpu().numpy().reshape(buffer.observations.shape)
    stored_actions = flat_actions.cpu().numpy()
    buffer.actions[:] = (stored_actions.reshape(-1, 1) if discrete else stored_actions).reshape(buffer.actions.shape)
    buffer.rewards[:] = rewards.cpu().numpy()
    buffer.episode_starts[:] = episode_starts.cpu().numpy()
    buffer.values[:] = values.reshape(horizon, n_trajectories).cpu().numpy()
    buffer.log_probs[:] = log_probs.reshape(horizon, n_trajectories).cpu().numpy()
    buffer.pos, buffer.full = horizon, True
    # A trajectory that terminated on its last step must not bootstrap from the restart state's value.
    buffer.compute_returns_and_advantage(last_values=last_values, dones=terminated.cpu().numpy().astype(np.float32))
    n_transitions = horizon * n_trajectories
    return ImaginationStats(
        eig_mean=float(information_gain.mean()),
        eig_max=float(information_gain.max()),
        imagined_return=float(rewards.sum(0).mean()),
        n_transitions=n_transitions,
    )
