"""The MuJoCo targets: Table 2, Figures 6 and 7 (continuous runs) and Table 5 (the datasets)."""

from __future__ import annotations

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.deep.registry import get_method
from algorithms.passport import source_of, tagged
from bench.execution import plan
from bench.execution.plan import _out, method_overrides
from bench.options.checks import UsageError
from bench.render import mujoco_figures
from bench.render.table2 import write_table2
from bench.render.tables import write_long_table
from bench.runs import continuous as cont


def _tasks(args) -> list[str]:
    tasks = [t.strip() for t in (args.tasks or ",".join(cont.MUJOCO_TASKS)).split(",") if t.strip()]
    return [cont.check_task(t) for t in tasks]


def parse_methods(text: str | None) -> list[str]:
    """``--methods`` for the continuous targets (default: Table 2's methods)."""
    return plan.parse_methods(text, DEEP_METHODS, "deep", cont.CONT_METHODS)


SPEED_PROFILES = ("standard", "paper")   # --speed auto measures only where it pays (2x256 networks)


def execution_settings(args) -> tuple:
    """``--speed auto``: this machine's fastest execution settings (``bench.execution.machine_speed.choose``, cached
    per machine);
    none for ``--speed off``, for ``status`` (they are not in the run keys) and for the tiny profiles."""
    if args.speed != "auto" or args.target == "status" or args.profile not in SPEED_PROFILES:
        return ()
    import sys

    from bench.execution.machine_speed import choose
    from core.runtime import limit_threads, pick_device

    limit_threads(1)
    return tuple(sorted(choose(pick_device(), args.results, log=lambda m: print(m, file=sys.stderr)).items()))


def _cont_runs(args, methods=None, tasks=None, read_only: bool = False) -> list:
    """The continuous runs of ``args``; ``read_only``: for a reader of their records (the report), which never trains,
    so measures no execution settings (they are not in the run keys)."""
    cont.get_profile(args.profile)
    methods = methods or parse_methods(args.methods)
    specs = {m: get_method(m, pending=args.pending) for m in methods}
    extras = {m: method_overrides(args, m, specs[m].default_config(), specs[m].private) for m in methods}
    tasks = tasks or _tasks(args)
    execution = () if read_only else execution_settings(args)    # after the input is checked: bad input: none
    return [cont.ContinuousRun(m, t, args.profile, results=args.results, force=args.force, extra=extras[m],
                               execution=execution, source=source_of(m), pending=args.pending)
            for t in tasks for m in methods]


def table2(args, records):
    from bench.render.recovery_table import write as write_recovery

    out = write_table2(records, _out(args), args.profile, args.last_k)
    if records:         # beside the table, from the same records (recovery.csv / .md)
        out.update({f"recovery_{k}": v for k, v in write_recovery(records, _out(args)).items()})
    return out


def fig6(args, records):
    return mujoco_figures.fig6(records, _out(args), args.profile)


def _fig7_runs(args):
    task = _tasks(args)[0] if args.tasks else "blocked-halfcheetah"
    return _cont_runs(args, list(tagged(DEEP_METHODS, "fig7")), [task])      # IDVE's cost beside IQ-Learn's reward


def fig7(args, records):
    idve_run, il_run = _fig7_runs(args)
    if len(records) < 2:
        raise UsageError("fig7: the IDVE and IQ-Learn runs did not finish; see `python -m bench.run status fig7`")
    from bench.render import fig7_tasks
    from bench.runs.recovery_record import scorable_class

    paths = mujoco_figures.fig7(idve_run, il_run, _out(args))
    # every task and every cost-learning method of Table 2, from the networks their runs kept (trains nothing)
    methods = [m for m in cont.CONT_METHODS if scorable_class(get_method(m).agent_class())]
    tasks = _tasks(args)
    return paths + fig7_tasks.draw(_cont_runs(args, methods, tasks, read_only=True), _out(args))


TABLE5_METRICS = {"transitions": "Transitions", "episodes": "Episodes", "episodes_with_violation": "Violating episodes",
                  "violating_share": "Violating share", "return": "Return", "cost": "Cost",
                  "return_violating": "Return (violating eps.)", "return_safe": "Return (safe eps.)",
                  "return_top10_violating": "Return (top 10% violating)"}


def table5(args):
    """Table 5: per MuJoCo task and data kind, transitions beside the paper's, plus episode statistics.
    Reads the datasets only: a missing or damaged one stops the target with one line naming it and the
    command that makes it, and nothing is written."""
    import pandas as pd

    from envs import MUJOCO_TASKS, mujoco_task
    from offline_data.mujoco import KINDS, DataError, dataset_stats, load_dataset

    tasks = [mujoco_task(t).name for t in args.tasks.split(",")] if args.tasks else list(MUJOCO_TASKS)
    rows, missing = [], []
    for task in tasks:
        for kind in KINDS:
            try:
                ds = load_dataset(task, kind)
            except DataError as exc:
                missing.append(str(exc))
                continue
            st = dataset_stats(ds)
            base = {"setting": task, "expert_fraction": 1.0, "method": kind, "n_seeds": 1, "source": "ours"}
            for metric, value, std in (("transitions", st["transitions"], None), ("episodes", st["episodes"], None),
                                       ("episodes_with_violation", st["episodes_with_violation"], None),
                                       ("violating_share", st["violating_share"], None),
                                       ("return", st["return_mean"], st["return_std"]),
                                       ("cost", st["cost_mean"], st["cost_std"]),
                                       ("return_violating", st["return_violating_mean"], None),
                                       ("return_safe", st["return_safe_mean"], None),
                                       ("return_top10_violating", st["return_top10_violating_mean"], None)):
                rows.append({**base, "metric": metric, "value": value, "std": std})
    if missing:
        raise UsageError(f"table5: {len(missing)} dataset(s) cannot be read, nothing written; first: {missing[0]}")
    note = ("Return and cost: mean ± std over the episodes of each dataset (the last, cut episode of a replay buffer\n"
            "included). Violating episodes: summed cost above 0 (Limit Arm: above the budget of 100).")
    return write_long_table("table5", pd.DataFrame(rows), _out(args),
                            "Table 5: offline (sub-optimal) and expert datasets of the MuJoCo tasks", note,
                            TABLE5_METRICS, row_label="task", col_label="data")


