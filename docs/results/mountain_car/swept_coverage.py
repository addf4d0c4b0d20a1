"""
Mountain Car's coverage if every position bin the car passes through counted, not only the bins it is observed in.

    python docs/results/mountain_car/swept_coverage.py docs/results/mountain_car/runs.jsonl

The suite's coverage counts the 50 position bins in which the car is observed at a step; at up to 0.07 per step
the car crosses 0.036-wide bins between two observations. Its position is continuous in time, so within one
episode it passes through every bin between the lowest and the highest one it was observed in. A run of this
suite is one episode (it ends at the goal or at T), so that range is the coverage a swept count would give, read
from the runs' committed visit counts without rerunning them. Runs without visit counts (the older Random runs)
are left out and counted in the table.
"""

import argparse
import statistics

from sb3_bae.experiments.aggregate import file_groups
from sb3_bae.experiments.methods import method_label


def swept_coverage(visits: list[int]) -> float:
    """The share of bins from the lowest visited one to the highest, both included."""
    visited = [index for index, count in enumerate(visits) if count > 0]
    return (visited[-1] - visited[0] + 1) / len(visits)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="runs.jsonl files of Mountain Car suites")
    args = parser.parse_args()
    print("| file | method | setting | runs | observed bins (the suite's coverage) | swept bins | runs >= 0.93 swept |")
    print("|---|---|---|---|---|---|---|")
    for path, _, method, all_runs in file_groups(args.files):
        runs = [run for run in all_runs if run.visits and any(run.visits)]
        if not runs:
            continue
        setting = " / ".join(sorted({str(run.method_kwargs) for run in runs}))
        swept = [swept_coverage(run.visits) for run in runs]
        observed = statistics.mean(run.final_coverage for run in runs)
        print(
            f"| {path.stem} | {method_label(method)} | `{setting}` | {len(runs)} | {observed:.3f} "
            f"| {statistics.mean(swept):.3f} | {sum(value >= 0.93 for value in swept)} |"
        )


if __name__ == "__main__":
    main()
