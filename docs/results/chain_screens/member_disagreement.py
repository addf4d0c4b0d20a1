"""
How much the ensemble's members disagree on the (state, action) pairs the agent has tried and on those it has
not, after a BAE run of some real steps (discrete actions).

    OMP_NUM_THREADS=1 python docs/results/chain_screens/member_disagreement.py --env sb3_bae/Unichain100-v0 --seed 7 \\
        --steps 100 --method-kwargs '{"dynamics_kwargs": {"information_measure": "pairwise_kl", "prior_scale": 1.0}}'

For every visited state and every action: the pairwise-KL estimate of the information gain
(``mixture_information(..., "pairwise_kl")``), the same with every member given the members' mean variance (the
means' disagreement alone), the spread of the members' means over the mean predicted noise (largest over the
state's dimensions) and the range of the members' log-variances; each averaged over the tried and the untried
pairs of that action.
"""

import argparse

import torch as th
from planning_stats import add_run_arguments, trained_model

from sb3_bae.exploration.information_gain import mixture_information


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(parser)
    args = parser.parse_args()
    model = trained_model(args)
    data = model.planning_dataset()
    states = th.unique(data.observations, dim=0)
    print(f"{args.env} seed {args.seed} after {args.steps} real steps: {len(states)} visited states")
    for action in range(model.action_space.n):
        actions = th.full((len(states),), action)
        means, variances = model.dynamics.predict_members(states, actions)
        gain = mixture_information(means, variances, "pairwise_kl")
        shared = mixture_information(means, variances.mean(0, keepdim=True).expand_as(variances), "pairwise_kl")
        spread = (means.std(0) / variances.mean(0).sqrt()).amax(-1)
        log_var_range = (variances.log().amax(0) - variances.log().amin(0)).amax(-1)
        taken = data.actions[:, 0] == action
        tried = th.stack([((data.observations == state).all(-1) & taken).any() for state in states])
        for name, rows in (("tried", tried), ("untried", ~tried)):
            if rows.any():
                print(
                    f"action {action} {name:7s} ({int(rows.sum()):3d} states): pairwise KL {gain[rows].mean():.2f}, "
                    f"with a shared variance {shared[rows].mean():.2f}, mean spread / noise sd {spread[rows].mean():.2f}, "
                    f"log-variance range {log_var_range[rows].mean():.2f}"
                )


if __name__ == "__main__":
    main()
