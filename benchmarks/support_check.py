"""
Time the support check of ``BAEPPO(imagined_support_radius=...)`` for one imagined step: whether each of K imagined
states lies within the radius of some visited state (``sb3_bae.bae.imagination._off_support``), against the
number of visited states, one torch thread::

    OMP_NUM_THREADS=1 python benchmarks/support_check.py
"""

import argparse
import time

import torch as th

from sb3_bae.bae.imagination import _off_support


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=10, help="imagined trajectories K")
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    th.set_num_threads(1)
    generator = th.Generator().manual_seed(0)
    print("| visited states | obs dim | ms per imagined step |")
    print("|---|---|---|")
    for n_visited, obs_dim in ((800, 2), (8000, 4)):  # a Unichain100 run's 400 steps, a U-maze run's 4000
        states = th.randn(args.rows, obs_dim, generator=generator)
        visited = th.randn(n_visited, obs_dim, generator=generator)
        inverse_radius = th.ones(obs_dim)
        for _ in range(10):
            _off_support(states, visited, inverse_radius)
        start = time.perf_counter()
        for _ in range(args.repeats):
            _off_support(states, visited, inverse_radius)
        print(f"| {n_visited} | {obs_dim} | {(time.perf_counter() - start) / args.repeats * 1000:.3f} |")


if __name__ == "__main__":
    main()
