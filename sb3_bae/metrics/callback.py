"""An SB3 callback that records exploration metrics for any algorithm and any number of envs."""

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image, TensorBoardOutputFormat

from sb3_bae.common.info_keys import EXTRINSIC_REWARD
from sb3_bae.metrics.coverage import CoverageTracker, make_coverage_tracker
from sb3_bae.metrics.visitation import visitation_image

__all__ = ["VISITS_KEY", "CoverageCallback"]

#: TensorBoard tag of the visitation map
VISITS_KEY = "exploration/visits"


class CoverageCallback(BaseCallback):
    """
    Record state coverage, extrinsic returns and steps to goal during ``learn``, and log them.

    Convention with several envs: one tracker holds the union of the states visited by all envs, and each
    vectorised step adds one curve point per env (envs in index order), so there is one point per real step
    and point ``k`` (0-based) belongs to ``num_timesteps = k + 1``; ``steps_to_goal`` counts real steps the
    same way. The initial states (VecEnv ``reset_infos``, also after every automatic reset) count as visited.

    Extrinsic rewards are read from ``info["extrinsic_reward"]`` when present (intrinsic-reward wrappers put
    the original reward there), else from the step reward. ``cumulative_return[k]`` is the sum of the extrinsic
    rewards of the first ``k + 1`` real steps (over all envs and episodes); ``episode_returns`` holds the
    extrinsic return of every finished episode.

    Logged through the SB3 logger (written whenever the algorithm dumps its logs): ``exploration/coverage``,
    ``exploration/cumulative_return``, ``exploration/solved``, ``exploration/steps_to_goal`` (once solved),
    ``exploration/episode_return`` (mean over the episodes finished since the last dump).

    :param tracker: the coverage tracker; ``None`` builds one from the training env at the start of training
    :param stop_at_goal: end training (``on_step`` returns ``False``) at the step that first reaches the goal,
        the paper's "termination once the agent collects the goal"; the curves then stop there
    :param log_visits_every: every this many real steps, and at the end of training, write the visitation map
        (``sb3_bae.metrics.visitation``: the fraction of steps spent in each cell) to TensorBoard as the image
        ``exploration/visits``; ``None`` for never
    :param verbose: 1 prints when the goal is first reached
    """

    def __init__(
        self,
        tracker: CoverageTracker | None = None,
        stop_at_goal: bool = False,
        log_visits_every: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if log_visits_every is not None and log_visits_every < 1:
            raise ValueError(f"log_visits_every must be None or a positive number of steps, got {log_visits_every}")
        self.tracker = tracker
        self.stop_at_goal = stop_at_goal
        self.log_visits_every = log_visits_every
        self.timesteps: list[int] = []
        self.cumulative_return: list[float] = []
        self.episode_returns: list[float] = []
        self._total_return = 0.0
        self._running_returns = np.zeros(0)
        # The observation training ended on (the algorithm's ``_last_obs``), to tell a continued run from a reset.
        self._obs_at_end: Any = None

    @property
    def coverage(self) -> list[float]:
        """Coverage fraction after every real step."""
        return self.tracker.coverage if self.tracker is not None else []

    @property
    def steps_to_goal(self) -> int | None:
        """Real steps up to and including the first that reached the goal, ``None`` if not reached."""
        return self.tracker.steps_to_goal if self.tracker is not None else None

    @property
    def solved(self) -> bool:
        """Whether any env reached the goal."""
        return self.tracker is not None and self.tracker.solved

    def _on_training_start(self) -> None:
        if self.tracker is None:
            self.tracker = make_coverage_tracker(self.training_env)
        n_envs = self.training_env.num_envs
        if len(self._running_returns) != n_envs:
            self._running_returns = np.zeros(n_envs)
        # SB3 resets the env at the start of learn unless it goes on from where the last call ended
        # (reset_num_timesteps=False with the same env): then the start state was counted already.
        if self.model._last_obs is None or self.model._last_obs is not self._obs_at_end:
            for info in self._reset_infos():
                self.tracker.observe_reset(info)

    def _reset_infos(self) -> list[dict[str, Any]]:
        # SB3's own VecEnvWrappers (VecNormalize, VecMonitor, ...) do not forward ``reset_infos``: read them from
        # the innermost VecEnv that has them.
        venv = self.training_env
        while not any(venv.reset_infos) and hasattr(venv, "venv"):
            venv = venv.venv
        return venv.reset_infos

    def _on_step(self) -> bool:
        assert self.tracker is not None
        infos: list[dict[str, Any]] = self.locals["infos"]
        rewards = self.locals["rewards"]
        dones = self.locals["dones"]
        first = self.num_timesteps - len(infos)
        was_solved = self.tracker.solved
        for i, info in enumerate(infos):
            reward = float(info.get(EXTRINSIC_REWARD, rewards[i]))
            self.tracker.observe_step(info)
            self._total_return += reward
            self._running_returns[i] += reward
            self.timesteps.append(first + i + 1)
            self.cumulative_return.append(self._total_return)
            if dones[i]:
                self.episode_returns.append(float(self._running_returns[i]))
                self.logger.record_mean("exploration/episode_return", self._running_returns[i])
                self._running_returns[i] = 0.0
                # The VecEnv has already reset this env; its new initial state is visited too
                self.tracker.observe_reset(self._reset_infos()[i])

        self.logger.record("exploration/coverage", self.tracker.final_coverage)
        self.logger.record("exploration/cumulative_return", self._total_return)
        self.logger.record("exploration/solved", float(self.tracker.solved))
        if self.tracker.solved:
            self.logger.record("exploration/steps_to_goal", self.tracker.steps_to_goal)
            if not was_solved and self.verbose >= 1:
                print(f"CoverageCallback: goal reached after {self.tracker.steps_to_goal} real steps")
        if self.log_visits_every is not None and self.num_timesteps % self.log_visits_every < len(infos):
            self.log_visits()
        return not (self.stop_at_goal and self.tracker.solved)

    def _on_training_end(self) -> None:
        self._obs_at_end = self.model._last_obs
        if self.log_visits_every is not None:
            self.log_visits()

    def log_visits(self) -> None:
        """Write the visitation map so far to the TensorBoard outputs of the logger (``exploration/visits``)."""
        assert self.tracker is not None
        outputs = [output for output in self.logger.output_formats if isinstance(output, TensorBoardOutputFormat)]
        if not outputs:
            return
        array = visitation_image(self.tracker, {"visits": self.tracker.visit_counts}, f"after {self.num_timesteps} real steps")
        # Straight to TensorBoard: ``logger.record`` keeps one value per key until the next dump
        image = Image(array, "HWC")
        for output in outputs:
            output.write({VISITS_KEY: image}, {VISITS_KEY: ("stdout", "log", "json", "csv")}, self.num_timesteps)
