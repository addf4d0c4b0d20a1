"""
How fast could one imagination phase be? A lower bound for issue 12's imagination share.

Times K x J = 10 x 200 imagined steps of a hand-fused step that does the least an SVGP imagined step must do, on
the shapes of the benchmark's Unichain settings (2-d state, 3 actions, 20 inducing points per output, a policy of
two 64-unit tanh layers): the policy's logits and a Gumbel-max draw, the one-hot input, the kernel against the
inducing points, the predictive mean and variance with a precomputed inverse factor (a matmul instead of the
package's triangular solve), a draw of the next state, the Gaussian information gain and the box. The noise for
all steps is drawn before the loop. Random parameters stand in for trained ones (the cost does not depend on
their values). Then the same step under ``torch.compile`` (inductor, C++ on the CPU), with its compile time::

    OMP_NUM_THREADS=1 python benchmarks/imagined_step_floor.py

Compare with the imagination column of ``benchmarks/planning_step.py`` (``docs/results/planning_step.md``).
"""

import argparse
import statistics
import time

import torch as th
from torch.nn import functional as F


def make_step(n_obs: int = 2, n_actions: int = 3, n_inducing: int = 20, hidden: int = 64):
    """A fused imagined step ``(obs, uniform, noise) -> (next_obs, action, gain)`` over fixed random parameters."""
    generator = th.Generator().manual_seed(0)

    def randn(*shape: int, scale: float = 1.0) -> th.Tensor:
        return scale * th.randn(*shape, generator=generator)

    input_dim = n_obs + n_actions
    w1, b1, w2, b2 = randn(hidden, n_obs), randn(hidden), randn(hidden, hidden, scale=0.125), randn(hidden)
    w_action, b_action = randn(n_actions, hidden, scale=0.125), randn(n_actions)
    lengthscale = th.rand(n_obs, 1, input_dim, generator=generator) + 0.5
    scaled_inducing = randn(n_obs, n_inducing, input_dim) / lengthscale
    inducing_sq_norm = scaled_inducing.pow(2).sum(-1, keepdim=True)
    factor = th.linalg.cholesky(th.eye(n_inducing) + 0.1)
    inverse_factor = th.linalg.solve_triangular(factor, th.eye(n_inducing), upper=False).expand(n_obs, -1, -1)
    scale_t = th.tril(randn(n_obs, n_inducing, n_inducing, scale=0.1)).mT
    variational_mean = randn(n_obs, n_inducing, 1)
    outputscale = th.ones(n_obs, 1)
    noise = th.full((n_obs,), 0.01)
    one_hot = th.eye(n_actions)
    low, high = th.full((n_obs,), -5.0), th.full((n_obs,), 5.0)

    def step(obs: th.Tensor, uniform: th.Tensor, normal: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        latent = th.tanh(F.linear(th.tanh(F.linear(obs, w1, b1)), w2, b2))
        action = th.argmax(F.linear(latent, w_action, b_action) - th.log(-th.log(uniform)), dim=-1)
        scaled = th.cat([obs, one_hot[action]], dim=-1) / lengthscale
        sq_dist = inducing_sq_norm + scaled.pow(2).sum(-1).unsqueeze(-2) - 2.0 * scaled_inducing @ scaled.mT
        projection = inverse_factor @ (outputscale.unsqueeze(-1) * th.exp(-0.5 * sq_dist.clamp_min(0.0)))
        mean = (projection * variational_mean).sum(-2).mT
        variance = (outputscale - projection.pow(2).sum(-2) + (scale_t @ projection).pow(2).sum(-2)).clamp_min(0.0).mT
        next_obs = obs + mean + (variance + noise).sqrt() * normal
        gain = 0.5 * th.log1p(variance / noise).sum(-1)
        return th.maximum(th.minimum(next_obs, high), low), action, gain

    return step


def imagine(step, n_trajectories: int, horizon: int, n_obs: int = 2, n_actions: int = 3) -> th.Tensor:
    uniform = th.rand(horizon, n_trajectories, n_actions).clamp_min(th.finfo(th.float32).tiny)
    normal = th.randn(horizon, n_trajectories, n_obs)
    obs = th.zeros(n_trajectories, n_obs)
    for t in range(horizon):
        obs, _, _ = step(obs, uniform[t], normal[t])
    return obs


def seconds_per_phase(step, n_trajectories: int, horizon: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        imagine(step, n_trajectories, horizon)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-imagined", type=int, default=10)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    th.set_num_threads(1)
    step = make_step()
    with th.no_grad():
        imagine(step, args.n_imagined, 5)
        eager = seconds_per_phase(step, args.n_imagined, args.horizon, args.repeats)
        start = time.perf_counter()
        compiled_step = th.compile(step, fullgraph=True, dynamic=False)
        imagine(compiled_step, args.n_imagined, 2)
        compile_seconds = time.perf_counter() - start
        compiled = seconds_per_phase(compiled_step, args.n_imagined, args.horizon, args.repeats)
    print(f"K={args.n_imagined} J={args.horizon}; one torch thread, medians of {args.repeats} phases\n")
    print("| step | imagination phase (s) | compile (s) |")
    print("|---|---|---|")
    print(f"| fused, eager | {eager:.4f} | - |")
    print(f"| fused, torch.compile | {compiled:.4f} | {compile_seconds:.1f} |")
    saving = eager - compiled
    if saving > 0:
        print(f"\ncompiling pays after {compile_seconds / saving:.0f} imagination phases")


if __name__ == "__main__":
    main()
