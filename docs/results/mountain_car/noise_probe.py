import sys, torch as th, numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from sb3_bae.experiments.belief_profile import _learn
class CB(BaseCallback):
    def _on_step(self):
        n = self.num_timesteps
        if n in (100, 200, 300):
            d = self.model.dynamics
            data = self.model.transition_dataset if hasattr(self.model, "transition_dataset") else None
            obs = th.tensor([[-0.5, 0.0], [-0.7, 0.01], [-0.5, 0.015], [-0.3, -0.01]], dtype=th.float32)
            for a in (0, 2):
                acts = th.full((4,), a)
                with th.no_grad():
                    out = d.predict(obs, acts)
                mean, epi, ale = [x.numpy() for x in out[:3]]
                print(n, "a", a, "mean dv", (mean[:, 1]-obs[:, 1].numpy()).round(4), "epi std", np.sqrt(epi[:, 1]).round(4), "ale std", np.sqrt(ale[:, 1]).round(4), flush=True)
        return True
_learn("sb3_bae/MountainCarSparse-v0", sys.argv[1], int(sys.argv[2]), 301, CB())
