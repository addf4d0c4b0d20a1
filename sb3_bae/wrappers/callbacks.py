"""Logging of the reactive bonuses through SB3's logger."""

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD
from sb3_bae.wrappers.base import IntrinsicRewardVecEnv

__all__ = ["IntrinsicRewardLogger", "find_bonus_wrapper"]


def find_bonus_wrapper(env: VecEnv | None) -> IntrinsicRewardVecEnv | None:
    """
    The outermost bonus wrapper in a chain of ``VecEnvWrapper``, or None.

    :param env: a (possibly wrapped) ``VecEnv``
    """
    while env is not None:
        if isinstance(env, IntrinsicRewardVecEnv):
            return env
        env = env.venv if isinstance(env, VecEnvWrapper) else None
    return None


class IntrinsicRewardLogger(BaseCallback):
    """
    Record the intrinsic reward of each rollout through the SB3 logger.

    Keys: ``intrinsic/bonus_mean`` (mean of ``info["intrinsic_reward"]`` over the rollout's steps and envs),
    ``intrinsic/extrinsic_mean`` (same for ``info["extrinsic_reward"]``) and, when a bonus wrapper is found in
    the training env, ``intrinsic/model_loss`` and ``intrinsic/n_model_updates``. Reading the infos rather than the
    wrapper makes it work wherever the wrapper sits in the chain.

    :param verbose: verbosity level
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._bonus: list[float] = []
        self._extrinsic: list[float] = []

    def _on_rollout_start(self) -> None:
        self._bonus, self._extrinsic = [], []

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if INTRINSIC_REWARD in info:
                self._bonus.append(float(info[INTRINSIC_REWARD]))
            if EXTRINSIC_REWARD in info:
                self._extrinsic.append(float(info[EXTRINSIC_REWARD]))
        return True

    def _on_rollout_end(self) -> None:
        if self._bonus:
            self.logger.record("intrinsic/bonus_mean", float(np.mean(self._bonus)))
        if self._extrinsic:
            self.logger.record("intrinsic/extrinsic_mean", float(np.mean(self._extrinsic)))
        wrapper = find_bonus_wrapper(self.training_env)
        if wrapper is not None:
            if np.isfinite(wrapper.model_loss):
                self.logger.record("intrinsic/model_loss", wrapper.model_loss)
            self.logger.record("intrinsic/n_model_updates", wrapper.n_model_updates)
