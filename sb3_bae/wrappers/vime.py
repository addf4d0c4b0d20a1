"""VIME: the information gain of a Bayesian neural network as a reward bonus (Houthooft et al., 2016)."""

import inspect
from collections import deque
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_bae.dynamics.bnn import BNNDynamics
from sb3_bae.dynamics.data import TransitionDataset
from sb3_bae.wrappers.base import BonusModel, IntrinsicRewardVecEnv, check_bonus_spaces, check_positive_int, check_venv

__all__ = ["DEFAULT_BNN_KWARGS", "VIMEBonus", "VIMEModel"]

# As in the original VIME: the posterior starts at the prior (std 0.5) and the likelihood noise is fixed, so
# that a deterministic transition cannot drive the noise to zero and the information gain up without bound.
DEFAULT_BNN_KWARGS: dict[str, Any] = {"prior_std": 0.5, "init_std": 0.5, "noise_std": 0.5}


# Arguments of BNNDynamics that VIMEModel sets itself
_OWN_BNN_ARGUMENTS = ("observation_space", "action_space", "learning_rate", "batch_size")


def _check_bnn_kwargs(bnn_kwargs: Any) -> None:
    if bnn_kwargs is None:
        return
    if not isinstance(bnn_kwargs, dict):
        raise ValueError(f"bnn_kwargs must be a dict of BNNDynamics arguments, got {bnn_kwargs!r}")
    accepted = [name for name in inspect.signature(BNNDynamics.__init__).parameters if name != "self"]
    for key in bnn_kwargs:
        if key in _OWN_BNN_ARGUMENTS:
            raise ValueError(
                f"bnn_kwargs[{key!r}]: pass it as an argument of the VIME wrapper or VIMEModel "
                "(or not at all), not in bnn_kwargs"
            )
        if key not in accepted:
            options = sorted(set(accepted) - set(_OWN_BNN_ARGUMENTS))
            raise ValueError(f"bnn_kwargs: unknown BNNDynamics argument {key!r}; its arguments are {options}")


class VIMEModel(BonusModel):
    """
    Variational Information Maximising Exploration, the paper's "VIME" baseline (eq. 1, section 2.1).

    A ``BNNDynamics`` (Bayes-by-backprop, factorised Gaussian posterior) is fitted online on the wrapper's
    transitions. The bonus of a real transition is its information gain ``KL(q_new || q_old)``: the
    divergence between the BNN posterior after an update on that transition and the posterior before
    (``BNNDynamics.transition_information_gain``; the model itself is left unchanged). As in the original,
    the KL is divided by the median of the most recent ``kl_window`` values, so the bonus is relative and
    its scale does not depend on the model: ``r = r^e + eta * KL / median(recent KL)``. The raw KL is kept
    in ``info["information_gain"]`` and in ``last_information_gain``.

    Unlike a prediction error, the information gain fades on transitions whose outcome is pure noise once
    the posterior has learnt the noise (section 2.2). See ``sb3_bae.wrappers.base`` for the wrapper order
    and ``BonusModel`` for the training schedule. ``VIMEBonus`` (a ``VecEnv`` wrapper) and ``VIMEBonusWrapper``
    (a gymnasium wrapper) hold one.

    The BNN trains on every stored transition (``fit`` with ``gradient_steps`` minibatch steps of
    ``batch_size``); once more than ``buffer_size`` transitions have been seen, on the most recent
    ``buffer_size`` only.

    :param observation_space: a flat ``Box``
    :param action_space: ``Discrete`` or flat ``Box``
    :param n_envs: transitions per call to ``observe`` (the number of environments of the wrapper)
    :param eta: bonus coefficient
    :param kl_window: number of recent KL values whose median normalises the bonus
    :param n_updates: update steps on a transition when computing its information gain
    :param bnn_kwargs: keyword arguments of ``BNNDynamics`` (``hidden_sizes``, ``prior_std``, ...), over
        ``DEFAULT_BNN_KWARGS``
    :param learning_rate: Adam learning rate of the BNN
    :param buffer_size: replay capacity in transitions
    :param batch_size: minibatch size of a BNN update
    :param train_freq: update the BNN every ``train_freq`` calls to ``observe``
    :param gradient_steps: minibatch updates per training round
    :param learning_starts: transitions collected before the first update (the bonus is zero until then)
    :param seed: seed of the BNN's initialisation and of the weight draws of the information gain
    :param device: torch device of the BNN
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int = 1,
        eta: float = 1.0,
        kl_window: int = 128,
        n_updates: int = 1,
        bnn_kwargs: dict[str, Any] | None = None,
        learning_rate: float = 1e-2,
        buffer_size: int = 100_000,
        batch_size: int = 64,
        train_freq: int = 1,
        gradient_steps: int = 1,
        learning_starts: int = 64,
        seed: int | None = None,
        device: th.device | str = "cpu",
    ) -> None:
        check_positive_int("kl_window", kl_window)
        check_positive_int("n_updates", n_updates)
        _check_bnn_kwargs(bnn_kwargs)
        super().__init__(
            observation_space,
            action_space,
            n_envs=n_envs,
            eta=eta,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            learning_starts=learning_starts,
            seed=seed,
            device=device,
        )
        self.kl_window = int(kl_window)
        self.n_updates = int(n_updates)
        self.bnn_kwargs = {**DEFAULT_BNN_KWARGS, **(bnn_kwargs or {})}
        self._build_networks(seed)
        self.dataset = self._new_dataset()
        self.recent_kl: deque[float] = deque(maxlen=kl_window)
        self.last_information_gain = np.zeros(self.n_envs, dtype=np.float32)

    def _build_networks(self, seed: int | None) -> None:
        with th.random.fork_rng(devices=[]):
            if seed is not None:
                th.manual_seed(seed)
            self.dynamics = BNNDynamics(
                self.observation_space,
                self.action_space,
                learning_rate=self.learning_rate,
                batch_size=self.batch_size,
                **self.bnn_kwargs,
            ).to(self.device)
        # The weight draws of the information gain: from the seed, or from torch's global generator (as the
        # networks are) so that a seeded program repeats them and different seeds differ.
        self.generator = th.Generator(device=self.device)
        self.generator.manual_seed(seed if seed is not None else int(th.randint(2**62, ())))

    def _new_dataset(self) -> TransitionDataset:
        return self.dynamics.make_dataset(capacity=min(self.buffer_size, 1024))

    def _store(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> None:
        self.dataset.add(obs, actions, next_obs)

    def _training_dataset(self) -> TransitionDataset:
        """All transitions while they fit in ``buffer_size``; then the replay buffer's (the most recent)."""
        if not self.replay_buffer.full:
            return self.dataset
        buffer = self.replay_buffer
        dataset = self._new_dataset()
        dataset.add(
            buffer.observations.reshape(-1, self.obs_dim),
            buffer.actions.reshape(buffer.buffer_size * self.n_envs, -1),
            buffer.next_observations.reshape(-1, self.obs_dim),
        )
        self.dataset = dataset
        return dataset

    def _intrinsic_reward(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        gain = self.dynamics.transition_information_gain(
            th.as_tensor(obs),
            th.as_tensor(actions),
            th.as_tensor(next_obs),
            n_updates=self.n_updates,
            generator=self.generator,
        )
        gain = gain.double().cpu().numpy()
        self.last_information_gain = gain.astype(np.float32)
        self.recent_kl.extend(gain.tolist())
        # Relative bonus (Houthooft et al., 2016, section 2.5): the KL over the median of recent KLs.
        median = max(float(np.median(self.recent_kl)), 1e-12)
        return gain / median

    def observe(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        infos: list[dict[str, Any]] | None = None,
    ) -> np.ndarray:
        self.last_information_gain = np.zeros(self.n_envs, dtype=np.float32)
        bonus = super().observe(obs, actions, next_obs, rewards, dones, infos)
        if infos is not None:
            for i, info in enumerate(infos):
                info["information_gain"] = float(self.last_information_gain[i])
        return bonus

    observe.__doc__ = BonusModel.observe.__doc__

    def _train(self, gradient_steps: int) -> float:
        return self.dynamics.fit(self._training_dataset(), gradient_steps)

    def _state_modules(self) -> dict[str, Any]:
        assert self.dynamics.optimizer is not None
        return {"dynamics": self.dynamics, "optimizer": self.dynamics.optimizer}

    def _extra_state(self) -> dict[str, Any]:
        return {"recent_kl": th.tensor(list(self.recent_kl), dtype=th.float64)}

    def _set_extra_state(self, state: dict[str, Any]) -> None:
        self.recent_kl = deque(state["recent_kl"].tolist(), maxlen=self.kl_window)


class VIMEBonus(IntrinsicRewardVecEnv):
    """
    The VIME bonus as a ``VecEnv`` wrapper: ``r = r^e + eta * KL / median(recent KL)`` with one ``VIMEModel``
    for all the environments (see it for the bonus, ``IntrinsicRewardVecEnv`` for the wrapper). The model's
    attributes (``dynamics``, ``recent_kl``, ``model_loss``, ...) are the wrapper's.

    :param venv: the vectorised environment to wrap (put ``Monitor`` inside it)
    :param eta: bonus coefficient
    :param kl_window: number of recent KL values whose median normalises the bonus
    :param n_updates: update steps on a transition when computing its information gain
    :param bnn_kwargs: keyword arguments of ``BNNDynamics`` (``hidden_sizes``, ``prior_std``, ...), over
        ``DEFAULT_BNN_KWARGS``
    :param learning_rate: Adam learning rate of the BNN
    :param buffer_size: replay capacity in transitions
    :param batch_size: minibatch size of a BNN update
    :param train_freq: update the BNN every ``train_freq`` calls to ``step``
    :param gradient_steps: minibatch updates per training round
    :param learning_starts: transitions collected before the first update (the bonus is zero until then)
    :param seed: seed of the BNN's initialisation and of the weight draws of the information gain
    :param device: torch device of the BNN
    """

    bonus_model: VIMEModel

    def __init__(
        self,
        venv: VecEnv,
        eta: float = 1.0,
        kl_window: int = 128,
        n_updates: int = 1,
        bnn_kwargs: dict[str, Any] | None = None,
        learning_rate: float = 1e-2,
        buffer_size: int = 100_000,
        batch_size: int = 64,
        train_freq: int = 1,
        gradient_steps: int = 1,
        learning_starts: int = 64,
        seed: int | None = None,
        device: th.device | str = "cpu",
    ) -> None:
        check_venv(type(self).__name__, venv)
        check_bonus_spaces(type(self).__name__, venv.observation_space, venv.action_space)
        model = VIMEModel(
            venv.observation_space,
            venv.action_space,
            n_envs=venv.num_envs,
            eta=eta,
            kl_window=kl_window,
            n_updates=n_updates,
            bnn_kwargs=bnn_kwargs,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            batch_size=batch_size,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            learning_starts=learning_starts,
            seed=seed,
            device=device,
        )
        super().__init__(venv, model)
