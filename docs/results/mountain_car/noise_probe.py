"""
What a BAE run's dynamics model makes of Mountain Car's velocity, after 60, 100, 200 and 300 real steps: the target
normaliser's standard deviation of each state change, and at four states and two actions the predicted velocity
change with its epistemic and aleatoric standard deviations (env units). The finding of session 31: before the
targets had their own scale threshold, the velocity change's standard deviation was 1 (left unscaled) and BAE
DK's aleatoric standard deviation 0.0063-0.03, more than any velocity change in one step.

    OMP_NUM_THREADS=1 python docs/results/mountain_car/noise_probe.py deep_kernel 12
"""

import sys

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_bae.experiments.belief_profile import _learn

STEPS = (60, 100, 200, 300)
STATES = th.tensor([[-0.5, 0.0], [-0.7, 0.01], [-0.5, 0.015], [-0.3, -0.01]], dtype=th.float32)


class VelocityProbe(BaseCallback):
    def _on_step(self) -> bool:
        if self.num_timesteps not in STEPS:
            return True
        dynamics = self.model.dynamics
        print(self.num_timesteps, "target std", dynamics.target_normalizer.std.numpy().round(5), flush=True)
        for action in (0, 2):
            with th.no_grad():
                prediction = dynamics.predict(STATES, th.full((len(STATES),), action))
            change = (prediction.mean[:, 1] - STATES[:, 1]).numpy().round(4)
            epistemic = np.sqrt(prediction.epistemic_var[:, 1].numpy()).round(4)
            aleatoric = np.sqrt(prediction.aleatoric_var[:, 1].numpy()).round(4)
            print(f"  action {action}: dv {change}, epistemic std {epistemic}, aleatoric std {aleatoric}", flush=True)
        return True


if __name__ == "__main__":
    _learn("sb3_bae/MountainCarSparse-v0", sys.argv[1], int(sys.argv[2]), max(STEPS) + 1, VelocityProbe())
