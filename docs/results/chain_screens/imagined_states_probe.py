"""
Where BAE's imagined states lie on a Unichain, and what the model's information gain is off the chain's curve.

Every observation of a Unichain lies on the curve ``(theta, sin(theta))``. Every ``--every`` real steps after the
warm-up this prints, for the last planning phase's imagined states, the share that lie off that curve (``|sin(theta)
- y| > 0.05``, about one state's change of ``sin``), their mean imagined reward against that of the states on it, and
the share at the first state (theta below half a state), the quantiles (5/25/50/75/95%) of every imagined
state's offset ``y - sin(theta)`` and of the states of those off the curve; then the dynamics model's information
gain (mean over the three actions) at every fourth state from 0 to 44, on the curve and shifted off it by ``d`` along ``y``::

    python docs/results/chain_screens/imagined_states_probe.py --env sb3_bae/Unichain100-v0 --seed 10 --steps 250 \
        --method-kwargs '{"dynamics_kwargs": {"prior_interaction": 0.0}}'

BAEPPO with the experiments' settings for ``--dynamics`` (``sb3_bae.experiments.belief_profile``), updated by
``--method-kwargs``; one torch thread.
"""

import argparse
import json
from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_bae import BAEPPO
from sb3_bae.envs.unichain import UnichainEnv
from sb3_bae.experiments.belief_profile import _learn

OFF_CURVE = 0.05
SHIFTS = (0.0, 0.02, 0.05, 0.1, 0.2)
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


class ChainProbe(BaseCallback):
    """Calls ``probe(model, chain)`` every ``every`` real steps after the warm-up."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0 and self.num_timesteps > self.model.learning_starts:
            self.probe(self.model, self.training_env.get_attr("unwrapped")[0])
        return True

    def probe(self, model: BAEPPO, chain: UnichainEnv) -> None:
        raise NotImplementedError


class ImaginedStatesProbe(ChainProbe):
    """Prints where the imagined states lie and the gain off the curve."""

    def probe(self, model: BAEPPO, chain: UnichainEnv) -> None:
        per_state = 2 * np.pi / chain.n_states
        buffer = model.imagined_buffer
        imagined = buffer.observations.reshape(-1, 2)
        rewards = buffer.rewards.reshape(-1)
        off = np.abs(np.sin(imagined[:, 0]) - imagined[:, 1]) > OFF_CURVE
        first = imagined[:, 0] / per_state < 0.5

        def mean(values: np.ndarray) -> float:
            return float(values.mean()) if values.size else float("nan")

        offset = imagined[:, 1] - np.sin(imagined[:, 0])
        where_off = np.quantile(imagined[off, 0] / per_state, QUANTILES).round(1).tolist() if off.any() else "-"
        off_after_ten = float(off.reshape(buffer.buffer_size, -1)[min(10, buffer.buffer_size - 1)].mean())
        print(
            f"step {self.num_timesteps}, real state {chain.state}: imagined states off the curve {off.mean():.2f} "
            f"(mean imagined reward {mean(rewards[off]):.2f} there, {mean(rewards[~off]):.2f} on it; after 10 imagined "
            f"steps {off_after_ten:.2f}); at state 0 {first.mean():.2f}, of which off the curve {mean(off[first]):.2f}\n"
            f"  y - sin(theta) quantiles {np.quantile(offset, QUANTILES).round(2).tolist()}; state (theta / theta per state) "
            f"quantiles of those off the curve {where_off}"
        )
        states = np.arange(0, 48, 4)
        on_curve = th.as_tensor(chain.encode(states))
        print(f"  mean gain over the actions at states {states.tolist()}, shifted by d along y:")
        for shift in SHIFTS:
            obs = on_curve.clone()
            obs[:, 1] += shift
            gains = [model.dynamics.information_gain(obs, th.full((len(states),), a)).numpy() for a in range(3)]
            print(f"  d={shift}: " + " ".join(f"{g:.2f}" for g in np.mean(gains, axis=0)))


def run_probe(make_callback: Callable[[int], ChainProbe], description: str, default_steps: int) -> None:
    """Parse the probes' shared arguments and run BAEPPO on a Unichain with the probe's callback."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--env", default="sb3_bae/Unichain100-v0")
    parser.add_argument("--dynamics", default="ensemble")
    parser.add_argument("--seed", type=int, default=10)
    parser.add_argument("--steps", type=int, default=default_steps)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--method-kwargs", default="{}", help="BAEPPO kwargs as JSON")
    args = parser.parse_args()
    th.set_num_threads(1)
    _learn(args.env, args.dynamics, args.seed, args.steps, make_callback(args.every), **json.loads(args.method_kwargs))


if __name__ == "__main__":
    run_probe(ImaginedStatesProbe, __doc__.split("\n\n")[0], default_steps=250)
