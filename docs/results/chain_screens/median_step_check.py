"""
How large ``EnsembleDynamics(input_noise_unit="median_step")``'s unit is in the normalised inputs' units, on
random-walk data of each chain (right with probability 1/2, left and stay 1/4 each; on the noisy-TV chain every
20th step stays, so that the TV at state 4 is watched now and then)::

    python docs/results/chain_screens/median_step_check.py
"""

import gymnasium as gym
import numpy as np

import sb3_bae  # noqa: F401  (registers the envs)
from sb3_bae.dynamics.ensemble import EnsembleDynamics

CHAINS = {"sb3_bae/Unichain-v0": 150, "sb3_bae/UnichainTV-v0": 150, "sb3_bae/Unichain100-v0": 250}


def main() -> None:
    rng = np.random.default_rng(0)
    for env_id, n_steps in CHAINS.items():
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0)
        observations, actions, next_observations = [], [], []
        for t in range(n_steps):
            watch = env_id == "sb3_bae/UnichainTV-v0" and t % 20 == 0
            action = 1 if watch else int(rng.choice(3, p=[0.25, 0.25, 0.5]))
            next_obs, _, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append([action])
            next_observations.append(next_obs)
            obs = env.reset()[0] if terminated or truncated else next_obs
        model = EnsembleDynamics(env.observation_space, env.action_space, input_noise=1.0, input_noise_unit="median_step")
        dataset = model.make_dataset()
        dataset.add(np.array(observations), np.array(actions), np.array(next_observations))
        model.fit(dataset, 0)  # the statistics only
        median_step = model._input_noise_std(model.normalized_data(dataset)[1])
        print(f"{env_id}: a median step is {[round(float(v), 3) for v in median_step]} of the inputs' standard deviation")


if __name__ == "__main__":
    main()
