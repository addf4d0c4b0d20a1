"""Time one active real step of BAEPPO (fit + imagine + planning update), against SB3's ``PPO.train()`` and
against another checkout of this package (a baseline commit), side by side.

One active step = fit the dynamics model + imagine K x J transitions + the PPO update on them. Defaults are
the paper's Unichain settings with the experiments' own (K=10, J=200, 50 model steps, 5 planning epochs,
learning rate 1e-3, 100 real transitions in the dataset). Each tree is timed in its own process with one
torch thread, and the processes alternate (``--rounds``), so that both see the same machine load::

    git worktree add /tmp/baseline 0929958
    OMP_NUM_THREADS=1 python benchmarks/planning_step.py --baseline-tree /tmp/baseline --rounds 3

Without ``--baseline-tree`` it times this tree only, and ``--ppo-reference`` adds plain ``PPO.train()`` on a
rollout of K x J transitions with the same epochs and minibatch size. ``--this-tree-steps svgp=10`` gives
this tree's model other fit steps than the baseline's (to compare each tree at its experiments' settings),
and ``--profile 25`` prints each tree's cProfile (cumulative time, top 25 rows) of the timed planning phases.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PHASES = ("fit", "imagine", "update")


def time_active_step(env_id: str, dynamics: str, n_data: int, horizon: int, n_imagined: int, planning_epochs: int,
                     model_train_steps: int, learning_rate: float, repeats: int,
                     profile_rows: int = 0) -> dict[str, float]:  # fmt: skip
    """Median seconds per phase of one planning phase after ``n_data`` real transitions (in this process)."""
    import cProfile
    import pstats

    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_bae  # noqa: F401  (registers the environments)
    from sb3_bae import BAEPPO

    th.set_num_threads(1)
    model = BAEPPO(
        "MlpPolicy",
        make_vec_env(env_id, n_envs=1, seed=0),
        dynamics=dynamics,
        horizon=horizon,
        n_imagined=n_imagined,
        planning_epochs=planning_epochs,
        model_train_steps=model_train_steps,
        learning_rate=learning_rate,
        learning_starts=n_data,
        seed=0,
        device="cpu",
    )
    model.learn(n_data + 1)  # warm-up data plus one planning phase (excluded: first-fit initialisation)
    samples: dict[str, list[float]] = {phase: [] for phase in PHASES}
    profiler = cProfile.Profile()
    for _ in range(repeats):
        before = dict(model.timings)
        if profile_rows:
            profiler.enable()
        model.plan()
        profiler.disable()
        for phase in PHASES:
            samples[phase].append(model.timings[phase] - before[phase])
    if profile_rows:
        # To stderr: stdout carries the JSON result.
        pstats.Stats(profiler, stream=sys.stderr).sort_stats("cumulative").print_stats(profile_rows)
    result = {phase: statistics.median(values) for phase, values in samples.items()}
    result["total"] = statistics.median([sum(samples[phase][i] for phase in PHASES) for i in range(repeats)])
    return result


def time_ppo_train(env_id: str, batch: int, n_epochs: int, batch_size: int, repeats: int) -> float:
    """Median seconds of SB3's ``PPO.train()`` on a full rollout buffer of ``batch`` real transitions."""
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_bae  # noqa: F401

    th.set_num_threads(1)
    ppo = PPO("MlpPolicy", make_vec_env(env_id, n_envs=1, seed=0), n_steps=batch, n_epochs=n_epochs,
              batch_size=batch_size, device="cpu")  # fmt: skip
    ppo.learn(batch)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        ppo.train()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _run_in_tree(tree: Path, worker_args: list[str], show_profile: bool) -> dict[str, float]:
    """Run this file's worker in a fresh process that imports ``sb3_bae`` from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    completed = subprocess.run(
        [sys.executable, __file__, "--worker", *worker_args], env=env, cwd=tree, check=True, capture_output=True, text=True
    )
    if show_profile:
        print(f"\n### cProfile, {tree}, {' '.join(worker_args)}\n```\n{completed.stderr.strip()}\n```\n", file=sys.stderr)
    return json.loads(completed.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="sb3_bae/Unichain-v0")
    parser.add_argument("--dynamics", nargs="+", default=["svgp", "deep_kernel", "ensemble"])
    parser.add_argument("--n-data", type=int, default=100, help="real transitions in the dataset when timing")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--n-imagined", type=int, default=10)
    parser.add_argument("--model-train-steps", type=int, default=50)
    parser.add_argument("--planning-epochs", type=int, default=5)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--repeats", type=int, default=5, help="planning phases timed per process")
    parser.add_argument("--rounds", type=int, default=3, help="alternating processes per tree and model")
    parser.add_argument("--baseline-tree", type=Path, default=None, help="another checkout to compare with")
    parser.add_argument("--ppo-reference", action="store_true", help="also time SB3's PPO.train() on K x J")
    parser.add_argument("--this-tree-steps", nargs="*", default=[], metavar="DYNAMICS=N",
                        help="model fit steps of this tree's models where they differ from --model-train-steps")  # fmt: skip
    parser.add_argument("--profile", type=int, default=0, metavar="ROWS", help="print cProfile rows (stderr)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:
        result = time_active_step(args.env, args.dynamics[0], args.n_data, args.horizon, args.n_imagined,
                                  args.planning_epochs, args.model_train_steps, args.learning_rate, args.repeats,
                                  args.profile)  # fmt: skip
        print(json.dumps(result))
        return

    trees = {"this tree": REPO}
    if args.baseline_tree is not None:
        trees["baseline"] = args.baseline_tree.resolve()
    own_steps = {name: int(steps) for name, steps in (item.split("=") for item in args.this_tree_steps)}
    print(f"env={args.env} K={args.n_imagined} J={args.horizon} model_train_steps={args.model_train_steps} "
          f"planning_epochs={args.planning_epochs} lr={args.learning_rate} n_data={args.n_data}; one torch thread, "
          f"{args.rounds} alternating processes per tree x {args.repeats} plans each (medians)\n")  # fmt: skip
    if own_steps:
        print(f"this tree's model fit steps: {own_steps}\n")
    header = "| dynamics | tree | fit (s) | imagine (s) | update (s) | active step (s) |"
    if len(trees) > 1:
        header += " this tree / baseline |"
    print(header)
    print("|---" * (header.count("|") - 1) + "|")
    for dynamics in args.dynamics:
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
        for round_index in range(args.rounds):
            for name, tree in trees.items():
                steps = own_steps.get(dynamics, args.model_train_steps) if name == "this tree" else args.model_train_steps
                worker_args = ["--env", args.env, "--dynamics", dynamics, "--n-data", str(args.n_data), "--horizon",
                               str(args.horizon), "--n-imagined", str(args.n_imagined), "--model-train-steps", str(steps),
                               "--planning-epochs", str(args.planning_epochs), "--learning-rate", str(args.learning_rate),
                               "--repeats", str(args.repeats),
                               "--profile", str(args.profile if round_index == 0 else 0)]  # fmt: skip
                runs[name].append(_run_in_tree(tree, worker_args, args.profile > 0 and round_index == 0))
        medians = {name: {key: statistics.median(r[key] for r in results) for key in (*PHASES, "total")}
                   for name, results in runs.items()}  # fmt: skip
        for name, m in medians.items():
            row = f"| {dynamics} | {name} | {m['fit']:.3f} | {m['imagine']:.3f} | {m['update']:.3f} | {m['total']:.3f} |"
            if len(trees) > 1:
                ratio = m["total"] / medians["baseline"]["total"]
                row += f" {ratio:.2f} |" if name != "baseline" else " 1.00 |"
            print(row, flush=True)
    if args.ppo_reference:
        batch = args.horizon * args.n_imagined
        reference = time_ppo_train(args.env, batch, args.planning_epochs, max(2, batch // 4), args.repeats)
        print(f"\nSB3 PPO.train() on {batch} transitions, {args.planning_epochs} epochs x minibatch {batch // 4}: "
              f"{reference:.3f} s")  # fmt: skip


if __name__ == "__main__":
    main()
