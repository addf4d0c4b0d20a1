"""BAEPPO: PPO that plans to explore with a Bayesian dynamics model (Bayesian Active Exploration)."""

import math
import time
import warnings
from collections.abc import Callable
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import obs_as_tensor, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch.nn import functional as F

from sb3_bae.bae.imagination import ImaginationStats, ImaginedRewardFn, TerminationFn, imagine, spread_states
from sb3_bae.bae.policies import (
    MlpPolicy,
    check_scalable,
    entropy_floor,
    log_prob_and_values,
    tempered_actions,
    to_env_actions,
)
from sb3_bae.bae.reward_model import RewardModel
from sb3_bae.common.info_keys import EXTRINSIC_REWARD, TERMINAL_OBSERVATION, TIME_LIMIT_TRUNCATED
from sb3_bae.common.optim import adam_kwargs
from sb3_bae.common.torch_layers import BoxScalingExtractor
from sb3_bae.dynamics import DynamicsModel, TransitionDataset, make_dynamics
from sb3_bae.dynamics.data import check_spaces

__all__ = ["BAEPPO", "ENTROPY_FLOOR_WEIGHT"]

SelfBAEPPO = TypeVar("SelfBAEPPO", bound="BAEPPO")


#: Weight of the planning loss's penalty per nat of entropy below ``planning_min_entropy``. The penalty's gradient
#: fades as the policy sharpens: at 1 a policy loss that favours one action still wins below the floor, at 10 the
#: floor holds (``tests/test_bae_ppo.py``, ``test_planning_min_entropy_*``).
ENTROPY_FLOOR_WEIGHT = 10.0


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
    real rollouts (``real_update=True``, logged as ``train/*``); the imagined update uses ``planning_*``
    settings and the same learning rate, clip ranges, value coefficient, gradient clipping, ``target_kl`` and
    optimiser, and logs as ``bae/*`` (``bae/n_planning_updates`` counts its epochs).

    :param policy: The policy model to use (MlpPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param n_steps: Number of real steps per env between log dumps (and the length of the real rollout that
        ``real_update`` trains on); the default suits runs of a few hundred real steps
    :param batch_size: Minibatch size of the real-rollout update
    :param n_epochs: Number of epochs of the real-rollout update
    :param gamma: Discount factor
    :param gae_lambda: Factor for trade-off of bias vs variance for Generalized Advantage Estimator
    :param clip_range: Clipping parameter, it can be a function of the current progress remaining (from 1 to 0)
    :param clip_range_vf: Clipping parameter for the value function
    :param normalize_advantage: Whether to normalize or not the advantage
    :param ent_coef: Entropy coefficient of the real-rollout update (the imagined update uses ``planning_ent_coef``)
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
    :param learning_starts: number of real steps with uniformly random actions before planning (T_warm),
        counted in ``num_timesteps`` as SB3's off-policy algorithms count theirs: ``learn(reset_num_timesteps=True)``
        (SB3's default, and the RL Zoo's ``-i``) warms up again although the dataset is kept; pass
        ``reset_num_timesteps=False`` to go on planning from the first step
    :param plan_freq: plan (fit, imagine, update) before every ``plan_freq``-th real step after the warm-up
    :param model_train_steps: gradient steps of each (warm-started) dynamics fit
    :param horizon: imagined trajectory length J, or a schedule zeta of the progress remaining (1 -> 0)
        returning it
    :param n_imagined: imagined trajectories K per real env
    :param eig_coef: weight of the expected information gain in the imagined reward
    :param extrinsic_reward: extrinsic part of the imagined reward: ``"none"``, ``"learned"`` (a reward model
        fitted on the real rewards) or a callable ``reward_fn(obs, action, next_obs) -> (batch,)`` on tensors
        (returning a tensor or an array). Its states are in the units the agent sees: normalised under
        ``VecNormalize`` (``VecNormalize.unnormalize_obs`` maps them back); its actions are the env's
    :param extrinsic_coef: weight of the extrinsic part
    :param termination_fn: optional ``termination_fn(obs, action, next_obs) -> (batch,) bool`` for imagination,
        called as ``reward_fn`` is (the same units)
    :param planning_epochs: PPO epochs on each imagined batch
    :param planning_batch_size: minibatch size of the imagined update (default: a quarter of the batch)
    :param planning_ent_coef: entropy coefficient of the imagined update; 0 (the paper's fully exploitative PPO,
        appendix C.2.1) lets the policy become deterministic, after which imagination only follows its one
        action; a small value keeps the other actions in imagination's reach
    :param imagined_start_fraction: fraction of the ``n_imagined`` trajectories per env that start from real
        states drawn from the dataset instead of the current state, rounded half up to a whole number of
        trajectories (``n_imagined_from_data``; 0: all from the current state,
        Algorithm 1). Planning from the current state alone teaches the policy and the critic only what lies
        within the horizon of where the agent is; trajectories from states visited earlier let them learn the
        way to a frontier that is further away (the experiments use 0.5 for the SVGP and the ensemble,
        ``sb3_bae.experiments.settings.DYNAMICS_SETTINGS``)
    :param imagined_start_sampling: how the starts from visited states are drawn: ``"uniform"``, rows of the
        dataset uniformly (a place where the agent sat for long gives most of them); ``"spread"``, rows spread
        over the visited region whatever its density, its edges first (``sb3_bae.bae.imagination.spread_states``;
        after a random first row the choice is deterministic, so each plan starts from nearly the same extreme
        states). It only matters with ``imagined_start_fraction > 0``
    :param deterministic_real_actions: after the warm-up, take the policy's mode on the real env instead of a
        sample (Algorithm 1 samples); with ``planning_ent_coef`` the imagined policy stays random while the
        real agent follows its plan
    :param real_action_temperature: after the warm-up, the real agent samples from the policy at this temperature
        (``sb3_bae.bae.policies.tempered_actions``: discrete probabilities raised to ``1 / temperature``, Gaussian
        standard deviations scaled by it): 1 is Algorithm 1's sample, 0 the mode (as ``deterministic_real_actions``).
        Below 1 the real agent is sharper than the planner, whose randomness ``planning_min_entropy`` may keep up.
        Like ``deterministic_real_actions`` it acts in ``learn`` only (``predict`` is SB3's), and with
        ``real_update`` PPO's update takes the tempered actions as the policy's own samples
    :param real_update: also run SB3's own PPO update (``train/*`` logs) on each real rollout of ``n_steps``
        steps, with the env's rewards: for tasks whose reward the agent should also learn to collect, on top of
        the planned exploration. Off in the paper
    :param imagined_obs_margin: imagined states are kept within the range of the real states seen so far, in
        the agent's units, widened by this fraction of it on each side (and to the observation space's bounds,
        normalised under ``VecNormalize``)
    :param imagined_out_of_bounds: a predicted next state outside those bounds is clipped to them dimension by
        dimension (``"clip"``) or not taken, the trajectory staying where it is (``"stay"``; see
        ``sb3_bae.bae.imagination.imagine``)
    :param imagined_reward_bound: imagined rewards are clipped to ``[-bound, bound]``
    :param imagined_sampling: ``"predictive"`` draws imagined next states from the posterior predictive;
        ``"epistemic"`` from the posterior of the latent dynamics only (no observation noise), so that noise on
        the observations does not make imagined trajectories diffuse like a random walk
    :param imagined_stop_gain: an imagined trajectory ends (rewarded for its last transition, then restarted
        from its start state) after a transition whose information gain exceeds this many nats, so
        that the planner is rewarded for reaching where the model cannot predict, not for wandering among the
        model's own inventions past it (``sb3_bae.bae.imagination.imagine``); ``None``: never
    :param imagined_support_radius: a predicted next state farther from every real state seen so far than this
        many times the largest one-step change of some dimension in the data is not taken, the trajectory staying
        where it is: imagination reaches about one step past the visited states (1.0) and no further, so that
        compounded model errors cannot lead it to states no real one resembles (``support`` in
        ``sb3_bae.bae.imagination.imagine``); ``None``: no such constraint (the paper)
    :param planning_clip_separately: in the planning update, clip the gradient norm of the critic's parameters
        and that of the other parameters each to ``max_grad_norm``, instead of all of them together as SB3's PPO
        does: the value loss on imagined returns of tens of nats has a gradient some thousand times the policy
        loss's, so a joint clip scales the policy's gradient by what the value loss happens to be
        (``docs/results/chain_screens/planning_stats.py``). False: SB3's joint clip
    :param planning_min_entropy: a floor on the planning policy's entropy, relative to its randomness before
        training (``sb3_bae.bae.policies.entropy_floor``: this fraction of ``log n`` for ``n`` discrete actions; for
        a Gaussian, its initial standard deviations scaled by this fraction): while the mean entropy over an
        imagined minibatch is below it, the planning loss adds ``ENTROPY_FLOOR_WEIGHT`` times the shortfall;
        above it nothing is added (with ``planning_ent_coef=0``, the paper's PPO without an entropy term). The
        floor is on the batch's mean, so the policy can still be sharper than it at some states. Without a floor a
        policy trained on its own imagined batches can collapse onto one action; its batches then hold no other
        action whose advantage could pull it back, and the real agent repeats that action for the rest of the
        run (``docs/results/mountain_car/``). ``None``: no floor
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    # Dynamics models need flat Box observations, so only the MLP policy applies.
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 64,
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
        planning_ent_coef: float = 0.0,
        imagined_start_fraction: float = 0.0,
        imagined_start_sampling: Literal["uniform", "spread"] = "uniform",
        deterministic_real_actions: bool = False,
        real_action_temperature: float = 1.0,
        real_update: bool = False,
        imagined_obs_margin: float = 0.5,
        imagined_out_of_bounds: Literal["clip", "stay"] = "clip",
        imagined_reward_bound: float = 1e3,
        imagined_sampling: Literal["predictive", "epistemic"] = "predictive",
        imagined_stop_gain: float | None = None,
        imagined_support_radius: float | None = None,
        planning_clip_separately: bool = False,
        planning_min_entropy: float | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str):
            env = maybe_make_env(env, verbose)  # as SB3 would, so that the spaces can be checked first
        if env is not None:
            # Before SB3's own check, whose advice (MultiInputPolicy) does not apply to BAEPPO.
            check_spaces(env.observation_space, env.action_space)
        with warnings.catch_warnings():
            if not real_update:
                # SB3 checks batch_size against n_steps for its update on real rollouts, which runs only with real_update.
                warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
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
        _check_arguments(
            horizon=horizon,
            n_imagined=n_imagined,
            plan_freq=plan_freq,
            planning_epochs=planning_epochs,
            learning_starts=learning_starts,
            model_train_steps=model_train_steps,
            planning_batch_size=planning_batch_size,
            planning_ent_coef=planning_ent_coef,
            imagined_start_fraction=imagined_start_fraction,
            eig_coef=eig_coef,
            extrinsic_coef=extrinsic_coef,
            imagined_obs_margin=imagined_obs_margin,
            imagined_reward_bound=imagined_reward_bound,
            imagined_stop_gain=imagined_stop_gain,
            imagined_support_radius=imagined_support_radius,
            planning_min_entropy=planning_min_entropy,
            real_action_temperature=real_action_temperature,
        )
        if deterministic_real_actions and real_action_temperature != 1:
            raise ValueError(
                "Set either deterministic_real_actions=True or real_action_temperature=0 (both take the mode), "
                f"not both; got real_action_temperature={real_action_temperature!r}"
            )
        if not (callable(extrinsic_reward) or extrinsic_reward in ("none", "learned")):
            raise ValueError(f"extrinsic_reward must be 'none', 'learned' or a callable, got {extrinsic_reward!r}")
        if termination_fn is not None and not callable(termination_fn):
            raise ValueError(f"termination_fn must be a callable or None, got {termination_fn!r}")
        if imagined_start_sampling not in ("uniform", "spread"):
            raise ValueError(f"imagined_start_sampling must be 'uniform' or 'spread', got {imagined_start_sampling!r}")
        if imagined_start_sampling == "spread" and imagined_start_fraction == 0:
            warnings.warn(
                "imagined_start_sampling='spread' has no effect with imagined_start_fraction=0: every imagined "
                "trajectory starts from the current state",
                stacklevel=2,
            )
        flags = {
            "real_update": real_update,
            "deterministic_real_actions": deterministic_real_actions,
            "planning_clip_separately": planning_clip_separately,
        }
        for name, flag in flags.items():
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        if imagined_out_of_bounds not in ("clip", "stay"):
            raise ValueError(f"imagined_out_of_bounds must be 'clip' or 'stay', got {imagined_out_of_bounds!r}")
        if imagined_sampling not in ("predictive", "epistemic"):
            raise ValueError(f"imagined_sampling must be 'predictive' or 'epistemic', got {imagined_sampling!r}")
        if dynamics_kwargs is not None and not isinstance(dynamics_kwargs, dict):
            raise ValueError(f"dynamics_kwargs must be a dict or None, got {type(dynamics_kwargs).__name__}")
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
        self.planning_ent_coef = float(planning_ent_coef)
        self.imagined_start_fraction = float(imagined_start_fraction)
        self.imagined_start_sampling = imagined_start_sampling
        self.deterministic_real_actions = bool(deterministic_real_actions)
        self.real_action_temperature = float(real_action_temperature)
        self.real_update = real_update
        self.imagined_obs_margin = float(imagined_obs_margin)
        self.imagined_out_of_bounds = imagined_out_of_bounds
        self.imagined_reward_bound = float(imagined_reward_bound)
        self.imagined_sampling = imagined_sampling
        self.imagined_stop_gain = None if imagined_stop_gain is None else float(imagined_stop_gain)
        self.imagined_support_radius = None if imagined_support_radius is None else float(imagined_support_radius)
        self.planning_clip_separately = bool(planning_clip_separately)
        self.planning_min_entropy = None if planning_min_entropy is None else float(planning_min_entropy)
        self.transition_dataset: TransitionDataset | None = None
        # Cumulative wall-clock seconds of each planning phase, for experiments and logs.
        self.timings = {"fit": 0.0, "imagine": 0.0, "update": 0.0}
        # Planning updates (one per epoch on an imagined batch), counted apart from SB3's ``_n_updates``.
        self.n_planning_updates = 0
        # Under VecNormalize: the env's own observation of the current state (``_last_obs`` is normalised).
        self._last_original_obs: np.ndarray | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        # A copy: the defaults below must not reach the caller's dict (reused for another run, they would leak).
        self.policy_kwargs = dict(self.policy_kwargs)
        optimizer_class = self.policy_kwargs.get("optimizer_class", th.optim.Adam)
        if optimizer_class is th.optim.Adam and "optimizer_kwargs" not in self.policy_kwargs:
            # Planning takes ~20 policy steps per real step on small networks: the fused Adam is most of the saving.
            self.policy_kwargs["optimizer_kwargs"] = adam_kwargs(self.device)
        # Our MlpPolicy defaults to BoxScalingExtractor; any other policy class keeps its own default
        default_extractor = BoxScalingExtractor if issubclass(self.policy_class, MlpPolicy) else None
        extractor = self.policy_kwargs.get("features_extractor_class", default_extractor)
        if self._observation_normalizer() is not None and extractor is not None and issubclass(extractor, BoxScalingExtractor):
            # VecNormalize has normalised the observations already; its observation_space keeps the raw bounds
            self.policy_kwargs["features_extractor_kwargs"] = {
                "scale": False,
                **self.policy_kwargs.get("features_extractor_kwargs", {}),
            }
        super()._setup_model()
        if self.planning_min_entropy is not None:
            entropy_floor(self.policy, self.planning_min_entropy)  # a ValueError now for a distribution it cannot scale
        # SB3's load sets its kwargs on the instance after __init__ and before this: check the value again here.
        _check_real_action_temperature(self.real_action_temperature)
        if self.real_action_temperature != 1:
            check_scalable(self.policy, "real_action_temperature")
        if isinstance(self.dynamics_name_or_model, DynamicsModel):
            self.dynamics = self.dynamics_name_or_model
            if (self.dynamics.obs_dim, self.dynamics.action_space) != (self.observation_space.shape[0], self.action_space):  # type: ignore[index]
                raise ValueError(
                    f"dynamics was built for {self.dynamics.obs_dim}-d observations and actions in "
                    f"{self.dynamics.action_space}; this env has observations {self.observation_space} and actions "
                    f"{self.action_space}."
                )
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
        self._last_imagined_buffer: RolloutBuffer | None = None

    @property
    def imagined_buffer(self) -> RolloutBuffer | None:
        """The imagined batch of the latest planning phase (one column per trajectory), None before the first."""
        return self._last_imagined_buffer

    # ----------------------------------------------------------------------------------------------------------
    # Planning: fit, imagine, update (Algorithm 1)

    def current_horizon(self) -> int:
        """The imagined horizon J at the current progress (``horizon`` or its schedule zeta)."""
        value = self.horizon(self._current_progress_remaining) if callable(self.horizon) else self.horizon
        if not _is_whole(value) or int(value) < 1:
            raise ValueError(f"The horizon schedule returned {value}; it must be a whole number >= 1")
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

    def _observation_normalizer(self) -> VecNormalize | None:
        """
        The env's ``VecNormalize`` if it normalises observations (the agent then sees other units than the env's).

        :raises ValueError: when a wrapper above it changes the observations' shape (e.g. ``VecFrameStack``): the
            env's own observations that ``VecNormalize`` returns would then not be the ones the agent sees (a
            wrapper that changes their values in place cannot be told apart and is not caught)
        """
        vec_normalize = self.get_vec_normalize_env()
        if vec_normalize is None or not vec_normalize.norm_obs:
            return None
        wrapper = self.env
        while wrapper is not vec_normalize:
            if wrapper.observation_space.shape != vec_normalize.observation_space.shape:
                raise ValueError(
                    f"BAEPPO needs VecNormalize as the outermost wrapper that changes observations, but "
                    f"{type(wrapper).__name__} above it turns {vec_normalize.observation_space} into "
                    f"{wrapper.observation_space}. Wrap it inside VecNormalize instead, e.g. "
                    "VecNormalize(VecFrameStack(venv, n_stack))."
                )
            wrapper = wrapper.venv  # type: ignore[attr-defined]
        return vec_normalize

    def planning_dataset(self) -> TransitionDataset:
        """
        The real transitions in the units the agent sees, which the model is fitted on and imagines in:
        ``transition_dataset`` itself, or, under ``VecNormalize`` (whose statistics move, so the dataset keeps
        the env's own observations, as SB3's replay buffers do), a copy normalised with today's statistics.
        """
        assert self.transition_dataset is not None
        vec_normalize = self._observation_normalizer()
        if vec_normalize is None:
            return self.transition_dataset
        return self.transition_dataset.with_states_mapped(
            lambda states: th.as_tensor(vec_normalize.normalize_obs(states.numpy()), dtype=states.dtype)
        )

    def _observation_bounds(self) -> tuple[th.Tensor, th.Tensor]:
        """The observation space's bounds in the units the agent sees."""
        vec_normalize = self._observation_normalizer()
        if vec_normalize is not None:
            # VecNormalize leaves ``observation_space`` in raw units while the agent sees (obs - mean) / std
            # clipped to ``clip_obs``; the statistics move, so only the clip bounds what it can ever see.
            bound = th.full(self.observation_space.shape, float(vec_normalize.clip_obs))  # type: ignore[arg-type]
            return -bound, bound
        space = self.observation_space
        return th.as_tensor(space.low, dtype=th.float32), th.as_tensor(space.high, dtype=th.float32)  # type: ignore[attr-defined]

    def imagined_obs_bounds(self, data: TransitionDataset | None = None) -> tuple[th.Tensor, th.Tensor]:
        """
        The box imagined states are clipped to: the range of the real states seen so far (in the agent's
        units), widened by ``imagined_obs_margin`` of it on each side, within the observation space's bounds.

        :param data: ``planning_dataset()``, if the caller has it already
        :return: ``(low, high)``, each ``(obs_dim,)``
        """
        data = self.planning_dataset() if data is None else data
        seen_low, seen_high = data.obs_low, data.obs_high
        margin = self.imagined_obs_margin * (seen_high - seen_low).clamp_min(1e-3)
        space_low, space_high = self._observation_bounds()
        low = th.maximum(seen_low - margin, space_low)
        high = th.minimum(seen_high + margin, space_high)
        return low.to(self.device), high.to(self.device)

    def _fit_models(self, data: TransitionDataset) -> None:
        loss = self.dynamics.fit(data, self.model_train_steps)
        self.logger.record_mean("bae/model_loss", loss)
        if self.reward_model is not None:
            inputs, _ = self.dynamics.normalized_data(data)
            rewards = data.rewards.to(self.device, th.float32)
            self.logger.record_mean("bae/reward_model_loss", self.reward_model.fit(inputs, rewards, self.model_train_steps))

    def _imagined_reward_fn(self) -> ImaginedRewardFn | None:
        if self.extrinsic_reward == "none":
            return None
        reward_fn = self.reward_model.reward_fn(self.dynamics) if self.reward_model is not None else self.extrinsic_reward
        coef = self.extrinsic_coef
        return lambda obs, action, next_obs: coef * reward_fn(obs, action, next_obs)  # type: ignore[operator]

    @property
    def n_imagined_from_data(self) -> int:
        """
        How many of each env's ``n_imagined`` trajectories start from visited states: ``imagined_start_fraction``
        of them, rounded half up (0.5 of K=1 is 1, of K=3 is 2, of K=5 is 3).
        """
        return math.floor(self.imagined_start_fraction * self.n_imagined + 0.5)

    def _imagined_start_states(self, data: TransitionDataset) -> th.Tensor:
        """
        ``(n_envs * n_imagined, obs_dim)``: each env's ``n_imagined`` rows start from its current state, the last
        ``n_imagined_from_data`` of them from real states drawn from the dataset instead (as
        ``imagined_start_sampling`` says).
        """
        start_obs = obs_as_tensor(self._last_obs, self.device).float().repeat_interleave(self.n_imagined, dim=0)  # type: ignore[arg-type]
        n_from_data = self.n_imagined_from_data
        if n_from_data == 0:
            return start_obs
        visited = data.observations
        n_drawn = self.n_envs * n_from_data
        if self.imagined_start_sampling == "spread":
            drawn = spread_states(visited, n_drawn).to(self.device, th.float32)
        else:
            drawn = visited[th.randint(len(visited), (n_drawn,))].to(self.device, th.float32)
        per_env = start_obs.view(self.n_envs, self.n_imagined, -1)  # a view: writing it writes start_obs
        per_env[:, self.n_imagined - n_from_data :] = drawn.view(self.n_envs, n_from_data, -1)
        return start_obs

    def _imagined_support(self, data: TransitionDataset) -> tuple[th.Tensor, th.Tensor] | None:
        """The visited states and the radius around them that imagined states must stay within, if any."""
        if self.imagined_support_radius is None:
            return None
        return data.visited_states(), self.imagined_support_radius * data.max_step

    def _imagine(self, data: TransitionDataset) -> tuple[RolloutBuffer, ImaginationStats]:
        horizon = self.current_horizon()
        buffer = self._imagined_buffer(horizon)
        start_obs = self._imagined_start_states(data)
        low, high = self.imagined_obs_bounds(data)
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
            out_of_bounds=self.imagined_out_of_bounds,
            stop_gain=self.imagined_stop_gain,
            support=self._imagined_support(data),
        )
        self._last_imagined_buffer = buffer
        return buffer, stats

    def _planning_update(self, buffer: RolloutBuffer) -> None:
        """
        PPO's clipped update on the imagined batch, by default with no entropy bonus (appendix C.2.1;
        ``planning_ent_coef``). Same losses, clip ranges, value coefficient, gradient clipping, ``target_kl`` and
        optimiser as SB3's ``PPO.train``; its own epochs and minibatch size, and its own logs (``bae/*``), so
        planning and real updates stay apart.
        """
        policy = self.policy
        policy.set_training_mode(True)
        progress = self._current_progress_remaining
        learning_rate = self.lr_schedule(progress)
        update_learning_rate(policy.optimizer, learning_rate)
        clip_range = self.clip_range(progress)  # type: ignore[operator]
        clip_range_vf = self.clip_range_vf(progress) if self.clip_range_vf is not None else None  # type: ignore[operator]

        n = buffer.buffer_size * buffer.n_envs
        obs = th.as_tensor(buffer.observations.reshape(n, -1), device=self.device)
        actions = th.as_tensor(buffer.actions.reshape(n, -1), device=self.device)
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        old_values, old_log_prob, advantages, returns = (
            th.as_tensor(array.reshape(n), device=self.device)
            for array in (buffer.values, buffer.log_probs, buffer.advantages, buffer.returns)
        )
        batch_size = min(self.planning_batch_size or max(2, n // 4), n)
        floor = None if self.planning_min_entropy is None else entropy_floor(policy, self.planning_min_entropy)
        parameter_groups = _critic_and_the_rest(policy) if self.planning_clip_separately else [list(policy.parameters())]
        policy_losses, value_losses, clip_fractions, approx_kls, entropies, floor_active = [], [], [], [], [], []
        for _ in range(self.planning_epochs):
            stop = False
            for index in th.randperm(n, device=self.device).split(batch_size):
                entropy_term = None
                if self.planning_ent_coef > 0 or floor is not None:
                    values, log_prob, entropy = policy.evaluate_actions(obs[index], actions[index])
                    values = values.flatten()
                    # No closed-form entropy for some distributions (SB3 returns None): use -log pi instead.
                    entropy_term = th.mean(entropy) if entropy is not None else -th.mean(log_prob)
                else:
                    log_prob, values = log_prob_and_values(policy, obs[index], actions[index])
                advantage = advantages[index]
                if self.normalize_advantage and len(index) > 1:
                    advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
                log_ratio = log_prob - old_log_prob[index]
                ratio = th.exp(log_ratio)
                policy_loss = -th.min(advantage * ratio, advantage * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                if clip_range_vf is not None:
                    old = old_values[index]
                    values = old + th.clamp(values - old, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(returns[index], values)
                with th.no_grad():
                    approx_kl = th.mean(ratio - 1 - log_ratio)
                    clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()))
                policy_losses.append(policy_loss.detach())
                value_losses.append(value_loss.detach())
                approx_kls.append(approx_kl)
                if self.target_kl is not None and float(approx_kl) > 1.5 * self.target_kl:
                    stop = True
                    break
                loss = policy_loss + self.vf_coef * value_loss
                if entropy_term is not None:
                    loss = loss - self.planning_ent_coef * entropy_term
                    entropies.append(entropy_term.detach())
                if floor is not None:
                    shortfall = F.relu(floor - entropy_term)
                    loss = loss + ENTROPY_FLOOR_WEIGHT * shortfall
                    floor_active.append((shortfall > 0).float())
                policy.optimizer.zero_grad()
                loss.backward()
                for group in parameter_groups:
                    th.nn.utils.clip_grad_norm_(group, self.max_grad_norm)
                policy.optimizer.step()
            self.n_planning_updates += 1
            if stop:
                break
        policy.set_training_mode(False)

        self.logger.record_mean("bae/policy_loss", float(th.stack(policy_losses).mean()))
        self.logger.record_mean("bae/value_loss", float(th.stack(value_losses).mean()))
        self.logger.record_mean("bae/approx_kl", float(th.stack(approx_kls).mean()))
        self.logger.record_mean("bae/clip_fraction", float(th.stack(clip_fractions).mean()))
        if entropies:
            self.logger.record_mean("bae/entropy", float(th.stack(entropies).mean()))
        if floor_active:
            self.logger.record_mean("bae/entropy_floor_active", float(th.stack(floor_active).mean()))
        self.logger.record("bae/learning_rate", learning_rate)
        self.logger.record("bae/n_planning_updates", self.n_planning_updates, exclude="tensorboard")
        if not all(bool(th.isfinite(p).all()) for p in policy.parameters()):
            raise RuntimeError(
                f"The policy has non-finite parameters after the planning update at real step {self.num_timesteps}."
            )

    def plan(self) -> None:
        """
        One planning phase from the current real state(s), Algorithm 1's inner loop: fit the dynamics model on
        every real transition so far, imagine K x J transitions with the current policy, reward them with the
        information gain, and update the policy with PPO on that imagined batch.
        """
        start = time.perf_counter()
        data = self.planning_dataset()
        self._fit_models(data)
        fitted = time.perf_counter()
        buffer, stats = self._imagine(data)
        imagined = time.perf_counter()
        self._planning_update(buffer)
        updated = time.perf_counter()
        for phase, seconds in (("fit", fitted - start), ("imagine", imagined - fitted), ("update", updated - imagined)):
            self.timings[phase] += seconds

        self.logger.record_mean("bae/eig_mean", stats.eig_mean)
        # The mean over plans of each plan's largest gain, so it never falls below ``eig_mean``.
        self.logger.record_mean("bae/eig_max", stats.eig_max)
        self.logger.record_mean("bae/imagined_return", stats.imagined_return)
        self.logger.record("bae/horizon", buffer.buffer_size)
        for phase, seconds in self.timings.items():
            self.logger.record(f"bae/time_{phase}_s", seconds)

    # ----------------------------------------------------------------------------------------------------------
    # The real rollout: warm-up, plan, act, store

    def _warming_up(self) -> bool:
        assert self.transition_dataset is not None
        return self.num_timesteps < self.learning_starts or len(self.transition_dataset) == 0

    def _plans_now(self) -> bool:
        """Plan before this real step: after the warm-up, before every ``plan_freq``-th vectorised step."""
        return not self._warming_up() and (self.num_timesteps - self.learning_starts) // self.n_envs % self.plan_freq == 0

    def _real_actions(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(actions, values, log_probs)`` of the next real step: the policy's, or uniform during the warm-up."""
        if self.real_action_temperature == 1 or self._warming_up():
            actions, values, log_probs = self.policy(obs, deterministic=self.deterministic_real_actions)
        else:
            actions = tempered_actions(self.policy, obs, self.real_action_temperature)
            values, log_probs, _ = self.policy.evaluate_actions(obs, actions)
        if self._warming_up():
            random_actions = np.array([self.action_space.sample() for _ in range(self.n_envs)])
            if isinstance(self.action_space, spaces.Box) and self.policy.squash_output:
                random_actions = self.policy.scale_action(random_actions)
            actions = th.as_tensor(random_actions, device=self.device).reshape(actions.shape)
            values, log_probs, _ = self.policy.evaluate_actions(obs, actions)
        return actions, values, log_probs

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
        episode statistics; with ``real_update`` they also fill ``rollout_buffer`` for PPO's own update.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        n_steps = 0
        rollout_buffer.reset()
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)
        callback.on_rollout_start()

        while n_steps < n_rollout_steps and self.num_timesteps < self._total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            if self._plans_now():
                self.plan()

            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)
            with th.no_grad():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                actions_t, values, log_probs = self._real_actions(obs_tensor)
                env_actions = to_env_actions(self.policy, actions_t).cpu().numpy()
            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs
            self._check_observations(new_obs, dones, infos)

            # Stored before the callback sees the step: a checkpoint then holds every real transition, and a
            # run stopped by a callback goes on from the right state when learn is called again.
            self._store_transitions(env_actions, new_obs, rewards, dones, infos)
            # PPO.collect_rollouts' names, which callbacks read: the policy's actions and the env's (clipped) ones.
            actions, clipped_actions = actions_t.cpu().numpy(), env_actions
            if self.real_update:
                self._add_to_rollout(rollout_buffer, actions, rewards, dones, infos, values, log_probs)
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1

        if self.real_update and rollout_buffer.full:
            with th.no_grad():
                values = self.policy.predict_values(obs_as_tensor(new_obs, self.device))  # type: ignore[arg-type]
            rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _check_observations(self, new_obs: np.ndarray, dones: np.ndarray, infos: list[dict]) -> None:
        """Name the real step and the environment when it returns NaN or inf, before anything stores it."""
        for idx in range(len(dones)):
            terminal = infos[idx].get(TERMINAL_OBSERVATION) if dones[idx] else None
            for name, value in (("observation", new_obs[idx]), ("terminal observation", terminal)):
                if value is not None and not np.all(np.isfinite(value)):
                    raise ValueError(
                        f"The environment returned a non-finite {name} at real step {self.num_timesteps} "
                        f"(env index {idx}): {value}. BAEPPO's dynamics model cannot learn from NaN or inf states."
                    )

    def _store_transitions(
        self, env_actions: np.ndarray, new_obs: np.ndarray, rewards: np.ndarray, dones: np.ndarray, infos: list[dict]
    ) -> None:
        """
        Add the real transitions to the dynamics dataset (the true next state, also at episode ends), in the
        env's own units under ``VecNormalize`` (see ``planning_dataset``).
        """
        assert self.transition_dataset is not None
        vec_normalize = self._observation_normalizer()
        obs, next_obs = self._last_obs, np.array(new_obs, copy=True)
        if vec_normalize is not None:
            obs, next_obs = self._last_original_obs, vec_normalize.get_original_obs().copy()
            self._last_original_obs = next_obs.copy()
        for idx, done in enumerate(dones):
            terminal = infos[idx].get(TERMINAL_OBSERVATION) if done else None
            if terminal is not None:
                # VecNormalize normalises the terminal observation in the info, as SB3's replay buffers undo it.
                next_obs[idx] = terminal if vec_normalize is None else vec_normalize.unnormalize_obs(terminal)
        reward_normalizer = self.get_vec_normalize_env()
        if reward_normalizer is not None:
            # The env's own rewards, as SB3's replay buffers store them: normalised ones follow moving statistics.
            rewards = reward_normalizer.get_original_reward()
        extrinsic = np.array([info.get(EXTRINSIC_REWARD, reward) for info, reward in zip(infos, rewards)], dtype=np.float64)
        self.transition_dataset.add(obs, env_actions, next_obs, rewards=extrinsic)  # type: ignore[arg-type]

    def _add_to_rollout(
        self,
        rollout_buffer: RolloutBuffer,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict],
        values: th.Tensor,
        log_probs: th.Tensor,
    ) -> None:
        """One real step into SB3's rollout buffer, as ``PPO.collect_rollouts`` adds it (time-limit bootstrap)."""
        rewards = np.array(rewards, dtype=np.float32, copy=True)
        for idx, done in enumerate(dones):
            terminal = infos[idx].get(TERMINAL_OBSERVATION)
            if done and terminal is not None and infos[idx].get(TIME_LIMIT_TRUNCATED, False):
                with th.no_grad():
                    terminal_value = self.policy.predict_values(self.policy.obs_to_tensor(terminal)[0])[0]  # type: ignore[arg-type]
                rewards[idx] += self.gamma * float(terminal_value)
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.reshape(-1, 1)
        rollout_buffer.add(self._last_obs, actions, rewards, self._last_episode_starts, values, log_probs)  # type: ignore[arg-type]

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        total_timesteps, callback = super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        vec_normalize = self._observation_normalizer()
        if vec_normalize is not None:
            original = vec_normalize.get_original_obs()
            self._last_original_obs = (
                vec_normalize.unnormalize_obs(self._last_obs) if original is None else original.copy()  # type: ignore[arg-type]
            )
        return total_timesteps, callback

    def train(self) -> None:
        """PPO's own update on the real rollout (extrinsic rewards, ``train/*`` logs), when ``real_update`` is set."""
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
        final_step = total_timesteps if reset_num_timesteps else self.num_timesteps + total_timesteps
        if final_step <= self.learning_starts:
            warnings.warn(
                f"learning_starts={self.learning_starts} >= the last step of this run ({final_step}): "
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
        return [*super()._excluded_save_params(), "dynamics", "reward_model", "_imagined_buffers", "_last_imagined_buffer"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer", "dynamics", "dynamics.optimizer"]
        if self.reward_model is not None:
            state_dicts += ["reward_model", "reward_model.optimizer"]
        return state_dicts, []


def _critic_and_the_rest(policy: ActorCriticPolicy) -> list[list[th.Tensor]]:
    """The critic's own parameters (value head and value network) and all the others, as two lists."""
    critic = [*policy.value_net.parameters(), *policy.mlp_extractor.value_net.parameters()]
    if not policy.share_features_extractor:
        critic += list(policy.vf_features_extractor.parameters())
    critic_ids = {id(parameter) for parameter in critic}
    return [critic, [parameter for parameter in policy.parameters() if id(parameter) not in critic_ids]]


def _is_whole(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return False  # True is an int to Python, not a count
    return isinstance(value, (int, np.integer)) or (isinstance(value, float) and value.is_integer())


def _check_arguments(**arguments: Any) -> None:
    """A ``ValueError`` naming the first of BAEPPO's own arguments that is out of range."""
    horizon = arguments["horizon"]
    if not callable(horizon) and (not _is_whole(horizon) or horizon < 1):
        raise ValueError(f"horizon must be a whole number >= 1 or a schedule, got {horizon!r}")
    for name, low in (
        ("n_imagined", 1),
        ("plan_freq", 1),
        ("planning_epochs", 1),
        ("learning_starts", 0),
        ("model_train_steps", 0),
    ):
        value = arguments[name]
        if not _is_whole(value) or value < low:
            raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    batch = arguments["planning_batch_size"]
    if batch is not None and (not _is_whole(batch) or batch < 2):
        raise ValueError(f"planning_batch_size must be a whole number >= 2 or None, got {batch!r}")
    for name in ("eig_coef", "extrinsic_coef", "imagined_obs_margin", "imagined_reward_bound", "planning_ent_coef"):
        value = arguments[name]
        if not isinstance(value, (int, float, np.number)) or not math.isfinite(float(value)):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
    if arguments["imagined_obs_margin"] < 0:
        raise ValueError(f"imagined_obs_margin must be >= 0, got {arguments['imagined_obs_margin']}")
    fraction = arguments["imagined_start_fraction"]
    if not isinstance(fraction, (int, float, np.number)) or not 0 <= float(fraction) <= 1:
        raise ValueError(f"imagined_start_fraction must be a number in [0, 1], got {fraction!r}")
    if arguments["planning_ent_coef"] < 0:
        raise ValueError(f"planning_ent_coef must be >= 0, got {arguments['planning_ent_coef']}")
    if arguments["imagined_reward_bound"] <= 0:
        raise ValueError(f"imagined_reward_bound must be > 0, got {arguments['imagined_reward_bound']}")
    _check_real_action_temperature(arguments["real_action_temperature"])
    floor = arguments["planning_min_entropy"]
    if floor is not None and (
        isinstance(floor, (bool, np.bool_)) or not isinstance(floor, (int, float, np.number)) or not 0 < float(floor) <= 1
    ):
        raise ValueError(f"planning_min_entropy must be a number in (0, 1] or None, got {floor!r}")
    for name in ("imagined_stop_gain", "imagined_support_radius"):
        value = arguments[name]
        if value is not None and (
            not isinstance(value, (int, float, np.number)) or not math.isfinite(float(value)) or value <= 0
        ):
            raise ValueError(f"{name} must be a finite number > 0 or None, got {value!r}")


def _check_real_action_temperature(temperature: Any) -> None:
    """A number in [0, 1]; checked at construction and again when ``BAEPPO.load`` sets it from its kwargs."""
    if (
        isinstance(temperature, (bool, np.bool_))
        or not isinstance(temperature, (int, float, np.number))
        or not 0 <= float(temperature) <= 1
    ):
        raise ValueError(f"real_action_temperature must be a number in [0, 1], got {temperature!r}")
