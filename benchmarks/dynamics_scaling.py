"""Cost of the dynamics models as the number of real transitions grows.

For every model of ``DYNAMICS_MODELS`` whose module exists: the time of one training step (the mean over a
``fit`` call of several steps, so the per-call overhead is included) and of one batched ``predict`` of 10 and
of 1,000 queries, at n = 250, 1,000 and 4,000 transitions of a 4-d state with a 2-d Box action. Prints a
Markdown table. Run single-threaded for comparable numbers::

    OMP_NUM_THREADS=1 python benchmarks/dynamics_scaling.py
"""

import argparse
import importlib.util
import time

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_bae.dynamics import DYNAMICS_MODELS, make_dynamics


def available_models() -> list[str]:
    """Names of the registered models whose module can be imported."""
    return [name for name, (module, _) in DYNAMICS_MODELS.items() if importlib.util.find_spec(module) is not None]


def best_time(fn, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls of ``fn``, in seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def benchmark(name: str, n: int, fit_steps: int, repeats: int, seed: int = 0) -> tuple[float, float, float]:
    """``(seconds per fit step, seconds per predict of 10, seconds per predict of 1000)``."""
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    obs_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    act_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    model = make_dynamics(name, obs_space, act_space)
    dataset = model.make_dataset(capacity=n)
    obs = rng.uniform(-1, 1, size=(n, 4)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    next_obs = obs + 0.1 * np.tanh(obs + actions.sum(1, keepdims=True)) + 0.01 * rng.normal(size=obs.shape).astype(np.float32)
    dataset.add(obs, actions, next_obs)
    model.fit(dataset, 1)  # first fit: initialisation (inducing points, training subset)
    fit_time = best_time(lambda: model.fit(dataset, fit_steps), repeats) / fit_steps
    timings = [fit_time]
    for batch in (10, 1000):
        query_obs = th.as_tensor(rng.uniform(-1, 1, size=(batch, 4)), dtype=th.float32)
        query_actions = th.as_tensor(rng.uniform(-1, 1, size=(batch, 2)), dtype=th.float32)
        model.predict(query_obs, query_actions)  # warm cache
        timings.append(best_time(lambda o=query_obs, a=query_actions: model.predict(o, a), repeats))
    return timings[0], timings[1], timings[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[250, 1000, 4000])
    parser.add_argument("--models", nargs="+", default=None, help="default: every available model")
    parser.add_argument("--fit-steps", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    models = args.models or available_models()
    print(f"torch {th.__version__}, {th.get_num_threads()} thread(s)\n")
    print("| model | n | fit step (ms) | predict 10 (ms) | predict 1000 (ms) |")
    print("|---|---:|---:|---:|---:|")
    for name in models:
        for n in args.sizes:
            fit, small, large = benchmark(name, n, args.fit_steps, args.repeats)
            print(f"| {name} | {n} | {1e3 * fit:.2f} | {1e3 * small:.2f} | {1e3 * large:.2f} |", flush=True)


if __name__ == "__main__":
    main()
