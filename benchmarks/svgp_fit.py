"""
The SVGP's fit with and without the collapsed-bound gradient (``SVGPDynamics(collapsed_fit=...)``), side by side
in one process: BAEPPO's SVGP after ``--n-data`` real Unichain transitions, then ``--repeats`` fits of
``--steps`` gradient steps each, the two settings alternating, one torch thread (medians)::

    OMP_NUM_THREADS=1 python benchmarks/svgp_fit.py
"""

import argparse
import statistics
import time

import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae import BAEPPO


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="sb3_bae/Unichain-v0")
    parser.add_argument("--n-data", type=int, default=100)
    parser.add_argument("--steps", type=int, default=50, help="gradient steps per fit")
    parser.add_argument("--repeats", type=int, default=10, help="timed fits per setting")
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {}
    for collapsed_fit in (True, False):
        model = BAEPPO(
            "MlpPolicy",
            make_vec_env(args.env, n_envs=1, seed=0),
            dynamics="svgp",
            dynamics_kwargs={"collapsed_fit": collapsed_fit},
            learning_starts=args.n_data,
            seed=0,
            device="cpu",
        )
        model.learn(args.n_data + 1)  # the warm-up data and a first fit (k-means of the inducing points)
        models[collapsed_fit] = model
    seconds: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.repeats):
        for collapsed_fit, model in models.items():
            start = time.perf_counter()
            model.dynamics.fit(model.transition_dataset, args.steps)
            seconds[collapsed_fit].append(time.perf_counter() - start)
    n = len(models[True].transition_dataset)
    print(f"env={args.env} n_data={n} steps={args.steps} repeats={args.repeats}; one torch thread (medians)\n")
    print("| collapsed_fit | fit (s) | per step (ms) |\n|---|---|---|")
    for collapsed_fit in (True, False):
        median = statistics.median(seconds[collapsed_fit])
        print(f"| {collapsed_fit} | {median:.3f} | {1e3 * median / args.steps:.2f} |")
    ratio = statistics.median(seconds[True]) / statistics.median(seconds[False])
    print(f"\ncollapsed / autograd: {ratio:.2f}")


if __name__ == "__main__":
    main()
