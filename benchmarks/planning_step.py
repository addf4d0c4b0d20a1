"""Time one active real step of BAEPPO against SB3's own ``PPO.train()`` on a batch of the same size.

One active step = fit the dynamics model + imagine K x J transitions + the PPO update on them. The reference
is plain ``PPO.train()`` with the same epochs and minibatch size on a rollout of K x J transitions, in the same
process. Usage::

    OMP_NUM_THREADS=1 python benchmarks/planning_step.py --dynamics svgp deep_kernel ensemble --repeats 5
"""

import argparse
import time

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401
from sb3_bae import BAEPPO


def time_ppo_train(env_id: str, batch: int, n_epochs: int, batch_size: int, repeats: int) -> float:
    """Median seconds of ``PPO.train()`` on a full rollout buffer of ``batch`` real transitions."""
    ppo = PPO(
        "MlpPolicy",
        make_vec_env(env_id, n_envs=1, seed=0),
        n_steps=batch,
        n_epochs=n_epochs,
        batch_size=batch_size,
        device="cpu",
    )
    ppo.learn(batch)  # fills the buffer once (and trains once: warm-up)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        ppo.train()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def time_active_step(env_id: str, dynamics: str, n_data: int, horizon: int, n_imagined: int, n_epochs: int, batch_size: int,
                     model_train_steps: int, repeats: int) -> dict[str, float]:  # fmt: skip
    """Median seconds of one planning phase (fit, imagine, update) after ``n_data`` real transitions."""
    model = BAEPPO(
        "MlpPolicy",
        make_vec_env(env_id, n_envs=1, seed=0),
        dynamics=dynamics,
        horizon=horizon,
        n_imagined=n_imagined,
        planning_epochs=n_epochs,
        planning_batch_size=batch_size,
        model_train_steps=model_train_steps,
        learning_starts=n_data,
        seed=0,
        device="cpu",
    )
    model.learn(n_data + 1)  # warm-up data plus one planning phase (excluded: first-fit initialisation)
    phases = {"fit": [], "imagine": [], "update": []}
    for _ in range(repeats):
        before = dict(model.timings)
        model.plan()
        for phase in phases:
            phases[phase].append(model.timings[phase] - before[phase])
    result = {phase: float(np.median(values)) for phase, values in phases.items()}
    result["total"] = sum(result.values())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="sb3_bae/Unichain-v0")
    parser.add_argument("--dynamics", nargs="+", default=["svgp", "deep_kernel", "ensemble"])
    parser.add_argument("--n-data", type=int, default=100, help="real transitions in the dataset when timing")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--n-imagined", type=int, default=10)
    parser.add_argument("--model-train-steps", type=int, default=50)
    parser.add_argument("--settings", nargs="+", default=["10x64", "5x500"], help="PPO epochs x minibatch size pairs")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)

    batch = args.horizon * args.n_imagined
    print(f"env={args.env} K={args.n_imagined} J={args.horizon} (batch {batch}), n_data={args.n_data}, "
          f"model_train_steps={args.model_train_steps}, torch threads=1\n")  # fmt: skip
    print("| dynamics | epochs x minibatch | fit (s) | imagine (s) | update (s) | active step (s) | PPO.train() (s) | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for setting in args.settings:
        n_epochs, batch_size = (int(v) for v in setting.split("x"))
        reference = time_ppo_train(args.env, batch, n_epochs, batch_size, args.repeats)
        for dynamics in args.dynamics:
            step = time_active_step(args.env, dynamics, args.n_data, args.horizon, args.n_imagined, n_epochs, batch_size,
                                    args.model_train_steps, args.repeats)  # fmt: skip
            print(
                f"| {dynamics} | {n_epochs} x {batch_size} | {step['fit']:.3f} | {step['imagine']:.3f} | {step['update']:.3f} "
                f"| {step['total']:.3f} | {reference:.3f} | {step['total'] / reference:.2f}x |"
            )


if __name__ == "__main__":
    main()
