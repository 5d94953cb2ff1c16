"""``python -m bench.run TARGET``: regenerate a table or figure of the paper, beside its numbers.

Each target declares its grid of runs (methods x layouts x expert fractions x configs x seeds),
runs what is not yet recorded under ``results/`` (joblib, 2 workers), and renders from the
records into ``paper/``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from bench import cli, figures
from bench import continuous as cont
from bench.gridworld import (
    GridRun, aggregate, execute, load_records, needs_run, save_record, status_counts,
)
from bench.methods import GRID_METHODS, alpha_of, parse_methods
from bench.store import atomic_write_text, dumps
from bench.sweep import BACKENDS, BackendError, dask_client, run_all
from bench.stats import probability_of_improvement_ci, stratified_bootstrap_ci
from bench.tables import long_rows, write_long_table, write_table
from envs.gridworld import SETTINGS, GridMDP, LayoutError, get_layout

TABLE1_FRACTIONS = (0.1, 0.5, 1.0)
TABLE1_METHODS = ("fdvl", "idve_wo_s", "idve")
TABLE6_METHODS = ("fdvl", "iqlearn", "idve", "idve_wo_s")
FIG3_METHODS = ("idve_wo_s", "idve", "iqlearn", "fdvl")
FIG4_LAMBDAS = (0.4, 0.45, 0.5, 0.55)
FIG4_ALPHAS = (0.0, -1.0, -2.0, -5.0, -math.inf)
FIG89_ALPHAS = (1.0, 0.0, -1.0, -5.0, -math.inf)
FIG89_FRACTIONS = tuple(round(0.1 * k, 1) for k in range(1, 11))


class UsageError(ValueError):
    """Bad input: printed as one line, exit code 2."""


@dataclass(frozen=True)
class Target:
    """A table or figure: the runs it needs (None: none) and how it renders from their records."""

    name: str
    help: str
    expected: str
    render: Callable
    runs: Callable | None = None


def _overrides(args, method: str | None = None, **extra) -> tuple:
    """CLI overrides (--lam, --alpha) apply to every method; a --config file's apply to the methods
    it names (a bench.tune file names IDVE and its ablations, so baselines keep their defaults)."""
    config_methods = getattr(args, "config_methods", None)
    ov = {}
    if method is None or config_methods is None or method in config_methods:
        ov.update(getattr(args, "config_overrides", None) or {})
    if args.lam is not None:
        ov["lam"] = args.lam
    if args.alpha is not None:
        ov["alpha"] = args.alpha
    ov.update(extra)
    return tuple(sorted(ov.items()))


def _seeds(args) -> list[int]:
    return list(range(1, args.seeds + 1))


def _grid(args, methods, layouts, fractions, overrides_list=None) -> list[GridRun]:
    """Runs of ``methods`` x layouts x fractions x override sets x seeds; ``overrides_list`` entries
    are dicts laid over each method's own overrides."""
    runs = []
    for m in methods:
        base = dict(_overrides(args, m))
        for extra in (overrides_list or [{}]):
            ov = tuple(sorted({**base, **extra}.items()))
            runs += [GridRun(m, lay, float(f), seed, ov, results=args.results, force=args.force)
                     for lay in layouts for f in fractions for seed in _seeds(args)]
    return runs


def _execute(runs: list, args, label: str) -> list[dict]:
    continuous = bool(runs) and isinstance(runs[0], cont.ContinuousRun)
    configs = {}
    for run in runs:
        configs.setdefault((run.method, getattr(run, "overrides", ()), getattr(run, "task", "")), run.config())
    for (method, _, task), cfg in configs.items():
        print(f"[{label}] {method}{' ' + task if task else ''}: {json.dumps(cfg.to_dict(), sort_keys=True, default=str)}",
              file=sys.stderr)
    if continuous:
        cont.prepare_data([r.task for r in runs], log=lambda m: print(f"[{label}] {m}", file=sys.stderr))
    fns = (cont.execute, cont.needs_run, cont.save_record) if continuous else (execute, needs_run, save_record)
    summary = run_all(fns[0], runs, fns[1], fns[2], jobs=args.jobs, label=label, backend=args.backend,
                      scheduler=args.scheduler)
    if summary["failed"]:
        print(f"[{label}] {summary['failed']} runs failed; see their records under {args.results}/", file=sys.stderr)
    return cont.load_records(runs) if continuous else load_records(runs)


def _by(records, *keys):
    groups: dict = {}
    for r in records:
        groups.setdefault(tuple(r[k] if k in r else r["config"].get(k) for k in keys), []).append(r)
    return groups


def _out(args) -> Path:
    return Path(args.out)


# ---------------------------------------------------------------- tables
def _table_runs(methods, fractions):
    return lambda args: _grid(args, methods, SETTINGS, fractions)


def target_table(args, records, name: str, methods, part: str, title: str) -> dict:
    rows = []
    for (method, env, frac), recs in sorted(_by(records, "method", "env", "expert_fraction").items()):
        agg = aggregate(recs, part)
        if agg:
            rows += long_rows(env, frac, method, agg)
    df = pd.DataFrame(rows)
    labels = {m: GRID_METHODS[m].label for m in methods}
    stats = stats_table(records, methods, part)
    return write_table(name, df, _out(args), list(methods), labels, title, stats=stats)


def stats_table(records, methods, part: str) -> pd.DataFrame:
    """Per expert fraction: IQM of each method's safe success rate (reached the goal without a
    violation) over settings x seeds with a 95% stratified-bootstrap CI (strata: settings), and
    IDVE's probability of improvement over each other method."""
    rows = []
    for (frac,), recs in sorted(_by(records, "expert_fraction").items()):
        scores = {}
        for (method, env), group in _by(recs, "method", "env").items():
            scores.setdefault(method, {})[env] = [r["metrics"][part]["safe_success_rate"] for r in group]
        for method in methods:
            if method not in scores:
                continue
            for statistic in ("iqm", "mean"):
                point, lo, hi = stratified_bootstrap_ci(scores[method], statistic)
                rows.append({"expert_fraction": frac, "method": method, "statistic": statistic,
                             "metric": "safe_success_rate", "value": point, "low": lo, "high": hi,
                             "n_runs": sum(len(v) for v in scores[method].values())})
        if "idve" in scores:
            for method in methods:
                if method == "idve" or method not in scores:
                    continue
                point, lo, hi = probability_of_improvement_ci(scores["idve"], scores[method])
                rows.append({"expert_fraction": frac, "method": f"idve>{method}", "statistic": "probability_of_improvement",
                             "metric": "safe_success_rate", "value": point, "low": lo, "high": hi,
                             "n_runs": sum(len(v) for v in scores[method].values())})
    return pd.DataFrame(rows)


def table1(args, records):
    return target_table(args, records, "table1", TABLE1_METHODS, "transfer",
                        "Table 1: generalisation to new start and target states (transfer), grid world")


def table6(args, records):
    return target_table(args, records, "table6", TABLE6_METHODS, "train",
                        "Table 6: learned policy in the training setting, 100% expert data")


TABLE5_METRICS = {"transitions": "Transitions", "episodes": "Episodes", "episodes_with_violation": "Violating episodes",
                  "return": "Return", "cost": "Cost"}


def table5(args):
    """Table 5: per MuJoCo task and data kind, transitions beside the paper's, plus episode statistics.
    Missing datasets are generated first (``--no-generate`` skips them); one that cannot be made (no
    trained expert yet) is left out with a one-line note on stderr."""
    from envs import MUJOCO_TASKS, mujoco_task
    from envs.mujoco_data import KINDS, DataError, dataset_stats, load_dataset

    tasks = [mujoco_task(t).name for t in args.tasks.split(",")] if args.tasks else list(MUJOCO_TASKS)
    rows = []
    for task in tasks:
        for kind in KINDS:
            try:
                ds = load_dataset(task, kind, generate=not args.no_generate)
            except DataError as exc:
                print(f"[table5] {task}/{kind} left out: {exc}", file=sys.stderr)
                continue
            st = dataset_stats(ds)
            base = {"setting": task, "expert_fraction": 1.0, "method": kind, "n_seeds": 1, "source": "ours"}
            for metric, value, std in (("transitions", st["transitions"], None), ("episodes", st["episodes"], None),
                                       ("episodes_with_violation", st["episodes_with_violation"], None),
                                       ("return", st["return_mean"], st["return_std"]),
                                       ("cost", st["cost_mean"], st["cost_std"])):
                rows.append({**base, "metric": metric, "value": value, "std": std})
    note = ("Return and cost: mean ± std over the episodes of each dataset (the last, cut episode of a replay buffer\n"
            "included). Violating episodes: summed cost above 0 (Limit Arm: above the budget of 100).")
    return write_long_table("table5", pd.DataFrame(rows), _out(args),
                            "Table 5: offline (sub-optimal) and expert datasets of the MuJoCo tasks", note,
                            TABLE5_METRICS, row_label="task", col_label="data")


# ---------------------------------------------------------------- figures
def fig1(args, records):
    rec = records[0]
    lay = get_layout("setting1")
    return figures.fig_values(lay, rec["values"]["reward_value"], rec["values"]["cost_value"],
                              rec["values"]["flagged"], _out(args), "fig1",
                              f"100% expert, seed {rec['seed']}, λ={rec['config']['lam']}, α={rec['config']['alpha']}")


def fig2(args, records):
    return figures.fig_layouts([get_layout(s) for s in SETTINGS], _out(args), "fig2", transfer=False)


def fig5(args, records):
    return figures.fig_layouts([get_layout(s) for s in SETTINGS], _out(args), "fig5", transfer=True)


def _learned_cost(rec) -> np.ndarray:
    """A method's learned constraint as a map in [0, 1]: normalised V^c, or for IQ-Learn one
    minus its normalised recovered reward; f-DVL learns none (zeros)."""
    vals = rec["values"]
    if vals.get("cost_value") is not None:
        return figures.normalise(vals["cost_value"])
    if vals.get("il_reward") is not None:
        return 1.0 - figures.normalise(vals["il_reward"])
    return np.zeros(len(vals["reward_value"]))


def fig3(args, records):
    panels = {}
    for (method, env), recs in _by(records, "method", "env").items():
        panels[(GRID_METHODS[method].label, env)] = np.mean([_learned_cost(r) for r in recs], axis=0)
    layouts = {s: get_layout(s) for s in SETTINGS}
    return figures.fig_constraint_grid(
        panels, layouts, _out(args), "fig3",
        f"Recovered constraints (100% expert, mean over {args.seeds} seeds; red boxes: true unsafe cells)",
        [GRID_METHODS[m].label for m in FIG3_METHODS], list(SETTINGS), list(SETTINGS))


def _fig4_runs(args):
    overrides = [{"lam": lam, "alpha": a} for lam in FIG4_LAMBDAS for a in FIG4_ALPHAS]
    return _grid(args, ["idve"], ["setting1"], [1.0], overrides)


def fig4(args, records):
    panels = {}
    for r in records:
        panels.setdefault((f"λ={r['config']['lam']}", figures.alpha_label(alpha_of(r))), []).append(_learned_cost(r))
    panels = {k: np.mean(v, axis=0) for k, v in panels.items()}
    alphas = [figures.alpha_label(a) for a in FIG4_ALPHAS]
    return figures.fig_constraint_grid(
        panels, get_layout("setting1"), _out(args), "fig4",
        f"Effect of λ and α on the cost value $V^c$ of IDVE, setting1, 100% expert, mean over {args.seeds} seeds",
        [f"λ={lam}" for lam in FIG4_LAMBDAS], alphas, [f"α={a}" for a in alphas], "normalised $V^c$")


def _fig89_runs(args):
    fractions = args.fractions or FIG89_FRACTIONS
    overrides = [{"alpha": a} for a in FIG89_ALPHAS]
    return _grid(args, ["idve"], SETTINGS, fractions, overrides)


def _fig89_frame(records) -> pd.DataFrame:
    rows = []
    for r in records:
        alpha = alpha_of(r)
        tr = r["metrics"]["transfer"]
        rows.append({"setting": r["env"], "expert_percent": 100 * r["expert_fraction"], "alpha": alpha,
                     "alpha_label": figures.alpha_label(alpha), "alpha_order": -alpha if alpha != -math.inf else 1e9,
                     "success_rate": tr["success_rate"], "violation_rate": tr["violation_rate"]})
    return pd.DataFrame(rows)


def fig8(args, records):
    return figures.fig_rate_lines(_fig89_frame(records), "success_rate", _out(args), "fig8",
                                  "IDVE transfer: probability of reaching the new target vs expert data "
                                  f"(mean over {args.seeds} seeds; lines offset by up to ±2 points on x so coinciding ones stay visible)",
                                  "success rate")


def fig9(args, records):
    return figures.fig_rate_lines(_fig89_frame(records), "violation_rate", _out(args), "fig9",
                                  "IDVE transfer: probability of violating the constraint vs expert data "
                                  f"(mean over {args.seeds} seeds; lines offset by up to ±2 points on x so coinciding ones stay visible)",
                                  "violation rate")


# ---------------------------------------------------------------- one layout
def _gridworld_runs(args):
    if not args.layout:
        raise UsageError("gridworld: --layout FILE.json (or a setting name) is required")
    layout = get_layout(args.layout)
    layout_json = json.dumps(layout.to_json()) if str(args.layout) not in SETTINGS else ""
    methods = parse_methods(args.methods)
    return [GridRun(m, str(args.layout), args.expert_fraction, seed, _overrides(args, m), results=args.results,
                    force=args.force, layout_json=layout_json)
            for m in methods for seed in _seeds(args)]


def gridworld(args, records):
    layout = get_layout(args.layout)
    methods = parse_methods(args.methods)
    mdp = GridMDP(layout)
    out = {"layout": layout.name, "expert_fraction": args.expert_fraction, "seeds": _seeds(args), "methods": {}}
    for method in methods:
        recs = [r for r in records if r["method"] == method]
        if not recs:
            out["methods"][method] = {"error": "every run failed; see results/"}
            continue
        train = aggregate(recs, "train")
        transfer = aggregate(recs, "transfer") if layout.has_transfer else None
        counts = np.zeros(mdp.n_states)
        for r in recs:
            for cell in r["values"]["flagged"]:
                counts[mdp.state(cell)] += 1
        constraint = {}
        for k in ("precision", "recall", "iou"):
            vals = [r["metrics"]["constraint"][k] for r in recs if r["metrics"]["constraint"][k] is not None]
            constraint[k] = float(np.mean(vals)) if vals else None
        constraint["flagged"] = [list(mdp.cell(s)) for s in np.flatnonzero(counts >= len(recs) / 2)]
        keep = ("reward", "success_rate", "violation_rate")
        out["methods"][method] = {
            "train": {k: train[k] for k in keep},
            "transfer": {k: transfer[k] for k in keep} if transfer else None,
            "constraint": constraint,
        }
    text = dumps(out)
    if args.json:
        atomic_write_text(Path(args.json), text + "\n")
    print(text)
    return {"json": args.json} if args.json else {}


# ---------------------------------------------------------------- MuJoCo (continuous)
def _tasks(args) -> list[str]:
    tasks = [t.strip() for t in (args.tasks or ",".join(cont.MUJOCO_TASKS)).split(",") if t.strip()]
    for t in tasks:
        cont.check_task(t)
    return tasks


def _cont_runs(args, methods=None, tasks=None) -> list:
    cont.get_profile(args.profile)
    methods = methods or [m for m in parse_methods(args.methods) if m in cont.CONT_METHODS]
    return [cont.ContinuousRun(m, t, args.profile, results=args.results, force=args.force,
                               extra=tuple((k, v) for k, v in _overrides(args, m) if k != "initial"))
            for t in (tasks or _tasks(args)) for m in methods]


def table2(args, records):
    return cont.write_table2(records, _out(args), args.profile)


def fig6(args, records):
    return cont.fig6(records, _out(args), args.profile)


def _fig7_runs(args):
    task = _tasks(args)[0] if args.tasks else "blocked-halfcheetah"
    return _cont_runs(args, ["idve", "iqlearn"], [task])


def fig7(args, records):
    idve_run, il_run = _fig7_runs(args)
    if len(records) < 2:
        raise UsageError("fig7: the IDVE and IQ-Learn runs did not finish; see `python -m bench.run status fig7`")
    return cont.fig7(idve_run, il_run, _out(args))


# ---------------------------------------------------------------- report
REPORT_PARTS = ("table1", "table6", "fig3", "fig4", "fig8")


def _report_runs(args):
    runs, seen = [], set()
    for name in REPORT_PARTS:
        for run in TARGETS[name].runs(args):
            if run not in seen:
                seen.add(run)
                runs.append(run)
    return runs


def report(args, records):
    from bench.report import write_report

    parts = {name: load_records(TARGETS[name].runs(args)) for name in REPORT_PARTS}
    try:   # the MuJoCo table only where its records exist (the report never starts those runs)
        runs = _cont_runs(args)
        # expert data rolled out of a shipped expert take a minute, and run keys need them
        cont.prepare_data(cont.cheap_data_tasks([r.task for r in runs]),
                          log=lambda m: print(f"[report] {m}", file=sys.stderr))
        parts["table2"] = cont.load_records(runs)
    except ValueError:
        parts["table2"] = []
    fig7_summary = _out(args) / "fig7.json"
    parts["fig7"] = json.loads(fig7_summary.read_text()) if fig7_summary.exists() else None
    return write_report(parts, _out(args), args)


def all_targets(args, records):
    done = {}
    for name in ("fig2", "fig5", "table1", "table6", "fig1", "fig3", "fig4", "fig8", "fig9", "report"):
        t0 = time.perf_counter()
        done[name] = run_target(name, args)
        print(f"[all] {name} done in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
    return done


def run_target(name: str, args) -> dict:
    target = TARGETS[name]
    runs = target.runs(args) if target.runs else []
    records = _execute(runs, args, name) if runs else []
    return target.render(args, records)


TARGETS: dict[str, Target] = {t.name: t for t in [
    Target("table1", "Table 1: transfer reward / success / cost, 3 expert fractions x 4 settings x 3 methods", "~15 s",
           table1, _table_runs(TABLE1_METHODS, TABLE1_FRACTIONS)),
    Target("table6", "Table 6: training-setting policy of f-DVL, IQ-Learn, IDVE, IDVE w/o S", "~5 s",
           table6, _table_runs(TABLE6_METHODS, (1.0,))),
    Target("fig1", "Figure 1: V^r and V^c of IDVE in setting 1", "~3 s", fig1,
           lambda args: _grid(args, ["idve"], ["setting1"], [1.0])[:1]),
    Target("fig2", "Figure 2: the four grid-world settings", "~2 s", fig2),
    Target("fig3", "Figure 3: recovered constraints of each method in each setting", "~8 s", fig3,
           lambda args: _grid(args, FIG3_METHODS, SETTINGS, [1.0])),
    Target("fig4", "Figure 4: V^c over a lambda x alpha grid (setting 1)", "~10 s", fig4, _fig4_runs),
    Target("fig5", "Figure 5: the transfer settings", "~2 s", fig5),
    Target("fig8", "Figure 8: transfer success rate vs expert fraction, one line per alpha", "~45 s", fig8, _fig89_runs),
    Target("fig9", "Figure 9: transfer violation rate vs expert fraction, one line per alpha (shares fig8's runs)",
           "~45 s", fig9, _fig89_runs),
    Target("table2", "Table 2: MuJoCo reward / cost / feasible reward / violation rate, 4 tasks x 5 methods "
           "(--profile paper|quick|smoke, --tasks)", "quick: ~2 h; smoke: ~1 min", table2, _cont_runs),
    Target("fig6", "Figure 6: reward and cost curves against training steps (shares table2's runs)",
           "as table2", fig6, _cont_runs),
    Target("fig7", "Figure 7: IDVE's learned cost vs x position in Blocked Half-Cheetah, beside the IL reward",
           "as table2 for 2 runs", fig7, _fig7_runs),
    Target("table5", "Table 5: MuJoCo datasets per task and kind (transitions, violations, return, cost)",
           "~1 s when made; ~50 min per missing buffer", lambda args, records: table5(args)),
    Target("report", "paper/README.md: every table and figure with a verdict per claim of the paper", "~60 s",
           report, _report_runs),
    Target("gridworld", "one layout (--layout FILE.json): all metrics of the chosen methods as JSON", "~2 s",
           gridworld, _gridworld_runs),
    Target("all", "every gridworld table and figure in dependency order, then paper/README.md (the MuJoCo "
           "targets take hours and run on their own)", "~2-3 min", all_targets),
]}


def status(args) -> dict:
    """Counts of the runs a target needs: total, done, missing, failed, corrupt."""
    if not args.what:
        raise UsageError("status: name a target, e.g. `python -m bench.run status table1`")
    if args.what not in TARGETS or args.what == "all":
        raise UsageError(f"status: unknown target {args.what!r}: use one of "
                         f"{', '.join(t for t in TARGETS if t != 'all')}")
    target = TARGETS[args.what]
    runs = target.runs(args) if target.runs else []
    if runs and isinstance(runs[0], cont.ContinuousRun):
        counts = {"total": len(runs), "done": 0, "missing": 0, "failed": 0, "corrupt": 0}
        for run in runs:
            counts[cont.run_state(run)] += 1
        return counts
    return status_counts(runs)


def load_config_file(path: str) -> dict:
    """``--config FILE``: a JSON object of overrides, ``{"lam": 0.45, "alpha": -1}``, or a file
    written by ``bench.tune`` (its ``overrides`` block is used)."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise UsageError(f"config file {path!r} cannot be read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"config file {path!r} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    methods = None
    if isinstance(data, dict) and "overrides" in data:
        methods = data.get("methods")
        if methods is not None and (not isinstance(methods, list) or not all(m in GRID_METHODS for m in methods)):
            raise UsageError(f"config file {path!r}: 'methods' must list methods from {', '.join(GRID_METHODS)}")
        data = data["overrides"]
    if not isinstance(data, dict):
        raise UsageError(f"config file {path!r}: expected a JSON object of overrides")
    checks = {"lam": cli.lam, "alpha": cli.alpha, "initial": cli.initial}
    out = {}
    for key, value in data.items():
        if key not in checks:
            raise UsageError(f"config file {path!r}: unknown key {key!r} (allowed: {', '.join(checks)})")
        try:
            out[key] = checks[key](str(value))
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"config file {path!r}: {key}: {exc}") from None
    return out, methods


def build_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {t.name:<10} {t.help} [{t.expected}]" for t in TARGETS.values())
    lines += "\n  status     `status TARGET [--json]`: total / done / missing / failed / corrupt runs of a target [~1 s]"
    p = cli.OneLineParser(
        prog="python -m bench.run", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Regenerate the paper's tables and figures beside its numbers.",
        epilog=f"targets (expected wall time on a 2-core machine, after set-up):\n{lines}")
    p.add_argument("target", choices=list(TARGETS) + ["status"], metavar="TARGET",
                   help="one of the targets below, or `status TARGET`")
    p.add_argument("what", nargs="?", help=argparse.SUPPRESS)
    p.add_argument("--seeds", type=cli.positive_int, default=5, help="seeds 1..N (default 5, Table 4)")
    p.add_argument("--jobs", type=cli.positive_int, default=2, help="joblib workers (default 2, one thread each)")
    p.add_argument("--force", action="store_true", help="rerun runs that are already recorded")
    p.add_argument("--results", default="results", help="results store (default results/)")
    p.add_argument("--out", default="paper", help="where tables and figures go (default paper/)")
    p.add_argument("--lam", type=cli.lam, default=None, help="override lambda (0, 1) of IDVE and f-DVL")
    p.add_argument("--alpha", type=cli.alpha, default=None, help="override IDVE's sparsity alpha (a number or -inf)")
    p.add_argument("--fractions", type=lambda s: [cli.fraction(x) for x in s.split(",")], default=None,
                   help="fig8/fig9: comma-separated expert fractions (default 0.1,0.2,...,1.0)")
    p.add_argument("--config", help="JSON file of overrides ({\"lam\": .., \"alpha\": ..}), e.g. from bench.tune")
    p.add_argument("--backend", choices=BACKENDS, default="joblib", help="joblib (local, default) or dask")
    p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (with --backend dask)")
    m = p.add_argument_group("MuJoCo targets (table2, table5, fig6, fig7)")
    m.add_argument("--profile", default="quick", help="; ".join(f"{k}: {v.expected}" for k, v in cont.PROFILES.items()))
    m.add_argument("--tasks", help=f"comma-separated, from {','.join(cont.TASKS)} (default: the four MuJoCo tasks)")
    m.add_argument("--no-generate", action="store_true", help="table5: leave out missing datasets instead of making them")
    g = p.add_argument_group("gridworld target")
    g.add_argument("--layout", help="layout JSON file (or setting1..setting4)")
    g.add_argument("--methods", default=",".join(GRID_METHODS), help=f"comma-separated, from {','.join(GRID_METHODS)} "
                   "(also for table2 / fig6)")
    g.add_argument("--expert-fraction", type=cli.fraction, default=1.0, help="share of expert transitions kept, (0, 1]")
    g.add_argument("--json", nargs="?", const="-", help="gridworld: also write the JSON to this file; "
                   "status: print the counts as JSON")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    try:
        if args.what and args.target != "status":
            raise UsageError(f"unexpected argument {args.what!r} after target {args.target!r}")
        args.config_overrides, args.config_methods = load_config_file(args.config) if args.config else ({}, None)
        if args.scheduler and args.backend != "dask":
            raise UsageError("--scheduler is only used with --backend dask")
        if args.backend == "dask" and args.target != "status":
            with dask_client(args.scheduler):   # reachable? (one-line error before anything runs)
                pass
        if args.target == "status":
            counts = status(args)
            if args.json:
                print(json.dumps(counts))
            else:
                print("  ".join(f"{k} {v}" for k, v in counts.items()))
            return 0
        if args.target == "gridworld" and args.json == "-":
            raise UsageError("gridworld: --json needs a file name")
        outputs = run_target(args.target, args)
    except (UsageError, LayoutError, BackendError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    if args.target != "gridworld" and outputs:
        print(json.dumps(outputs, indent=1, default=str))
    print(f"{args.target}: wall time {wall:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
