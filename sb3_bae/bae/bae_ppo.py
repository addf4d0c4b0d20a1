"""BAEPPO: PPO that plans to explore with a Bayesian dynamics model (Bayesian Active Exploration)."""

import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_bae.bae.imagination import ImaginedRewardFn, TerminationFn, imagine
from sb3_bae.bae.policies import MlpPolicy
from sb3_bae.bae.reward_model import RewardModel
from sb3_bae.dynamics import DynamicsModel, TransitionDataset, make_dynamics
from sb3_bae.dynamics.data import check_spaces

__all__ = ["BAEPPO"]

SelfBAEPPO = TypeVar("SelfBAEPPO", bound="BAEPPO")


class BAEPPO(PPO):
    """
    Bayesian Active Exploration with PPO ("The Whys and Hows of Active Exploration in Model-Based
    Reinforcement Learning", section 3 and Algorithm 1).

    Instead of rewarding novelty after the fact, the agent plans ahead in imagination: before every
    ``plan_freq``-th real step it fits a Bayesian dynamics model on all real transitions, draws
    ``n_imagined`` (K) trajectories of ``horizon`` (J) steps per env from the posterior predictive with the
    current policy, rewards each imagined transition with ``eig_coef * EIG(s, a)`` (plus an optional extrinsic
    term), and runs a PPO update with no entropy bonus on that imagined batch (appendix C.2.1). The real
    action is then taken by the updated policy. ``learn(total_timesteps)`` counts real steps only, and takes
    exactly that many (for ``n_envs=1``; a multiple of ``n_envs`` otherwise).

    The PPO parameters below (up to ``device``) keep their SB3 meaning and apply to the optional update on
    real rollouts (``real_update=True``); the imagined update uses ``planning_*`` settings and the same
    clip range, value coefficient, gradient clipping and optimiser.

    :param policy: The policy model to use (MlpPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param n_steps: Number of real steps per env between log dumps (and between real-rollout updates)
    :param batch_size: Minibatch size of the real-rollout update
    :param n_epochs: Number of epochs of the real-rollout update
    :param gamma: Discount factor
    :param gae_lambda: Factor for trade-off of bias vs variance for Generalized Advantage Estimator
    :param clip_range: Clipping parameter, it can be a function of the current progress remaining (from 1 to 0)
    :param clip_range_vf: Clipping parameter for the value function
    :param normalize_advantage: Whether to normalize or not the advantage
    :param ent_coef: Entropy coefficient of the real-rollout update (the imagined update always uses 0)
    :param vf_coef: Value function coefficient for the loss calculation
    :param max_grad_norm: The maximum value for the gradient clipping
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE
    :param rollout_buffer_class: Rollout buffer class to use for real rollouts
    :param rollout_buffer_kwargs: Keyword arguments to pass to the rollout buffer on creation
    :param target_kl: Limit the KL divergence between updates
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param dynamics: name of a model for ``make_dynamics`` (``svgp``, ``deep_kernel``, ``ensemble``,
        ``exact_gp``, ``bnn``) or a ``DynamicsModel`` instance
    :param dynamics_kwargs: keyword arguments for the dynamics model's constructor (with a name)
    :param learning_starts: number of real steps with uniformly random actions before planning (T_warm)
    :param plan_freq: plan (fit, imagine, update) before every ``plan_freq``-th real step after the warm-up
    :param model_train_steps: gradient steps of each (warm-started) dynamics fit
    :param horizon: imagined trajectory length J, or a schedule zeta of the progress remaining (1 -> 0)
        returning it
    :param n_imagined: imagined trajectories K per real env
    :param eig_coef: weight of the expected information gain in the imagined reward
    :param extrinsic_reward: extrinsic part of the imagined reward: ``"none"``, ``"learned"`` (a reward model
        fitted on the real rewards) or a callable ``reward_fn(obs, action, next_obs) -> (batch,)`` on tensors
    :param extrinsic_coef: weight of the extrinsic part
    :param termination_fn: optional ``termination_fn(obs, action, next_obs) -> (batch,) bool`` for imagination
    :param planning_epochs: PPO epochs on each imagined batch
    :param planning_batch_size: minibatch size of the imagined update (default: a quarter of the batch)
    :param real_update: also run a PPO update on each real rollout of ``n_steps`` with extrinsic rewards
    :param imagined_obs_margin: imagined states are clipped to the range of the real data widened by this
        fraction of it on each side (and to the observation space's bounds)
    :param imagined_reward_bound: imagined rewards are clipped to ``[-bound, bound]``
    :param imagined_sampling: ``"predictive"`` draws imagined next states from the posterior predictive;
        ``"epistemic"`` from the posterior of the latent dynamics only (no observation noise), so that noise on
        the observations does not make imagined trajectories diffuse like a random walk
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    # Dynamics models need flat Box observations, so only the MLP policy applies.
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 256,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        rollout_buffer_class: type[RolloutBuffer] | None = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        target_kl: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        dynamics: str | DynamicsModel = "svgp",
        dynamics_kwargs: dict[str, Any] | None = None,
        learning_starts: int = 10,
        plan_freq: int = 1,
        model_train_steps: int = 50,
        horizon: int | Callable[[float], int] = 50,
        n_imagined: int = 10,
        eig_coef: float = 1.0,
        extrinsic_reward: Literal["none", "learned"] | ImaginedRewardFn = "none",
        extrinsic_coef: float = 1.0,
        termination_fn: TerminationFn | None = None,
        planning_epochs: int = 10,
        planning_batch_size: int | None = None,
        real_update: bool = False,
        imagined_obs_margin: float = 0.5,
        imagined_reward_bound: float = 1e3,
        imagined_sampling: Literal["predictive", "epistemic"] = "predictive",
        _init_setup_model: bool = True,
    ) -> None:
        if env is not None and not isinstance(env, str):
            # Before SB3's own check, whose advice (MultiInputPolicy) does not apply to BAEPPO.
            check_spaces(env.observation_space, env.action_space)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if not callable(horizon) and int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        for name, value in (("n_imagined", n_imagined), ("plan_freq", plan_freq), ("planning_epochs", planning_epochs)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        for name, value in (("learning_starts", learning_starts), ("model_train_steps", model_train_steps)):
            if int(value) < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if planning_batch_size is not None and planning_batch_size < 2:
            raise ValueError(f"planning_batch_size must be >= 2, got {planning_batch_size}")
        if not (callable(extrinsic_reward) or extrinsic_reward in ("none", "learned")):
            raise ValueError(f"extrinsic_reward must be 'none', 'learned' or a callable, got {extrinsic_reward!r}")
        if imagined_sampling not in ("predictive", "epistemic"):
            raise ValueError(f"imagined_sampling must be 'predictive' or 'epistemic', got {imagined_sampling!r}")
        if not isinstance(dynamics, (str, DynamicsModel)):
            raise ValueError(f"dynamics must be a model name or a DynamicsModel instance, got {type(dynamics).__name__}")
        self.dynamics_name_or_model = dynamics
        self.dynamics_kwargs = dynamics_kwargs or {}
        self.learning_starts = int(learning_starts)
        self.plan_freq = int(plan_freq)
        self.model_train_steps = int(model_train_steps)
        self.horizon = horizon
        self.n_imagined = int(n_imagined)
        self.eig_coef = float(eig_coef)
        self.extrinsic_reward = extrinsic_reward
        self.extrinsic_coef = float(extrinsic_coef)
        self.termination_fn = termination_fn
        self.planning_epochs = int(planning_epochs)
        self.planning_batch_size = planning_batch_size
        self.real_update = real_update
        self.imagined_obs_margin = float(imagined_obs_margin)
        self.imagined_reward_bound = float(imagined_reward_bound)
        self.imagined_sampling = imagined_sampling
        self.transition_dataset: TransitionDataset | None = None
        # Cumulative wall-clock seconds of each planning phase, for experiments and logs.
        self.timings = {"fit": 0.0, "imagine": 0.0, "update": 0.0}
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        if isinstance(self.dynamics_name_or_model, DynamicsModel):
            self.dynamics = self.dynamics_name_or_model
        else:
            self.dynamics = make_dynamics(
                self.dynamics_name_or_model, self.observation_space, self.action_space, **self.dynamics_kwargs
            )
        self.dynamics = self.dynamics.to(self.device)
        if self.transition_dataset is None:
            self.transition_dataset = self.dynamics.make_dataset()
        self.reward_model = (
            RewardModel(self.dynamics.input_dim).to(self.device) if self.extrinsic_reward == "learned" else None
        )
        self._imagined_buffers: dict[int, RolloutBuffer] = {}
        if isinstance(self.observation_space, spaces.Box):
            self._space_low = th.as_tensor(self.observation_space.low, dtype=th.float32, device=self.device)
            self._space_high = th.as_tensor(self.observation_space.high, dtype=th.float32, device=self.device)

    # ----------------------------------------------------------------------------------------------------------
    # Planning: fit, imagine, update (Algorithm 1)

    def current_horizon(self) -> int:
        """The imagined horizon J at the current progress (``horizon`` or its schedule zeta)."""
        value = self.horizon(self._current_progress_remaining) if callable(self.horizon) else self.horizon
        if int(value) < 1:
            raise ValueError(f"The horizon schedule returned {value}; it must be >= 1")
        return int(value)

    def _imagined_buffer(self, horizon: int) -> RolloutBuffer:
        if horizon not in self._imagined_buffers:
            self._imagined_buffers[horizon] = RolloutBuffer(
                horizon,
                self.observation_space,  # type: ignore[arg-type]
                self.action_space,
                device=self.device,
                gamma=self.gamma,
                gae_lambda=self.gae_lambda,
                n_envs=self.n_imagined * self.n_envs,
            )
        return self._imagined_buffers[horizon]

    def _imagined_obs_bounds(self) -> tuple[th.Tensor, th.Tensor]:
        assert self.transition_dataset is not None
        obs_dim = self.dynamics.obs_dim
        seen = self.transition_dataset.inputs[:, :obs_dim]
        reached = seen + self.transition_dataset.targets
        low = th.minimum(seen.min(0).values, reached.min(0).values).to(self.device, th.float32)
        high = th.maximum(seen.max(0).values, reached.max(0).values).to(self.device, th.float32)
        margin = self.imagined_obs_margin * (high - low).clamp_min(1e-3)
        low, high = low - margin, high + margin
        return th.maximum(low, self._space_low), th.minimum(high, self._space_high)

    def _fit_models(self) -> None:
        assert self.transition_dataset is not None
        start = time.perf_counter()
        loss = self.dynamics.fit(self.transition_dataset, self.model_train_steps)
        self.logger.record_mean("bae/model_loss", loss)
        if self.reward_model is not None:
            inputs = self.dynamics.input_normalizer(self.transition_dataset.inputs.to(self.device))
            rewards = self.transition_dataset.rewards.to(self.device, th.float32)
            self.logger.record_mean("bae/reward_model_loss", self.reward_model.fit(inputs, rewards, self.model_train_steps))
        self.timings["fit"] += time.perf_counter() - start

    def _imagined_reward_fn(self) -> ImaginedRewardFn | None:
        if self.extrinsic_reward == "none":
            return None
        reward_fn = self.reward_model.reward_fn(self.dynamics) if self.reward_model is not None else self.extrinsic_reward
        coef = self.extrinsic_coef
        return lambda obs, action, next_obs: coef * reward_fn(obs, action, next_obs)  # type: ignore[operator]

    @contextmanager
    def _planning_settings(self, buffer: RolloutBuffer) -> Iterator[None]:
        """Let PPO's own ``train`` run on the imagined batch, with no entropy bonus (appendix C.2.1)."""
        saved = (self.rollout_buffer, self.n_epochs, self.batch_size, self.ent_coef)
        batch = buffer.buffer_size * buffer.n_envs
        self.rollout_buffer, self.n_epochs, self.ent_coef = buffer, self.planning_epochs, 0.0
        self.batch_size = min(self.planning_batch_size or max(2, batch // 4), batch)
        try:
            yield
        finally:
            self.rollout_buffer, self.n_epochs, self.batch_size, self.ent_coef = saved

    def plan(self) -> None:
        """One planning phase from the current real state(s): fit, imagine, update the policy on the imagined batch."""
        self._fit_models()

        start = time.perf_counter()
        horizon = self.current_horizon()
        buffer = self._imagined_buffer(horizon)
        start_obs = obs_as_tensor(self._last_obs, self.device).float().repeat_interleave(self.n_imagined, dim=0)  # type: ignore[arg-type]
        low, high = self._imagined_obs_bounds()
        stats = imagine(
            self.policy,
            self.dynamics,
            buffer,
            start_obs,
            obs_low=low,
            obs_high=high,
            eig_coef=self.eig_coef,
            reward_fn=self._imagined_reward_fn(),
            termination_fn=self.termination_fn,
            reward_bound=self.imagined_reward_bound,
            real_step=self.num_timesteps,
            aleatoric=self.imagined_sampling == "predictive",
        )
        self.timings["imagine"] += time.perf_counter() - start

        start = time.perf_counter()
        with self._planning_settings(buffer):
            super().train()
        self.timings["update"] += time.perf_counter() - start
        if not all(bool(th.isfinite(p).all()) for p in self.policy.parameters()):
            raise RuntimeError(
                f"The policy has non-finite parameters after the planning update at real step {self.num_timesteps}."
            )

        self.logger.record_mean("bae/eig_mean", stats.eig_mean)
        self.logger.record("bae/eig_max", stats.eig_max)
        self.logger.record_mean("bae/imagined_return", stats.imagined_return)
        self.logger.record("bae/horizon", horizon)
        for phase, seconds in self.timings.items():
            self.logger.record(f"bae/time_{phase}_s", seconds)

    # ----------------------------------------------------------------------------------------------------------
    # The real rollout: warm-up, plan, act, store

    def _random_actions(self) -> np.ndarray:
        return np.array([self.action_space.sample() for _ in range(self.n_envs)])

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """
        Take up to ``n_rollout_steps`` real steps (never past ``total_timesteps``), planning in imagination
        before every ``plan_freq``-th step after the warm-up. Only real steps reach the callback and the
        episode statistics.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        assert self.transition_dataset is not None
        self.policy.set_training_mode(False)
        n_steps = 0
        rollout_buffer.reset()
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)
        callback.on_rollout_start()

        while n_steps < n_rollout_steps and self.num_timesteps < self._total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            warming_up = self.num_timesteps < self.learning_starts or len(self.transition_dataset) == 0
            if not warming_up and (self.num_timesteps - self.learning_starts) // self.n_envs % self.plan_freq == 0:
                self.plan()
                self.policy.set_training_mode(False)

            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)
            with th.no_grad():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                actions_t, values, log_probs = self.policy(obs_tensor)
                if warming_up:
                    random_actions = self._random_actions()
                    actions_t = th.as_tensor(random_actions, device=self.device).reshape(actions_t.shape)
                    _, log_probs, _ = self.policy.evaluate_actions(obs_tensor, actions_t)
            actions = actions_t.cpu().numpy()
            clipped_actions = actions
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += env.num_envs

            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1

            self._store_transitions(clipped_actions, new_obs, rewards, dones, infos)

            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)
            for idx, done in enumerate(dones):
                if (
                    done
                    and infos[idx].get("terminal_observation") is not None
                    and infos[idx].get("TimeLimit.truncated", False)
                ):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        terminal_value = self.policy.predict_values(terminal_obs)[0]  # type: ignore[arg-type]
                    rewards[idx] += self.gamma * terminal_value
            if self.real_update:
                rollout_buffer.add(self._last_obs, actions, rewards, self._last_episode_starts, values, log_probs)  # type: ignore[arg-type]
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        if self.real_update and rollout_buffer.full:
            with th.no_grad():
                values = self.policy.predict_values(obs_as_tensor(new_obs, self.device))  # type: ignore[arg-type]
            rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _store_transitions(
        self, actions: np.ndarray, new_obs: np.ndarray, rewards: np.ndarray, dones: np.ndarray, infos: list[dict]
    ) -> None:
        """Add the real transitions to the dynamics dataset (the true next state, also at episode ends)."""
        assert self.transition_dataset is not None
        next_obs = np.array(new_obs, copy=True)
        for idx, done in enumerate(dones):
            if done and infos[idx].get("terminal_observation") is not None:
                next_obs[idx] = infos[idx]["terminal_observation"]
        extrinsic = np.array([info.get("extrinsic_reward", reward) for info, reward in zip(infos, rewards)], dtype=np.float64)
        self.transition_dataset.add(self._last_obs, actions, next_obs, rewards=extrinsic)  # type: ignore[arg-type]

    def train(self) -> None:
        """PPO update on the real rollout (extrinsic rewards), when ``real_update`` is set and the rollout is full."""
        if self.real_update and self.rollout_buffer.full:
            super().train()

    def learn(
        self: SelfBAEPPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "BAEPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBAEPPO:
        if total_timesteps <= self.learning_starts:
            warnings.warn(
                f"learning_starts={self.learning_starts} >= total_timesteps={total_timesteps}: "
                "every step will be random and BAEPPO will never plan.",
                UserWarning,
            )
        if self.n_envs > 1 and total_timesteps % self.n_envs:
            warnings.warn(
                f"total_timesteps={total_timesteps} is not a multiple of n_envs={self.n_envs}; "
                "real steps are taken in whole vectorised steps and will round up.",
                UserWarning,
            )
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    # ----------------------------------------------------------------------------------------------------------
    # Save / load

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "dynamics", "reward_model", "_imagined_buffers", "_space_low", "_space_high"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer", "dynamics", "dynamics.optimizer"]
        if self.reward_model is not None:
            state_dicts += ["reward_model", "reward_model.optimizer"]
        return state_dicts, []
