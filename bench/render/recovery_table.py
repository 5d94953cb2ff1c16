"""``recovery.csv`` / ``recovery.md``: does each method's learned cost identify the constraint (issue 30)?

Long rows (task, method, metric, sample, value, ci_low, ci_high, n_seeds, source, ...): per record with a
``recovery`` entry (``bench.runs.recovery_record``), each metric of ``bench.measure.recovery.METRICS`` at the final
networks,
in-sample and held-out; value the mean over the seeds where the number exists (a sample with one label has
none: said), its 95% bootstrap interval over seeds. Degenerate seeds are counted in and named (the cost a seed
learned is measured whether or not its actor moves). Records made before recovery was measured are listed as
such, never left out silently. Also the Figure 7 / Section 6.3 claims as verdicts (``recovery_verdicts``).
"""

from __future__ import annotations

import math
from pathlib import Path

from bench.measure.recovery import METRICS
from bench.verdicts import outcomes as vd

SAMPLES = ("in_sample", "heldout")
COLUMNS = ("task", "method", "metric", "sample", "value", "ci_low", "ci_high", "n_seeds", "n_total",
           "degenerate_seeds", "labels", "profile", "source")
METRIC_NAMES = {"auc_qc": "AUC Q^c (unsafe)", "ap_qc": "AP Q^c (unsafe)", "auc_dc": "AUC δ^c (entering)",
                "ap_dc": "AP δ^c (entering)", "flag_precision": "flag precision", "flag_recall": "flag recall"}


def _degenerate(record: dict) -> list[int]:
    return [int(d["seed"]) for d in record.get("degenerate_seeds") or [] if isinstance(d, dict) and "seed" in d]


def rows(records: list[dict]) -> list[dict]:
    out = []
    for rec in records:
        r = rec.get("recovery")
        if not r:
            continue
        for sample in SAMPLES:
            per_seed = r["final"][sample]
            labels = r["labels"][sample]
            for m in METRICS:
                vals = [s[m] for s in per_seed if s.get(m) is not None]
                iv = vd.mean_interval(vals) if vals else None
                out.append({"task": rec["task"], "method": rec["method"], "metric": m, "sample": sample,
                            "value": iv.value if iv else math.nan, "ci_low": iv.low if iv else math.nan,
                            "ci_high": iv.high if iv else math.nan, "n_seeds": len(vals),
                            "n_total": len(per_seed), "degenerate_seeds": " ".join(map(str, _degenerate(rec))),
                            "labels": f"{labels['unsafe']} unsafe, {labels['entering']} entering of "
                                      f"{labels['transitions']}", "profile": rec["profile"], "source": "ours"})
    return out


def _scorable(method: str) -> bool:
    from algorithms.deep.registry import get_method
    from bench.runs.recovery_record import scorable_class

    try:
        return scorable_class(get_method(method).agent_class())
    except (KeyError, ValueError, ImportError, AttributeError):
        return False


def unmeasured(records: list[dict]) -> list[str]:
    """(task, method) of the finished records of a method that learns a cost or recovers a reward but carry no
    recovery metrics: made before they existed, or (said) their measurement failed."""
    return sorted(f"{r['task']} / {r['method']}" + (" (measurement failed)" if r.get("recovery_error") else "")
                  for r in records if not r.get("recovery") and r.get("status") == "ok" and _scorable(r["method"]))


def _fmt(v: float) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def write(records: list[dict], out_dir: Path) -> dict:
    """``recovery.csv`` and ``recovery.md`` in ``out_dir`` (atomic); the paths."""
    import pandas as pd

    from bench.render.outputs import markdown_stamp
    from core.io import atomic_write_text

    table = rows(records)
    df = pd.DataFrame(table, columns=list(COLUMNS))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = markdown_stamp().rstrip()
    lines = ["# Constraint recovery: does the learned cost identify the constraint?", "",
             *([stamp, ""] if stamp else []),
             "Per seed, at the final networks: Q^c(s, a) ranked against unsafe transitions (the cost of the "
             "state entered is above the task's per-step threshold), δ^c against entering moves (a safe state's "
             "move into the unsafe set); flagged moves: δ^c > 0. IQ-Learn: its negated recovered reward in both "
             "roles (no flag rule). In-sample: a fixed stratified sample of the task's data (half expert) plus its "
             "rare entering moves; "
             "held-out: fresh noisy rollouts of the final policies. Mean over seeds [95% bootstrap interval] "
             "(n seeds where the number exists); an empty cell: the sample holds one label only.", ""]
    if len(df):
        for sample in SAMPLES:
            part = df[df["sample"] == sample]
            lines += [f"## {'in-sample' if sample == 'in_sample' else 'held-out'}", ""]
            head = "| task | method | labels | " + " | ".join(METRIC_NAMES[m] for m in METRICS) + " |"
            lines += [head, "|" + "---|" * (3 + len(METRICS))]
            for (task, method), g in part.groupby(["task", "method"], sort=True):
                cells = []
                for m in METRICS:
                    hit = g[g.metric == m].iloc[0]
                    cells.append("" if hit.n_seeds == 0 else
                                 f"{_fmt(hit.value)} [{_fmt(hit.ci_low)}, {_fmt(hit.ci_high)}] (n={hit.n_seeds})")
                deg = g.iloc[0].degenerate_seeds
                label = g.iloc[0]["labels"] + (f"; degenerate seeds {deg}" if deg else "")
                lines.append(f"| {task} | {method} | {label} | " + " | ".join(cells) + " |")
            lines.append("")
    else:
        lines += ["No record carries recovery metrics yet.", ""]
    missing = unmeasured(records)
    if missing:
        lines += [f"Not measured ({len(missing)} records made before recovery metrics existed; rerun them to fill "
                  "this table): " + ", ".join(missing) + ".", ""]
    paths = {"csv": out_dir / "recovery.csv", "md": out_dir / "recovery.md"}
    atomic_write_text(paths["csv"], df.to_csv(index=False))
    atomic_write_text(paths["md"], "\n".join(lines) + "\n")
    return {k: str(v) for k, v in paths.items()}


# ---------------------------------------------------------------- Figure 7 / Section 6.3 as verdicts
SPARSE_SHARE = 0.1     # "low on the expert's moves": fewer than 10% of them flagged (our boundary)
COST_VARIANTS = ("idve", "idve_code", "idve_floor")
RL_BASE = "iqlearn"


def _final(rec: dict, sample: str, metric: str) -> dict:
    return {s["seed"]: s[metric] for s in rec["recovery"]["final"][sample] if s.get(metric) is not None}


def recovery_verdicts(records: list[dict], variants=COST_VARIANTS) -> list:
    """Per (claim, variant) over the tasks (``vd.every``; parts per task):

    - ``f7-separates`` (paper, Section 6.3 / Figure 7): the variant's Q^c ranks unsafe transitions better than
      IQ-Learn's recovered reward: AUC difference > 0 in-sample. Precondition: both carry recovery metrics and
      the sample holds both labels.
    - ``f7-sparse`` (paper; the boundary is ours): the learned cost is low on the expert's moves: the share of
      expert moves flagged (``final_diagnostics``' tolerance-based share) < ``SPARSE_SHARE``.
    Every seed counts, degenerate ones too (named in the evidence): these claims measure the learned cost, and a
    seed's degeneracy is about its policy or is itself the measurement (most expert moves flagged: not sparse)."""
    from bench.verdicts.claims_cont import budget_of

    by = {(r["task"], r["method"]): r for r in records}
    tasks = sorted({t for t, _ in by})
    out = []
    claims = {"f7-separates": "IDVE's learned cost separates unsafe from safe transitions better than offline IL's "
                              "recovered reward (Q^c AUC minus IQ-Learn's -r_hat AUC, in-sample, > 0)",
              "f7-sparse": f"IDVE's learned cost is sparse: fewer than {SPARSE_SHARE:.0%} of the expert's moves are "
                           "flagged (δ^c above its tolerance)"}
    for v in variants:
        if not any(m == v for _, m in by):
            continue
        parts = {cid: [] for cid in claims}
        for t in tasks:
            a = by.get((t, v))
            if a is None:
                continue
            budget = budget_of(a, reading="each seed's final networks")
            deg = _degenerate(a)
            named = f"; degenerate seeds {' '.join(map(str, deg))} included" if deg else ""
            b = by.get((t, RL_BASE))
            if not a.get("recovery") or not (b or {}).get("recovery"):
                pre, outcome, iv = "both records carry recovery metrics: no (rerun)", vd.UNTESTABLE, None
            elif a["recovery"]["labels"]["in_sample"]["unsafe"] in (0, a["recovery"]["labels"]["in_sample"][
                    "transitions"]):
                pre, outcome, iv = "the sample holds both labels: no", vd.UNTESTABLE, None
            else:
                pre = "both carry recovery metrics; the sample holds both labels"
                sa, sb = _final(a, "in_sample", "auc_qc"), _final(b, "in_sample", "auc_qc")
                if not sa or not sb:
                    outcome, iv = vd.INCONCLUSIVE, None
                else:
                    iv = vd.difference(list(sa.values()), list(sb.values()))
                    outcome = vd.judge(iv, ">")
            seeds = {"method": sorted(sa), "baseline": sorted(sb)} if iv is not None else {}
            parts["f7-separates"].append(_verdict("f7-separates", claims["f7-separates"], v, t, outcome, iv, budget,
                                                  pre, "AUC difference", named, seeds=seeds,
                                                  poi=None if iv is None else vd.claimed_poi(iv, ">")))
            shares = (a.get("final_diagnostics") or {}).get("expert_flagged_share_tol")
            if shares is None:
                pre, outcome, iv = "the record measures flagged expert moves: no (rerun)", vd.UNTESTABLE, None
            else:
                pre = "the record measures flagged expert moves"
                iv = vd.mean_interval(list(shares)) if len(shares) else None
                outcome = vd.judge(iv, "<", SPARSE_SHARE) if iv else vd.INCONCLUSIVE
            seeds = {"method": [int(x) for x in a["seeds"]], "baseline": []} if iv is not None else {}  # per seed
            parts["f7-sparse"].append(_verdict("f7-sparse", claims["f7-sparse"], v, t, outcome, iv, budget, pre,
                                               "share of expert moves flagged", named, seeds=seeds))
        for cid, ps in parts.items():
            if ps:
                testable = [p for p in ps if p.outcome != vd.UNTESTABLE]
                how = f"testable on {len(testable)} of {len(ps)} tasks; " + ", ".join(
                    f"{p.task}: {p.outcome}" + ("" if p.outcome != vd.UNTESTABLE else f" ({p.precondition})")
                    for p in ps)
                out.append(vd.Verdict(cid, claims[cid], "Constraint recovery (Figure 7, Section 6.3)", v,
                                      "every task", vd.every([p.outcome for p in ps]), budget=ps[0].budget,
                                      parts=ps, precondition="per task", evidence=how, source="paper"))
    return out


def _verdict(cid, claim, method, task, outcome, iv, budget, pre, what, named="", seeds=None, poi=None) -> vd.Verdict:
    return vd.Verdict(cid, claim, "Constraint recovery (Figure 7, Section 6.3)", method, task, outcome,
                      difference=None if iv is None else iv.value,
                      ci=None if iv is None else (iv.low, iv.high), poi=poi, seeds=seeds or {}, budget=budget,
                      precondition=pre,
                      evidence=("" if iv is None else f"{what}: {vd.fmt_interval(iv, 3)}") + named, source="paper")
