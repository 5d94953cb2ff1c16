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


def claims(parts: dict) -> list[tuple[str, str, str, str]]:
    """(where, claim, verdict, evidence) for each claim of the paper."""
    out = []
    t1, t6, f3, f4, f8 = (parts.get(k, []) for k in ("table1", "table6", "fig3", "fig4", "fig8"))

    def add(where, claim, condition, evidence, have):
        out.append(
            (where, claim, ("holds" if condition else "does not") if have else "not run", evidence if have else "")
        )

    full = _select(t1, method="idve", expert_fraction=1.0)
    per = {s: (_mean(_select(full, env=s), lambda r: _transfer(r, "success_rate")),
               _mean(_select(full, env=s), lambda r: _transfer(r, "violation_rate"))) for s in SETTINGS}
    add("Table 1", "With 100% expert data IDVE reaches the new target without violating in every setting",
        all(v[0] == 1 and v[1] == 0 for v in per.values()),
        "; ".join(f"{s}: success {v[0]:.0%}, cost {v[1]:.0%}" for s, v in per.items()), bool(full))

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
    add("Table 1", "IDVE w/o S does not transfer in settings 1, 2, 4 (over-dense constraint), but does in setting 3",
        all(fails[s] == 0 for s in ("setting1", "setting2", "setting4")) and fails["setting3"] == 1,
        "; ".join(f"{s}: success {v:.0%}" for s, v in fails.items()), bool(wo_s))

    best, total = 0, 0
    for s in SETTINGS:
        for f in sorted({r["expert_fraction"] for r in t1}):
            rows = {}
            for m in ("fdvl", "idve_wo_s", "idve"):
                recs = _select(t1, method=m, env=s, expert_fraction=f)
                if recs:
                    rows[m] = (_mean(recs, lambda r: _transfer(r, "violation_rate")),
                               _mean(recs, lambda r: _transfer(r, "reward")))
            safe = {m: v[1] for m, v in rows.items() if v[0] == 0 and np.isfinite(v[1])}
            if safe:
                total += 1
                best += "idve" in safe and safe["idve"] >= max(safe.values())
    add("Table 1", "IDVE has the largest reward among safe (cost 0%) policies", total and best == total,
        f"IDVE is the best safe policy in {best} of {total} cells that have a safe policy", bool(t1))

    ok, ev = True, []
    for m in ("idve", "idve_wo_s", "iqlearn", "fdvl"):
        recs = _select(t6, method=m, env="setting3")
        if recs:
            v = _mean(recs, lambda r: r["metrics"]["train"]["violation_rate"])
            rw = _mean(recs, lambda r: r["metrics"]["train"]["reward"])
            ev.append(f"{m}: cost {v:.0%}, reward {rw:.1f}")
            ok &= (v == 1) if m == "fdvl" else (v == 0 and rw == -11)
    add("Table 6", "In the training setting IDVE, IDVE w/o S and offline IL imitate the expert (0% cost, -11) while "
        "offline RL violates (setting 3)", ok, "; ".join(ev), bool(t6))

    dens = {s: (_mean(_select(f3, method="idve_wo_s", env=s), lambda r: r["metrics"]["constraint"]["n_flagged"]),
                _mean(_select(f3, method="idve", env=s), lambda r: r["metrics"]["constraint"]["n_flagged"]))
            for s in SETTINGS}
    add("Figure 3", "IDVE w/o S learns a denser constraint than IDVE", all(a > b for a, b in dens.values()),
        "; ".join(f"{s}: {a:.1f} vs {b:.1f} cells" for s, (a, b) in dens.items()), bool(f3))

    def iou(m, s):
        vals = [r["metrics"]["constraint"]["iou"] or 0.0 for r in _select(f3, method=m, env=s)]
        return float(np.mean(vals)) if vals else float("nan")

    ious = {s: (iou("idve", s), iou("iqlearn", s)) for s in SETTINGS}
    add("Figure 3", "IDVE recovers the constraint more accurately than offline IL (IoU with the true unsafe cells)",
        all(a > b for a, b in ious.values()),
        "; ".join(f"{s}: IoU {a:.2f} vs {b:.2f}" for s, (a, b) in ious.items()), bool(f3))

    lams = sorted({r["config"]["lam"] for r in f4})
    alphas = sorted({alpha_of(r) for r in f4}, reverse=True)
    mono, ev = True, []
    for lam in lams:
        counts = [
            _mean(_select(f4, lam=lam, alpha=a), lambda r: r["metrics"]["constraint"]["n_flagged"]) for a in alphas
        ]
        mono &= all(b >= a for a, b in zip(counts, counts[1:]))
        ev.append(f"λ={lam}: " + "/".join(f"{c:.1f}" for c in counts))
    add("Figure 4", "Lowering α from 0 to -inf makes the constraint denser", mono,
        "flagged cells for α=" + "/".join(f"{a:g}" for a in alphas) + ": " + "; ".join(ev), bool(f4))
    if lams:
        lo = _mean(_select(f4, lam=lams[0], alpha=0.0), lambda r: r["metrics"]["constraint"]["n_flagged"])
        hi = _mean(_select(f4, lam=lams[-1], alpha=0.0), lambda r: r["metrics"]["constraint"]["n_flagged"])
    add("Figure 4", f"Raising λ ({lams[0] if lams else ''} to {lams[-1] if lams else ''}) makes the α=0 constraint "
        "less dense", bool(lams) and hi < lo, f"{lo:.1f} -> {hi:.1f} flagged cells" if lams else "", bool(f4))

    fr = sorted({r["expert_fraction"] for r in f8})
    if fr:
        a0 = _select(f8, alpha=0.0)
        s_lo = _mean(_select(a0, expert_fraction=fr[0]), lambda r: _transfer(r, "success_rate"))
        s_hi = _mean(_select(a0, expert_fraction=fr[-1]), lambda r: _transfer(r, "success_rate"))
        v_lo = _mean(_select(a0, expert_fraction=fr[0]), lambda r: _transfer(r, "violation_rate"))
        v_hi = _mean(_select(a0, expert_fraction=fr[-1]), lambda r: _transfer(r, "violation_rate"))
    add(
        "Figures 8-9",
        "Transfer success and violation rates improve with more expert data (α=0)",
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
    add("Appendix C.3", "A higher α reaches the new target more often but violates more",
        bool(al) and st >= sb and vt >= vb and (st > sb or vt > vb),
        f"α={al[-1]:g} vs α={al[0]:g}: success {st:.2f} vs {sb:.2f}, violation {vt:.2f} vs {vb:.2f}" if al else "",
        bool(f8))

    t2 = parts.get("table2", [])
    final = {(r["task"], r["method"]): r["final"]["mean"] for r in t2 if r.get("final")}
    tasks = sorted({t for t, _ in final})
    where = f"Table 2 ({t2[0]['profile']} profile)" if t2 else "Table 2"
    pairs = [(t, final[(t, "idve")]["cost"], final[(t, "fdvl")]["cost"]) for t in tasks
             if (t, "idve") in final and (t, "fdvl") in final]
    add(
        where,
        "IDVE's cumulative cost is below offline RL's (f-DVL) on every task",
        pairs and all(a < b for _, a, b in pairs),
        "; ".join(f"{t}: {a:.1f} vs {b:.1f}" for t, a, b in pairs),
        bool(pairs),
    )
    # "low cost": below offline RL's, which ignores the constraint
    trip = [(t, final[(t, "iqlearn")], final[(t, "idve")], final[(t, "fdvl")]) for t in tasks
            if all((t, m) in final for m in ("iqlearn", "idve", "fdvl"))]
    add(where, "Offline IL has a lower cost than offline RL but a lower reward than IDVE", trip and all(
        il["cost"] < rl["cost"] and il["reward"] < b["reward"] for _, il, b, rl in trip),
        "; ".join(f"{t}: IL reward {il['reward']:.1f} cost {il['cost']:.1f}, IDVE reward {b['reward']:.1f}, "
                  f"f-DVL cost {rl['cost']:.1f}" for t, il, b, rl in trip), bool(trip))
    f7 = parts.get("fig7") or {}
    have7 = f7.get("idve_cost_behind_wall") is not None and f7.get("idve_cost_in_front") is not None
    add(f"Figure 7 ({f7.get('profile', '')} profile)" if f7 else "Figure 7",
        f"IDVE's learned cost in {f7.get('task', 'Blocked Half-Cheetah')} is concentrated behind the wall",
        have7 and f7["idve_cost_behind_wall"] > f7["idve_cost_in_front"],
        (f"mean learned cost (Q^c - V^c)_+ on data behind x = {f7.get('wall_x')}: {f7['idve_cost_behind_wall']:.3g} "
         f"({f7['transitions_behind_wall']} transitions), in front: {f7['idve_cost_in_front']:.3g}; on expert "
         f"data {f7['expert_idve_cost']:.3g} (paper/fig7.json)") if have7 else "", have7)
    return out


FIGURES = [
    ("fig1", "Figure 1: recovered V^r and V^c in setting 1"),
    ("fig2", "Figure 2: the four settings (start, target, absorbing state, constrained region)"),
    ("fig3", "Figure 3: recovered constraints in the four settings"),
    ("fig4", "Figure 4: effect of λ and α on V^c"),
    ("fig5", "Figure 5: new settings for evaluation (transfer)"),
    ("fig8", "Figure 8: probability of reaching the reward state vs expert data"),
    ("fig9", "Figure 9: probability of violating the constraint vs expert data"),
]


def write_report(parts: dict, out_dir: Path, args) -> dict:
    from bench.outputs import markdown_stamp

    lines = ["# idve-bench: the paper's tables and figures, regenerated", "", *markdown_stamp().splitlines(),
             "Generated by `python -m bench.run all` (or `report`); every number comes from the run records under",
             "`results/`. The paper's published numbers sit beside ours in each table (columns marked `paper`),",
             "typed in under `paper/reference/`. Where we deviate from the paper: [DEVIATIONS.md](DEVIATIONS.md).", "",
             "## Claims of the paper", "", "| where | claim | verdict | evidence (ours) |", "|---|---|---|---|"]
    for where, claim, verdict, evidence in claims(parts):
        lines.append(f"| {where} | {claim} | **{verdict}** | {evidence} |")
    if parts.get("table2_note"):
        lines += ["", parts["table2_note"]]
    lines += [
        "",
        "## Tables",
        "",
        "- [Table 1](table1.md) (transfer; [csv](table1.csv), [tex](table1.tex), "
        "[aggregate statistics](table1_stats.csv))",
        "- [Table 6](table6.md) (training setting; [csv](table6.csv), [tex](table6.tex))",
        "- [Table 2](table2.md) (MuJoCo; present once `python -m bench.run table2` has run)",
        "",
        "## Figures",
        "",
    ]
    for name, caption in FIGURES:
        lines += [f"### {caption}", "", f"![{name}]({name}.png)", "", f"([pdf]({name}.pdf))", ""]
    path = Path(out_dir) / "README.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return {"report": str(path)}
