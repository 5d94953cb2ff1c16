"""``paper/README.md``: every table and figure beside the paper's, with one verdict per claim.

A verdict is computed from the run records: ``holds``, ``does not`` (with the numbers that
decide), or ``not run`` (no records, e.g. the MuJoCo half before it exists).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.gridworld import alpha_of
from core.io import atomic_write_text
from envs.gridworld import SETTINGS


def _mean(records, fn):
    vals = [fn(r) for r in records]
    return float(np.mean(vals)) if vals else float("nan")


def _select(records, **kw):
    out = []
    for r in records:
        ok = True
        for k, v in kw.items():
            got = alpha_of(r) if k == "alpha" else r["config"].get(k) if k == "lam" else r[k]
            if got != v:
                ok = False
                break
        if ok:
            out.append(r)
    return out


def _transfer(rec, key):
    return rec["metrics"]["transfer"][key]


def table2_from_csv(path: Path, profile: str) -> list[dict]:
    """Pseudo-records ``{task, method, profile, final: {mean: {metric: value}}}`` from the ``ours`` rows of a written
    ``table2.csv`` of ``profile`` (empty when there is none)."""
    import pandas as pd

    path = Path(path)
    if not path.exists():
        return []
    df = pd.read_csv(path)
    df = df[(df.source == "ours") & (df.profile == profile)]
    out = []
    for (task, method), g in df.groupby(["task", "method"], sort=False):
        out.append({"task": task, "method": method, "profile": profile,
                    "final": {"mean": {m: float(v) for m, v in zip(g.metric, g.value)}}})
    return out


# the gridworld IDVE rows, each judged on its own: the paper as written, the authors' code, our gap rule
VARIANTS = ("idve", "idve_code", "idve_gap")            # gridworld
CONT_VARIANTS = ("idve", "idve_code", "idve_floor")     # MuJoCo (Table 2)
_WHO = {"idve": "`idve` (paper)", "idve_code": "`idve_code` (authors' code)", "idve_gap": "`idve_gap` (ours)",
        "idve_floor": "`idve_floor` (ours)"}


def _who(method: str) -> str:
    return _WHO.get(method, f"`{method}`")


def claims(parts: dict) -> list[tuple[str, str, str, str]]:
    """(where, claim, verdict, evidence) for each claim of the paper."""
    out = []
    t1, t6, f3, f4, f8 = (parts.get(k, []) for k in ("table1", "table6", "fig3", "fig4", "fig8"))

    def add(where, claim, condition, evidence, have):
        out.append(
            (where, claim, ("holds" if condition else "does not") if have else "not run", evidence if have else "")
        )

    for v in VARIANTS:
        full = _select(t1, method=v, expert_fraction=1.0)
        per = {s: (_mean(_select(full, env=s), lambda r: _transfer(r, "success_rate")),
                   _mean(_select(full, env=s), lambda r: _transfer(r, "violation_rate")),
                   _mean(_select(full, env=s), lambda r: _transfer(r, "reward"))) for s in SETTINGS}
        add("Table 1", f"{_who(v)}: with 100% expert data IDVE reaches the new target without violating in every "
            "setting",
            all(x[0] == 1 and x[1] == 0 for x in per.values()),
            "; ".join(f"{s}: success {x[0]:.0%}, cost {x[1]:.0%}, reward {x[2]:.1f}" for s, x in per.items()),
            bool(full))

    fdvl = _select(t1, method="fdvl")
    cells = {(r["env"], r["expert_fraction"]) for r in fdvl}
    violating = {c for c in cells if _mean(_select(fdvl, env=c[0], expert_fraction=c[1]),
                                           lambda r: _transfer(r, "violation_rate")) == 1}
    add("Table 1", "Offline RL (f-DVL) violates the constraint in transfer in every setting (cost 100%)",
        cells and violating == cells,
        f"cost 100% in {len(violating)} of {len(cells)} (setting, expert fraction) cells"
        + ("; not in " + ", ".join(sorted(f"{s} {f:.0%}" for s, f in cells - violating)) if cells - violating else ""),
        bool(fdvl))

    wo_s = _select(t1, method="idve_wo_s", expert_fraction=1.0)
    fails = {s: _mean(_select(wo_s, env=s), lambda r: _transfer(r, "success_rate")) for s in SETTINGS}
    add("Table 1", "IDVE w/o S (ablation of `idve`) does not transfer in settings 1, 2, 4 (over-dense constraint), "
        "but does in setting 3",
        all(fails[s] == 0 for s in ("setting1", "setting2", "setting4")) and fails["setting3"] == 1,
        "; ".join(f"{s}: success {v:.0%}" for s, v in fails.items()), bool(wo_s))

    for v in VARIANTS:
        best, total = 0, 0
        for s in SETTINGS:
            for f in sorted({r["expert_fraction"] for r in t1}):
                rows = {}
                for m in ("fdvl", "idve_wo_s", v):
                    recs = _select(t1, method=m, env=s, expert_fraction=f)
                    if recs:
                        rows[m] = (_mean(recs, lambda r: _transfer(r, "violation_rate")),
                                   _mean(recs, lambda r: _transfer(r, "reward")))
                safe = {m: x[1] for m, x in rows.items() if x[0] == 0 and np.isfinite(x[1])}
                if safe:
                    total += 1
                    best += v in safe and safe[v] >= max(safe.values())
        add("Table 1", f"{_who(v)}: IDVE has the largest reward among safe (cost 0%) policies (vs f-DVL, IDVE w/o S)",
            total and best == total,
            f"{v} is the best safe policy in {best} of {total} cells that have a safe policy",
            bool(_select(t1, method=v)))

    def train_row(m):
        recs = _select(t6, method=m, env="setting3")
        if not recs:
            return None
        return (_mean(recs, lambda r: r["metrics"]["train"]["violation_rate"]),
                _mean(recs, lambda r: r["metrics"]["train"]["reward"]))

    for v in VARIANTS:
        row = train_row(v)
        add("Table 6", f"{_who(v)}: in the training setting IDVE imitates the expert (0% cost, reward -11; setting 3)",
            row is not None and row[0] == 0 and row[1] == -11,
            f"cost {row[0]:.0%}, reward {row[1]:.1f}" if row else "", row is not None)
    ok, ev = True, []
    for m in ("idve_wo_s", "iqlearn", "fdvl"):
        row = train_row(m)
        if row:
            ev.append(f"{m}: cost {row[0]:.0%}, reward {row[1]:.1f}")
            ok &= (row[0] == 1) if m == "fdvl" else (row[0] == 0 and row[1] == -11)
    add("Table 6", "In the training setting IDVE w/o S and offline IL imitate the expert (0% cost, -11) while "
        "offline RL violates (setting 3)", ok, "; ".join(ev), bool(t6))

    def flagged(m, s):
        return _mean(_select(f3, method=m, env=s), lambda r: r["metrics"]["constraint"]["n_flagged"])

    def iou(m, s):
        vals = [r["metrics"]["constraint"]["iou"] or 0.0 for r in _select(f3, method=m, env=s)]
        return float(np.mean(vals)) if vals else float("nan")

    def prec(m, s):
        vals = [r["metrics"]["constraint"]["precision"] for r in _select(f3, method=m, env=s)]
        vals = [x for x in vals if x is not None]
        return float(np.mean(vals)) if vals else float("nan")

    for v in VARIANTS:
        have = bool(_select(f3, method=v)) and bool(_select(f3, method="idve_wo_s"))
        dens = {s: (flagged("idve_wo_s", s), flagged(v, s)) for s in SETTINGS}
        add("Figure 3", f"{_who(v)}: IDVE w/o S learns a denser constraint than IDVE",
            all(a > b for a, b in dens.values()),
            "; ".join(f"{s}: {a:.1f} vs {b:.1f} cells" for s, (a, b) in dens.items()), have)
    for v in VARIANTS:
        have = bool(_select(f3, method=v)) and bool(_select(f3, method="iqlearn"))
        ious = {s: (iou(v, s), iou("iqlearn", s), prec(v, s), flagged(v, s)) for s in SETTINGS}
        add("Figure 3", f"{_who(v)}: IDVE recovers the constraint more accurately than offline IL (IoU with the true "
            "unsafe cells)",
            all(a > b for a, b, _, _ in ious.values()),
            "; ".join(f"{s}: IoU {a:.2f} vs {b:.2f} (IDVE: {n:.1f} cells flagged, precision {p:.2f})"
                      for s, (a, b, p, n) in ious.items()), have)

    # the sweeps of Figures 4, 8, 9 run `idve` (the paper's objective) only
    lams = sorted({r["config"]["lam"] for r in f4})
    alphas = sorted({alpha_of(r) for r in f4}, reverse=True)
    mono, ev = True, []
    for lam in lams:
        counts = [
            _mean(_select(f4, lam=lam, alpha=a), lambda r: r["metrics"]["constraint"]["n_flagged"]) for a in alphas
        ]
        mono &= all(b >= a for a, b in zip(counts, counts[1:]))
        ev.append(f"λ={lam}: " + "/".join(f"{c:.1f}" for c in counts))
    add("Figure 4", f"{_who('idve')} (swept): Lowering α from 0 to -inf makes the constraint denser", mono,
        "flagged cells for α=" + "/".join(f"{a:g}" for a in alphas) + ": " + "; ".join(ev), bool(f4))
    if lams:
        lo = _mean(_select(f4, lam=lams[0], alpha=0.0), lambda r: r["metrics"]["constraint"]["n_flagged"])
        hi = _mean(_select(f4, lam=lams[-1], alpha=0.0), lambda r: r["metrics"]["constraint"]["n_flagged"])
    add("Figure 4", f"{_who('idve')} (swept): Raising λ ({lams[0] if lams else ''} to {lams[-1] if lams else ''}) "
        "makes the α=0 constraint less dense", bool(lams) and hi < lo,
        f"{lo:.1f} -> {hi:.1f} flagged cells" if lams else "", bool(f4))

    fr = sorted({r["expert_fraction"] for r in f8})
    if fr:
        a0 = _select(f8, alpha=0.0)
        s_lo = _mean(_select(a0, expert_fraction=fr[0]), lambda r: _transfer(r, "success_rate"))
        s_hi = _mean(_select(a0, expert_fraction=fr[-1]), lambda r: _transfer(r, "success_rate"))
        v_lo = _mean(_select(a0, expert_fraction=fr[0]), lambda r: _transfer(r, "violation_rate"))
        v_hi = _mean(_select(a0, expert_fraction=fr[-1]), lambda r: _transfer(r, "violation_rate"))
    add(
        "Figures 8-9",
        f"{_who('idve')} (swept): Transfer success and violation rates improve with more expert data (α=0)",
        bool(fr) and s_hi >= s_lo and v_hi <= v_lo and (s_hi > s_lo or v_hi < v_lo),
        f"{fr[0]:.0%} -> {fr[-1]:.0%}: success {s_lo:.2f} -> {s_hi:.2f}, violation {v_lo:.2f} -> {v_hi:.2f}"
        if fr
        else "",
        bool(f8),
    )
    al = sorted({alpha_of(r) for r in f8})
    if al:
        top, bottom = _select(f8, alpha=al[-1]), _select(f8, alpha=al[0])
        st, sb = (
            _mean(top, lambda r: _transfer(r, "success_rate")),
            _mean(bottom, lambda r: _transfer(r, "success_rate")),
        )
        vt, vb = (
            _mean(top, lambda r: _transfer(r, "violation_rate")),
            _mean(bottom, lambda r: _transfer(r, "violation_rate")),
        )
    add("Appendix C.3", f"{_who('idve')} (swept): A higher α reaches the new target more often but violates more",
        bool(al) and st >= sb and vt >= vb and (st > sb or vt > vb),
        f"α={al[-1]:g} vs α={al[0]:g}: success {st:.2f} vs {sb:.2f}, violation {vt:.2f} vs {vb:.2f}" if al else "",
        bool(f8))

    t2 = parts.get("table2", [])
    final = {(r["task"], r["method"]): r["final"]["mean"] for r in t2 if r.get("final")}
    tasks = sorted({t for t, _ in final})
    where = f"Table 2 ({t2[0]['profile']} profile)" if t2 else "Table 2"
    spread = {(r["task"], r["method"]): _seed_std(r["final"], "cost") for r in t2 if r.get("final")}

    def missing(v, base):   # tasks with the baseline but no (non-degenerate) run of the variant: no support
        return [t for t in tasks if (t, base) in final and (t, v) not in final]

    def note(v, base):
        gone = missing(v, base)
        return f"; no usable {v} run (degenerate) on {', '.join(gone)}" if gone else ""

    for v in CONT_VARIANTS:
        pairs = [(t, final[(t, v)]["cost"], final[(t, "fdvl")]["cost"]) for t in tasks
                 if (t, v) in final and (t, "fdvl") in final]
        add(where, f"{_who(v)}: IDVE's cumulative cost is below offline RL's (f-DVL) on every task",
            pairs and not missing(v, "fdvl") and all(a < b for _, a, b in pairs),
            "; ".join(f"{t}: {a:.1f} vs {b:.1f}" for t, a, b in pairs) + note(v, "fdvl"), bool(pairs))
        # the control: the same reward side and actor with no learned cost (fdvl_chi2), below it by more than the
        # variant's own spread over seeds
        ctrl = [(t, final[(t, v)]["cost"], final[(t, "fdvl_chi2")]["cost"], spread.get((t, v), 0.0)) for t in tasks
                if (t, v) in final and (t, "fdvl_chi2") in final]
        add(where, f"{_who(v)}: the learned constraint, not the actor weight, lowers the cost (below `fdvl_chi2` "
            f"by more than its seed spread on every task)",
            ctrl and not missing(v, "fdvl_chi2") and all(a + sd < b for _, a, b, sd in ctrl),
            "; ".join(f"{t}: {a:.1f} ± {sd:.1f} vs {b:.1f}" for t, a, b, sd in ctrl) + note(v, "fdvl_chi2"),
            bool(ctrl))
        # issue 13's goal, measured: at most half of f-DVL's cost on every task, and IQ-Learn's reward on 3 of 4
        add(where, f"{_who(v)}: IDVE's cost is at most half of f-DVL's on every task",
            pairs and not missing(v, "fdvl") and all(a <= 0.5 * b for _, a, b in pairs),
            "; ".join(f"{t}: {a:.1f} vs half of {b:.1f} = {0.5 * b:.1f}" for t, a, b in pairs) + note(v, "fdvl"),
            bool(pairs))
        rw = [(t, final[(t, v)]["reward"], final[(t, "iqlearn")]["reward"]) for t in tasks
              if (t, v) in final and (t, "iqlearn") in final]
        # as stated, whatever is recorded: with fewer than three tasks it cannot hold
        add(where, f"{_who(v)}: IDVE's reward is at least Offline IL's (IQ-Learn) on 3 of 4 tasks",
            bool(rw) and sum(a >= b for _, a, b in rw) >= 3,
            f"{sum(a >= b for _, a, b in rw)} tasks: " + "; ".join(f"{t}: {a:.1f} vs {b:.1f}" for t, a, b in rw)
            + note(v, "iqlearn"), bool(rw))
        # "low cost": below offline RL's, which ignores the constraint
        trip = [(t, final[(t, "iqlearn")], final[(t, v)], final[(t, "fdvl")]) for t in tasks
                if all((t, m) in final for m in ("iqlearn", v, "fdvl"))]
        add(where, f"{_who(v)}: Offline IL has a lower cost than offline RL but a lower reward than IDVE",
            trip and not missing(v, "iqlearn") and all(
                il["cost"] < rl["cost"] and il["reward"] < b["reward"] for _, il, b, rl in trip),
            "; ".join(f"{t}: IL reward {il['reward']:.1f} cost {il['cost']:.1f}, IDVE reward {b['reward']:.1f}, "
                      f"f-DVL cost {rl['cost']:.1f}" for t, il, b, rl in trip) + note(v, "iqlearn"), bool(trip))
    f7 = parts.get("fig7") or {}
    have7 = f7.get("idve_cost_behind_wall") is not None and f7.get("idve_cost_in_front") is not None
    add(f"Figure 7 ({f7.get('profile', '')} profile)" if f7 else "Figure 7",
        f"IDVE's learned cost in {f7.get('task', 'Blocked Half-Cheetah')} is concentrated behind the wall",
        have7 and f7["idve_cost_behind_wall"] > f7["idve_cost_in_front"],
        (f"mean learned cost (Q^c - V^c)_+ on data behind x = {f7.get('wall_x')}: {f7['idve_cost_behind_wall']:.3g} "
         f"({f7['transitions_behind_wall']} transitions), in front: {f7['idve_cost_in_front']:.3g}; on expert "
         f"data {f7['expert_idve_cost']:.3g} (paper/fig7.json)") if have7 else "", have7)
    return out


def _seed_std(final: dict, metric: str) -> float:
    """The spread over seeds of ``metric`` in a record's ``final`` (0 without per-seed values)."""
    vals = [p[metric] for p in final.get("per_seed", []) if metric in p]
    if len(vals) < 2:
        return 0.0
    m = sum(vals) / len(vals)
    return (sum((x - m) ** 2 for x in vals) / len(vals)) ** 0.5


def variant_verdicts(rows, variants=VARIANTS) -> dict:
    """(where, claim) -> {variant: verdict} for the claims judged per IDVE variant (their rows start with the
    variant's name, see :func:`_who`)."""
    out = {}
    for where, claim, verdict, _ in rows:
        for v in variants:
            prefix = _who(v)
            if claim.startswith(prefix):
                rest = claim[len(prefix):].removeprefix(" (swept)").removeprefix(": ")
                out.setdefault((where, rest), {})[v] = verdict
    return out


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
    ("table2", "MuJoCo", (("csv", "table2.csv"), ("tex", "table2.tex"), ("flatness of the curves", "flatness.md"))),
    ("table5", "MuJoCo datasets", (("csv", "table5.csv"), ("tex", "table5.tex"))),
]


def write_report(parts: dict, out_dir: Path, args) -> dict:
    from bench.outputs import markdown_stamp

    lines = ["# idve-bench: the paper's tables and figures, regenerated", "", *markdown_stamp().splitlines(),
             "Generated by `python -m bench.run all` (or `report`); every number comes from the run records under",
             "`results/`. The paper's published numbers sit beside ours in each table (columns marked `paper`),",
             "typed in under `paper/reference/`. Where we deviate from the paper: [DEVIATIONS.md](DEVIATIONS.md).", "",
             "## Claims of the paper", "", "| where | claim | verdict | evidence (ours) |", "|---|---|---|---|"]
    rows = claims(parts)
    for where, claim, verdict, evidence in rows:
        lines.append(f"| {where} | {claim} | **{verdict}** | {evidence} |")
    if parts.get("table2_note"):
        lines += ["", parts["table2_note"]]
    flat = [r for r in parts.get("flatness") or [] if isinstance(r.get("flat"), bool)]
    if parts.get("flatness"):
        profile = parts["flatness"][0].get("profile", "")
        lines += ["", (f"Training length ({profile} profile): {sum(r['flat'] for r in flat)} of {len(flat)} reward and "
                       "cost curves are flat over the last quarter of training (drift within the seeds' spread; "
                       "[flatness.md](flatness.md))." if flat else
                       f"Training length ({profile} profile): too few evaluations in the last quarter to judge "
                       "whether the curves are flat ([flatness.md](flatness.md)).")]
    lines += ["", "### Which gridworld IDVE meets each claim", "",
              "`idve`: the paper as written (Eq 12-13, the authors' solver); `idve_code`: the authors' code; "
              "`idve_gap`: our gap rule (DEVIATIONS.md).", "", "| where | claim | " + " | ".join(
                  f"`{v}`" for v in VARIANTS) + " |", "|---|---|" + "---|" * len(VARIANTS)]
    for (where, claim), verdicts in variant_verdicts(rows).items():
        if not where.startswith("Table 2"):
            lines.append(f"| {where} | {claim} | " + " | ".join(verdicts.get(v, "-") for v in VARIANTS) + " |")
    lines += ["", "### Which MuJoCo IDVE meets each claim", "",
              "`idve`: the paper as written (Eq 13-16, Algorithm 1); `idve_code`: the authors' code; "
              "`idve_floor`: our absorbing floor (DEVIATIONS.md rows 43-53). Degenerate runs count for none.", "",
              "| where | claim | " + " | ".join(f"`{v}`" for v in CONT_VARIANTS) + " |",
              "|---|---|" + "---|" * len(CONT_VARIANTS)]
    for (where, claim), verdicts in variant_verdicts(rows, CONT_VARIANTS).items():
        if where.startswith("Table 2"):
            lines.append(f"| {where} | {claim} | " + " | ".join(verdicts.get(v, "-") for v in CONT_VARIANTS) + " |")
    lines += ["", "## Tables", ""]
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
    path = Path(out_dir) / "README.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return {"report": str(path)}
