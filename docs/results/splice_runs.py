"""
Replace one method's runs in a committed results file with runs made under an explicit setting that has since
become that method's default, and redraw the report.

Used for BAE DK's ``input_skip`` (docs/results/deep_kernel_input_skip.md): its 20-seed screens ran with
``--method-kwargs '{"bae_deep_kernel": {"dynamics_kwargs": {"input_skip": true}}}'``; with ``input_skip=True`` the
model default, a run without method kwargs computes the same thing (checked bit for bit on a Mountain Car seed),
so the screens' lines are written with empty method kwargs, which is how a rerun of the suite would key them.

    python docs/results/splice_runs.py results/mc_dk_skip/runs.jsonl docs/results/mountain_car \
        --method bae_deep_kernel --setting '{"dynamics_kwargs": {"input_skip": true}}'

With ``--old-setting`` and ``--old-to`` the runs it replaces are kept, keyed with the setting that now reproduces
them (the former default made explicit), e.g. BAE DeepEns's runs with the divergence when the pairwise-KL estimate
became its default::

    python docs/results/splice_runs.py results/tv_ens_kl/runs.jsonl docs/results/unichain_tv --method bae_ensemble \
        --setting '{"dynamics_kwargs": {"information_measure": "pairwise_kl"}}' \
        --old-setting '{"dynamics_kwargs": {"information_measure": "jensen_renyi"}}' \
        --old-to docs/results/unichain_tv/variants/ens_jensen_renyi.jsonl
"""

import argparse
import dataclasses
import json
from pathlib import Path

from sb3_bae.experiments.aggregate import aggregate, latest_results
from sb3_bae.experiments.results import load_results, save_results
from sb3_bae.experiments.tensorboard import write_dashboards


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("source", help="runs.jsonl holding the runs made with the explicit setting")
    parser.add_argument("report_dir", help="committed report folder (its runs.jsonl is rewritten, its report redrawn)")
    parser.add_argument("--method", required=True, help="the method whose runs are replaced")
    parser.add_argument("--setting", required=True, help="the method kwargs (JSON) that are now the default")
    parser.add_argument("--old-setting", help="method kwargs (JSON) that reproduce the replaced runs")
    parser.add_argument("--old-to", help="runs.jsonl to write the replaced runs to, keyed with --old-setting")
    args = parser.parse_args()
    if (args.old_setting is None) != (args.old_to is None):
        raise SystemExit("--old-setting and --old-to go together")
    setting = json.loads(args.setting)
    replacements = [run for run in load_results(args.source) if run.method == args.method]
    for run in replacements:
        if run.method_kwargs != setting:
            raise SystemExit(f"{args.source}: seed {run.seed} ran with {run.method_kwargs}, not {setting}")
    replacements = [dataclasses.replace(run, method_kwargs={}) for run in replacements]
    target = Path(args.report_dir) / "runs.jsonl"
    by_seed = {(run.env_id, run.seed): run for run in replacements}
    # In place, so that the table keeps its order of methods
    previous = load_results(target)
    if args.old_to is not None:
        old_setting = json.loads(args.old_setting)
        old_to = Path(args.old_to)
        if old_to.exists():
            raise SystemExit(f"{old_to} exists: a second splice would key the runs it replaced now as {old_setting}")
        replaced = [run for run in previous if run.method == args.method and (run.env_id, run.seed) in by_seed]
        if any(run.method_kwargs for run in replaced):
            raise SystemExit(f"{target}: only runs of the former default (no method kwargs) can be kept as {old_setting}")
        replaced = [dataclasses.replace(run, method_kwargs=old_setting) for run in replaced]
        save_results(old_to, replaced)
        print(f"{old_to}: the {len(replaced)} replaced runs, keyed with {old_setting}")
    runs = [by_seed.pop((run.env_id, run.seed), run) if run.method == args.method else run for run in previous]
    runs = latest_results(runs + list(by_seed.values()))
    envs = {run.env_id for run in replacements}
    save_results(target, runs)
    aggregate(runs, args.report_dir)
    write_dashboards(Path(args.report_dir) / "tensorboard", runs, runs=False)
    print(f"{target}: {len(replacements)} runs of {args.method} replaced ({', '.join(sorted(envs))})")


if __name__ == "__main__":
    main()
