"""
One Markdown row per (results file, env, method): a table of screens that ran one setting each, side by side.

    python docs/results/screen_table.py docs/results/chain_screens/*.jsonl

Each file is one suite run with one ``--method-kwargs`` setting (shown in the table); the row gives the seeds, the
solved seeds, the median steps to the goal over the solved seeds, the mean final coverage and the failed seeds.
"""

import argparse
import json
import statistics

from sb3_bae.experiments.aggregate import file_groups
from sb3_bae.experiments.methods import method_label


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="runs.jsonl files, one setting each")
    args = parser.parse_args()
    print("| file | env | method | setting | seeds | solved | median steps to goal | mean final coverage | failed seeds |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path, env_id, method, runs in file_groups(args.files):
        settings = sorted({json.dumps(run.method_kwargs, sort_keys=True) for run in runs})
        steps = [run.steps_to_goal for run in runs if run.solved]
        median = f"{statistics.median(steps):g}" if steps else "-"
        coverage = statistics.mean(run.final_coverage for run in runs)
        failed = ", ".join(str(run.seed) for run in runs if not run.solved) or "-"
        solved = sum(run.solved for run in runs)
        print(
            f"| {path.stem} | {env_id} | {method_label(method)} | `{' / '.join(settings)}` | {len(runs)} "
            f"| {solved}/{len(runs)} | {median} | {coverage:.3f} | {failed} |"
        )


if __name__ == "__main__":
    main()
