"""The Random baseline (section 5) as a minimal SB3 algorithm, so that callbacks, logging and saving work as usual."""

import sys
import time
from typing import Any, TypeVar

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import is_vectorized_observation, safe_mean

__all__ = ["RandomAgent"]

SelfRandomAgent = TypeVar("SelfRandomAgent", bound="RandomAgent")


class RandomAgent(BaseAlgorithm):
    """
    Uniformly random actions: the paper's "Random" exploration baseline.

    ``learn`` steps the VecEnv with actions drawn from the action space's own (seeded) generator, counts
    ``num_timesteps`` in real steps and calls the callbacks once per vectorised step, exactly like SB3's
    algorithms, so metric callbacks work unchanged. It has no networks; ``save`` / ``load`` keep the spaces
    and counters.

    :param env: the environment (an env id, a gymnasium env or a VecEnv; several envs are supported)
    :param policy: unused, for the SB3 constructor signature (``load`` passes it back)
    :param stats_window_size: window of the ``rollout/`` episode statistics
    :param tensorboard_log: TensorBoard log folder, ``None`` for none
    :param verbose: 0 silent, 1 logs to stdout
    :param seed: seed of the action generator (and of the envs, SB3-style)
    :param device: unused (no networks), for the SB3 constructor signature
    :param _init_setup_model: whether to set the model up at construction (``load`` passes ``False``)
    """

    def __init__(
        self,
        env: GymEnv | str | None,
        policy: Any = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=0.0,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.set_random_seed(self.seed)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # No networks, no optimisers
        return [], []

    def _sample_actions(self, n: int) -> np.ndarray:
        return np.stack([np.asarray(self.action_space.sample()) for _ in range(n)])

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        :param observation: one observation or a batch (only its batch size is used)
        :param state: unused (no recurrent state), returned as is
        :param episode_start: unused
        :param deterministic: unused: the actions are random either way
        :return: random action(s), shaped like SB3's ``predict`` output, and ``state``
        """
        if is_vectorized_observation(observation, self.observation_space):
            first = next(iter(observation.values())) if isinstance(observation, dict) else observation
            return self._sample_actions(len(first)), state
        return np.asarray(self.action_space.sample()), state

    def learn(
        self: SelfRandomAgent,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1000,
        tb_log_name: str = "RandomAgent",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRandomAgent:
        """
        Step the envs with random actions for ``total_timesteps`` real steps.

        :param total_timesteps: real environment steps (summed over envs)
        :param callback: SB3 callback(s), called once per vectorised step
        :param log_interval: dump the logs every this many real steps (and at the end); ``None`` never
        :param tb_log_name: name of the TensorBoard run
        :param reset_num_timesteps: whether to reset ``num_timesteps`` (and the envs)
        :param progress_bar: show a progress bar (tqdm / rich)
        :return: this agent
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        assert self.env is not None
        callback.on_training_start(locals(), globals())
        last_dump = self.num_timesteps
        while self.num_timesteps < total_timesteps:
            actions = self._sample_actions(self.env.num_envs)
            new_obs, rewards, dones, infos = self.env.step(actions)
            self.num_timesteps += self.env.num_envs
            self._update_info_buffer(infos, dones)
            self._episode_num += int(np.sum(dones))
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            callback.update_locals(locals())
            if not callback.on_step():
                break
            self._last_obs = new_obs
            self._last_episode_starts = dones
            if log_interval is not None and self.num_timesteps - last_dump >= log_interval:
                self.dump_logs()
                last_dump = self.num_timesteps
        if log_interval is not None and self.num_timesteps > last_dump:
            self.dump_logs()
        callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write the ``time/`` and ``rollout/`` statistics (and whatever callbacks recorded) to the logger."""
        assert self.ep_info_buffer is not None
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        if len(self.ep_info_buffer) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        self.logger.dump(step=self.num_timesteps)
