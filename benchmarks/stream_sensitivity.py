"""How much a BAE method's solved count depends on its random stream rather than on the algorithm.

Runs a method with the suite's runner (one episode, stop at the goal) on seeds 0..N-1, with ``--extra-draws``
(default 1) extra torch draws before ``learn``: the same algorithm and settings, another stream of random
numbers. Comparing the solved counts of the normal and the shifted runs of one tree, and of two trees, tells
seed noise from a regression.
Works on any checkout whose ``sb3_bae`` the ``PYTHONPATH`` points at (e.g. a baseline worktree)::

    OMP_NUM_THREADS=1 PYTHONPATH=/tmp/baseline python benchmarks/stream_sensitivity.py bae_deep_kernel \\
        sb3_bae/Unichain-v0 results/stream/dk_base.jsonl --seeds 20
"""

import argparse
import json
import statistics

import torch as th


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("method", help="a suite method, e.g. bae_deep_kernel")
    parser.add_argument("env_id")
    parser.add_argument("out", help="JSON-lines file, appended to (seeds already in it are skipped)")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--timesteps", type=int, default=200)
    parser.add_argument("--extra-draws", type=int, default=1, help="torch draws before learn (another stream each)")
    args = parser.parse_args()
    th.set_num_threads(1)

    from sb3_bae.bae import bae_ppo
    from sb3_bae.experiments.runner import run_single

    learn = bae_ppo.BAEPPO.learn

    def shifted_learn(self, *learn_args, **learn_kwargs):
        th.rand(args.extra_draws)  # extra draws: every later torch draw comes from another part of the stream
        return learn(self, *learn_args, **learn_kwargs)

    bae_ppo.BAEPPO.learn = shifted_learn
    try:
        with open(args.out) as file:
            done = {json.loads(line)["seed"] for line in file if line.strip()}
    except FileNotFoundError:
        done = set()
    for seed in range(args.seeds):
        if seed in done:
            continue
        result = run_single(args.method, args.env_id, seed, args.timesteps, stop_at_goal=True)
        with open(args.out, "a") as file:
            file.write(
                json.dumps({"seed": seed, "steps_to_goal": result.steps_to_goal, "coverage": result.coverage[-1]}) + "\n"
            )
    with open(args.out) as file:
        rows = [json.loads(line) for line in file if line.strip()]
    steps = [row["steps_to_goal"] for row in rows if row["steps_to_goal"] is not None]
    median = statistics.median(steps) if steps else "-"
    print(f"{args.method} on {args.env_id}: {len(steps)}/{len(rows)} solved, median steps to goal {median}")


if __name__ == "__main__":
    main()
