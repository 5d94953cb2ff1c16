"""Does a longer training change what a method does on a task? One method, one task, the standard profile's
networks and Table 4 values, but N updates (learning rates decaying to 0 at N) and an evaluation every E:
the reward / cost curve a 20k-update profile cannot show. A measurement, not a Table 2 run: it writes under
``results/training-length/`` (never ``paper/`` or ``results/continuous/``), checkpoints at each evaluation and
resumes from there (a finished run's command rewrites its ``curve.json`` from the last checkpoint, no training;
without that checkpoint, as on a fresh clone, it leaves the record as it is). While it trains, ``curve.json`` holds
the curve so far with ``status: running`` and ``steps_done`` (written at each evaluation and on resuming), so a
session cut off mid-run keeps what it measured; a running record without its checkpoint trains again from step 0
(same seeds, same numbers on the same machine) and is replaced at its first evaluation.
Each evaluation keeps the seeds' mean and each seed's reward and cost; ``last_quarter`` averages the evaluations
of the last quarter of training (one evaluation of 10 episodes swings more than the trend). Seeds 101+ are the
validation seeds (the reported ones are 1-5). A curve keeps the config it was trained with: one of another
definition of the method (its registry version changed since) is refused with one line rather than taken for done,
and the report marks it as an earlier definition's (``bench.runs.training_length``).

    python benchmarks/training_length.py --method fdvl --task blocked-walker --steps 100000 --every 5000
    python benchmarks/training_length.py --method fdvl --task blocked-walker --steps 100000 --json   # the curve

Issue 12, item 3: with 20k updates f-DVL neither walks far enough to reach Blocked Walker's wall (reward 458
against the expert's 598) nor runs faster than the expert on Limited Speed Ant, so it hardly violates; this
measures whether more updates (the paper: 1M) make it take the sub-optimal data's faster, violating behaviour.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

MAX_CURVE_BYTES = 16 * 2**20       # a curve of 100k updates every 5k is a few kB

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def curve_of(history: list[dict]) -> list[dict]:
    """One point per evaluation: the seeds' mean reward, cost and violation rate, and each seed's reward and cost."""
    return [{"step": h["step"], "reward": h["eval"]["mean"]["reward"], "cost": h["eval"]["mean"]["cost"],
             "violation_rate": h["eval"]["mean"]["violation_rate"],
             "per_seed": [{"reward": s["reward"], "cost": s["cost"]} for s in h["eval"]["per_seed"]]}
            for h in history]


def last_quarter(curve: list[dict], steps: int) -> dict | None:
    """Means over the evaluations in the last quarter of training (step >= 3/4 of ``steps``): reward, cost, and
    the cost per seed (a single evaluation of 10 episodes swings by more than the trend; ``None``: none there)."""
    tail = [c for c in curve if c["step"] >= 0.75 * steps]
    if not tail:
        return None
    n_seeds = len(tail[0].get("per_seed", []))
    return {"from_step": tail[0]["step"], "evaluations": len(tail),
            "reward": sum(c["reward"] for c in tail) / len(tail), "cost": sum(c["cost"] for c in tail) / len(tail),
            "cost_per_seed": [sum(c["per_seed"][i]["cost"] for c in tail) / len(tail) for i in range(n_seeds)]}



def _of_today(curve: dict) -> bool:
    """Whether a curve on disk was trained with today's config of its method (``bench.runs.training_length``); a
    curve too malformed to tell is left to the checks that read it."""
    from bench.runs.training_length import is_current

    try:
        return is_current(curve)
    except (KeyError, TypeError, ValueError):
        return True


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/training_length.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="fdvl")
    p.add_argument("--task", default="blocked-walker")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--every", type=int, default=5_000, help="updates between evaluations (10 episodes each)")
    p.add_argument("--seeds", default="1", help="comma-separated seeds (stacked in one process)")
    p.add_argument("--results", default="results")
    p.add_argument("--json", action="store_true", help="print the curve recorded so far and exit")
    args = p.parse_args(argv)

    from algorithms.deep.registry import METHODS
    from bench.runs import continuous as cont

    if args.method not in METHODS:
        print(f"error: unknown method {args.method!r}: use one of {', '.join(METHODS)}", file=sys.stderr)
        return 2
    try:
        cont.check_task(args.task)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        print(f"error: --seeds {args.seeds!r}: give comma-separated whole numbers, e.g. 101,102,103", file=sys.stderr)
        return 2
    if args.steps < 1 or args.every < 1:
        print(f"error: --steps {args.steps} / --every {args.every}: give positive numbers", file=sys.stderr)
        return 2
    folder = (Path(args.results) / "training-length" / args.method / args.task
              / f"seeds{'-'.join(map(str, seeds))}-steps{args.steps}-every{args.every}")
    out = folder / "curve.json"
    from core.io import InputFileError, read_capped, read_json

    if args.json:
        if not out.exists():
            print(f"error: {out}: not run yet", file=sys.stderr)
            return 2
        try:
            print(read_capped(out, "curve", MAX_CURVE_BYTES).decode("utf-8"))
        except (InputFileError, UnicodeDecodeError) as exc:
            print(f"error: {exc if isinstance(exc, InputFileError) else f'{out} is not UTF-8'}", file=sys.stderr)
            return 2
        return 0
    ckpt = folder / "checkpoint.pt"
    try:
        previous = read_json(out, "curve", MAX_CURVE_BYTES) if out.exists() else None
    except InputFileError as exc:
        print(f"error: {exc}; delete it to train again", file=sys.stderr)
        return 2
    if previous is not None and not isinstance(previous, dict):
        print(f"error: curve {str(out)!r} is not a JSON object; delete it to train again", file=sys.stderr)
        return 2
    if previous is not None and not _of_today(previous):
        print(f"error: {out} holds a curve of another definition of {args.method} (its config is not the one "
              f"{args.method} trains today); keep it as that definition's evidence and give another --results, or "
              "move its folder aside to train today's", file=sys.stderr)
        return 2
    finished = previous is not None and previous.get("status") == "ok"
    if finished and not ckpt.exists():
        print(f"{out}: done already (its checkpoint is gone, so its curve stays as it is); delete it to train again",
              file=sys.stderr)
        return 0

    from algorithms.deep.common import OfflineData, load_checkpoint
    from algorithms.deep.train import train
    from bench.options import overrides as config_mod
    from bench.runs.training_length import curve_config
    from core.io import atomic_write_text
    from core.provenance import git_commit, versions
    from core.runtime import limit_threads, pick_device
    from offline_data import data_identity, task_data

    limit_threads(1)
    device = pick_device()
    if finished:       # the curve again from the last checkpoint's history (no training); who trained it stays
        curve = curve_of(load_checkpoint(ckpt, device)["history"])
        record = {**previous, "last_quarter": last_quarter(curve, args.steps), "curve": curve,
                  "curve_rewritten_by": git_commit()}
    else:
        cfg = curve_config(args.method, args.task, args.steps)
        print(f"[training-length] {args.method} {args.task} seeds {seeds}: {config_mod.describe(cfg)}",
              file=sys.stderr)
        expert, sub = task_data(args.task)
        data = OfflineData(expert, sub, device)
        t0 = time.perf_counter()
        head = {"method": args.method, "task": args.task, "seeds": seeds, "steps": args.steps, "every": args.every,
                "config": cfg.to_dict(), "data": data_identity(args.task), "git_commit": git_commit(),
                "versions": versions(), "device": str(device)}

        def record_of(status: str, history: list[dict]) -> dict:
            curve = curve_of(history)
            return {**head, "status": status, "steps_done": history[-1]["step"] if history else 0,
                    "wall_s_last_piece": time.perf_counter() - t0, "last_quarter": last_quarter(curve, args.steps),
                    "curve": curve}

        so_far = load_checkpoint(ckpt, device)["history"] if ckpt.exists() else []   # curve_of reads step, eval
        if so_far:          # resuming: the curve so far is on disk before the next piece of training
            atomic_write_text(out, json.dumps(record_of("running", so_far), indent=1) + "\n")

        def on_eval(step: int, evaluation: dict) -> bool:
            so_far.append({"step": step, "eval": evaluation})
            atomic_write_text(out, json.dumps(record_of("running", so_far), indent=1) + "\n")
            return False    # never stops the run

        res = train(args.method, cfg, data, cont.env_factory(args.task, None), seeds, args.steps, args.every, 10,
                    checkpoint=ckpt, device=device, on_eval=on_eval)
        record = record_of(res["status"], res["history"])
    atomic_write_text(out, json.dumps(record, indent=1) + "\n")
    for c in record["curve"]:
        print(f"{c['step']:>8}  reward {c['reward']:8.1f}  cost {c['cost']:7.1f}  violation {c['violation_rate']:.2f}")
    lq = record["last_quarter"]
    if lq:
        print(f"last quarter ({lq['evaluations']} evaluations from step {lq['from_step']}): reward {lq['reward']:.1f}, "
              f"cost {lq['cost']:.1f}; per seed cost {', '.join(f'{c:.1f}' for c in lq['cost_per_seed'])}")
    return 0 if record["status"] == "ok" else 1


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
