"""
The members' disagreement on and off a curve of training states, with and without input noise: 60 states on
``(t, sin t)``, ``t`` in [0, 3], each moving by ``(0.1, 0.1 cos t)``, five members with the final settings' Fourier
prior, 300 steps; the variance of the members' means (summed over the outputs, averaged over 20 points) on the curve
and 0.3 above it, for two seeds::

    python docs/results/chain_screens/curve_disagreement_check.py
"""

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_bae.dynamics.ensemble import EnsembleDynamics

SETTINGS = {
    "no noise": {},
    "noise 0.3": {"input_noise": 0.3},
    "noise 0.3, unspanned": {"input_noise": 0.3, "input_noise_directions": "unspanned"},
}


def main() -> None:
    t = np.linspace(0.0, 3.0, 60)
    obs = np.stack([t, np.sin(t)], axis=1)
    next_obs = obs + np.stack([np.full_like(t, 0.1), 0.1 * np.cos(t)], axis=1)
    query_t = np.linspace(0.2, 2.8, 20)
    for seed in range(2):
        for name, kwargs in SETTINGS.items():
            th.manual_seed(seed)
            model = EnsembleDynamics(
                spaces.Box(-5.0, 5.0, (2,)),
                spaces.Box(-5.0, 5.0, (1,)),
                n_members=5,
                learning_rate=1e-2,
                prior_scale=1.0,
                prior_function="fourier",
                **kwargs,
            )
            dataset = model.make_dataset()
            dataset.add(obs, np.zeros((len(t), 1)), next_obs)
            model.fit(dataset, 300)
            row = []
            for shift in (0.0, 0.3):
                query = th.as_tensor(np.stack([query_t, np.sin(query_t) + shift], axis=1), dtype=th.float32)
                means, _ = model.predict_members(query, th.zeros(len(query_t), 1))
                row.append(float(means.var(dim=0).sum(dim=-1).mean()))
            print(f"seed {seed}, {name}: on the curve {row[0]:.3g}, 0.3 off it {row[1]:.3g}")


if __name__ == "__main__":
    main()
