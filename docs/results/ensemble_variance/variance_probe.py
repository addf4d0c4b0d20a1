"""
What BAE DeepEns's members believe about the noise of each state dimension, at chosen real steps of one run.

For every real transition in the dataset so far it prints, per state dimension: the size of the real state change
(and the largest),
the aleatoric and epistemic standard deviations the ensemble predicts for it (env units), and the error of the
members' mean; then each member's median log-variance over the data and the soft bounds on it (normalised units).
On noiseless dynamics (every env here) a well-fitted model predicts an aleatoric standard deviation far below the
typical change. Session 32 (docs/results/chain_screens/README.md)::

    python docs/results/ensemble_variance/variance_probe.py sb3_bae/PointUMaze-v1 0 600,1000
    python docs/results/ensemble_variance/variance_probe.py sb3_bae/PointUMaze-v1 0 1000 \
        --method-kwargs '{"dynamics_kwargs": {"learn_min_log_var": false}}'
"""

import argparse
import json

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.experiments.methods_bae import make_bae


def quantiles(values: th.Tensor) -> str:
    """10/50/90 % quantiles of each column of ``values (n, d)``."""
    rows = np.quantile(values.detach().numpy(), [0.1, 0.5, 0.9], axis=0).T
    return "  ".join("[" + " ".join(f"{q:.2g}" for q in row) + "]" for row in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("env")
    parser.add_argument("seed", type=int)
    parser.add_argument("steps", help="comma-separated real steps to probe at")
    parser.add_argument("--method-kwargs", default="{}", help="BAEPPO kwargs (JSON) over the experiments' settings")
    args = parser.parse_args()
    th.set_num_threads(1)
    model = make_bae(make_vec_env(args.env, n_envs=1, seed=args.seed), args.env, "ensemble", seed=args.seed,
                     **json.loads(args.method_kwargs))  # fmt: skip
    print(f"{args.env}, BAE DeepEns, seed {args.seed}, method kwargs {args.method_kwargs}")
    print("per state dimension, 10/50/90 % quantiles over the real transitions so far")
    for step in (int(s) for s in args.steps.split(",")):
        model.learn(step - model.num_timesteps, reset_num_timesteps=False)
        data, dynamics = model.transition_dataset, model.dynamics
        obs, actions, next_obs = data.observations, data.actions, data.next_observations
        prediction = dynamics.predict(obs, actions)
        _, inputs = dynamics._prepare(obs, actions)
        with th.no_grad():
            _, log_var = dynamics(inputs)  # (members, n, d), before any prediction floor
        print(f"step {step} ({len(obs)} transitions)")
        change = (next_obs - obs).abs()
        largest = " ".join(f"{value:.2g}" for value in change.max(0).values.tolist())
        print(f"  |real change|       {quantiles(change)}  largest {largest}")
        print(f"  aleatoric std       {quantiles(prediction.aleatoric_var.sqrt())}")
        print(f"  epistemic std       {quantiles(prediction.epistemic_var.sqrt())}")
        print(f"  |error of the mean| {quantiles((prediction.mean - next_obs).abs())}")
        for dim, row in enumerate(log_var.median(dim=1).values.T.tolist()):
            print(f"  dim {dim}: members' median log-variance {' '.join(f'{value:.1f}' for value in row)}")
        bounds = (dynamics.min_log_var, dynamics.max_log_var)
        low, high = (" ".join(f"{value:.2f}" for value in bound.tolist()) for bound in bounds)
        print(f"  soft bounds on the log-variance: min {low}; max {high}")


if __name__ == "__main__":
    main()
