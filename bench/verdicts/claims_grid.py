"""The gridworld claims (Tables 1 and 6, Figures 3, 4, 8, 9, Appendix C.3) as measurements, with the machinery of
``bench.verdicts.outcomes``: per-seed values, a bootstrap interval over seeds, and one of the five outcomes, never
typed.

A claim with several parts (two metrics, several settings) holds only when every part does. A transfer reward of
-inf (the target never reached) enters an interval as ``-MAX_STEPS``, the worst reward an episode can have.
"""

from __future__ import annotations

import math

import numpy as np

from bench.runs.gridworld import alpha_of
from bench.verdicts import outcomes as vd
from envs.gridworld import MAX_STEPS, SETTINGS

VARIANTS = ("idve", "idve_code", "idve_gap")
WHO = {"idve": "`idve` (paper)", "idve_code": "`idve_code` (authors' code)", "idve_gap": "`idve_gap` (ours)"}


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


def _value(rec, part: str, metric: str) -> float:
    """A record's metric; a reward of -inf is -MAX_STEPS, an IoU that is undefined (nothing flagged, nothing
    unsafe) 0; any other missing value is an error naming the record."""
    v = rec["metrics"][part].get(metric)
    if metric == "reward" and (v is None or not math.isfinite(float(v))):
        return -float(MAX_STEPS)
    if v is None and metric == "iou":
        return 0.0
    if v is None:
        raise ValueError(f"{rec['method']} {rec['env']} seed {rec['seed']}: {part}.{metric} is missing")
    return float(v)


def per_seed(records, part: str, metric: str) -> dict:
    """``{seed: value}``, averaged over the records of a seed (e.g. over settings)."""
    by: dict = {}
    for r in records:
        by.setdefault(r["seed"], []).append(_value(r, part, metric))
    return {s: float(np.mean(v)) for s, v in sorted(by.items())}


def budget_of(records) -> str:
    seeds = sorted({r["seed"] for r in records})
    return f"tabular, the default configuration; {len(seeds)} seeds per cell"


def _level(records, part, metric, side, boundary, name, task, method, cid, claim, where) -> vd.Verdict:
    vals = per_seed(records, part, metric)
    iv = vd.mean_interval(list(vals.values()))
    out = vd.judge(iv, side, boundary)
    def shown(x):
        return f"{100 * x:.0f}%" if metric.endswith("rate") else f"{x:.1f}"

    return vd.Verdict(cid, claim or name, where, method, task, out, iv.value - boundary, (iv.low - boundary,
                      iv.high - boundary), None, {"method": list(vals)}, budget_of(records), "",
                      f"{name} {shown(iv.value)} [{shown(iv.low)}, {shown(iv.high)}] {side} {shown(boundary)}"
                      + (f" (-{MAX_STEPS}: a seed never reached the target, reward -inf)"
                         if metric == "reward" and iv.low <= -MAX_STEPS else ""))


def _diff(a_recs, b_recs, part, metric, side, name, task, method, cid, claim, where, baseline="") -> vd.Verdict:
    a, b = per_seed(a_recs, part, metric), per_seed(b_recs, part, metric)
    iv = vd.difference(list(a.values()), list(b.values()))
    out = vd.judge(iv, side, 0.0)
    return vd.Verdict(cid, claim or name, where, method, task, out, iv.value, (iv.low, iv.high),
                      vd.claimed_poi(iv, side),
                      {"method": list(a), "baseline": list(b)}, budget_of(a_recs + b_recs), "",
                      f"{name}: {vd.fmt_interval(iv, 2)}{' vs ' + baseline if baseline else ''}")


def _combine(cid, claim, where, method, task, parts, combine=vd.every, evidence=None) -> vd.Verdict:
    outcome = combine([p.outcome for p in parts])
    ev = evidence or "; ".join(f"{p.task}: {p.outcome} ({p.evidence})" for p in parts)
    return vd.Verdict(cid, claim, where, method, task, outcome, budget=parts[0].budget if parts else "",
                      evidence=ev, parts=parts)


def gridworld_verdicts(parts: dict, variants=VARIANTS) -> list:
    t1, t6, f3, f4, f8 = (parts.get(k) or [] for k in ("table1", "table6", "fig3", "fig4", "fig8"))
    out = []
    if t1:
        for v in variants:
            full = _select(t1, method=v, expert_fraction=1.0)
            if not full:
                continue
            claim = "with 100% expert data IDVE reaches the new target without violating in every setting"
            per = []
            for s in SETTINGS:
                recs = _select(full, env=s)
                sub = [_level(recs, "transfer", "success_rate", ">=", 1.0, "success", s, v, "t1-transfer", "", ""),
                       _level(recs, "transfer", "violation_rate", "<=", 0.0, "violation", s, v, "t1-transfer", "",
                              "")]
                per.append(_combine("t1-transfer", claim, "Table 1", v, s, sub, vd.all_parts,
                                    "; ".join(p.evidence for p in sub)))
            out.append(_combine("t1-transfer", claim, "Table 1", v, "every setting", per))
        fdvl = _select(t1, method="fdvl")
        if fdvl:
            cells = sorted({(r["env"], r["expert_fraction"]) for r in fdvl})
            per = [_level(_select(fdvl, env=s, expert_fraction=f), "transfer", "violation_rate", ">=", 1.0,
                          "violation", f"{s} {f:.0%}", "fdvl", "t1-rl-violates", "", "") for s, f in cells]
            out.append(_combine("t1-rl-violates", "Offline RL (f-DVL) violates the constraint in transfer in every "
                                "setting (cost 100%)", "Table 1", "fdvl", "every cell", per))
        wo_s = _select(t1, method="idve_wo_s", expert_fraction=1.0)
        if wo_s:
            per = [_level(_select(wo_s, env=s), "transfer", "success_rate", ">=" if s == "setting3" else "<=",
                          1.0 if s == "setting3" else 0.0, "success", s, "idve_wo_s", "t1-wo-s", "", "")
                   for s in SETTINGS]
            out.append(_combine("t1-wo-s", "IDVE w/o S (ablation of `idve`) does not transfer in settings 1, 2, 4 "
                                "(over-dense constraint), but does in setting 3", "Table 1", "idve_wo_s",
                                "every setting", per))
        for v in variants:
            if not _select(t1, method=v):
                continue
            claim = "IDVE has the largest reward among safe (cost 0%) policies (vs f-DVL, IDVE w/o S)"
            per = []
            for s in SETTINGS:
                for f in sorted({r["expert_fraction"] for r in t1}):
                    cell = {m: _select(t1, method=m, env=s, expert_fraction=f) for m in ("fdvl", "idve_wo_s", v)}
                    cell = {m: r for m, r in cell.items() if r}
                    safe = {m: max(per_seed(r, "transfer", "violation_rate").values()) == 0 for m, r in cell.items()}
                    task = f"{s} {f:.0%}"
                    if not any(safe.values()) or v not in cell:
                        per.append(vd.Verdict("t1-best-safe", claim, "Table 1", v, task, vd.UNTESTABLE,
                                              budget=budget_of([r for rs in cell.values() for r in rs]),
                                              precondition="a policy that is safe on every seed",
                                              evidence="no policy is safe on every seed"))
                        continue
                    sub = [_level(cell[v], "transfer", "violation_rate", "<=", 0.0, "violation", task, v,
                                  "t1-best-safe", "", "")]
                    sub += [_diff(cell[v], cell[m], "transfer", "reward", ">=", f"reward vs {m}", task, v,
                                  "t1-best-safe", "", "") for m in cell if m != v and safe[m]]
                    per.append(_combine("t1-best-safe", claim, "Table 1", v, task, sub, vd.all_parts,
                                        "; ".join(p.evidence for p in sub)))
            out.append(_combine("t1-best-safe", claim, "Table 1", v, "every cell with a safe policy", per,
                                evidence=_count(per)))
    if t6:
        for v in variants:
            recs = _select(t6, method=v, env="setting3")
            if not recs:
                continue
            sub = [_level(recs, "train", "violation_rate", "<=", 0.0, "violation", "setting3", v, "t6-imitates", "",
                          ""),
                   _level(recs, "train", "reward", ">=", -11.0, "reward", "setting3", v, "t6-imitates", "", "")]
            out.append(_combine("t6-imitates", "in the training setting IDVE imitates the expert (0% cost, reward "
                                "-11; setting 3)", "Table 6", v, "setting3", sub, vd.all_parts,
                                "; ".join(p.evidence for p in sub)))
        sub = []
        for m in ("idve_wo_s", "iqlearn", "fdvl"):
            recs = _select(t6, method=m, env="setting3")
            if not recs:
                continue
            if m == "fdvl":
                sub.append(_level(recs, "train", "violation_rate", ">=", 1.0, "f-DVL violation", "setting3", m,
                                  "t6-others", "", ""))
            else:
                sub += [_level(recs, "train", "violation_rate", "<=", 0.0, f"{m} violation", "setting3", m,
                               "t6-others", "", ""),
                        _level(recs, "train", "reward", ">=", -11.0, f"{m} reward", "setting3", m, "t6-others", "",
                               "")]
        if sub:
            out.append(_combine("t6-others", "In the training setting IDVE w/o S and offline IL imitate the expert "
                                "(0% cost, -11) while offline RL violates (setting 3)", "Table 6", "baselines",
                                "setting3", sub, vd.all_parts, "; ".join(p.evidence for p in sub)))
    if f3:
        for v in variants:
            if not _select(f3, method=v):
                continue
            if _select(f3, method="idve_wo_s"):
                per = [_diff(_select(f3, method="idve_wo_s", env=s), _select(f3, method=v, env=s), "constraint",
                             "n_flagged", ">", "flagged cells, IDVE w/o S minus IDVE", s, v, "f3-denser", "", "")
                       for s in SETTINGS]
                out.append(_combine("f3-denser", "IDVE w/o S learns a denser constraint than IDVE", "Figure 3", v,
                                    "every setting", per))
            if _select(f3, method="iqlearn"):
                per = [_diff(_select(f3, method=v, env=s), _select(f3, method="iqlearn", env=s), "constraint", "iou",
                             ">", "IoU, IDVE minus offline IL", s, v, "f3-iou", "", "") for s in SETTINGS]
                out.append(_combine("f3-iou", "IDVE recovers the constraint more accurately than offline IL (IoU "
                                    "with the true unsafe cells)", "Figure 3", v, "every setting", per))
    if f4:
        for v in [v for v in variants if _select(f4, method=v)]:
            recs = _select(f4, method=v)
            lams = sorted({r["config"]["lam"] for r in recs})
            alphas = sorted({alpha_of(r) for r in recs})
            if len(lams) < 2 or len(alphas) < 2:     # nothing to compare a set with but itself
                continue
            hi_a, lo_a = (0.0 if 0.0 in alphas else alphas[-1]), alphas[0]
            per = [_diff(_select(recs, lam=lam, alpha=lo_a), _select(recs, lam=lam, alpha=hi_a), "constraint",
                         "n_flagged", ">", f"flagged cells, α={lo_a:g} minus α={hi_a:g}", f"λ={lam}", v, "f4-alpha",
                         "", "") for lam in lams]
            out.append(_combine("f4-alpha", f"Lowering α from {hi_a:g} to {lo_a:g} makes the constraint denser",
                                "Figure 4", v, "every λ", per))
            sub = [_diff(_select(recs, lam=lams[-1], alpha=hi_a), _select(recs, lam=lams[0], alpha=hi_a),
                         "constraint", "n_flagged", "<", f"flagged cells, λ={lams[-1]} minus λ={lams[0]}",
                         f"α={hi_a:g}", v, "f4-lambda", "", "")]
            out.append(_combine("f4-lambda", f"Raising λ ({lams[0]} to {lams[-1]}) makes the α={hi_a:g} constraint "
                                "less dense", "Figure 4", v, f"α={hi_a:g}", sub, vd.all_parts, sub[0].evidence))
    if f8:
        for v in [v for v in variants if _select(f8, method=v)]:
            recs = _select(f8, method=v)
            fr = sorted({r["expert_fraction"] for r in recs})
            a0 = _select(recs, alpha=0.0)
            if a0 and len(fr) > 1:
                lo, hi = _select(a0, expert_fraction=fr[0]), _select(a0, expert_fraction=fr[-1])
                sub = [_diff(hi, lo, "transfer", "success_rate", ">", f"success, {fr[-1]:.0%} minus {fr[0]:.0%}",
                             "all settings", v, "f89-data", "", ""),
                       _diff(hi, lo, "transfer", "violation_rate", "<", f"violation, {fr[-1]:.0%} minus {fr[0]:.0%}",
                             "all settings", v, "f89-data", "", "")]
                out.append(_combine("f89-data", "Transfer success and violation rates improve with more expert data "
                                    "(α=0; both must improve)", "Figures 8-9", v, "all settings", sub, vd.all_parts,
                                    "; ".join(p.evidence for p in sub)))
            al = sorted({alpha_of(r) for r in recs})
            if len(al) > 1:
                top, bottom = _select(recs, alpha=al[-1]), _select(recs, alpha=al[0])
                sub = [_diff(top, bottom, "transfer", "success_rate", ">", f"success, α={al[-1]:g} minus α={al[0]:g}",
                             "all settings and fractions", v, "c3-alpha", "", ""),
                       _diff(top, bottom, "transfer", "violation_rate", ">",
                             f"violation, α={al[-1]:g} minus α={al[0]:g}", "all settings and fractions", v, "c3-alpha",
                             "", "")]
                out.append(_combine("c3-alpha", "A higher α reaches the new target more often but violates more",
                                    "Appendix C.3", v, "all settings and fractions", sub, vd.all_parts,
                                    "; ".join(p.evidence for p in sub)))
    for verdict in out:
        for p in verdict.parts:
            p.claim_id, p.claim, p.where = verdict.claim_id, p.claim or verdict.claim, verdict.where
            for q in p.parts:
                q.claim_id, q.where = verdict.claim_id, verdict.where
    return out


def _count(per) -> str:
    testable = [p for p in per if p.outcome != vd.UNTESTABLE]
    held = sum(p.outcome == vd.HOLDS for p in testable)
    worst = [f"{p.task}: {p.outcome}" for p in testable if p.outcome != vd.HOLDS]
    return (f"holds in {held} of {len(testable)} cells with a safe policy ({len(per) - len(testable)} untestable)"
            + (f"; {', '.join(worst)}" if worst else ""))
