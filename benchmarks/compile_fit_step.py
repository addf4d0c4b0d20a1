"""
Does ``torch.compile`` pay for the SVGP's fit step on a CPU? (Issue 12: "torch.compile only where it measurably
pays on CPU, including its compile time".)

Times one gradient step of the SVGP head's loss (forward, backward, Adam) eagerly and compiled with
``torch.compile(dynamic=True)`` (the dataset grows by one transition per real step, so the shapes are dynamic),
on the Unichain sizes of ``benchmarks/planning_step.py`` (100 transitions, 2 inputs, 1 output, 20 inducing
points), one torch thread::

    OMP_NUM_THREADS=1 python benchmarks/compile_fit_step.py
"""

import argparse
import time

import torch as th

from sb3_bae.dynamics.svgp import VariationalGPHead


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-data", type=int, default=100)
    parser.add_argument("--input-dim", type=int, default=2)
    parser.add_argument("--n-outputs", type=int, default=1)
    parser.add_argument("--n-inducing", type=int, default=20)
    parser.add_argument("--steps", type=int, default=200, help="timed steps per variant")
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)

    head = VariationalGPHead(args.input_dim, args.n_outputs, n_inducing=args.n_inducing)
    inputs, targets = th.randn(args.n_data, args.input_dim), th.randn(args.n_data, args.n_outputs)
    head.initialize_inducing(inputs)
    optimizer = th.optim.Adam(head.parameters(), lr=1e-3)

    def loss(x: th.Tensor, y: th.Tensor) -> th.Tensor:
        return head.loss(x, y, x.shape[0])

    def step(fn, x: th.Tensor, y: th.Tensor) -> None:
        value = fn(x, y)
        optimizer.zero_grad()
        value.backward()
        optimizer.step()

    compiled = th.compile(loss, dynamic=True)
    start = time.perf_counter()
    for n in (args.n_data, args.n_data + 1, args.n_data + 2):  # the first calls compile (and check dynamic shapes)
        step(compiled, th.randn(n, args.input_dim), th.randn(n, args.n_outputs))
    compile_seconds = time.perf_counter() - start

    print(f"n_data={args.n_data} input_dim={args.input_dim} n_outputs={args.n_outputs} n_inducing={args.n_inducing}")
    print(f"compile (first three steps): {compile_seconds:.1f} s")
    for name, fn in (("eager", loss), ("compiled", compiled)):
        step(fn, inputs, targets)
        start = time.perf_counter()
        for _ in range(args.steps):
            step(fn, inputs, targets)
        print(f"{name}: {(time.perf_counter() - start) / args.steps * 1e3:.2f} ms per step")


if __name__ == "__main__":
    main()
