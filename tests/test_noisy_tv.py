"""The noisy TV (Proposition 2.1): prediction error is drawn to pure noise, information gain is not."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_bae  # noqa: F401
from sb3_bae.dynamics import make_dynamics


def _tv_data(n_steps: int = 600, seed: int = 0):
    # A walker near the spawn (states 2-6) that watches the TV (stay in state 4) a third of the time
    env = gym.make("sb3_bae/UnichainTV-v0").unwrapped
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    rows, watched = [], []
    for _ in range(n_steps):
        state = info["state"]
        if state == 4 and rng.random() < 0.5:
            action = 1
        elif state <= 2:
            action = 2
        elif state >= 6:
            action = 0
        else:
            action = int(rng.integers(3))
        next_obs, _, _, _, info = env.step(action)
        rows.append((obs, action, next_obs))
        watched.append(info["tv"])
        obs = next_obs
    obs, actions, next_obs = (np.array(column) for column in zip(*rows, strict=True))
    return env, obs, actions, next_obs, np.array(watched)


@pytest.mark.parametrize("dynamics", ["svgp", "deep_kernel", "ensemble"])
def test_information_gain_is_not_drawn_to_the_tv_prediction_error_is(dynamics):
    th.manual_seed(0)
    env, obs, actions, next_obs, watched = _tv_data()
    assert 0.1 < watched.mean() < 0.5
    model = make_dynamics(dynamics, env.observation_space, env.action_space)
    data = model.make_dataset()
    data.add(obs, actions, next_obs)
    model.fit(data, 300)
    with th.no_grad():
        tv_obs = th.as_tensor(env.encode(np.full(8, 4)), dtype=th.float32)
        stay = th.ones(8, dtype=th.long)
        far_obs = th.as_tensor(env.encode(np.full(8, 30)), dtype=th.float32)
        tv_gain = model.information_gain(tv_obs, stay)
        unvisited_gain = model.information_gain(far_obs, stay)
        prediction = model.predict(th.as_tensor(obs, dtype=th.float32), th.as_tensor(actions))
    # The l2 error a prediction-error bonus pays stays large at the TV: its next observation is noise
    squared_error = ((prediction.mean - th.as_tensor(next_obs)) ** 2).sum(-1).numpy()
    # Regular transitions: neither the TV's nor one that starts from a TV picture
    regular = ~watched & ~np.concatenate([[False], watched[:-1]])
    assert squared_error[watched].mean() > 5 * squared_error[regular].mean()
    # The information gain at the TV is below that of a never-visited state
    assert tv_gain.max() < unvisited_gain.min()
