"""
What a BAE agent believes along the Unichain, step by step: a diagnostic for runs that stall.

``ChainProfileCallback`` records, every ``every`` real steps (right after that step's planning update), the
dynamics model's information gain and predicted move for each action in every chain state (at the noiseless
observation), the policy's probability of "right" per state, and where the imagined trajectories of the
last planning phase went. Command line::

    python -m sb3_bae.experiments.unichain_profile --dynamics deep_kernel --seed 0 --steps 60 --every 5

prints one block per recorded step (states sub-sampled by ``--stride``); ``--method-kwargs`` takes BAEPPO
keyword arguments as JSON, e.g. ``'{"imagined_sampling": "epistemic"}'``.
"""

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO
from sb3_bae.envs.unichain import UnichainEnv
from sb3_bae.experiments.methods_bae import bae_settings

__all__ = ["ChainProfile", "ChainProfileCallback", "main", "profile_run"]

ACTION_NAMES = ("left", "stay", "right")


@dataclass
class ChainProfile:
    """
    The agent's view of the chain after one real step.

    :param step: real step
    :param state: the true state the agent is in
    :param visited: sorted true states visited so far
    :param information_gain: ``(3, n_states)`` EIG of each action in each state
    :param predicted_move: ``(3, n_states)`` predicted mean change of the state index per action
    :param aleatoric_var: ``(obs_dim,)`` learned noise variance (env units) at the current state, action "stay"
    :param prob_right: ``(n_states,)`` the policy's probability of "right" per state
    :param imagined_states: quantiles (5, 25, 50, 75, 95 %) of the state index over the imagined batch
    """

    step: int
    state: int
    visited: list[int]
    information_gain: np.ndarray
    predicted_move: np.ndarray
    aleatoric_var: np.ndarray
    prob_right: np.ndarray
    imagined_states: np.ndarray

    def format(self, stride: int = 3) -> str:
        """A text block, every ``stride``-th state."""
        columns = slice(None, None, stride)

        def rounded(values: np.ndarray, digits: int) -> list[float]:
            return np.round(np.asarray(values, dtype=np.float64), digits).tolist()

        lines = [
            f"step {self.step}: state {self.state}, visited {len(self.visited)} states "
            f"[{self.visited[0]}, {self.visited[-1]}], noise var {rounded(self.aleatoric_var, 4)}",
            f"  imagined state quantiles (5/25/50/75/95%): {rounded(self.imagined_states, 1)}",
            f"  states            {np.arange(self.prob_right.shape[0])[columns].tolist()}",
        ]
        for index, name in enumerate(ACTION_NAMES):
            if name != "stay":
                lines.append(f"  EIG({name:5s})       {rounded(self.information_gain[index, columns], 2)}")
                lines.append(f"  move({name:5s})      {rounded(self.predicted_move[index, columns], 1)}")
        lines.append(f"  pi(right)         {rounded(self.prob_right[columns], 2)}")
        return "\n".join(lines)


class ChainProfileCallback(BaseCallback):
    """
    Record a ``ChainProfile`` every ``every`` real steps of a ``BAEPPO`` run on a single Unichain env.

    :param every: record at real steps that are multiples of this (after the warm-up)
    :param verbose: 1 prints each profile as it is recorded
    :param stride: state sub-sampling of the printed profiles
    """

    def __init__(self, every: int = 5, verbose: int = 0, stride: int = 3) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be positive, got {every}")
        self.every = every
        self.stride = stride
        self.profiles: list[ChainProfile] = []
        self._visited: set[int] = set()

    def _init_callback(self) -> None:
        if not isinstance(self.model, BAEPPO):
            raise TypeError(f"ChainProfileCallback needs a BAEPPO model, got {type(self.model).__name__}")
        chain = self.training_env.get_attr("unwrapped")[0]  # type: ignore[union-attr]
        if not isinstance(chain, UnichainEnv):
            raise TypeError(f"ChainProfileCallback needs a Unichain env, got {type(chain).__name__}")
        self.chain = chain

    def _on_step(self) -> bool:
        self._visited.add(int(self.locals["infos"][0]["state"]))
        model = self.model
        assert isinstance(model, BAEPPO)
        if self.num_timesteps % self.every != 0 or self.num_timesteps <= model.learning_starts:
            return True
        self.profiles.append(self._profile(model))
        if self.verbose:
            print(self.profiles[-1].format(self.stride))
        return True

    @th.no_grad()
    def _profile(self, model: BAEPPO) -> ChainProfile:
        n_states = self.chain.n_states
        obs = th.as_tensor(self.chain.encode(np.arange(n_states)), device=model.device)
        per_state = 2 * np.pi / n_states  # theta per state
        gains, moves = [], []
        for action in range(3):
            actions = th.full((n_states,), action, device=model.device)
            prediction = model.dynamics.predict(obs, actions)
            gains.append(model.dynamics.information_gain(obs, actions).cpu().numpy())
            moves.append(((prediction.mean[:, 0] - obs[:, 0]) / per_state).cpu().numpy())
        state = int(self.chain.state)
        noise = model.dynamics.predict(obs[state : state + 1], th.ones(1, device=model.device)).aleatoric_var[0]
        probs = model.policy.get_distribution(obs).distribution.probs[:, 2]  # type: ignore[attr-defined]
        buffer = model.imagined_buffer
        imagined = buffer.observations.reshape(-1, obs.shape[1])[:, 0] / per_state
        return ChainProfile(
            step=self.num_timesteps,
            state=state,
            visited=sorted(self._visited),
            information_gain=np.stack(gains),
            predicted_move=np.stack(moves),
            aleatoric_var=noise.cpu().numpy(),
            prob_right=probs.cpu().numpy(),
            imagined_states=np.quantile(imagined, [0.05, 0.25, 0.5, 0.75, 0.95]),
        )


def profile_run(
    env_id: str = "sb3_bae/Unichain-v0",
    dynamics: str = "deep_kernel",
    seed: int = 0,
    steps: int = 60,
    every: int = 5,
    verbose: int = 0,
    stride: int = 3,
    **method_kwargs: Any,
) -> list[ChainProfile]:
    """
    Run BAEPPO with the experiments' settings on a Unichain and record its profiles.

    :param env_id: a Unichain env id
    :param dynamics: dynamics model name
    :param seed: seed of the env and the agent
    :param steps: real steps (the run does not stop at the goal)
    :param every: record every this many real steps
    :param verbose: 1 prints each profile
    :param stride: state sub-sampling of the printed profiles
    :param method_kwargs: BAEPPO keyword arguments overriding the experiments' settings
    :return: the profiles
    """
    env = make_vec_env(env_id, n_envs=1, seed=seed)
    model = BAEPPO(
        "MlpPolicy", env, dynamics=dynamics, seed=seed, device="cpu", **bae_settings(env_id, dynamics, **method_kwargs)
    )
    callback = ChainProfileCallback(every, verbose, stride)
    model.learn(steps, callback=callback)
    return callback.profiles


def main(argv: Sequence[str] | None = None) -> None:
    """
    Command-line entry point (see the module docstring).

    :param argv: arguments, ``None`` for ``sys.argv``
    """
    parser = argparse.ArgumentParser(description="Print what a BAE agent believes along the Unichain.")
    parser.add_argument("--env", default="sb3_bae/Unichain-v0", help="a Unichain env id")
    parser.add_argument("--dynamics", default="deep_kernel", help="dynamics model name")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=60, help="real steps")
    parser.add_argument("--every", type=int, default=5, help="print every this many real steps")
    parser.add_argument("--stride", type=int, default=3, help="print every this many states")
    parser.add_argument("--method-kwargs", type=json.loads, default={}, help="BAEPPO kwargs as JSON")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    profile_run(args.env, args.dynamics, args.seed, args.steps, args.every, 1, args.stride, **args.method_kwargs)


if __name__ == "__main__":
    main()
