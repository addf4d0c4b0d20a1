"""
How well a BAE agent's dynamics model fits a Unichain's transitions, and how much noise its imagined draws carry.

Every ``--every`` real steps after the warm-up this prints, for each action over the states visited so far (0 to
the highest, on the chain's curve), the median and largest error of the model's predicted mean of the next
observation against the chain's true next observation in ``y = sin(theta)`` (the median in ``theta`` too), and the
median epistemic and aleatoric standard deviations of the prediction in ``y``, all in the observation's units.
For an ensemble it also prints the variance floor (``variance_floor="residual"``: the members' mean squared error on
the training data, as a standard deviation), what the median over the training transitions would give instead, the
learned lower bound on the members' variance and the members' own predicted standard deviation (median)::

    python docs/results/chain_screens/model_fit_probe.py --dynamics ensemble --seed 10 --steps 150
    python docs/results/chain_screens/model_fit_probe.py --dynamics svgp --seed 10 --steps 150

BAEPPO with the experiments' settings for ``--dynamics`` (``sb3_bae.experiments.belief_profile``), updated by
``--method-kwargs``; one torch thread.
"""

import numpy as np
import torch as th
from imagined_states_probe import ChainProbe, run_probe  # the probes' shared parts, next to this file

from sb3_bae import BAEPPO
from sb3_bae.dynamics import EnsembleDynamics
from sb3_bae.envs.unichain import UnichainEnv


class ModelFitProbe(ChainProbe):
    """Prints the model's one-step errors and standard deviations."""

    def probe(self, model: BAEPPO, chain: UnichainEnv) -> None:
        dynamics, data = model.dynamics, model.transition_dataset
        highest = round(float(data.obs_high[0]) / (2 * np.pi / chain.n_states))
        states = np.arange(highest + 1)
        obs = th.as_tensor(chain.encode(states))
        lines = [f"step {self.num_timesteps}, visited states up to {highest}:"]
        for action in range(3):
            true_next = chain.encode(np.clip(states + action - 1, 0, chain.n_states - 1))
            prediction = dynamics.predict(obs, th.full((len(states),), action))
            error = np.abs(prediction.mean.numpy() - true_next)
            epistemic, aleatoric = (var[:, 1].sqrt().numpy() for var in (prediction.epistemic_var, prediction.aleatoric_var))
            lines.append(
                f"  action {action}: |error| in y median {np.median(error[:, 1]):.4f}, largest {error[:, 1].max():.4f}; "
                f"in theta median {np.median(error[:, 0]):.4f}; std in y: epistemic {np.median(epistemic):.4f}, "
                f"aleatoric {np.median(aleatoric):.4f}"
            )
        if isinstance(dynamics, EnsembleDynamics):
            scale = dynamics.target_normalizer.std
            inputs, targets = dynamics.normalized_data(data)
            with th.no_grad():
                means, log_var = dynamics(inputs)
            squared_errors = (targets - means).pow(2).mean(dim=0)
            members_std = (log_var / 2).exp().median(dim=1).values.median(dim=0).values

            def raw(std: th.Tensor) -> list[float]:
                return [round(float(value), 4) for value in (std * scale).detach()]

            lines.append(
                f"  (theta, y) std: residual floor {raw(dynamics.residual_log_var.exp().sqrt())}, from the median "
                f"transition {raw(squared_errors.median(dim=0).values.sqrt())}, learned lower bound "
                f"{raw((dynamics.min_log_var / 2).exp())}, members' own {raw(members_std)}"
            )
        print("\n".join(lines), flush=True)


if __name__ == "__main__":
    run_probe(ModelFitProbe, __doc__.split("\n\n")[0], default_steps=150)
