"""
What ``EnsembleDynamics(mean_head="least_squares")`` adds to a fit: the ensemble's fit of ``--steps`` gradient steps
with the solve and without it, side by side in one process, on ``--n-data`` random transitions of a state and action
of the U-maze's sizes (4 and 2), at several data sizes, one torch thread (medians of ``--repeats`` alternating fits).
The solve runs on at most ``MEAN_HEAD_ROWS`` transitions; ``--no-cap`` times it on all of them::

    OMP_NUM_THREADS=1 python benchmarks/ensemble_mean_head.py
    OMP_NUM_THREADS=1 python benchmarks/ensemble_mean_head.py --no-cap
"""

import argparse
import statistics
import time

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_bae.dynamics import ensemble as ensemble_module
from sb3_bae.dynamics.ensemble import EnsembleDynamics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-data", type=int, nargs="+", default=[100, 400, 1000, 4000])
    parser.add_argument("--steps", type=int, default=50, help="gradient steps per fit")
    parser.add_argument("--repeats", type=int, default=5, help="timed fits per setting and data size")
    parser.add_argument("--no-cap", action="store_true", help="solve on all the data (no MEAN_HEAD_ROWS)")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.no_cap:
        ensemble_module.MEAN_HEAD_ROWS = max(args.n_data)
    obs_space, action_space = spaces.Box(-5.0, 5.0, (4,)), spaces.Box(-1.0, 1.0, (2,))
    settings = {"prior_scale": 1.0, "prior_function": "fourier", "variance_floor": "residual"}
    cap = "none" if args.no_cap else ensemble_module.MEAN_HEAD_ROWS
    print(f"{args.steps} gradient steps per fit, one torch thread, medians of {args.repeats} fits; solved rows: at most {cap}")
    print()
    print("| transitions | fit, gradient head (s) | fit, least-squares head (s) | the solve's share |")
    print("|---|---|---|---|")
    rng = np.random.default_rng(0)
    for n_data in args.n_data:
        obs, actions = rng.normal(size=(n_data, 4)), rng.uniform(-1, 1, size=(n_data, 2))
        next_obs = obs + 0.1 * actions.repeat(2, axis=1)
        models = {}
        for head in ("gradient", "least_squares"):
            th.manual_seed(0)
            model = EnsembleDynamics(obs_space, action_space, mean_head=head, **settings)
            dataset = model.make_dataset()
            dataset.add(obs, actions, next_obs)
            model.fit(dataset, args.steps)  # untimed: the first fit
            models[head] = (model, dataset)
        seconds: dict[str, list[float]] = {head: [] for head in models}
        for _ in range(args.repeats):
            for head, (model, dataset) in models.items():
                start = time.perf_counter()
                model.fit(dataset, args.steps)
                seconds[head].append(time.perf_counter() - start)
        plain, solved = (statistics.median(seconds[head]) for head in ("gradient", "least_squares"))
        print(f"| {n_data} | {plain:.4f} | {solved:.4f} | {(solved - plain) / solved:.0%} |")


if __name__ == "__main__":
    main()
