"""The gridworld targets: Tables 1 and 6, Figures 1-5, 8, 9 and one user layout (``gridworld``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from algorithms.passport import label_of, tagged
from algorithms.tabular.registry import METHODS as GRID_METHODS
from bench.execution import plan
from bench.execution.plan import _by, _grid, _out, _overrides, _seeds
from bench.options.checks import UsageError
from bench.render import figures
from bench.render.outputs import stamp
from bench.render.tables import long_rows, write_table
from bench.runs.gridworld import GridRun, aggregate, alpha_of
from bench.verdicts.stats import probability_of_improvement_ci, stratified_bootstrap_ci
from core.io import atomic_write_text, strict_jsonable
from envs.gridworld import SETTINGS, GridMDP, get_layout

if TYPE_CHECKING:
    import pandas as pd

TABLE1_FRACTIONS = (0.1, 0.5, 1.0)
# each target's methods: the registry entries tagged with its name, in their places (algorithms.passport)
TABLE1_METHODS = tagged(GRID_METHODS, "table1")
TABLE6_METHODS = tagged(GRID_METHODS, "table6")
FIG3_METHODS = tagged(GRID_METHODS, "fig3")
FIG4_LAMBDAS = (0.4, 0.45, 0.5, 0.55)
FIG4_ALPHAS = (0.0, -1.0, -2.0, -5.0, -math.inf)
FIG89_ALPHAS = (1.0, 0.0, -1.0, -5.0, -math.inf)
FIG89_FRACTIONS = tuple(round(0.1 * k, 1) for k in range(1, 11))
# Figures 4, 8, 9 sweep the methods tagged for them (the IDVE variants, each judged on its own,
# bench.verdicts.claims_grid); figN.png is the paper's `idve`, figN_<method>.png each other one
FIG4_METHODS = tagged(GRID_METHODS, "fig4")
FIG89_METHODS = tagged(GRID_METHODS, "fig8")       # Figure 9 reads Figure 8's runs


def _per_variant(records, render) -> list[str]:
    files = []
    for variant in dict.fromkeys(r["method"] for r in records):
        recs = [r for r in records if r["method"] == variant]
        if recs:
            files += render(variant, recs, "" if variant == "idve" else f"_{variant}")
    return files


def seeds_text(n: int) -> str:
    """``5 seeds``, ``1 seed``."""
    return f"{n} seed{'' if n == 1 else 's'}"


# ---------------------------------------------------------------- tables
def table_runs(methods, fractions):
    """A table's runs: of its tagged ``methods``, or of ``--methods`` where given."""
    return lambda args: _grid(args, parse_methods(args.methods, methods), SETTINGS, fractions)


def target_table(args, records, name: str, methods, part: str, title: str) -> dict:
    import pandas as pd
    rows = []
    for (method, env, frac), recs in sorted(_by(records, "method", "env", "expert_fraction").items()):
        agg = aggregate(recs, part)
        if agg:
            rows += long_rows(env, frac, method, agg)
    df = pd.DataFrame(rows)
    methods = parse_methods(args.methods, methods)
    labels = {m: label_of(GRID_METHODS, m) for m in methods}
    stats = stats_table(records, methods, part)
    return write_table(name, df, _out(args), list(methods), labels, title, stats=stats)


def stats_table(records, methods, part: str) -> pd.DataFrame:
    """Per expert fraction: IQM of each method's safe success rate (reached the goal without a
    violation) over settings x seeds with a 95% stratified-bootstrap CI (strata: settings), and
    IDVE's probability of improvement over each other method."""
    import pandas as pd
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
                rows.append(
                    {
                        "expert_fraction": frac,
                        "method": f"idve>{method}",
                        "statistic": "probability_of_improvement",
                        "metric": "safe_success_rate",
                        "value": point,
                        "low": lo,
                        "high": hi,
                        "n_runs": sum(len(v) for v in scores[method].values()),
                    }
                )
    return pd.DataFrame(rows)


def table1(args, records):
    return target_table(args, records, "table1", TABLE1_METHODS, "transfer",
                        "Table 1: generalisation to new start and target states (transfer), grid world")


def table6(args, records):
    return target_table(args, records, "table6", TABLE6_METHODS, "train",
                        "Table 6: learned policy in the training setting, 100% expert data")


# ---------------------------------------------------------------- figures
def _fig1_runs(args):
    """IDVE's first seed at 100% expert on setting 1, or on ``--layout`` (a setting or a layout file)."""
    name = str(args.layout) if args.layout else "setting1"
    layout_json = json.dumps(get_layout(name).to_json()) if name not in SETTINGS else ""
    return [GridRun("idve", name, 1.0, 1, _overrides(args, "idve"), results=args.results, force=args.force,
                    layout_json=layout_json)]


def fig1(args, records):
    rec = records[0]
    lay = get_layout(str(args.layout) if args.layout else "setting1")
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
        panels[(label_of(GRID_METHODS, method), env)] = np.mean([_learned_cost(r) for r in recs], axis=0)
    layouts = {s: get_layout(s) for s in SETTINGS}
    return figures.fig_constraint_grid(
        panels, layouts, _out(args), "fig3",
        f"Recovered constraints (100% expert, mean over {seeds_text(args.seeds)}; red boxes: true unsafe cells)",
        [label_of(GRID_METHODS, m) for m in FIG3_METHODS], list(SETTINGS), list(SETTINGS))


def _fig4_runs(args):
    overrides = [{"lam": lam, "alpha": a} for lam in FIG4_LAMBDAS for a in FIG4_ALPHAS]
    return _grid(args, list(FIG4_METHODS), ["setting1"], [1.0], overrides)


def fig4(args, records):
    def render(variant, recs, suffix):
        panels = {}
        for r in recs:
            panels.setdefault((f"λ={r['config']['lam']}", figures.alpha_label(alpha_of(r))), []).append(
                _learned_cost(r))
        panels = {k: np.mean(v, axis=0) for k, v in panels.items()}
        alphas = [figures.alpha_label(a) for a in FIG4_ALPHAS]
        who = "IDVE" if variant == "idve" else label_of(GRID_METHODS, variant)
        return figures.fig_constraint_grid(
            panels, get_layout("setting1"), _out(args), f"fig4{suffix}",
            f"Effect of λ and α on the cost value $V^c$ of {who}, setting1, 100% expert, "
            f"mean over {seeds_text(args.seeds)}",
            [f"λ={lam}" for lam in FIG4_LAMBDAS], alphas, [f"α={a}" for a in alphas], "normalised $V^c$")

    return _per_variant(records, render)


def _fig89_runs(args):
    fractions = args.fractions or FIG89_FRACTIONS
    overrides = [{"alpha": a} for a in FIG89_ALPHAS]
    return _grid(args, list(FIG89_METHODS), SETTINGS, fractions, overrides)


def _fig89_frame(records) -> pd.DataFrame:
    import pandas as pd
    rows = []
    for r in records:
        alpha = alpha_of(r)
        tr = r["metrics"]["transfer"]
        rows.append({"setting": r["env"], "expert_percent": 100 * r["expert_fraction"], "alpha": alpha,
                     "alpha_label": figures.alpha_label(alpha), "alpha_order": -alpha if alpha != -math.inf else 1e9,
                     "success_rate": tr["success_rate"], "violation_rate": tr["violation_rate"]})
    return pd.DataFrame(rows)


def _fig89(args, records, metric: str, name: str, what: str):
    """Figures 8 and 9: one transfer rate of each IDVE variant against the expert fraction, one line per alpha."""
    def render(variant, recs, suffix):
        who = "IDVE" if variant == "idve" else label_of(GRID_METHODS, variant)
        return figures.fig_rate_lines(
            _fig89_frame(recs), metric, _out(args), f"{name}{suffix}",
            f"{who} transfer: probability of {what} vs expert data "
            f"(mean over {seeds_text(args.seeds)}; lines offset by up to ±2 points on x so coinciding ones stay "
            "visible)",
            metric.replace("_", " "),
        )

    return _per_variant(records, render)


def fig8(args, records):
    return _fig89(args, records, "success_rate", "fig8", "reaching the new target")


def fig9(args, records):
    return _fig89(args, records, "violation_rate", "fig9", "violating the constraint")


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


AGGREGATION = {
    "flagged": "majority vote over seeds: a cell is listed when at least half of the seeds flag it "
               "(flagged_per_seed: each seed's own cells)",
    "precision, recall, iou, n_flagged": "mean and std over seeds of each seed's own value (seeds where it is "
                                         "undefined, null, are left out)",
    "reward, success_rate, violation_rate": "mean and std over seeds (per_seed: each seed); a reward is null with "
                                            "reward_reached false when a rollout never reaches the goal",
}


def _spread(vals) -> dict:
    """Mean and std (ddof = 1; None with fewer than two) of the finite values (None when there are none)."""
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return {"mean": float(np.mean(vals)) if vals else None,
            "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else None}


def _part(recs, part: str) -> dict | None:
    """A metrics block over seeds, strict JSON: per seed and mean / std; a reward of -inf is null plus
    ``reward_reached: false``."""
    blocks = [(r["seed"], r["metrics"][part]) for r in recs if r["metrics"].get(part) is not None]
    if not blocks:
        return None
    per_seed = []
    for seed, b in blocks:
        reached = bool(math.isfinite(b["reward"]))
        per_seed.append({"seed": seed, "reward": b["reward"] if reached else None, "reward_reached": reached,
                         "success_rate": b["success_rate"], "violation_rate": b["violation_rate"]})
    out = {"reward_reached": all(p["reward_reached"] for p in per_seed)}
    for k in ("reward", "success_rate", "violation_rate"):
        sp = _spread([p[k] for p in per_seed])
        out[k] = sp["mean"] if (k != "reward" or out["reward_reached"]) else None
        out[k + "_std"] = sp["std"] if (k != "reward" or out["reward_reached"]) else None
    out["per_seed"] = per_seed
    return out


def gridworld(args, records):
    """One layout: strict JSON of every method (per seed, mean, std; how each is aggregated) and its figures
    (the layout, IDVE's V^r / V^c, each method's learned cost and flagged cells) in the output folder. With
    ``--json FILE`` stdout is one summary line; without, the JSON."""
    layout = get_layout(args.layout)
    methods = parse_methods(args.methods)
    mdp = GridMDP(layout)
    out = {"layout": layout.name, "expert_fraction": args.expert_fraction, "seeds": _seeds(args),
           "aggregation": AGGREGATION, "methods": {}}
    panels, flagged_by = {}, {}
    for method in methods:
        recs = sorted((r for r in records if r["method"] == method), key=lambda r: r["seed"])
        if not recs:
            out["methods"][method] = {"error": f"every run failed; see {args.results}/"}
            continue
        counts = np.zeros(mdp.n_states)
        for r in recs:
            for cell in r["values"]["flagged"]:
                counts[mdp.state(cell)] += 1
        constraint = {}
        for k in ("precision", "recall", "iou", "n_flagged"):
            sp = _spread([r["metrics"]["constraint"][k] for r in recs])
            constraint[k], constraint[k + "_std"] = sp["mean"], sp["std"]
        constraint["flagged"] = [list(mdp.cell(s)) for s in np.flatnonzero(counts >= len(recs) / 2)]
        constraint["flagged_per_seed"] = {str(r["seed"]): r["values"]["flagged"] for r in recs}
        out["methods"][method] = {"train": _part(recs, "train"),
                                  "transfer": _part(recs, "transfer") if layout.has_transfer else None,
                                  "constraint": constraint}
        panels[label_of(GRID_METHODS, method)] = np.mean([_learned_cost(r) for r in recs], axis=0)
        flagged_by[label_of(GRID_METHODS, method)] = constraint["flagged"]
    if stamp() is not None:
        out["provenance"] = stamp()
    out_dir = _out(args)
    files = figures.fig_layout_panel(layout, out_dir, f"{layout.name}_layout")
    # V^r and V^c of the first method asked for that learns a cost value (an IDVE variant)
    with_cost = [m for m in methods if any(r["method"] == m and r["values"].get("cost_value") is not None
                                           for r in records)]
    if with_cost:
        shown = with_cost[0]
        idve = sorted((r for r in records if r["method"] == shown), key=lambda r: r["seed"])
        vr = np.mean([r["values"]["reward_value"] for r in idve], axis=0)
        vc = np.mean([r["values"]["cost_value"] for r in idve], axis=0)
        files += figures.fig_values(layout, vr, vc, out["methods"][shown]["constraint"]["flagged"], out_dir,
                                    f"{layout.name}_values",
                                    f"{shown}, mean over {seeds_text(len(idve))}; flagged: majority vote")
    if panels:
        files += figures.fig_flagged(panels, flagged_by, layout, out_dir, f"{layout.name}_constraints",
                                     f"{layout.name}: learned cost (normalised, mean over seeds) and flagged cells "
                                     "(cyan, majority vote over seeds); red boxes: true unsafe cells")
    out["figures"] = files
    text = json.dumps(strict_jsonable(out), indent=1, allow_nan=False)
    if args.json:
        atomic_write_text(Path(args.json), text + "\n")
        print(summary_line(out, args.json))
    else:
        print(text)
    return {"json": args.json, "figures": files} if args.json else {"figures": files}


def summary_line(out: dict, json_path: str) -> str:
    """One line: each method's transfer (or training) success and cost, where the JSON and the figures went."""
    parts = []
    for m, v in out["methods"].items():
        block = v.get("transfer") or v.get("train")
        if block is None:
            parts.append(f"{m} failed")
            continue
        parts.append(f"{m} success {100 * block['success_rate']:.0f}% cost {100 * block['violation_rate']:.0f}%")
    where = "transfer" if any(v.get("transfer") for v in out["methods"].values()) else "train"
    n = len(out["seeds"])
    folders = sorted({str(Path(f).parent) for f in out.get("figures", [])})
    figures = f"; figures in {', '.join(folders)}/" if folders else ""
    return (f"gridworld {out['layout']} ({where}, {seeds_text(n)}): " + "; ".join(parts)
            + f" -> {json_path}{figures}")


def parse_methods(text: str | None, default=None) -> list[str]:
    """``--methods`` for the gridworld targets (default: ``default``, else every tabular method)."""
    return plan.parse_methods(text, GRID_METHODS, "tabular", GRID_METHODS if default is None else default)
