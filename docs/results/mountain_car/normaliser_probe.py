import sys, torch as th, numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from sb3_bae.experiments.belief_profile import _learn
class CB(BaseCallback):
    def _on_step(self):
        n = self.num_timesteps
        if n in (60, 100, 200):
            d = self.model.dynamics
            print(n, "target std", d.target_normalizer.std.numpy(), "noise (norm)", d.head.noise.detach().numpy() if hasattr(d, "head") else d.noise.detach().numpy(), flush=True)
        return True
_learn("sb3_bae/MountainCarSparse-v0", sys.argv[1], int(sys.argv[2]), 201, CB())
