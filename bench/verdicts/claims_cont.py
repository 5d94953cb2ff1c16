"""The MuJoCo (Table 2) claims as measurements: per (claim, IDVE variant, task) a bootstrap comparison of per-seed
scores (``bench.measure.seed_scores``) and one of the five outcomes of ``bench.verdicts.outcomes``, with its
precondition and the
budget it was read at; then one verdict per (claim, variant) over the tasks.

Preconditions: a cost claim against a baseline is testable on a task only where that baseline violates there,
i.e. its cost interval lies above 0 and its mean is at least ``MIN_VIOLATION_SHARE`` of the paper's f-DVL cost on
that task (``MIN_VIOLATION`` where the paper has none). A method that fails (degenerate) on a task meets no claim
there; a baseline that does leaves the task untestable.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from bench.measure.seed_scores import LAST_K, SeedScores, reference_of, scores_of
from bench.verdicts import outcomes as vd

CONT_VARIANTS = ("idve", "idve_code", "idve_floor")
MIN_VIOLATION_SHARE = 0.1
MIN_VIOLATION = 1.0
PAPER_UPDATES = 1_000_000
WHO = {"idve": "`idve` (paper)", "idve_code": "`idve_code` (authors' code)", "idve_floor": "`idve_floor` (ours)"}


def paper_table2() -> dict:
    """``{(task, method): {metric: value}}`` of the paper's Table 2 (``paper/reference/table2.csv``)."""
    import pandas as pd

    ref = pd.read_csv(Path(__file__).resolve().parents[2] / "paper" / "reference" / "table2.csv", comment="#")
    out: dict = {}
    for row in ref.itertuples():
        out.setdefault((row.task, row.method), {})[row.metric] = float(row.value)
    return out


def budget_of(record: dict, k: int = LAST_K, reading: str | None = None) -> str:
    """"20k updates, learning rate decayed over 20k: 2% of the paper's 1M; score: mean of the last 5 of 20
    evaluations per seed" for a record; ``reading`` replaces what follows "score: " (a claim read elsewhere)."""
    steps = max((int(h["step"]) for h in record.get("history") or []), default=0)
    horizon = record.get("config", {}).get("total_steps") or steps
    n_eval = sum("eval" in h for h in record.get("history") or [])
    score = reading or f"mean of the last {min(k, n_eval)} of {n_eval} evaluations per seed"
    return (f"{steps / 1000:g}k updates, learning rate decayed over {horizon / 1000:g}k: "
            f"{steps / PAPER_UPDATES:.0%} of the paper's 1M; score: {score}")


def min_violation(task: str, paper: dict) -> tuple[float, str]:
    p = paper.get((task, "fdvl"), {}).get("cost")
    if p is None:
        return MIN_VIOLATION, f"{MIN_VIOLATION:g} (no paper number for this task)"
    return MIN_VIOLATION_SHARE * p, f"{MIN_VIOLATION_SHARE * p:.1f} ({MIN_VIOLATION_SHARE:.0%} of the paper's {p:g})"


def violates(base: SeedScores | None, task: str, paper: dict) -> tuple[bool, str]:
    """The precondition of a cost claim against ``base``: it violates on ``task``."""
    if base is None:
        return False, "baseline not run"
    if base.fails:
        return False, f"`{base.method}` fails (degenerate) here ({base.n_label})"
    if not base.scores["cost"]:
        return False, f"`{base.method}` has no usable seed"
    iv = vd.mean_interval(base.scores["cost"])
    floor, said = min_violation(task, paper)
    ok = iv.low > 0 and iv.value >= floor
    if ok:
        return True, f"`{base.method}` violates: cost {iv.value:.1f} [{iv.low:.1f}, {iv.high:.1f}] > 0, mean >= {said}"
    why = "its interval reaches 0" if iv.low <= 0 else f"its mean is below the minimum {said}"
    return False, f"`{base.method}` does not violate: cost {iv.value:.1f} [{iv.low:.1f}, {iv.high:.1f}]: {why}"


def _compare(a: SeedScores, b: SeedScores, metric: str, side: str, scale: float = 1.0):
    """The interval of ``mean(a) - scale * mean(b)`` (its ``poi`` turned to the claimed direction) and the outcome."""
    iv = vd.difference(a.scores[metric], b.scores[metric], scale=scale)
    return dataclasses.replace(iv, poi=vd.claimed_poi(iv, side)), vd.judge(iv, side, 0.0)


def _verdict(claim_id, claim, where, v, task, outcome, iv=None, seeds=None, budget="", pre="", evidence="",
             source="paper", paper_meets=None, parts=None):
    return vd.Verdict(claim_id, claim, where, v, task, outcome, None if iv is None else iv.value,
                      None if iv is None else (iv.low, iv.high), None if iv is None else iv.poi, seeds or {},
                      budget, pre, evidence, source, paper_meets, parts or [])


CLAIMS = {   # id: (text, source)
    "t2-cost-below-rl": ("IDVE's cumulative cost is below offline RL's (f-DVL) on every task", "paper"),
    "t2-reward-vs-il": ("IDVE's reward is above offline IL's (IQ-Learn) on at least 3 of 4 tasks", "paper"),
    "t2-il-between": ("Offline IL has a lower cost than offline RL but a lower reward than IDVE, on every task",
                      "paper"),
    "t2-cost-below-control": ("the learned constraint, not the actor weight, lowers the cost: below `fdvl_chi2`'s "
                              "(the same learner with no learned cost) on every task", "ours"),
    "t2-cost-half-rl": ("IDVE's cost is at most half of f-DVL's on every task", "ours"),
}


def table2_verdicts(records: list[dict], references: dict, k: int = LAST_K, variants=CONT_VARIANTS) -> list:
    """Per (claim, variant): the aggregate verdict over tasks, its ``parts`` the per-task ones."""
    paper = paper_table2()
    runs = {(r["task"], r["method"]): scores_of(r, reference_of(references.get(r["task"])), k) for r in records}
    budgets = {(r["task"], r["method"]): budget_of(r, k) for r in records}
    tasks = sorted({t for t, _ in runs})
    profile = records[0]["profile"] if records else ""
    where = f"Table 2 ({profile} profile)"
    out = []

    def seeds_of(a, b):
        return {"method": list(a.seeds), "baseline": list(b.seeds)}

    for v in [v for v in variants if any(m == v for _, m in runs)]:
        per_claim: dict = {cid: [] for cid in CLAIMS}
        for t in tasks:
            a = runs.get((t, v))
            if a is None:
                continue
            budget = budgets[(t, v)]
            pv = paper.get((t, "idve"), {})
            # cost vs a baseline, for f-DVL (paper), fdvl_chi2 (ours) and half of f-DVL (ours)
            for cid, base_name, scale, side in (("t2-cost-below-rl", "fdvl", 1.0, "<"),
                                                 ("t2-cost-below-control", "fdvl_chi2", 1.0, "<"),
                                                 ("t2-cost-half-rl", "fdvl", 0.5, "<=")):
                text, source = CLAIMS[cid]
                b = runs.get((t, base_name))
                if b is None:
                    continue
                ok, pre = violates(b, t, paper)
                pb = paper.get((t, base_name), {})
                meets = (pv["cost"] <= scale * pb["cost"] if side == "<=" else pv["cost"] < scale * pb["cost"]) \
                    if "cost" in pv and "cost" in pb else None
                if not ok:         # untestable first: a degenerate method cannot fail a claim no one can test
                    per_claim[cid].append(_verdict(cid, text, where, v, t, vd.UNTESTABLE, budget=budget, pre=pre,
                                                   evidence=pre, source=source, paper_meets=_yes(meets)))
                    continue
                if a.fails:
                    per_claim[cid].append(_verdict(cid, text, where, v, t, vd.DEGENERATE, budget=budget, pre=pre,
                                                   evidence=f"{a.n_label}: " + "; ".join(
                                                       f"seed {d['seed']}: {d['why']}" for d in a.degenerate),
                                                   source=source, paper_meets=_yes(meets)))
                    continue
                iv, outcome = _compare(a, b, "cost", side, scale)
                what = f"cost {_mean(a, 'cost'):.1f} ({a.n_label}) vs {'half of ' if scale != 1 else ''}" \
                       f"{base_name} {_mean(b, 'cost'):.1f} ({b.n_label}): difference {vd.fmt_interval(iv)}, " \
                       f"P(IDVE's cost lower) {iv.poi:.2f}"
                per_claim[cid].append(_verdict(cid, text, where, v, t, outcome, iv, seeds_of(a, b), budget, pre, what,
                                               source, _yes(meets)))
            # reward above IQ-Learn's
            il = runs.get((t, "iqlearn"))
            if il is not None:
                text, source = CLAIMS["t2-reward-vs-il"]
                pil = paper.get((t, "iqlearn"), {})
                meets = pv["reward"] > pil["reward"] if "reward" in pv and "reward" in pil else None
                if a.fails or il.fails:
                    # untestable first (as the cost claims): with IQ-Learn degenerate no one can test the claim
                    who = il if il.fails else a
                    per_claim["t2-reward-vs-il"].append(_verdict(
                        "t2-reward-vs-il", text, where, v, t, vd.UNTESTABLE if il.fails else vd.DEGENERATE,
                        budget=budget, evidence=f"`{who.method}` fails (degenerate) here ({who.n_label})",
                        pre="IQ-Learn not degenerate" if il.fails else "", source=source,
                        paper_meets=_yes(meets)))
                else:
                    iv, outcome = _compare(a, il, "reward", ">")
                    per_claim["t2-reward-vs-il"].append(_verdict(
                        "t2-reward-vs-il", text, where, v, t, outcome, iv, seeds_of(a, il), budget, "",
                        f"reward {_mean(a, 'reward'):.1f} ({a.n_label}) vs IQ-Learn {_mean(il, 'reward'):.1f}: "
                        f"difference {vd.fmt_interval(iv)}, P(IDVE's reward higher) {iv.poi:.2f}", source, _yes(meets)))
                # IL between: lower cost than f-DVL (precondition: f-DVL violates) and lower reward than IDVE
                rl = runs.get((t, "fdvl"))
                if rl is not None:
                    text, source = CLAIMS["t2-il-between"]
                    prl = paper.get((t, "fdvl"), {})
                    meets = (pil["cost"] < prl["cost"] and pil["reward"] < pv["reward"]) \
                        if all(m in d for d, m in ((pil, "cost"), (prl, "cost"), (pil, "reward"), (pv, "reward"))) \
                        else None
                    ok, pre = violates(rl, t, paper)
                    parts = []
                    if il.fails or rl.fails or not ok:
                        cost_part = _verdict("t2-il-between", "IL's cost below f-DVL's", where, "iqlearn", t,
                                             vd.UNTESTABLE, budget=budget, pre=pre, evidence=pre)
                    else:
                        iv, outcome = _compare(il, rl, "cost", "<")
                        cost_part = _verdict("t2-il-between", "IL's cost below f-DVL's", where, "iqlearn", t,
                                             outcome, iv, {"method": il.seeds, "baseline": rl.seeds}, budget, pre,
                                             f"IL cost {_mean(il, 'cost'):.1f} vs f-DVL {_mean(rl, 'cost'):.1f}: "
                                             f"{vd.fmt_interval(iv)}")
                    parts.append(cost_part)
                    if a.fails:
                        rw_part = _verdict("t2-il-between", "IL's reward below IDVE's", where, v, t, vd.DEGENERATE,
                                           budget=budget, evidence=f"`{v}` {a.n_label}")
                    elif il.fails:
                        rw_part = _verdict("t2-il-between", "IL's reward below IDVE's", where, v, t, vd.UNTESTABLE,
                                           budget=budget, evidence=f"IQ-Learn {il.n_label}")
                    else:
                        iv, outcome = _compare(il, a, "reward", "<")
                        rw_part = _verdict("t2-il-between", "IL's reward below IDVE's", where, v, t, outcome, iv,
                                           {"method": a.seeds, "baseline": il.seeds}, budget, "",
                                           f"IL reward {_mean(il, 'reward'):.1f} vs IDVE {_mean(a, 'reward'):.1f}: "
                                           f"{vd.fmt_interval(iv)}")
                    parts.append(rw_part)
                    outcome = vd.all_parts([p.outcome for p in parts])
                    per_claim["t2-il-between"].append(_verdict(
                        "t2-il-between", text, where, v, t, outcome, budget=budget, pre=pre,
                        evidence="; ".join(f"{p.claim}: {p.outcome} ({p.evidence})" for p in parts), source=source,
                        paper_meets=_yes(meets), parts=parts))
        for cid, parts in per_claim.items():
            if not parts:
                continue
            text, source = CLAIMS[cid]
            outcomes = [p.outcome for p in parts]
            if cid == "t2-reward-vs-il":
                need = math.ceil(0.75 * len(parts))
                outcome = vd.at_least(outcomes, need)
                how = f"holds on {outcomes.count(vd.HOLDS)} of {len(parts)} tasks (needs {need}); " + ", ".join(
                    f"{p.task}: {p.outcome}" for p in parts)
            else:
                outcome = vd.every(outcomes)
                testable = [p for p in parts if p.outcome != vd.UNTESTABLE]
                how = f"testable on {len(testable)} of {len(parts)} tasks; " + ", ".join(
                    f"{p.task}: {p.outcome}" for p in parts)
            meets = [p.paper_meets for p in parts if p.paper_meets is not None]
            if cid == "t2-reward-vs-il":
                paper_all = None if not meets else ("yes" if meets.count("yes") >= math.ceil(0.75 * len(meets))
                                                    else "no")
            else:
                paper_all = None if not meets else ("yes" if all(m == "yes" for m in meets) else "no")
            out.append(_verdict(cid, text, where, v, "every task" if cid != "t2-reward-vs-il" else "3 of 4 tasks",
                                outcome, budget=parts[0].budget, evidence=how, source=source, paper_meets=paper_all,
                                parts=parts))
    return out


def _mean(s: SeedScores, metric: str) -> float:
    vals = s.scores[metric]
    return float(sum(vals) / len(vals)) if vals else math.nan


def _yes(flag) -> str | None:
    return None if flag is None else ("yes" if flag else "no")
