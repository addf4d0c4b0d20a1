"""
Whether two results files hold the same runs bit for bit: one Markdown row per (method, env, seed) in both.

    python docs/results/compare_runs.py A/runs.jsonl B/runs.jsonl

A run is the same when its coverage and return curves, its visit counts and its steps to the goal are equal; where
they differ, the row gives the step up to which the coverage curves agree (a curve only moves when a new cell is
reached, so the trajectories may part a little earlier) and where each file records the runs were made.
"""

import argparse
import sys

from sb3_bae.experiments.provenance import describe_platform
from sb3_bae.experiments.results import RunResult, load_results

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


def by_run(path: str) -> dict[tuple[str, str, int], RunResult]:
    """
    :param path: a runs.jsonl file
    :return: its runs by (method, env, seed), the last of each (a warning names those that occur twice)
    """
    runs: dict[tuple[str, str, int], RunResult] = {}
    for run in load_results(path):
        key = (run.method, run.env_id, run.seed)
        if key in runs:
            print(f"{path}: {key} occurs more than once; comparing its last run", file=sys.stderr)
        runs[key] = run
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n\n")[0])
    parser.add_argument("first", help="a runs.jsonl file")
    parser.add_argument("second", help="another")
    args = parser.parse_args()
    first, second = by_run(args.first), by_run(args.second)
    for path, runs, other in ((args.first, first, second), (args.second, second, first)):
        if runs.keys() - other.keys():
            print(f"{path}: {len(runs.keys() - other.keys())} run(s) with no counterpart, not compared", file=sys.stderr)
    columns = ("method", "env", "seed", "same", "same settings", "steps to goal", "final coverage")
    columns += ("coverage curves agree for", "made on")
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for key in sorted(first.keys() & second.keys()):
        a, b = first[key], second[key]
        same = all(getattr(a, name) == getattr(b, name) for name in _COMPARED)
        agree = agreeing_steps(a.coverage, b.coverage)
        where = " / ".join(describe_platform(r.platform) if r.platform else "not recorded" for r in (a, b))
        print(
            f"| {key[0]} | {key[1]} | {key[2]} | {'yes' if same else 'no'} | {'yes' if a.key == b.key else 'no'} "
            f"| {a.steps_to_goal} / {b.steps_to_goal} "
            f"| {a.final_coverage:.3f} / {b.final_coverage:.3f} | {agree} of {len(a.coverage)} / {len(b.coverage)} "
            f"| {where} |"
        )


if __name__ == "__main__":
    main()
