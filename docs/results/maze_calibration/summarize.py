"""
Print the calibration tables (markdown) from the suites' ``runs.jsonl``.

Run from the repository root: ``python docs/results/maze_calibration/summarize.py results/maze_umaze_s1 ...``;
each run's ``maze_size_scaling`` is read from its ``env_kwargs`` (1 when absent). Coverage is the last point of
the run's curve, as in the suite's ``results.md``.
"""

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["summarize"]

METHOD_NAMES = {"random": "Random", "ppo_entropy": "pi-Entropy", "ppo_l2": "l2 Error"}


def summarize(folders: list[Path]) -> str:
    """
    :param folders: suite folders holding ``runs.jsonl``
    :return: one markdown table per env id: size, method, seeds, solved, steps to goal, final coverage, s / run
    """
    rows: dict[str, list[str]] = defaultdict(list)
    for folder in folders:
        runs = [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines() if line.strip()]
        by_key = defaultdict(list)
        for run in runs:
            scaling = (run.get("env_kwargs") or {}).get("maze_size_scaling", 1)
            by_key[(run["env_id"], scaling, run["method"])].append(run)
        for (env_id, scaling, method), group in by_key.items():
            steps = np.array([run["steps_to_goal"] for run in group if run["solved"]], dtype=float)
            coverage = np.array([run["coverage"][-1] if run["coverage"] else run["final_coverage"] for run in group])
            seconds = np.mean([run["wall_seconds"] for run in group])
            median = f"{np.median(steps):.0f}" if steps.size else "-"
            mean = f"{steps.mean():.0f} +- {1.645 * steps.std(ddof=1) / np.sqrt(steps.size):.0f}" if steps.size > 1 else median
            rows[env_id].append(
                f"| {scaling} | {METHOD_NAMES.get(method, method)} | {len(group)} | {len(steps)}/{len(group)} | {median} "
                f"| {mean} | {coverage.mean():.3f} +- {1.645 * coverage.std(ddof=1) / np.sqrt(coverage.size):.3f} "
                f"| {seconds:.1f} |"
            )
    header = (
        "| maze_size_scaling | method | seeds | solved | median steps to goal | mean steps to goal (+- 90% MC s.e.) "
        "| final coverage (mean +- 90% MC s.e.) | s / run |\n|---|---|---|---|---|---|---|---|"
    )
    return "\n\n".join(f"**{env_id}**\n\n{header}\n" + "\n".join(lines) for env_id, lines in rows.items())


if __name__ == "__main__":
    print(summarize([Path(arg) for arg in sys.argv[1:]]))
