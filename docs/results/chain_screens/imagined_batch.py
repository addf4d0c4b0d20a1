"""
The last imagined batch of a BAE run with the experiments' settings: the first steps of a few imagined
trajectories (actions, states, rewards) and each trajectory's imagined return, after ``--steps`` real steps.

    python docs/results/chain_screens/imagined_batch.py --env sb3_bae/Unichain100-v0 --dynamics ensemble --seed 6 --steps 100
"""

import argparse
import json

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the envs)
from sb3_bae.experiments.methods_bae import make_bae


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="sb3_bae/Unichain100-v0")
    parser.add_argument("--dynamics", default="ensemble")
    parser.add_argument("--seed", type=int, default=6)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--trajectories", type=int, default=5, help="trajectories printed")
    parser.add_argument("--first", type=int, default=12, help="imagined steps printed")
    parser.add_argument("--method-kwargs", type=json.loads, default={})
    args = parser.parse_args()
    th.set_num_threads(1)
    np.set_printoptions(precision=2, suppress=True, linewidth=200)

    env = make_vec_env(args.env, n_envs=1, seed=args.seed)
    model = make_bae(env, args.env, args.dynamics, args.seed, **args.method_kwargs)
    model.learn(args.steps)
    buffer = model.imagined_buffer
    if buffer is None:
        parser.error(f"no plan ran in {args.steps} real steps: the warm-up is {model.learning_starts} steps")
    shown = slice(0, args.trajectories)
    print(f"{args.env}, BAE {args.dynamics} seed {args.seed}, last plan before real step {args.steps}")
    print("imagination bounds (low, high):", *[bound.numpy() for bound in model.imagined_obs_bounds()])
    print(f"actions (rows: trajectories 0-{args.trajectories - 1}):\n", buffer.actions[: args.first, shown, 0].T)
    for dim in range(buffer.observations.shape[-1]):
        print(f"states, dimension {dim}:\n", buffer.observations[: args.first, shown, dim].T)
    print("rewards (information gain):\n", buffer.rewards[: args.first, shown].T)
    print("imagined return of every trajectory:", buffer.rewards.sum(0))


if __name__ == "__main__":
    main()
