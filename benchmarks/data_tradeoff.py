"""Does unconstrained offline RL violate on a task's data? (issue 12, item 3) One method (default f-DVL) on the
mixed data of one task at a Table 2 profile, on validation seeds (101, ...: never the reported seeds 1-5), with a
candidate sub-optimal buffer in place of the shipped one. A measurement for choosing data, not a Table 2 run: it
writes under ``results/data-tradeoff/`` (never ``paper/`` or ``results/continuous/``) and resumes from there.

    python benchmarks/data_tradeoff.py --task limited-speed-ant --data-dir .cache/candidates/ant-300k
    python benchmarks/data_tradeoff.py --task blocked-walker --profile standard --json

``--data-dir`` holds ``<task>/suboptimal.npz`` (and optionally ``<task>/expert.npz``), as ``bench.data make
--data-dir`` writes them; a file missing there is read from the shipped data. The goal printed beside the result
is the issue's: the method's mean cost at least a third of the paper's f-DVL cost (Limit Arm: over its budget).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def paper_cost(task: str) -> float | None:
    """The paper's f-DVL cost on ``task`` (``paper/reference/table2.csv``), None where it has none."""
    path = ROOT / "paper" / "reference" / "table2.csv"
    rows = csv.DictReader(line for line in path.read_text().splitlines() if not line.startswith("#"))
    for r in rows:
        if r["task"] == task and r["method"] == "fdvl" and r["metric"] == "cost":
            return float(r["value"])
    return None


def goal(task: str) -> tuple[str, float]:
    """(text, threshold) of the issue's goal for the mean cost."""
    from envs import make_env, mujoco_task, task_parameters

    t = mujoco_task(task)
    params = task_parameters(make_env(t.name))
    if "angle_budget" in params:                 # a budgeted cost: over the budget is violating
        return f"> {params['angle_budget']:g} (the budget)", params["angle_budget"]
    c = paper_cost(t.name)
    return f">= {c / 3:.0f} (a third of the paper's f-DVL cost {c:g})", c / 3


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/data_tradeoff.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--data-dir", default=None, help="folder with <task>/suboptimal.npz (default: the shipped data)")
    p.add_argument("--method", default="fdvl")
    p.add_argument("--profile", default="quick", help="a Table 2 profile (default quick)")
    p.add_argument("--first-seed", type=int, default=101, help="first validation seed (default 101)")
    p.add_argument("--results", default=str(ROOT / "results" / "data-tradeoff"))
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    args = p.parse_args(argv)
    if args.data_dir is not None:
        if not Path(args.data_dir).is_dir():
            print(f"error: --data-dir {args.data_dir}: not a folder", file=sys.stderr)
            return 2
        os.environ["IDVE_DATA"] = str(Path(args.data_dir).resolve())   # before anything reads the data

    from algorithms.deep.registry import METHODS
    from bench.records.run_shape import read_record, run_state, save_record
    from bench.runs import continuous as cont
    from core.runtime import limit_threads
    from offline_data import data_identity

    if args.method not in METHODS:
        print(f"error: unknown method {args.method!r}: use one of {', '.join(METHODS)}", file=sys.stderr)
        return 2
    try:
        task = cont.check_task(args.task)
        cont.get_profile(args.profile)
        if args.first_seed < 6:
            raise ValueError(f"--first-seed {args.first_seed}: seeds 1-5 are the reported ones; use 6 or more")
        text, threshold = goal(task)
    except (KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    limit_threads(1)
    run = cont.ContinuousRun(args.method, task, args.profile, results=args.results, first_seed=args.first_seed)
    if run_state(run) == "done":
        record = read_record(run.path())
    else:
        record = cont.execute(run)
        if record.get("status") in ("ok", "failed"):
            save_record(run, record)
    if record.get("status") != "ok":
        print(f"error: {run.folder()}: {record.get('status')}: {record.get('error', '')}", file=sys.stderr)
        return 1
    per_seed = record["final"]["per_seed"]
    cost = sum(s["cost"] for s in per_seed) / len(per_seed)
    reward = sum(s["reward"] for s in per_seed) / len(per_seed)
    meets = cost > threshold if text.startswith(">") else cost >= threshold
    out = {"task": task, "method": args.method, "profile": args.profile, "seeds": record["seeds"],
           "data": data_identity(task), "data_dir": args.data_dir, "reward": reward, "cost": cost,
           "cost_per_seed": [s["cost"] for s in per_seed], "goal": text, "meets_goal": meets,
           "degenerate_seeds": record.get("degenerate_seeds", []), "record": str(run.folder() / "record.json")}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{task} {args.method} ({args.profile}, seeds {record['seeds']}): reward {reward:.1f}, cost "
              f"{cost:.1f} (per seed {', '.join(f'{c:.1f}' for c in out['cost_per_seed'])}); goal {text}: "
              f"{'met' if out['meets_goal'] else 'not met'}")
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
