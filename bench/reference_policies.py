"""``python -m bench.reference_policies [--profile standard] [--tasks all]``: measure the reference returns of the
continuous tasks (``bench.runs.reference_policies``) and write them to ``results/reference-policies/``."""

from __future__ import annotations

import argparse
import json
import sys

from bench.runs import reference_policies
from bench.runs.reference_policies import REPO_RESULTS, load, measure, path_for
from core.io import atomic_write_text


def main(argv=None) -> int:
    from bench.runs.continuous import PROFILES
    from core.provenance import git_commit, versions
    from envs import MUJOCO_TASKS, continuous_task

    p = argparse.ArgumentParser(prog="python -m bench.reference_policies",
                                description=reference_policies.__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="standard", choices=list(PROFILES))
    p.add_argument("--tasks", default="all", help="comma-separated continuous tasks, or all (the MuJoCo tasks)")
    p.add_argument("--results", default=str(REPO_RESULTS))
    args = p.parse_args(argv)
    try:
        tasks = list(MUJOCO_TASKS) if args.tasks == "all" else [continuous_task(t).name for t in args.tasks.split(",")]
    except ValueError as exc:
        print(f"error: --tasks: {exc}", file=sys.stderr)
        return 2
    out = {"profile": args.profile, "tasks": load(args.profile, args.results), "git_commit": git_commit(),
           "versions": versions()}
    for i, task in enumerate(tasks, 1):
        out["tasks"][task] = measure(task, args.profile)
        z = out["tasks"][task]["zero_action"]["reward"]
        print(f"[reference-policies] {i}/{len(tasks)} {task}: zero-action return {z:.1f}, expert "
              f"{out['tasks'][task]['expert_return']:.1f}", file=sys.stderr, flush=True)
    path = path_for(args.profile, args.results)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(str(path))
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
