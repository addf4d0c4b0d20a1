"""
What BAE GP's SVGP has learned about a maze after some real steps: the lengthscale of each input for each output,
the outputscales and the noise variances (normalised units), and how well a linear model of (s, a) predicts
each state change under random actions. Any other env works too (without the linear model where the actions
are discrete), e.g. to see whether a bound on the lengthscales would bind there.

    python docs/results/medium_maze/gp_hyperparameters.py --steps 800
    python docs/results/medium_maze/gp_hyperparameters.py --steps 800 --method-kwargs '{"dynamics_kwargs": {"n_inducing": 60}}'
    python docs/results/medium_maze/gp_hyperparameters.py --env sb3_bae/Unichain100-v0 --steps 200
"""

import argparse
import json

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the envs)
from sb3_bae.experiments.methods_bae import make_bae

NAMES = ["x", "y", "vx", "vy", "ax", "ay"]


def linear_fit(env_id: str, steps: int, seed: int) -> list[str]:
    """
    R^2 of a least-squares linear model of s' - s on (s, a, 1), under uniformly random actions, and how its
    residuals are spread: a few large ones (contacts with the walls) against small ones everywhere (free motion).
    """
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows, deltas = [], []
    for _ in range(steps):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append(np.concatenate([obs, action]))
        deltas.append(next_obs - obs)
        obs = env.reset()[0] if terminated or truncated else next_obs
    design = np.c_[np.array(rows), np.ones(len(rows))]
    deltas = np.array(deltas)
    lines = []
    for j, name in enumerate(["dx", "dy", "dvx", "dvy"]):
        coef, *_ = np.linalg.lstsq(design, deltas[:, j], rcond=None)
        residual = deltas[:, j] - design @ coef
        r2 = 1.0 - np.mean(residual**2) / deltas[:, j].var()
        squares = np.sort(residual**2)[::-1]
        top_share = squares[: max(len(squares) // 10, 1)].sum() / squares.sum()
        median_ratio = np.median(np.abs(residual)) / deltas[:, j].std()
        lines.append(
            f"{name}: linear R^2 {r2:.3f}; the largest 10% of the residuals carry {top_share:.0%} of their squares; "
            f"median |residual| {median_ratio:.3f} std"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="sb3_bae/PointOpenMediumMaze-v0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--method-kwargs", type=json.loads, default={})
    args = parser.parse_args()
    th.set_num_threads(1)
    np.set_printoptions(precision=3, suppress=True)

    env = make_vec_env(args.env, n_envs=1, seed=args.seed)
    model = make_bae(env, args.env, "svgp", args.seed, **args.method_kwargs)
    model.learn(args.steps)
    head = model.dynamics.head
    print(f"{args.env}, BAE GP seed {args.seed}, after {args.steps} real steps, {args.method_kwargs or 'default settings'}")
    maze = head.n_outputs == 4 and head.input_dim == 6
    rows = "dx dy dvx dvy; columns " + " ".join(NAMES) if maze else "one per state dimension; columns [s, enc(a)]"
    print("lengthscales (normalised inputs): rows " + rows)
    print(head.kernel.lengthscale.detach().reshape(head.n_outputs, -1).numpy())
    print("outputscales", head.kernel.outputscale.detach().reshape(-1).numpy())
    print("noise variances", head.noise.detach().numpy())
    print("input std of the data (env units)", model.dynamics.input_normalizer.std.numpy())
    if maze:
        print("under random actions, 3000 steps:", "; ".join(linear_fit(args.env, 3000, args.seed)))


if __name__ == "__main__":
    main()
