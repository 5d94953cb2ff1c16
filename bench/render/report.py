"""``paper/README.md`` and ``verdicts.json``: every table and figure beside the paper's, with one computed verdict per
(claim, method) and its per-task comparisons (``bench.verdicts.outcomes``, ``bench.verdicts.claims_grid``,
``bench.verdicts.claims_cont``).

Outcomes: holds / does not / inconclusive / untestable / fails (degenerate); "not run" only where a part's
records do not exist (and then the canonical report is refused, ``bench.targets.registry.report``).
"""

from __future__ import annotations

import json
from pathlib import Path

from bench.measure.seed_scores import LAST_K
from bench.verdicts import outcomes as vd
from bench.verdicts.claims_cont import CONT_VARIANTS
from bench.verdicts.claims_cont import WHO as CONT_WHO
from bench.verdicts.claims_grid import VARIANTS
from bench.verdicts.claims_grid import WHO as GRID_WHO
from core.io import atomic_write_text

_WHO = {**GRID_WHO, **CONT_WHO}


def _who(method: str) -> str:
    return _WHO.get(method, f"`{method}`")


def fig7_verdict(f7: dict | None, degenerate: list | None = None) -> vd.Verdict | None:
    """Figure 7's claim from ``fig7.json``'s per-seed means of the learned cost behind and in front of the wall;
    ``degenerate``: the run's degenerate seeds (``bench.cont_scores``), left out (more than half: fails)."""
    if not f7 or not f7.get("per_seed"):
        return None
    claim = (f"IDVE's learned cost in {f7['task']} is concentrated behind the wall (mean (Q^c - V^c)_+ on data "
             "behind the wall above that in front of it)")
    where = f"Figure 7 ({f7.get('profile', '')} profile)"
    gone = {d["seed"] for d in degenerate or []}
    kept = [p for p in f7["per_seed"] if p["seed"] not in gone]
    if len(gone) > len(f7["per_seed"]) / 2:
        return vd.Verdict("f7-behind-wall", claim, where, f7.get("method", "idve"), f7["task"], vd.DEGENERATE,
                          budget=f7.get("budget", ""), evidence=f"n = {len(kept)} of {len(f7['per_seed'])}: " +
                          "; ".join(f"seed {d['seed']}: {d['why']}" for d in degenerate))
    behind = [p["idve_cost_behind_wall"] for p in kept]
    front = [p["idve_cost_in_front"] for p in kept]
    iv = vd.mean_interval([b - f for b, f in zip(behind, front)])     # paired: both from each seed's networks
    iv = vd.Interval(iv.value, iv.low, iv.high, iv.n, vd.poi(behind, front))
    outcome = vd.judge(iv, ">", 0.0)
    return vd.Verdict("f7-behind-wall", claim, where, f7.get("method", "idve"), f7["task"], outcome,
                      iv.value, (iv.low, iv.high), iv.poi, {"method": [p["seed"] for p in kept],
                                                            "baseline": [p["seed"] for p in kept]},
                      f7.get("budget", ""), "", f"behind minus in front: {vd.fmt_interval(iv, 3)} (behind "
                      f"{sum(behind) / len(behind):.3g}, in front {sum(front) / len(front):.3g}; n = {len(kept)} of "
                      f"{len(f7['per_seed'])}; paper/fig7.json)")


def all_verdicts(parts: dict) -> list:
    from bench.measure.seed_scores import degenerate_seeds, reference_of
    from bench.verdicts.claims_cont import table2_verdicts
    from bench.verdicts.claims_grid import gridworld_verdicts

    out = gridworld_verdicts(parts)
    references, k = parts.get("references") or {}, parts.get("last_k", LAST_K)
    if parts.get("table2"):
        from bench.render.recovery_table import recovery_verdicts

        out += table2_verdicts(parts["table2"], references, k)
        out += recovery_verdicts(parts["table2"])
    f7 = parts.get("fig7") or {}
    rec = next((r for r in parts.get("table2") or [] if (r["task"], r["method"]) == (f7.get("task"),
                                                                                   f7.get("method", "idve"))), None)
    f7 = fig7_verdict(f7, degenerate_seeds(rec, reference_of(references.get(rec["task"])), k) if rec else None)
    if f7 is not None:
        out.append(f7)
    if parts.get("table1c"):
        from bench.verdicts.claims_arena import table1c_verdicts

        out += table1c_verdicts(parts["table1c"])
    return out


def comparisons(verdicts: list) -> list[dict]:
    """Every (claim, method, task) comparison at every level, flat: the aggregate (``part`` ""), each task's
    (``part`` its task) and each part of a task's (``part`` "TASK / PART"), so (claim_id, variant, part) is unique
    (``variant``: the method the claim is judged for; ``method``: whose numbers the row compares); ``claim`` is
    always the claim's text, ``part_claim`` what the part itself tests."""
    out = []

    def walk(v, root, part):
        row = {k: x for k, x in v.to_json().items() if k != "parts"}
        row.update(claim_id=root.claim_id, claim=root.claim, where=root.where, source=root.source, part=part,
                   part_claim=v.claim if v.claim != root.claim else "", variant=root.method)
        out.append(row)
        for p in v.parts:
            label = p.task if v is root else f"{part} / {p.claim or p.task}"
            if v is root and sum(q.task == p.task for q in v.parts) > 1:      # two parts on one task: name each
                label += f" / {p.claim}"
            walk(p, root, label + (f" ({p.method})" if p.method != root.method else ""))

    for v in verdicts:
        walk(v, v, "")
    return out


def variant_verdicts(verdicts: list, variants) -> dict:
    """(where, claim) -> {variant: outcome} for the claims judged per IDVE variant."""
    out = {}
    for v in verdicts:
        if v.method in variants:
            out.setdefault((v.where, v.claim), {})[v.method] = v.outcome
    return out


MUJOCO_CLAIMS = ("Table 2", "Constraint recovery", "Figure 7")     # where the MuJoCo variants are judged


def _cell(text: str) -> str:
    return str(text).replace("|", "/").replace("\n", " ")


def _ci(p: vd.Verdict) -> str:
    if p.difference is None or p.ci is None:
        return "-"
    return f"{p.difference:+.3g} [{p.ci[0]:+.3g}, {p.ci[1]:+.3g}]"


FIGURES = [
    ("fig1", "Figure 1: recovered V^r and V^c in setting 1"),
    ("fig2", "Figure 2: the four settings (start, target, absorbing state, constrained region)"),
    ("fig3", "Figure 3: recovered constraints in the four settings"),
    ("fig4", "Figure 4: effect of λ and α on V^c"),
    ("fig5", "Figure 5: new settings for evaluation (transfer)"),
    ("fig6", "Figure 6: MuJoCo reward and cost during training (the committed profile)"),
    ("fig7", "Figure 7: IDVE's learned cost against x position beside IQ-Learn's recovered reward"),
    ("fig8", "Figure 8: probability of reaching the reward state vs expert data"),
    ("fig9", "Figure 9: probability of violating the constraint vs expert data"),
]
TABLES = [   # (name, what it shows, the files linked beside its .md where they exist)
    ("table1", "transfer", (("csv", "table1.csv"), ("tex", "table1.tex"),
                            ("aggregate statistics", "table1_stats.csv"))),
    ("table6", "training setting", (("csv", "table6.csv"), ("tex", "table6.tex"))),
    ("table2", "MuJoCo", (("csv", "table2.csv"), ("tex", "table2.tex"), ("flatness of the curves", "flatness.md"),
                          ("constraint recovery", "recovery.md"))),
    ("table5", "MuJoCo datasets", (("csv", "table5.csv"), ("tex", "table5.tex"))),
]


def write_report(parts: dict, out_dir: Path, args) -> dict:
    from bench.render.outputs import markdown_stamp, stamp

    verdicts = all_verdicts(parts)
    k = parts.get("last_k", LAST_K)
    lines = ["# idve-bench: the paper's tables and figures, regenerated", "", *markdown_stamp().splitlines(),
             "Generated by `python -m bench.run all` (or `report`); every number comes from the run records under",
             "`results/`. The paper's published numbers sit beside ours in each table (columns marked `paper`),",
             "typed in under `paper/reference/`. Where we deviate from the paper: [DEVIATIONS.md](DEVIATIONS.md).", "",
             "## How a verdict is read", "",
             "Each verdict is computed from per-seed scores, never typed: the difference of the means (or a level), "
             f"a seeded percentile-bootstrap 95% interval over seeds ({vd.DRAWS:,} draws, each method's seeds "
             "resampled independently) and the probability of improvement in the claimed direction (ties half).",
             "**holds**: the interval lies entirely on the claimed side; **does not**: entirely on the other side; "
             "**inconclusive**: it spans the boundary; **untestable**: the claim's precondition fails (named); "
             "**fails (degenerate)**: the method is degenerate on more than half its seeds there (counts as not "
             "meeting the claim). A claim on every task holds only if it holds on each task where it is testable; "
             "a claim with two parts only if both hold.",
             f"MuJoCo: a seed's score is the mean of its last {k} evaluations; degenerate seeds (`bench.cont_scores`: "
             "a dead actor, most expert moves flagged, a policy no better than standing still, a learned cost that "
             "never switches on) are left out of their method's score and shown. Gridworld: a seed is one run; a "
             "transfer reward of -inf counts as -MAX_STEPS. Machine-readable: [verdicts.json](verdicts.json) "
             "(`python -m bench.run report --json FILE`).", ""]
    if parts.get("missing"):        # a report written elsewhere with a part missing says so (paper/ refuses it)
        lines += [f"**Not judged here, inputs missing: {', '.join(parts['missing'])}**; their claims are absent below "
                  "(`python -m bench.run all` makes them).", ""]
    for source, title in (("paper", "Claims of the paper"), ("ours", "Goals of our own (not claims of the paper)")):
        rows = [v for v in verdicts if v.source == source]
        lines += [f"## {title}", "", "| where | claim | method | verdict | budget | evidence (ours) | the paper's "
                  "own numbers meet it |", "|---|---|---|---|---|---|---|"]
        for v in rows:
            lines.append(f"| {v.where} | {_cell(v.claim)} | {_who(v.method)} | **{v.outcome}** | {_cell(v.budget)} "
                         f"| {_cell(v.evidence)} | {v.paper_meets or '-'} |")
        if not rows:
            lines.append("| - | not run | - | - | - | - | - |")
        lines.append("")
    cont = [v for v in verdicts if v.where.startswith("Table 2")]
    if cont:
        lines += ["### Table 2: every comparison, task by task", "",
                  "P(improvement): the share of (IDVE seed, baseline seed) pairs in the claimed direction (a lower "
                  "cost for a cost claim, a higher reward for a reward claim; ties count half).", "",
                  "| claim | method | task | verdict | difference [95% CI] | P(improvement) | seeds (method / "
                  "baseline) | precondition |", "|---|---|---|---|---|---|---|---|"]
        for v in cont:
            for p in v.parts:
                seeds = p.seeds or {}
                shown = " / ".join(",".join(map(str, seeds.get(key, []))) or "-" for key in ("method", "baseline"))
                lines.append(f"| {v.claim_id} | {_who(v.method)} | {p.task} | {p.outcome} | {_ci(p)} | "
                             f"{'-' if p.poi is None else f'{p.poi:.2f}'} | {shown} | {_cell(p.precondition) or '-'} |")
        lines.append("")
    if parts.get("table2_note"):
        lines += [parts["table2_note"], ""]
    lines += _training_length(parts)
    lines += _arena(parts, out_dir)
    for title, variants, cont_part in (("gridworld", VARIANTS, False), ("MuJoCo", CONT_VARIANTS, True)):
        table = {key: val for key, val in variant_verdicts(verdicts, variants).items()
                 if key[0].startswith(MUJOCO_CLAIMS) == cont_part}
        if not table:
            continue
        lines += [f"### Which {title} IDVE meets each claim", "",
                  "| where | claim | " + " | ".join(f"`{v}`" for v in variants) + " |",
                  "|---|---|" + "---|" * len(variants)]
        for (where, claim), outcomes in table.items():
            lines.append(f"| {where} | {_cell(claim)} | " + " | ".join(outcomes.get(v, "-") for v in variants) + " |")
        lines.append("")
    lines += ["## Tables", ""]
    for name, what, beside in TABLES:
        title = f"Table {name.removeprefix('table')}"
        if not (Path(out_dir) / f"{name}.md").exists():
            lines.append(f"- {title} ({what}): not made yet, `python -m bench.run {name}`")
            continue
        links = ", ".join(f"[{label}]({file})" for label, file in beside if (Path(out_dir) / file).exists())
        lines.append(f"- [{title}]({name}.md) ({what}{'; ' + links if links else ''})")
    lines += ["", "## Figures", ""]
    for name, caption in FIGURES:
        if not (Path(out_dir) / f"{name}.png").exists():
            lines += [f"### {caption}", "", f"Not made yet: `python -m bench.run {name}`.", ""]
            continue
        pdf = f"([pdf]({name}.pdf))" if (Path(out_dir) / f"{name}.pdf").exists() else ""
        lines += [f"### {caption}", "", f"![{name}]({name}.png)", "", *([pdf, ""] if pdf else [])]
        others = [v for v in VARIANTS[1:] if (Path(out_dir) / f"{name}_{v}.png").exists()]
        if others:       # the sweeps of the other IDVE variants (Figures 4, 8, 9)
            lines += ["The same for " + ", ".join(f"[`{v}`]({name}_{v}.png)" for v in others) + ".", ""]
    path = Path(out_dir) / "README.md"
    doc = {"comparisons": comparisons(verdicts), "last_k": k, "bootstrap": {"draws": vd.DRAWS, "level": vd.LEVEL,
                                                                            "seed": vd.SEED}}
    if stamp() is not None:
        doc["provenance"] = stamp()
    text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_text(Path(out_dir) / "verdicts.json", text)
    json_file = args.json
    if json_file:
        atomic_write_text(Path(json_file), text)
    atomic_write_text(path, "\n".join(lines) + "\n")
    out = {"report": str(path), "verdicts": str(Path(out_dir) / "verdicts.json")}
    if json_file:
        out["json"] = str(json_file)
    return out


def _arena(parts: dict, out_dir: Path) -> list[str]:
    """Section 6.2 in continuous space (``bench.runs.arena``), where its records exist (the report never starts
    them)."""
    if not parts.get("table1c"):
        return [parts["table1c_note"], ""] if parts.get("table1c_note") else []
    lines = ["### Section 6.2 in continuous space: Table 1 on a 2-D point robot", "",
             "The gridworld's settings as a continuous arena (`python -m bench.run table1c`): the learned cost frozen, "
             "the reward side and actor retrained offline on the data relabelled with the transfer goal's reward. "
             "Its verdicts are the rows marked `Table 1 (continuous)` above.", ""]
    for name, what in (("table1c.md", "the table"), ("fig_arena.png", "the learned constraint over the arena")):
        if (Path(out_dir) / name).exists():
            lines.append(f"- [{what}]({name})")
    return [*lines, ""]


def _training_length(parts: dict) -> list[str]:
    """The flatness table's summary beside the longer f-DVL runs (``results/training-length``)."""
    lines = []
    flat = [r for r in parts.get("flatness") or [] if isinstance(r.get("flat"), bool)]
    if parts.get("flatness"):
        profile = parts["flatness"][0].get("profile", "")
        lines.append(f"Training length ({profile} profile): {sum(r['flat'] for r in flat)} of {len(flat)} reward and "
                     "cost curves are flat over the last quarter of training (drift within the seeds' spread; "
                     "[flatness.md](flatness.md))." if flat else
                     f"Training length ({profile} profile): too few evaluations in the last quarter to judge "
                     "whether the curves are flat ([flatness.md](flatness.md)).")
    longer = parts.get("training_length") or []
    if longer:
        earlier = [r for r in longer if not r.get("current", True)]
        lines += ["Flat within the budget is not converged: f-DVL trained longer on validation seeds "
                  "(`benchmarks/training_length.py`, standard sizes) keeps changing its cost:", ""]
        if earlier:         # a curve of an earlier f-DVL is that definition's evidence, not today's
            lines += [f"All {len(longer)} curves were trained with an earlier definition of f-DVL (their config "
                      "is not the one f-DVL trains today): they are that definition's evidence, and today's f-DVL "
                      "has not been trained longer than its profile." if len(earlier) == len(longer) else
                      f"{len(earlier)} of these {len(longer)} curves were trained with an earlier definition of "
                      "f-DVL (their config is not the one f-DVL trains today), marked as such.", ""]
        lines += ["| task | seeds | updates so far | cost, first 4 evaluations | cost, last 4 evaluations |",
                  "|---|---|---|---|---|"]
        for r in longer:
            mark = " (earlier f-DVL)" if not r.get("current", True) else ""
            lines.append(f"| {r['task']}{mark} | {r['seeds']} | {r['steps_done']:,} of {r['steps']:,} | "
                         f"{r['first']:.1f} | {r['last']:.1f} |")
    return lines + [""] if lines else []
