"""
Where a pinned U-maze run stands (issue 15): run BAE GP with the experiments' settings and the suite's coverage
callback (the same run as the suite's, bit for bit: the probe only reads), and every 250 real steps print the
policy's Gaussian at the current state, the spread of the last 200 real states, the imagined batch (share of
actions at a bound, their mean, where the imagined states lie, the imagined rewards), the prediction and the
information gain at the current state and the policy's mean action, the scaled distance to the nearest inducing
point, and the SVGP's lengthscales and noise::

    OMP_NUM_THREADS=1 python docs/results/umaze/pinned_probe.py 9 1500 > docs/results/umaze/pinned_seed9.txt

Arguments: the seed, the number of real steps, and optionally BAEPPO keyword arguments as JSON over the final
settings (e.g. ``'{"policy_kwargs": {"mean_squash": "softsign"}}'``).
"""

import json
import sys

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_bae.experiments.runner import get_runner
from sb3_bae.metrics.callback import CoverageCallback
from sb3_bae.metrics.coverage import make_coverage_tracker

ENV_ID = "sb3_bae/PointUMaze-v1"


def _rounded(values: th.Tensor | np.ndarray, digits: int) -> list:
    return np.round(np.asarray(values, dtype=float), digits).tolist()


class PinnedProbe(BaseCallback):
    """Prints what the agent and its model believe every ``every`` real steps."""

    def __init__(self, every: int = 250) -> None:
        super().__init__()
        self.every = every
        self.observations: list[np.ndarray] = []

    def _on_step(self) -> bool:
        obs = self.locals["new_obs"][0]
        self.observations.append(obs.copy())
        if self.num_timesteps % self.every:
            return True
        model = self.model
        state = th.as_tensor(obs[None], dtype=th.float32)
        with th.no_grad():
            distribution = model.policy.get_distribution(state).distribution
            mean, std = distribution.mean[0], distribution.stddev[0]
        recent = np.array(self.observations[-200:])
        print(f"step {self.num_timesteps}: obs {_rounded(obs, 2)} pi mean {_rounded(mean, 2)} std {_rounded(std, 3)}")
        print(
            f"   last 200 steps: x {recent[:, 0].min():.2f}..{recent[:, 0].max():.2f}, "
            f"y {recent[:, 1].min():.2f}..{recent[:, 1].max():.2f}, mean |v| {np.abs(recent[:, 2:]).mean():.3f}"
        )
        buffer = model.imagined_buffer
        if buffer is not None:
            actions, states = buffer.actions.reshape(-1, 2), buffer.observations.reshape(-1, 4)
            x_quantiles, y_quantiles = (_rounded(np.percentile(states[:, i], [5, 50, 95]), 2) for i in (0, 1))
            print(
                f"   imagined: share of actions at a bound {np.mean(np.abs(actions) >= 0.99):.2f}, "
                f"action mean {_rounded(actions.mean(0), 2)}, states x (5/50/95%) {x_quantiles} y {y_quantiles}"
            )
            print(f"   imagined rewards: mean {buffer.rewards.mean():.3f}, max {buffer.rewards.max():.3f}")
        dynamics = model.dynamics
        action = mean[None].clamp(-1.0, 1.0)
        prediction = dynamics.predict(state, action)
        gain = float(dynamics.information_gain(state, action)[0])
        print(
            f"   at (s, pi mean): epistemic {_rounded(prediction.epistemic_var[0], 4)} "
            f"aleatoric {_rounded(prediction.aleatoric_var[0], 4)} gain {gain:.3f}"
        )
        head = dynamics.head
        with th.no_grad():
            scaled = (head.inducing_points - dynamics.encode(state, action)) / head.kernel.lengthscale
            nearest = scaled.pow(2).sum(-1).sqrt().min(-1).values
        print(f"   scaled distance to the nearest inducing point per output {_rounded(nearest, 2)}")
        print(
            f"   lengthscales {_rounded(head.kernel.lengthscale.detach().squeeze(), 2)} "
            f"noise {_rounded(head.noise.detach().ravel(), 3)}",
            flush=True,
        )
        return True


def main() -> None:
    seed, steps = int(sys.argv[1]), int(sys.argv[2])
    method_kwargs = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    th.set_num_threads(1)
    coverage = CoverageCallback(make_coverage_tracker(ENV_ID, {}), stop_at_goal=False)
    get_runner("bae_svgp")(ENV_ID, seed, steps, CallbackList([coverage, PinnedProbe()]), {}, **method_kwargs)
    print("coverage", coverage.coverage[-1])


if __name__ == "__main__":
    main()
