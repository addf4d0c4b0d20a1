"""
What each planning update of one BAE run reads: the imagined rewards and advantages, and the gradients of PPO's
two losses on them.

    OMP_NUM_THREADS=1 python docs/results/chain_screens/planning_stats.py --env sb3_bae/MountainCarSparse-v0 \\
        --dynamics ensemble --seed 0 --steps 170

After each plan, on that plan's imagined batch (the policy as the update left it), printed for about a dozen
plans: the mean and standard deviation of the imagined rewards (the information gain); the standard deviation
and mean absolute value of the advantages as PPO computed them (``normalize_advantage=False`` uses them as they
are); on one minibatch, the norm of the gradient of the clipped policy loss (normalised advantages) and of
``vf_coef`` times the value loss over all the policy's parameters, which the update clips together to
``max_grad_norm``; and the mean imagined return and value. Also the helpers the other scripts here share:
``add_run_arguments`` and ``trained_model``.
"""

import argparse
import json

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae.bae import BAEPPO
from sb3_bae.bae.policies import log_prob_and_values
from sb3_bae.experiments.methods_bae import make_bae


def add_run_arguments(parser: argparse.ArgumentParser, seed: int = 0, steps: int = 100) -> None:
    """The arguments of one run: ``--env``, ``--dynamics``, ``--seed``, ``--steps``, ``--method-kwargs``."""
    parser.add_argument("--env", default="sb3_bae/Unichain100-v0")
    parser.add_argument("--dynamics", default="ensemble")
    parser.add_argument("--seed", type=int, default=seed)
    parser.add_argument("--steps", type=int, default=steps, help="real steps")
    parser.add_argument("--method-kwargs", type=json.loads, default={}, help="BAEPPO kwargs as JSON")


def trained_model(args: argparse.Namespace, callback: BaseCallback | None = None) -> BAEPPO:
    """The suite's BAE agent for ``args`` after ``args.steps`` real steps."""
    th.set_num_threads(1)
    env = make_vec_env(args.env, n_envs=1, seed=args.seed)
    model = make_bae(env, args.env, args.dynamics, args.seed, tensorboard_log=None, **args.method_kwargs)
    return model.learn(args.steps, callback=callback)


def _norm(gradients: tuple[th.Tensor | None, ...]) -> float:
    return float(th.sqrt(sum((g**2).sum() for g in gradients if g is not None)))


class PlanStats(BaseCallback):
    """After each real step that followed a plan, the statistics of that plan's imagined batch (module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[float, ...]] = []
        self._seen_updates = 0
        # Its own random numbers, so that the run is the one the suite makes with the same seed.
        self._generator = th.Generator().manual_seed(0)

    def _on_step(self) -> bool:
        model = self.model
        if model.n_planning_updates == self._seen_updates:
            return True
        self._seen_updates = model.n_planning_updates
        batch = model.imagined_buffer
        n = batch.buffer_size * batch.n_envs
        obs = th.as_tensor(batch.observations.reshape(n, -1))
        actions = th.as_tensor(batch.actions.reshape(n, -1))
        if isinstance(model.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        advantages, returns, old_log_prob = (
            th.as_tensor(array.reshape(n)) for array in (batch.advantages, batch.returns, batch.log_probs)
        )
        index = th.randperm(n, generator=self._generator)[: min(model.planning_batch_size or max(2, n // 4), n)]
        log_prob, values = log_prob_and_values(model.policy, obs[index], actions[index])
        advantage = (advantages[index] - advantages[index].mean()) / (advantages[index].std() + 1e-8)
        ratio = th.exp(log_prob - old_log_prob[index])
        clip = model.clip_range(1.0)
        policy_loss = -th.min(advantage * ratio, advantage * th.clamp(ratio, 1 - clip, 1 + clip)).mean()
        value_loss = model.vf_coef * th.nn.functional.mse_loss(returns[index], values)
        parameters = [p for p in model.policy.parameters() if p.requires_grad]
        policy_grad = th.autograd.grad(policy_loss, parameters, retain_graph=True, allow_unused=True)
        value_grad = th.autograd.grad(value_loss, parameters, allow_unused=True)
        self.rows.append(
            (
                self.num_timesteps,
                batch.rewards.mean(),
                batch.rewards.std(),
                batch.advantages.std(),
                np.abs(batch.advantages).mean(),
                _norm(policy_grad),
                _norm(value_grad),
                float(returns.mean()),
                batch.values.mean(),
            )
        )
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(parser, steps=110)
    args = parser.parse_args()
    stats = PlanStats()
    model = trained_model(args, stats)
    print(f"{args.env}, BAE {args.dynamics} seed {args.seed}; max_grad_norm {model.max_grad_norm}")
    for step, r_mean, r_sd, a_sd, a_abs, g_policy, g_value, ret, value in stats.rows[:: max(1, len(stats.rows) // 12)]:
        print(
            f"step {step}: reward mean {r_mean:.3f} sd {r_sd:.3f} | advantage sd {a_sd:.3f}, mean |advantage| "
            f"{a_abs:.3f} | |grad policy loss| {g_policy:.3f}, |grad vf_coef * value loss| {g_value:.1f} | "
            f"mean return {ret:.1f}, mean value {value:.1f}"
        )


if __name__ == "__main__":
    main()
