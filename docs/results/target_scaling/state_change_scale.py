"""
Standard deviation of each state change ``s' - s`` under random actions, per env: which envs have a state
dimension whose change lies between the dynamics models' target threshold (``TARGET_MIN_STD``, 1e-6) and the
inputs' threshold (1e-3), the only ones whose models changed when the target threshold was lowered.

    python docs/results/target_scaling/state_change_scale.py
"""

import gymnasium as gym
import numpy as np

import sb3_bae  # noqa: F401  (registers the envs)

ENVS = {
    "sb3_bae/Unichain-v0": 50,
    "sb3_bae/Unichain100-v0": 50,
    "sb3_bae/MountainCarSparse-v0": 50,
    "sb3_bae/PointUMaze-v0": 500,
    "sb3_bae/PointMediumMaze-v0": 500,
}


def state_change_std(env_id: str, n_steps: int, seed: int = 0) -> np.ndarray:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs = np.asarray(env.reset(seed=seed)[0], dtype=np.float64).ravel()
    changes = []
    for _ in range(n_steps):
        next_obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        next_obs = np.asarray(next_obs, dtype=np.float64).ravel()
        changes.append(next_obs - obs)
        obs = np.asarray(env.reset()[0], dtype=np.float64).ravel() if terminated or truncated else next_obs
    return np.std(changes, axis=0)


if __name__ == "__main__":
    print("| env | random steps (the warm-up) | std of s' - s per dimension |")
    print("|---|---|---|")
    for env_id, n_steps in ENVS.items():
        stds = ", ".join(f"{value:.2g}" for value in state_change_std(env_id, n_steps))
        print(f"| {env_id} | {n_steps} | {stds} |")
