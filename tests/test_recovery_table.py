"""bench.render.recovery_table: the recovery rows and the Figure 7 / Section 6.3 verdicts on hand-made records."""

from __future__ import annotations

import math

from bench.render.recovery_table import SPARSE_SHARE, recovery_verdicts, rows, unmeasured
from bench.verdicts import outcomes as vd


def _record(method, aucs, flagged=None, unsafe=50, task="t", degenerate=()):
    seeds = list(range(1, len(aucs) + 1))
    per_seed = [{"seed": s, "auc_qc": a, "ap_qc": a, "auc_dc": None, "ap_dc": None, "flag_precision": None,
                 "flag_recall": None} for s, a in zip(seeds, aucs)]
    rec = {"task": task, "method": method, "profile": "standard", "seeds": seeds, "status": "ok",
           "degenerate_seeds": [{"seed": s, "why": "x"} for s in degenerate], "history": [{"step": 20000}],
           "config": {"total_steps": 20000},
           "recovery": {"labels": {"in_sample": {"transitions": 100, "unsafe": unsafe, "entering": 5},
                                   "heldout": {"transitions": 10, "unsafe": 0, "entering": 0}},
                        "final": {"in_sample": per_seed,
                                  "heldout": [{**p, "auc_qc": None, "ap_qc": None} for p in per_seed]}}}
    if flagged is not None:
        rec["final_diagnostics"] = {"expert_flagged_share_tol": flagged}
    return rec


def _outcome(verdicts, cid, method="idve"):
    return next(v for v in verdicts if v.claim_id == cid and v.method == method).outcome


def test_separation_holds_does_not_and_is_untestable_as_measured():
    il = _record("iqlearn", [0.70, 0.72, 0.71, 0.69, 0.70])
    better = _record("idve", [0.95, 0.96, 0.94, 0.97, 0.95], flagged=[0.01, 0.02, 0.0, 0.01, 0.03])
    worse = _record("idve", [0.55, 0.50, 0.52, 0.58, 0.51], flagged=[0.6, 0.7, 0.5, 0.8, 0.9], degenerate=(1, 2, 3))
    assert _outcome(recovery_verdicts([better, il]), "f7-separates") == vd.HOLDS
    assert _outcome(recovery_verdicts([better, il]), "f7-sparse") == vd.HOLDS
    v = recovery_verdicts([worse, il])
    assert _outcome(v, "f7-separates") == vd.DOES_NOT
    assert _outcome(v, "f7-sparse") == vd.DOES_NOT         # most expert moves flagged: not sparse (seeds counted)
    part = next(x for x in v if x.claim_id == "f7-sparse").parts[0]
    assert "degenerate seeds 1 2 3 included" in part.evidence and part.ci[0] > SPARSE_SHARE
    no_recovery = {k: x for k, x in better.items() if k != "recovery"}
    assert _outcome(recovery_verdicts([no_recovery, il]), "f7-separates") == vd.UNTESTABLE
    one_label = _record("idve", [0.9] * 5, flagged=[0.0] * 5, unsafe=0)
    assert _outcome(recovery_verdicts([one_label, il]), "f7-separates") == vd.UNTESTABLE
    two_seeds = _record("idve", [0.95, 0.96], flagged=[0.0, 0.0])
    assert _outcome(recovery_verdicts([two_seeds, il]), "f7-separates") == vd.INCONCLUSIVE


def test_recovery_verdicts_name_their_seeds_poi_and_that_they_read_the_final_networks():
    il = _record("iqlearn", [0.70, 0.72, 0.71])
    me = _record("idve", [0.95, 0.96, 0.94, 0.97], flagged=[0.01, 0.02, 0.0, 0.01])
    v = recovery_verdicts([me, il])
    sep = next(x for x in v if x.claim_id == "f7-separates").parts[0]
    assert sep.seeds == {"method": [1, 2, 3, 4], "baseline": [1, 2, 3]} and sep.poi == 1.0
    sparse = next(x for x in v if x.claim_id == "f7-sparse").parts[0]
    assert sparse.seeds == {"method": [1, 2, 3, 4], "baseline": []} and sparse.poi is None
    assert sep.budget.endswith("score: each seed's final networks") and "last 5" not in sparse.budget
    assert sep.to_json()["seeds"]["method"] == [1, 2, 3, 4]


def test_rows_say_where_a_number_does_not_exist_and_list_the_unmeasured_records():
    rec = _record("idve", [0.9, 0.8, 0.7])
    got = {(r["metric"], r["sample"]): r for r in rows([rec])}
    assert math.isclose(got[("auc_qc", "in_sample")]["value"], 0.8) and got[("auc_qc", "in_sample")]["n_seeds"] == 3
    assert got[("auc_qc", "heldout")]["n_seeds"] == 0 and math.isnan(got[("auc_qc", "heldout")]["value"])
    old = {k: x for k, x in rec.items() if k != "recovery"}
    fdvl = {**old, "method": "fdvl"}
    assert unmeasured([old, fdvl]) == ["t / idve"]
