"""Running a target's runs: overrides checked against the methods, the runs executed on a backend (missing
datasets refused first) and each failure said in one line."""

from __future__ import annotations

import sys

from bench.execution.sweep import run_all
from bench.options import overrides as config_mod
from bench.options.checks import UsageError
from bench.records.run_shape import (
    describe_run,
    load_records,
    needs_run,
    read_record,
    run_state,
    save_record,
    time_left,
)
from bench.render import outputs
from bench.runs import continuous as cont
from bench.runs.gridworld import stacks


def execute_run(run):
    """A run's record (a module-level function, so that workers can unpickle it)."""
    return run.execute()


def check_overrides(args, runs) -> None:
    """Every override names a field of a method these runs use, with a value of the right type."""
    overrides = args.overrides
    if not overrides or not runs:
        return
    methods = {}
    for r in runs:
        spec = r.passport()
        methods.setdefault(r.method, (spec.default_config(), spec.private))
    overrides.check(methods)


def _execute(runs: list, args, label: str) -> list[dict]:
    configs = {}
    for run in runs:
        configs.setdefault((run.method, getattr(run, "overrides", getattr(run, "extra", ())),
                            getattr(run, "task", "")), run.config())
    for (method, _, task), cfg in configs.items():
        print(f"[{label}] {method}{' ' + task if task else ''}: {config_mod.describe(cfg)}", file=sys.stderr)
    tasks = [r.task for r in runs if isinstance(r, cont.ContinuousRun)]
    missing = cont.missing_data(tasks)
    if missing:
        raise UsageError(f"{label}: {len(missing)} dataset(s) cannot be read; first: {missing[0]}")
    rerun_stale = args.rerun_stale
    # continuous runs last minutes to hours: two of them already fill two workers
    serial_below = 2 if tasks else 8
    workers = max(args.jobs, 1)

    # each at its method's measured time (bench.records.run_shape.time_left); never below the longest
    def estimate(unfinished):
        left = time_left(runs, unfinished)
        return None if left is None else max(left[0] / workers, left[2])

    summary = run_all(execute_run, runs, lambda r: needs_run(r, rerun_stale), save_record, jobs=args.jobs,
                      label=label, backend=args.backend, scheduler=args.scheduler, serial_below=serial_below,
                      estimate=estimate if tasks and args.backend != "dask" else None,   # dask: its own rate
                      group=stacks)
    if summary["failed"]:
        print_failures(runs, label)
    if summary["busy"]:
        print(busy_line(label, summary["busy"], status_hint(label, args)), file=sys.stderr)
    return load_records(runs)


def busy_line(label: str, busy: int, hint: str) -> str:
    """What a target says of its runs that another process is training (``1 run is``, ``2 runs are``)."""
    runs, them = ("1 run is", "it") if busy == 1 else (f"{busy} runs are", "them")
    return (f"[{label}] {runs} being trained by another process; rerun when it has finished (`{hint}` shows "
            f"{them})")


MAX_FAILURE_LINES = 20


def print_failures(runs, label: str) -> int:
    """One stderr line per failed run of ``runs``: what it is and its recorded reason (the first
    ``MAX_FAILURE_LINES``, then how many more). Returns the number of failed runs."""
    failed = [r for r in runs if run_state(r) == "failed"]
    for run in failed[:MAX_FAILURE_LINES]:
        error = str((read_record(run.path()) or {}).get("error", "no reason recorded")).strip()
        error = error.splitlines()[0] if error else "no reason recorded"
        print(f"[{label}] failed: {describe_run(run)}: {error[:300]}", file=sys.stderr, flush=True)
    if len(failed) > MAX_FAILURE_LINES:
        print(f"[{label}] ... and {len(failed) - MAX_FAILURE_LINES} more failed runs", file=sys.stderr, flush=True)
    return len(failed)


# the options that choose a target's runs, with their defaults (left out of a suggested command)
_RUN_OPTIONS = (("--results", "results", "results"), ("--seeds", "seeds", 5), ("--layout", "layout", None),
                ("--methods", "methods", None), ("--expert-fraction", "expert_fraction", 1.0),
                ("--fractions", "fractions", None), ("--profile", "profile", outputs.COMMITTED_PROFILE),
                ("--tasks", "tasks", None), ("--config", "config", None), ("--lam", "lam", None),
                ("--alpha", "alpha", None))


def status_hint(name: str, args) -> str:
    """``python -m bench.run status NAME`` with the options that chose this target's runs (``--seeds``, ``--set``,
    ``--layout``, ...), so it counts the same runs."""
    import shlex

    parts = ["python", "-m", "bench.run", "status", name]
    for flag, attr, default in _RUN_OPTIONS:
        value = getattr(args, attr)       # a field of RunOptions, named in _RUN_OPTIONS
        if value is None or value == default:
            continue
        if isinstance(value, (list, tuple)):
            value = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        parts += [flag, str(value)]
    for item in args.set:
        parts += ["--set", item]
    return " ".join(shlex.quote(p) for p in parts)



class RunsFailed(UsageError):
    """A target whose runs did not all finish (exit code 2; the failed runs' reasons are said above it)."""


def _what(run) -> str:
    return " ".join(str(getattr(run, k)) for k in ("method", "task", "layout", "expert_fraction", "seed")
                    if hasattr(run, k))


def _files(result) -> list:
    if isinstance(result, dict):
        return [f for v in result.values() for f in _files(v)]
    if isinstance(result, (list, tuple)):
        return [f for v in result for f in _files(v)]
    return [result] if isinstance(result, str) and "." in result else []
