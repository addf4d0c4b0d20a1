"""
Would another way of calling the same small operators make an imagined step much cheaper? (Issue 12.) Times one
policy-sized forward pass (two tanh layers of 64 units on a batch of ten 2-d states, then a few element-wise
operators) eagerly in torch, as a TorchScript function, and in numpy, one thread::

    OMP_NUM_THREADS=1 python benchmarks/op_overhead.py

An imagined step dispatches about 200 such operators (``benchmarks/imagination_ops.py``); imagination is about a
third of an active step (``benchmarks/planning_step.py``), so even a way of calling them twice as fast would leave
the step far above a third of the baseline's.
"""

import argparse
import time

import numpy as np
import torch as th


def forward(x: th.Tensor, w1: th.Tensor, b1: th.Tensor, w2: th.Tensor, b2: th.Tensor) -> th.Tensor:
    hidden = th.tanh(th.nn.functional.linear(x, w1, b1))
    hidden = th.tanh(th.nn.functional.linear(hidden, w2, b2))
    return (hidden * hidden).sum(-1).log1p().exp()


def forward_numpy(x: np.ndarray, w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    hidden = np.tanh(x @ w1.T + b1)
    hidden = np.tanh(hidden @ w2.T + b2)
    return np.exp(np.log1p((hidden * hidden).sum(-1)))


def microseconds(function, arguments, calls: int) -> float:
    for _ in range(100):
        function(*arguments)
    start = time.perf_counter()
    for _ in range(calls):
        function(*arguments)
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=10_000)
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    tensors = (th.randn(10, 2), th.randn(64, 2), th.randn(64), th.randn(64, 64), th.randn(64))
    scripted = th.jit.script(forward)
    assert th.equal(forward(*tensors), scripted(*tensors))  # the same kernels, so the same numbers
    rows = [
        ("torch, eager", microseconds(forward, tensors, args.calls)),
        ("torch, TorchScript", microseconds(scripted, tensors, args.calls)),
    ]
    for dtype in (np.float32, np.float64):
        arrays = tuple(t.numpy().astype(dtype) for t in tensors)
        rows.append((f"numpy, {np.dtype(dtype).name}", microseconds(forward_numpy, arrays, args.calls)))
    print(f"one forward pass (7 operators), one thread, the mean over {args.calls} calls\n")
    print("| how | us per forward pass |\n|---|---|")
    for name, value in rows:
        print(f"| {name} | {value:.1f} |")


if __name__ == "__main__":
    main()
