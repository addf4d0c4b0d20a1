"""
Merge the runs of suites that ran in separate folders into one committed report, and draw it.

The maze suites keep each long-running BAE process on its own ``runs.jsonl`` (two processes never append to one
file), so a report is made from several folders, the newest run of each (method, env, seed, settings) kept::

    python docs/results/merge_runs.py docs/results/umaze results/umaze results/umaze_dk
    python docs/results/merge_runs.py docs/results/medium_maze results/medium_maze results/medium_maze_dk

The report folder gets ``runs.jsonl`` (methods in the paper's order, then by seed), the table and plots of
``sb3_bae.experiments.aggregate`` and the TensorBoard layout with the median and quartile curves.
"""

import argparse
from pathlib import Path

from sb3_bae.experiments.aggregate import aggregate, latest_results
from sb3_bae.experiments.methods import METHODS
from sb3_bae.experiments.results import load_results, save_results
from sb3_bae.experiments.tensorboard import write_dashboards


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("report_dir", help="committed report folder (its runs.jsonl is rewritten)")
    parser.add_argument("sources", nargs="+", help="suite folders (or runs.jsonl files) to merge")
    args = parser.parse_args()
    runs = []
    for source in map(Path, args.sources):
        runs += load_results(source / "runs.jsonl" if source.is_dir() else source)
    order = list(METHODS)
    runs = sorted(latest_results(runs), key=lambda run: (order.index(run.method), run.env_id, run.seed))
    out = Path(args.report_dir)
    target = save_results(out / "runs.jsonl", runs)
    aggregate(runs, out)
    write_dashboards(out / "tensorboard", runs, runs=False)
    print(f"{target}: {len(runs)} runs from {len(args.sources)} sources")


if __name__ == "__main__":
    main()
