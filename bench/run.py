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

from bench import figures
from bench.gridworld import GridRun, aggregate, execute, load_records, needs_run
from bench.methods import GRID_METHODS, parse_methods
from bench.store import atomic_write_text, dumps
from bench.sweep import run_all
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
    name: str
    help: str
    expected: str
    fn: Callable


def _overrides(args, **extra) -> tuple:
    ov = {}
    if args.lam is not None:
        ov["lam"] = args.lam
    if args.alpha is not None:
        ov["alpha"] = args.alpha
    ov.update(extra)
    return tuple(sorted(ov.items()))


def _seeds(args) -> list[int]:
    return list(range(1, args.seeds + 1))


def _grid(args, methods, layouts, fractions, overrides_list=None) -> list[GridRun]:
    overrides_list = overrides_list or [_overrides(args)]
    return [GridRun(m, lay, float(f), seed, ov, results=args.results, force=args.force)
            for m in methods for lay in layouts for f in fractions for ov in overrides_list for seed in _seeds(args)]


def _execute(runs: list[GridRun], args, label: str) -> list[dict]:
    summary = run_all(execute, runs, needs_run, jobs=args.jobs, label=label)
    if summary["failed"]:
        print(f"[{label}] {summary['failed']} runs failed; see their records under {args.results}/", file=sys.stderr)
    return load_records(runs)


def _by(records, *keys):
    groups: dict = {}
    for r in records:
        groups.setdefault(tuple(r[k] if k in r else r["config"].get(k) for k in keys), []).append(r)
    return groups


def _out(args) -> Path:
    return Path(args.out)


# ---------------------------------------------------------------- tables
def target_table(args, name: str, methods, fractions, part: str, title: str) -> dict:
    runs = _grid(args, methods, SETTINGS, fractions)
    records = _execute(runs, args, name)
    rows = []
    for (method, env, frac), recs in sorted(_by(records, "method", "env", "expert_fraction").items()):
        agg = aggregate(recs, part)
        if agg:
            rows += long_rows(env, frac, method, agg)
    df = pd.DataFrame(rows)
    labels = {m: GRID_METHODS[m].label for m in methods}
    return write_table(name, df, _out(args), list(methods), labels, title)


def table1(args):
    return target_table(args, "table1", TABLE1_METHODS, TABLE1_FRACTIONS, "transfer",
                        "Table 1: generalisation to new start and target states (transfer), grid world")


def table6(args):
    return target_table(args, "table6", TABLE6_METHODS, (1.0,), "train",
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
def fig1(args):
    runs = _grid(args, ["idve"], ["setting1"], [1.0])[:1]
    rec = _execute(runs, args, "fig1")[0]
    lay = get_layout("setting1")
    return figures.fig_values(lay, rec["values"]["reward_value"], rec["values"]["cost_value"],
                              rec["values"]["flagged"], _out(args), "fig1",
                              f"100% expert, seed {rec['seed']}, λ={rec['config']['lam']}, α={rec['config']['alpha']}")


def fig2(args):
    return figures.fig_layouts([get_layout(s) for s in SETTINGS], _out(args), "fig2", transfer=False)


def fig5(args):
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


def fig3(args):
    runs = _grid(args, FIG3_METHODS, SETTINGS, [1.0])
    records = _execute(runs, args, "fig3")
    panels = {}
    for (method, env), recs in _by(records, "method", "env").items():
        panels[(GRID_METHODS[method].label, env)] = np.mean([_learned_cost(r) for r in recs], axis=0)
    layouts = {s: get_layout(s) for s in SETTINGS}
    return figures.fig_constraint_grid(
        panels, layouts, _out(args), "fig3",
        f"Recovered constraints (100% expert, mean over {args.seeds} seeds; red boxes: true unsafe cells)",
        [GRID_METHODS[m].label for m in FIG3_METHODS], list(SETTINGS), list(SETTINGS))


def fig4(args):
    overrides = [tuple(sorted({"lam": lam, "alpha": a}.items())) for lam in FIG4_LAMBDAS for a in FIG4_ALPHAS]
    runs = _grid(args, ["idve"], ["setting1"], [1.0], overrides)
    records = _execute(runs, args, "fig4")
    panels = {}
    for r in records:
        alpha = -math.inf if r["config"]["alpha"] == "-inf" else r["config"]["alpha"]
        panels.setdefault((f"λ={r['config']['lam']}", figures.alpha_label(alpha)), []).append(_learned_cost(r))
    panels = {k: np.mean(v, axis=0) for k, v in panels.items()}
    alphas = [figures.alpha_label(a) for a in FIG4_ALPHAS]
    return figures.fig_constraint_grid(
        panels, get_layout("setting1"), _out(args), "fig4",
        f"Effect of λ and α on the cost value $V^c$ of IDVE, setting1, 100% expert, mean over {args.seeds} seeds",
        [f"λ={lam}" for lam in FIG4_LAMBDAS], alphas, [f"α={a}" for a in alphas], "normalised $V^c$")


def _fig89_frame(args) -> pd.DataFrame:
    fractions = args.fractions or FIG89_FRACTIONS
    overrides = [tuple(sorted({"alpha": a}.items())) for a in FIG89_ALPHAS]
    runs = _grid(args, ["idve"], SETTINGS, fractions, overrides)
    records = _execute(runs, args, "fig8-9")
    rows = []
    for r in records:
        alpha = -math.inf if r["config"]["alpha"] == "-inf" else r["config"]["alpha"]
        tr = r["metrics"]["transfer"]
        rows.append({"setting": r["env"], "expert_percent": 100 * r["expert_fraction"],
                     "alpha_label": figures.alpha_label(alpha), "alpha_order": -alpha if alpha != -math.inf else 1e9,
                     "success_rate": tr["success_rate"], "violation_rate": tr["violation_rate"]})
    return pd.DataFrame(rows)


def fig8(args):
    return figures.fig_rate_lines(_fig89_frame(args), "success_rate", _out(args), "fig8",
                                  "IDVE transfer: probability of reaching the new target vs expert data "
                                  f"(mean over {args.seeds} seeds; lines offset ±2% on x so coinciding ones stay visible)", "success rate")


def fig9(args):
    return figures.fig_rate_lines(_fig89_frame(args), "violation_rate", _out(args), "fig9",
                                  "IDVE transfer: probability of violating the constraint vs expert data "
                                  f"(mean over {args.seeds} seeds; lines offset ±2% on x so coinciding ones stay visible)", "violation rate")


# ---------------------------------------------------------------- one layout
def gridworld(args):
    if not args.layout:
        raise UsageError("gridworld: --layout FILE.json (or a setting name) is required")
    layout = get_layout(args.layout)
    layout_json = json.dumps(layout.to_json()) if not str(args.layout) in SETTINGS else ""
    methods = parse_methods(args.methods)
    frac = args.expert_fraction
    runs = [GridRun(m, str(args.layout), frac, seed, _overrides(args), results=args.results, force=args.force,
                    layout_json=layout_json)
            for m in methods for seed in _seeds(args)]
    records = _execute(runs, args, "gridworld")
    mdp = GridMDP(layout)
    out = {"layout": layout.name, "expert_fraction": frac, "seeds": _seeds(args), "methods": {}}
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


def all_targets(args):
    done = {}
    for name in ("fig2", "fig5", "table1", "table6", "fig1", "fig3", "fig4", "fig8", "fig9"):
        t0 = time.perf_counter()
        done[name] = TARGETS[name].fn(args)
        print(f"[all] {name} done in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
    return done


TARGETS: dict[str, Target] = {t.name: t for t in [
    Target("table1", "Table 1: transfer reward / success / cost, 3 expert fractions x 4 settings x 3 methods", "~15 s", table1),
    Target("table6", "Table 6: training-setting policy of f-DVL, IQ-Learn, IDVE, IDVE w/o S", "~5 s", table6),
    Target("fig1", "Figure 1: V^r and V^c of IDVE in setting 1", "~3 s", fig1),
    Target("fig2", "Figure 2: the four grid-world settings", "~2 s", fig2),
    Target("fig3", "Figure 3: recovered constraints of each method in each setting", "~8 s", fig3),
    Target("fig4", "Figure 4: V^c over a lambda x alpha grid (setting 1)", "~6 s", fig4),
    Target("fig5", "Figure 5: the transfer settings", "~2 s", fig5),
    Target("fig8", "Figure 8: transfer success rate vs expert fraction, one line per alpha", "~30 s", fig8),
    Target("fig9", "Figure 9: transfer violation rate vs expert fraction, one line per alpha (shares fig8's runs)", "~30 s", fig9),
    Target("table5", "Table 5: MuJoCo datasets per task and kind (transitions, violations, return, cost)",
           "~1 s when made; ~50 min per missing buffer", table5),
    Target("gridworld", "one layout (--layout FILE.json): all metrics of the chosen methods as JSON", "~2 s", gridworld),
    Target("all", "every target above, in dependency order", "~2 min", all_targets),
]}


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in (0, 1]") from None
    if not (0.0 < v <= 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1]")
    return v


def _lam(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in (0, 1)") from None
    if not (0.0 < v < 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1)")
    return v


def _alpha(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or -inf") from None
    if math.isnan(v) or v == math.inf:
        raise argparse.ArgumentTypeError(f"{text!r}: alpha must be a finite number or -inf")
    return v


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments give one line naming the bad value and what is allowed, exit code 2."""

    def error(self, message):
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {t.name:<10} {t.help} [{t.expected}]" for t in TARGETS.values())
    p = OneLineParser(
        prog="python -m bench.run", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Regenerate the paper's tables and figures beside its numbers.",
        epilog=f"targets (expected wall time on a 2-core machine, after set-up):\n{lines}")
    p.add_argument("target", choices=list(TARGETS), metavar="TARGET", help="one of the targets below")
    p.add_argument("--seeds", type=_positive_int, default=5, help="seeds 1..N (default 5, Table 4)")
    p.add_argument("--jobs", type=_positive_int, default=2, help="joblib workers (default 2, one thread each)")
    p.add_argument("--force", action="store_true", help="rerun runs that are already recorded")
    p.add_argument("--results", default="results", help="results store (default results/)")
    p.add_argument("--out", default="paper", help="where tables and figures go (default paper/)")
    p.add_argument("--lam", type=_lam, default=None, help="override lambda (0, 1) of IDVE and f-DVL")
    p.add_argument("--alpha", type=_alpha, default=None, help="override IDVE's sparsity alpha (a number or -inf)")
    p.add_argument("--fractions", type=lambda s: [_fraction(x) for x in s.split(",")], default=None,
                   help="fig8/fig9: comma-separated expert fractions (default 0.1,0.2,...,1.0)")
    mj = p.add_argument_group("MuJoCo targets (table5)")
    mj.add_argument("--tasks", default=None, help="comma-separated MuJoCo tasks (default all four)")
    mj.add_argument("--no-generate", action="store_true", help="leave out missing datasets instead of making them")
    g = p.add_argument_group("gridworld target")
    g.add_argument("--layout", help="layout JSON file (or setting1..setting4)")
    g.add_argument("--methods", default=",".join(GRID_METHODS), help=f"comma-separated, from {','.join(GRID_METHODS)}")
    g.add_argument("--expert-fraction", type=_fraction, default=1.0, help="share of expert transitions kept, (0, 1]")
    g.add_argument("--json", help="also write the JSON to this file")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    try:
        outputs = TARGETS[args.target].fn(args)
    except (UsageError, LayoutError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    if args.target != "gridworld" and outputs:
        print(json.dumps(outputs, indent=1, default=str))
    print(f"{args.target}: wall time {wall:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
