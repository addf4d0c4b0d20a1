"""
Count the torch operators one imagination phase dispatches, per imagined step (issue 12: on a CPU with batches of
ten rows the cost of an imagined step is the number of operators it launches, not their arithmetic).

Builds BAEPPO at the benchmark's Unichain settings (``benchmarks/planning_step.py``: K=10, J=200, 50 model steps,
100 real transitions), plans a few times, then records one more imagination phase with ``torch.profiler`` and
prints the operators by calls per imagined step, their self CPU time, and the total::

    OMP_NUM_THREADS=1 python benchmarks/imagination_ops.py --dynamics svgp
"""

import argparse

import torch as th
from stable_baselines3.common.env_util import make_vec_env
from torch.profiler import ProfilerActivity, profile

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae import BAEPPO
from sb3_bae.bae.imagination import imagine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dynamics", default="svgp")
    parser.add_argument("--env", default="sb3_bae/Unichain-v0")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--rows", type=int, default=40, help="operators to print")
    args = parser.parse_args()
    th.set_num_threads(1)
    model = BAEPPO(
        "MlpPolicy",
        make_vec_env(args.env, n_envs=1, seed=0),
        dynamics=args.dynamics,
        horizon=args.horizon,
        n_imagined=10,
        planning_epochs=5,
        model_train_steps=50,
        learning_rate=1e-3,
        learning_starts=100,
        seed=0,
        device="cpu",
    )
    model.learn(101)
    for _ in range(3):
        model.plan()
    # One more imagination phase with the fitted model, through the public pieces: the last plan's buffer, the
    # imagination bounds, and the latest real state as every trajectory's start.
    buffer = model.imagined_buffer
    start = model.transition_dataset.next_observations[-1:].repeat(buffer.n_envs, 1)
    low, high = model.imagined_obs_bounds()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        imagine(model.policy, model.dynamics, buffer, start, low, high)
    events = sorted(prof.key_averages(), key=lambda event: -event.count)
    print(f"{args.dynamics} on {args.env}, J={args.horizon}: operators per imagined step (nested calls included)")
    print("| operator | calls per step | self CPU (ms, whole phase) |")
    print("|---|---|---|")
    for event in events[: args.rows]:
        print(f"| {event.key} | {event.count / args.horizon:.2f} | {event.self_cpu_time_total / 1000:.2f} |")
    aten = sum(event.count for event in events if event.key.startswith("aten::"))
    print(f"\naten calls per imagined step: {aten / args.horizon:.1f}")


if __name__ == "__main__":
    main()
