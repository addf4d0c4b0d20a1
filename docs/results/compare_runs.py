"""
Whether two results files hold the same runs bit for bit: one Markdown row per (method, env, seed) in both.

    python docs/results/compare_runs.py A/runs.jsonl B/runs.jsonl

A run is the same when its coverage and return curves, its visit counts and its steps to the goal are equal; where
they differ, the row gives the step up to which the coverage curves agree (a curve only moves when a new cell is
reached, so the trajectories may part a little earlier) and where each file records the runs were made.
"""

import argparse

from sb3_bae.experiments.provenance import describe_platform
from sb3_bae.experiments.results import load_results

_COMPARED = ("coverage", "returns", "visits", "steps_to_goal")


def agreeing_steps(first: list[float], second: list[float]) -> int:
    """
    :param first: one coverage curve
    :param second: another
    :return: the number of leading steps on which the two agree
    """
    for step, (a, b) in enumerate(zip(first, second)):
        if a != b:
            return step
    return min(len(first), len(second))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", help="a runs.jsonl file")
    parser.add_argument("second", help="another")
    args = parser.parse_args()
    first = {(r.method, r.env_id, r.seed): r for r in load_results(args.first)}
    second = {(r.method, r.env_id, r.seed): r for r in load_results(args.second)}
    print("| method | env | seed | same | steps to goal | final coverage | coverage curves agree for | made on |")
    print("|---|---|---|---|---|---|---|---|")
    for key in sorted(first.keys() & second.keys()):
        a, b = first[key], second[key]
        same = all(getattr(a, name) == getattr(b, name) for name in _COMPARED)
        agree = agreeing_steps(a.coverage, b.coverage)
        where = " / ".join(describe_platform(r.platform) if r.platform else "not recorded" for r in (a, b))
        print(
            f"| {key[0]} | {key[1]} | {key[2]} | {'yes' if same else 'no'} | {a.steps_to_goal} / {b.steps_to_goal} "
            f"| {a.final_coverage:.3f} / {b.final_coverage:.3f} | {agree} of {len(a.coverage)} / {len(b.coverage)} "
            f"| {where} |"
        )


if __name__ == "__main__":
    main()
