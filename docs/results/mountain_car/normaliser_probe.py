"""
The target normaliser's standard deviations and the GP noise variance (normalised units) after 60, 100 and 200
real steps of a BAE run on Mountain Car (session 31: before the target scaling, the velocity change's was 1,
left unscaled).

    OMP_NUM_THREADS=1 python docs/results/mountain_car/normaliser_probe.py deep_kernel 12
"""

import sys

from stable_baselines3.common.callbacks import BaseCallback

from sb3_bae.experiments.belief_profile import _learn


class CB(BaseCallback):
    def _on_step(self):
        n = self.num_timesteps
        if n in (60, 100, 200):
            d = self.model.dynamics
            print(
                n,
                "target std",
                d.target_normalizer.std.numpy(),
                "noise (norm)",
                d.head.noise.detach().numpy() if hasattr(d, "head") else d.noise.detach().numpy(),
                flush=True,
            )
        return True


_learn("sb3_bae/MountainCarSparse-v0", sys.argv[1], int(sys.argv[2]), 201, CB())
