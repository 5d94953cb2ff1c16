"""The ``table1c`` target: the arena runs it declares (method x setting, one profile) and what it renders."""

from __future__ import annotations

from bench.render.table1c import fig_arena, write_table1c, write_verdicts
from bench.runs.arena import ArenaRun, get_profile, task_name

# the paper's Table 1 rows (f-DVL, IDVE w/o S, IDVE), the authors'-code IDVE, and offline IL (Table 6's baseline:
# transferred without retraining, it has no reward side to relabel)
TABLE1C_METHODS = ("fdvl", "idve_wo_s", "idve", "idve_code", "iqlearn")


def parse_methods(text):
    from algorithms.deep.registry import METHODS
    from bench.execution import plan

    return plan.parse_methods(text, METHODS, "deep", TABLE1C_METHODS)


def table1c_runs(args) -> list[ArenaRun]:
    from algorithms.deep.registry import get_method
    from algorithms.passport import source_of
    from bench.execution.plan import method_overrides
    from bench.runs.dataset_files import check_manifest_entries
    from envs import SETTINGS

    get_profile(args.profile)
    methods = parse_methods(args.methods)
    layouts = [args.layout] if args.layout else list(SETTINGS)
    runs = []
    for layout in layouts:
        if layout in SETTINGS:
            check_manifest_entries(layout)
        task = task_name(layout)
        for m in methods:
            spec = get_method(m, pending=args.pending)
            extra = method_overrides(args, m, spec.default_config(), spec.private)
            runs.append(ArenaRun(m, task, args.profile, results=args.results, force=args.force, extra=extra,
                                 source=source_of(m), layout=str(layout), pending=args.pending))
    return runs


def table1c(args, records) -> dict:
    from bench.execution.plan import _out

    out = _out(args)
    paths = write_table1c(records, out, args.profile)
    paths["figure"] = fig_arena(records, out, args.profile)
    paths["verdicts"] = write_verdicts(records, out)
    return paths
