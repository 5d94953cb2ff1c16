"""The targets of ``python -m bench.run``: one registry, each target the runs it needs and how it renders.

Adding a table or figure is one render function (``bench.targets.gridworld`` / ``bench.targets.mujoco``) and one
``Target`` line in ``TARGETS``; its runs are declared grids (``bench.execution.plan``) of ``GridRun`` /
``ContinuousRun`` (``bench.records.run_shape``), run on a backend by ``bench.execution.sweep``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from bench.execution.plan import _grid, _out
from bench.options.checks import UsageError
from bench.options.run_options import RunOptions
from bench.records.run_shape import (
    dedupe,
    load_records,
    run_state,
    status_counts,
)
from bench.render import outputs
from bench.render.records_table import results_table
from bench.runs.arena import get_profile as arena_profile
from bench.runs.continuous import get_profile as cont_profile
from bench.targets import arena as arena_target
from bench.targets.execute import RunsFailed, _execute, _files, _what, check_overrides, status_hint
from bench.targets.gridworld import (
    FIG3_METHODS,
    SETTINGS,
    TABLE1_FRACTIONS,
    TABLE1_METHODS,
    TABLE6_METHODS,
    _fig1_runs,
    _fig4_runs,
    _fig89_runs,
    _gridworld_runs,
    fig1,
    fig2,
    fig3,
    fig4,
    fig5,
    fig8,
    fig9,
    gridworld,
    seeds_text,
    table1,
    table6,
    table_runs,
)
from bench.targets.mujoco import _cont_runs, _fig7_runs, fig6, fig7, table2, table5
from bench.targets.report_inputs import MAX_TABLE_BYTES, _arena_part, _table2_part, _training_length_rows
from core.io import check_regular_file, read_json


@dataclass(frozen=True)
class Target:
    """A table or figure: the runs it needs (None: none) and how it renders from their records."""

    name: str
    help: str
    expected: str
    render: Callable
    runs: Callable | None = None
    writes_outputs: bool = True      # False: writes no table or figure (no output folder, no provenance)
    profile_seeds: Callable | None = None     # profile name -> its seed count, where the profile fixes the seeds
    precheck: Callable | None = None    # (args) -> None before any run: refuses (UsageError) what its runs cannot mend


# ---------------------------------------------------------------- report
# the report starts the runs of these; fig8's sweep (3,000 runs of the IDVE variants) is started by `bench.run fig8`
# (or `all`) only: without it the canonical report is refused, and a report elsewhere judges what is recorded
REPORT_RUNS = ("table1", "table6", "fig3", "fig4")


def _report_runs(args):
    return dedupe(run for name in REPORT_RUNS for run in TARGETS[name].runs(args))


def _add_recorded(parts: dict, missing: list, name: str, args) -> None:
    """Target ``name``'s records as a report part: judged only once all its runs are recorded (else "not run")."""
    runs = TARGETS[name].runs(args)
    recs = load_records(runs)
    parts[name] = recs if len(recs) == len(runs) else []
    if len(recs) < len(runs):
        missing.append(f"{name} ({len(runs) - len(recs)} of {len(runs)} runs)")


def _inputs_not_run_by_report(args) -> tuple[dict, list[str]]:
    """The report's inputs that it does not run itself (fig8's sweep, Table 2, Figure 7's summary, the reference
    returns): (the parts, what of them is missing)."""
    from bench.runs.reference_policies import load as load_references

    parts, missing = {}, []
    _add_recorded(parts, missing, "fig8", args)
    parts["table2"], parts["table2_note"] = _table2_part(args)
    if not parts["table2"]:
        missing.append("table2")
    fig7_summary = _out(args) / "fig7.json"
    parts["fig7"] = read_json(fig7_summary, what="Figure 7 summary") if fig7_summary.exists() else None
    if not (parts["fig7"] or {}).get("per_seed"):
        missing.append("fig7 (fig7.json with per-seed means)")
    parts["references"] = load_references(args.profile)
    if not parts["references"]:
        missing.append(f"reference returns of the {args.profile} profile (`python -m bench.reference_policies "
                       f"--profile {args.profile}`)")
    return parts, missing


def _refuse_paper_while_missing(args, missing: list[str]) -> None:
    paper = {Path(outputs.PAPER_DIR).resolve(), (Path(__file__).resolve().parents[2] / outputs.PAPER_DIR)}
    if missing and _out(args).resolve() in paper:
        raise UsageError(f"report: not written to {_out(args)}/ while inputs are missing: {', '.join(missing)}; run "
                         f"`python -m bench.run all` (or the targets named) first, or write elsewhere with --out DIR")


def report_precheck(args) -> None:
    """Before any of the report's runs: a canonical report whose other inputs are missing is refused at once (its
    own runs could not supply them)."""
    _refuse_paper_while_missing(args, _inputs_not_run_by_report(args)[1])


def report(args, records):
    """Judge every claim from the records (``bench.render.report``). Into ``paper/`` only with every input recorded: a
    canonical report with a part missing is refused (one line naming the targets to run first), so that the
    committed report never reads "not run" for what was merely not run here."""
    from bench.render.report import write_report

    parts, missing = {}, []
    for name in REPORT_RUNS:
        _add_recorded(parts, missing, name, args)
    others, others_missing = _inputs_not_run_by_report(args)
    parts.update(others)
    missing += others_missing
    import pandas as pd

    flat = _out(args) / "flatness.csv"
    parts["flatness"] = (pd.read_csv(flat).to_dict("records")
                         if flat.exists() and check_regular_file(flat, "flatness table", MAX_TABLE_BYTES) > 1 else [])
    parts["table1c"], parts["table1c_note"] = _arena_part(args)
    parts["last_k"] = args.last_k
    parts["training_length"] = _training_length_rows(args.results)
    parts["missing"] = missing
    _refuse_paper_while_missing(args, missing)
    return write_report(parts, _out(args), args)

def all_targets(args, records):
    done = {}
    for name in ("fig2", "fig5", "table1", "table6", "fig1", "fig3", "fig4", "fig8", "fig9", "report"):
        t0 = time.perf_counter()
        done[name] = run_target(name, args)
        print(f"[all] {name} done in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
    return done


def run_target(name: str, args: RunOptions) -> dict:
    """Run what ``name`` needs and render it into ``outputs.begin``'s folder. A table or figure whose runs did not
    all finish is not written (one line naming what is missing, exit code 2), so a committed output is never
    blanked; the ``gridworld`` target reports a failed method in its JSON instead."""
    target = TARGETS[name]
    if not target.writes_outputs:
        return target.render(args, [])
    out_dir = outputs.begin(args)
    args = replace(args, out=str(out_dir))
    if target.precheck:
        target.precheck(args)
    runs = target.runs(args) if target.runs else []
    check_overrides(args, runs)
    records = _execute(runs, args, name) if runs else []
    missing = [r for r in runs if run_state(r) != "done"] if len(records) < len(runs) else []
    if missing and name not in ("gridworld", "report"):
        raise RunsFailed(f"{name}: {len(missing)} of {len(runs)} runs have no finished record (first: "
                         f"{_what(missing[0])}); nothing written to {out_dir}/; see `{status_hint(name, args)}`")
    result = target.render(args, records)
    outputs.write_sidecar(out_dir, _files(result))
    if missing:      # the gridworld target and the report show what finished, and still fail
        raise RunsFailed(f"{name}: {len(missing)} of {len(runs)} runs have no finished record (first: "
                         f"{_what(missing[0])}); what finished is written to {out_dir}/; see "
                         f"`{status_hint(name, args)}`")
    return result



TARGETS: dict[str, Target] = {
    t.name: t
    for t in [
        Target(
            "table1",
            "Table 1: transfer reward / success / cost, 3 expert fractions x 4 settings x 5 methods "
            "(f-DVL, IDVE w/o S, idve, idve_code, idve_gap)",
            "~15 s on 2 quiet cores (13 s measured from an empty store, numba cache warm; ~50 s beside two busy "
            "processes)",
            table1,
            table_runs(TABLE1_METHODS, TABLE1_FRACTIONS),
        ),
        Target(
            "table6",
            "Table 6: training-setting policy of f-DVL, IQ-Learn, idve, idve_code, idve_gap, IDVE w/o S",
            "~1 min after table1",
            table6,
            table_runs(TABLE6_METHODS, (1.0,)),
        ),
        Target(
            "fig1",
            "Figure 1: V^r and V^c of IDVE in setting 1 (or in --layout FILE)",
            "~10 s (one idve run)",
            fig1,
            _fig1_runs,
        ),
        Target("fig2", "Figure 2: the four grid-world settings", "~2 s", fig2),
        Target(
            "fig3",
            "Figure 3: recovered constraints of each method in each setting",
            "~1 min after table1",
            fig3,
            lambda args: _grid(args, FIG3_METHODS, SETTINGS, [1.0]),
        ),
        Target(
            "fig4",
            "Figure 4: V^c of each IDVE variant (idve, idve_code, idve_gap) over a lambda x alpha grid (setting 1)",
            "~1 min (300 runs: 100 per variant, stacked)",
            fig4,
            _fig4_runs,
        ),
        Target("fig5", "Figure 5: the transfer settings", "~2 s", fig5),
        Target(
            "fig8",
            "Figure 8: transfer success rate vs expert fraction, one line per alpha, per IDVE variant",
            "~3 min (3,000 runs: 1,000 per variant, stacked per layout; 188 s measured on 2 quiet cores)",
            fig8,
            _fig89_runs,
        ),
        Target(
            "fig9",
            "Figure 9: transfer violation rate vs expert fraction, one line per alpha (shares fig8's runs)",
            "as fig8; ~2 s after fig8",
            fig9,
            _fig89_runs,
        ),
        Target(
            "table2",
            "Table 2: MuJoCo reward / cost / feasible reward / violation rate, 4 tasks x 8 methods "
            "(--profile standard, paper, quick, toy or smoke; --tasks, --methods)",
            "standard: ~14.6 h with --jobs 2 (measured: `bench.run status table2 --profile "
            "standard`); quick: ~1.3 h with --jobs 2; "
            "toy / smoke on point-wall: ~20-40 s",
            table2,
            _cont_runs,
            profile_seeds=lambda profile: cont_profile(profile).seeds,
        ),
        Target(
            "fig6",
            "Figure 6: reward and cost curves against training steps (shares table2's runs)",
            "as table2",
            fig6,
            _cont_runs,
            profile_seeds=lambda profile: cont_profile(profile).seeds,
        ),
        Target(
            "fig7",
            "Figure 7: IDVE's learned cost vs x position in Blocked Half-Cheetah, beside the IL reward",
            "as table2 for 2 runs",
            fig7,
            _fig7_runs,
            profile_seeds=lambda profile: cont_profile(profile).seeds,
        ),
        Target(
            "table1c",
            "Table 1 in continuous space: transfer of the learned constraint on a 2-D point robot in each "
            "setting's arena, 5 methods x 4 settings x 5 seeds, and fig_arena (the learned constraint over the "
            "arena); --profile standard (canonical), double or smoke; --layout FILE for one layout",
            "standard: 36 min with --jobs 2 (measured 2026-12-18 beside CI and other work: docs/arena.md); "
            "smoke: ~20-60 s",
            lambda args, records: arena_target.table1c(args, records),
            lambda args: arena_target.table1c_runs(args),
            profile_seeds=lambda profile: arena_profile(profile).seeds,
        ),
        Target(
            "table5",
            "Table 5: MuJoCo datasets per task and kind (transitions, violations, return, cost)",
            "~1 s when made; ~50 min per missing buffer",
            lambda args, records: table5(args),
        ),
        Target(
            "report",
            "paper/README.md: every table and figure with a verdict per claim of the paper",
            "~5 s once the runs exist; refused into paper/ while fig8's sweep (or another input) is missing",
            report,
            _report_runs,
            precheck=report_precheck,
        ),
        Target(
            "gridworld",
            "one layout (--layout FILE.json): strict JSON of every chosen method (per seed, mean, std) and its figures "
            "(layout, V^r / V^c, flagged cells)",
            "~2 s",
            gridworld,
            _gridworld_runs,
        ),
        Target(
            "results",
            "every run record under --results as one tidy table: --csv FILE and / or --parquet FILE (one row per "
            "record, metric and seed, config fields as config.*)",
            "~2 s",
            results_table,
            writes_outputs=False,
        ),
        Target(
            "all",
            "every gridworld table and figure in dependency order, then paper/README.md (the MuJoCo "
            "targets take hours and run on their own)",
            "~5 min from scratch (284 s measured on 2 quiet cores; fig8's sweep most of it); ~15 s once recorded",
            all_targets,
        ),
    ]
}




STATUS_HELP = ("`status TARGET [--json] [--markdown]`: total / done / missing / failed / corrupt / stale runs of a "
               "target, time used and left, runs in progress", "~1 s")


def target_lines() -> list[tuple[str, str, str]]:
    """(name, what, expected time) of every target and ``status``, from ``TARGETS``: the one source of
    ``--help`` and of the README's target table (``python -m bench.run --list-targets --markdown``)."""
    return [(t.name, t.help, t.expected) for t in TARGETS.values()] + [("status", *STATUS_HELP)]


def targets_markdown() -> str:
    lines = ["| target | what | expected wall time (2 cores, after set-up) |", "|---|---|---|"]
    lines += [f"| `{n}` | {h.replace('|', '/')} | {e} |" for n, h, e in target_lines()]
    return "\n".join(lines) + "\n"


def check_seeds_given(name: str, profile: str) -> None:
    """``--seeds`` given with a target whose profile fixes the seeds (Table 2, its figures, ``table1c``): a one-line
    ``UsageError`` instead of ignoring it."""
    target = TARGETS.get(name)
    if target is not None and target.profile_seeds is not None:
        raise UsageError(f"--seeds: {name} takes its seeds from its profile (--profile {profile}: "
                         f"{seeds_text(target.profile_seeds(profile))}); choose the seeds with --profile, not --seeds")


def status(args) -> tuple[dict, list]:
    """Counts of the runs a target needs (total, done, missing, failed, corrupt, stale), and those runs."""
    if not args.what:
        raise UsageError("status: name a target, e.g. `python -m bench.run status table1`")
    if args.what not in TARGETS or args.what in ("all", "results"):
        raise UsageError(f"status: unknown target {args.what!r}: use one of "
                         f"{', '.join(t for t in TARGETS if t not in ('all', 'results'))}")
    target = TARGETS[args.what]
    runs = target.runs(args) if target.runs else []
    return status_counts(runs), runs
