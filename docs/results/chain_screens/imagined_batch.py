"""
The last imagined batch of a BAE run with the experiments' settings: the first steps of a few imagined
trajectories (actions, states, rewards) and each trajectory's imagined return, after ``--steps`` real steps.

    python docs/results/chain_screens/imagined_batch.py --env sb3_bae/Unichain100-v0 --dynamics ensemble --seed 6 --steps 100
"""

import argparse

import numpy as np
from planning_stats import add_run_arguments, trained_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(parser, seed=6)
    parser.add_argument("--trajectories", type=int, default=5, help="trajectories printed")
    parser.add_argument("--first", type=int, default=12, help="imagined steps printed")
    args = parser.parse_args()
    np.set_printoptions(precision=2, suppress=True, linewidth=200)

    model = trained_model(args)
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
