"""
Predictive mean change, epistemic and aleatoric standard deviation of the velocity at four states, after 100,
200 and 300 real steps of a BAE run on Mountain Car (the finding of session 31: before the target scaling, BAE
DK's aleatoric standard deviation was 0.0063-0.03, larger than any velocity change in one step).

    OMP_NUM_THREADS=1 python docs/results/mountain_car/noise_probe.py deep_kernel 12
"""

import sys

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_bae.experiments.belief_profile import _learn


class CB(BaseCallback):
    def _on_step(self):
        n = self.num_timesteps
        if n in (100, 200, 300):
            d = self.model.dynamics
            obs = th.tensor([[-0.5, 0.0], [-0.7, 0.01], [-0.5, 0.015], [-0.3, -0.01]], dtype=th.float32)
            for a in (0, 2):
                acts = th.full((4,), a)
                with th.no_grad():
                    out = d.predict(obs, acts)
                mean, epi, ale = [x.numpy() for x in out[:3]]
                print(
                    n,
                    "a",
                    a,
                    "mean dv",
                    (mean[:, 1] - obs[:, 1].numpy()).round(4),
                    "epi std",
                    np.sqrt(epi[:, 1]).round(4),
                    "ale std",
                    np.sqrt(ale[:, 1]).round(4),
                    flush=True,
                )
        return True


_learn("sb3_bae/MountainCarSparse-v0", sys.argv[1], int(sys.argv[2]), 301, CB())
