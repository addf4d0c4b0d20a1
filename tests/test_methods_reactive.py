"""Tests of the reactive-baseline experiment runners (pi-Entropy, l2 Error, VIME)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_bae.bae.policies import BoundedMean, MlpPolicy
from sb3_bae.experiments.runner import get_runner
from sb3_bae.experiments.settings import ENTROPY_COEF, PPO_SETTINGS
from sb3_bae.wrappers import PredictionErrorBonus, VIMEBonus, find_bonus_wrapper

RUNNERS = {"entropy": get_runner("ppo_entropy"), "l2": get_runner("ppo_l2"), "vime": get_runner("ppo_vime")}
train_ppo_entropy, train_ppo_l2 = RUNNERS["entropy"], RUNNERS["l2"]
BONUS = {"entropy": None, "l2": PredictionErrorBonus, "vime": VIMEBonus}


class Recorder(BaseCallback):
    """Counts real steps and records what the runner built."""

    def __init__(self) -> None:
        super().__init__()
        self.steps = 0
        self.extrinsic: list[float] = []
        self.wrapper = None
        self.settings: dict = {}

    def _on_training_start(self) -> None:
        self.wrapper = find_bonus_wrapper(self.training_env)
        self.settings = {
            "n_steps": self.model.n_steps,
            "ent_coef": self.model.ent_coef,
            "seed": self.model.seed,
            "policy_class": type(self.model.policy),
        }

    def _on_step(self) -> bool:
        self.steps += 1
        for info, reward in zip(self.locals["infos"], self.locals["rewards"]):
            self.extrinsic.append(float(info.get("extrinsic_reward", reward)))
        return True


@pytest.mark.parametrize("name", sorted(RUNNERS))
def test_runner_protocol(name: str) -> None:
    callback = Recorder()
    extras = RUNNERS[name]("CartPole-v1", 3, 70, callback, {})
    assert callback.steps == 70
    assert callback.settings["n_steps"] == PPO_SETTINGS["n_steps"]
    assert callback.settings["seed"] == 3
    # CartPole pays exactly 1 per step: the callback sees the extrinsic reward, not the bonus.
    np.testing.assert_array_equal(callback.extrinsic, 1.0)
    if BONUS[name] is None:
        assert extras == {}
        assert callback.wrapper is None
        assert callback.settings["ent_coef"] == ENTROPY_COEF
    else:
        assert isinstance(callback.wrapper, BONUS[name])
        assert callback.settings["ent_coef"] == PPO_SETTINGS["ent_coef"]
        assert callback.wrapper.n_model_updates > 0
        assert set(extras) == {"time_bonus", "time_model_fit"}
        assert all(value >= 0 for value in extras.values())


@pytest.mark.parametrize("name", ["l2", "vime"])
def test_method_kwargs_override_ppo_and_wrapper(name: str) -> None:
    callback = Recorder()
    RUNNERS[name](
        "CartPole-v1",
        0,
        32,
        callback,
        {"max_episode_steps": 10},
        n_steps=16,
        batch_size=16,
        ent_coef=0.05,
        wrapper_kwargs={"eta": 0.25},
    )
    assert callback.settings["n_steps"] == 16 and callback.settings["ent_coef"] == 0.05
    assert callback.wrapper.eta == 0.25
    assert callback.wrapper.seed_value == 0  # the runner seeds the wrapper with the run's seed


def test_runner_with_several_envs() -> None:
    callback = Recorder()
    train_ppo_l2("CartPole-v1", 0, 64, callback, {}, n_envs=2, wrapper_kwargs={"features": "icm"})
    assert callback.wrapper.num_envs == 2 and callback.wrapper.features == "icm"
    assert callback.steps == 32  # on_step is per call to step, i.e. 2 transitions


def test_same_seed_same_run() -> None:
    runs = []
    for _ in range(2):
        callback = Recorder()
        train_ppo_l2("CartPole-v1", 5, 48, callback, {})
        runs.append((callback.extrinsic, callback.wrapper.last_bonus.copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_policy_by_alias_class_or_import_path() -> None:
    for policy, expected in [
        ("MlpPolicy", ActorCriticPolicy),
        ("sb3_bae.bae.policies.MlpPolicy", MlpPolicy),
        (MlpPolicy, MlpPolicy),
    ]:
        callback = Recorder()
        train_ppo_entropy("Pendulum-v1", 0, 16, callback, {}, policy=policy, n_steps=8, batch_size=8)
        assert callback.settings["policy_class"] is expected
    # BAE's policy keeps the mean of Pendulum's bounded torque inside the bounds
    assert isinstance(callback.model.policy.action_net, BoundedMean)


def test_wrapper_kwargs_without_bonus_raise() -> None:
    with pytest.raises(ValueError, match="wrapper_kwargs"):
        train_ppo_entropy("CartPole-v1", 0, 16, Recorder(), {}, wrapper_kwargs={"eta": 1.0})


@pytest.mark.skipif("sb3_bae/Unichain-v0" not in gym.registry, reason="Unichain is not registered")
@pytest.mark.parametrize("name", sorted(RUNNERS))
def test_runners_on_unichain(name: str) -> None:
    callback = Recorder()
    RUNNERS[name]("sb3_bae/Unichain-v0", 0, 50, callback, {})
    assert callback.steps == 50  # exactly total_timesteps, although 50 is not a multiple of n_steps
