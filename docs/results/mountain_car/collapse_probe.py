"""
Does the planner's policy collapse onto one action on a stuck Mountain Car run? Runs a BAE method with the
experiments' settings and the suite's coverage callback, and every 25 real steps prints the car's state, the
policy's action probabilities there, the range of the last 25 positions, and the latest imagined batch: the share
of each action, where its positions lie (5th, 50th, 95th percentile) and its rewards::

    OMP_NUM_THREADS=1 python docs/results/mountain_car/collapse_probe.py 7 > docs/results/mountain_car/collapse_gp_seed7.txt
    OMP_NUM_THREADS=1 python docs/results/mountain_car/collapse_probe.py 7 bae_svgp '{"planning_min_entropy": 0.3}'

Arguments: the seed, optionally the method (default ``bae_svgp``) and BAEPPO keyword arguments as JSON over the
final settings. Actions: 0 push left, 1 no push, 2 push right.
"""

import json
import sys

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_bae.experiments.runner import get_runner
from sb3_bae.metrics.callback import CoverageCallback
from sb3_bae.metrics.coverage import make_coverage_tracker

ENV_ID = "sb3_bae/MountainCarSparse-v0"


class CollapseProbe(BaseCallback):
    """Prints the policy at the car's state and the imagined batch every ``every`` real steps."""

    def __init__(self, every: int = 25) -> None:
        super().__init__()
        self.every = every
        self.positions: list[float] = []

    def _on_step(self) -> bool:
        obs = self.locals["new_obs"][0]
        self.positions.append(float(obs[0]))
        if self.num_timesteps % self.every:
            return True
        with th.no_grad():
            probs = self.model.policy.get_distribution(th.as_tensor(obs[None])).distribution.probs[0].numpy()
        recent = self.positions[-self.every :]
        line = (
            f"step {self.num_timesteps}: position {obs[0]:.3f} velocity {obs[1]:.4f} pi {[round(float(p), 3) for p in probs]} "
            f"last {self.every} positions {min(recent):.2f}..{max(recent):.2f}"
        )
        buffer = self.model.imagined_buffer
        if buffer is not None:
            actions = buffer.actions.reshape(-1).astype(int)
            positions = buffer.observations.reshape(-1, 2)[:, 0]
            shares = np.bincount(actions, minlength=3) / actions.size
            line += (
                f" | imagined actions {np.round(shares, 2).tolist()} positions (5/50/95%) "
                f"{np.round(np.percentile(positions, [5, 50, 95]), 2).tolist()} rewards mean {buffer.rewards.mean():.2f} "
                f"max {buffer.rewards.max():.2f}"
            )
        print(line, flush=True)
        return True


def main() -> None:
    seed = int(sys.argv[1])
    method = sys.argv[2] if len(sys.argv) > 2 else "bae_svgp"
    method_kwargs = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    th.set_num_threads(1)
    coverage = CoverageCallback(make_coverage_tracker(ENV_ID, {}), stop_at_goal=True)
    get_runner(method)(ENV_ID, seed, 400, CallbackList([coverage, CollapseProbe()]), {}, **method_kwargs)
    # As the suite reports it: the state the env resets to after the last step counts as visited.
    print(f"final coverage {coverage.tracker.final_coverage:.2f}, steps to the goal {coverage.steps_to_goal}")


if __name__ == "__main__":
    main()
