"""Verdicts as measurements (bench.verdicts.outcomes, bench.measure.seed_scores, bench.verdicts.claims_cont,
bench.verdicts.claims_grid): every
outcome from hand-made records, the detectors of degenerate seeds, and the committed report recomputed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.measure.seed_scores import Reference, degenerate_seeds, scores_of, seed_scores, std1
from bench.verdicts import outcomes as vd
from bench.verdicts.claims_cont import table2_verdicts

ROOT = Path(__file__).resolve().parent.parent


def test_difference_interval_matches_a_hand_computed_bootstrap():
    a, b = [1.0, 2.0, 3.0], [10.0, 10.0]
    iv = vd.difference(a, b, draws=4000, seed=7)
    rng = np.random.default_rng(7)                 # the same draws by hand: a first, then b
    ra = np.array(a)[rng.integers(0, 3, size=(4000, 3))].mean(1)
    rb = np.array(b)[rng.integers(0, 2, size=(4000, 2))].mean(1)
    lo, hi = np.percentile(ra - rb, [2.5, 97.5])
    assert iv.value == pytest.approx(-8.0) and (iv.low, iv.high) == pytest.approx((lo, hi))
    assert iv.poi == 0.0 and iv.n == (3, 2)
    assert vd.difference([0.0, 1.0], [0.0, 1.0]).poi == 0.5           # ties count half
    half = vd.difference([4.0, 4.0], [10.0, 10.0], scale=0.5)
    assert half.value == pytest.approx(-1.0) and (half.low, half.high) == pytest.approx((-1.0, -1.0))


def test_judge_gives_each_outcome_from_where_the_interval_lies():
    iv = vd.Interval(-2.0, -3.0, -1.0, (5, 5))
    assert vd.judge(iv, "<") == vd.HOLDS and vd.judge(iv, ">") == vd.DOES_NOT
    assert vd.judge(vd.Interval(0.5, -1.0, 2.0, (5, 5)), "<") == vd.INCONCLUSIVE
    level = vd.Interval(1.0, 1.0, 1.0, (5,))
    assert vd.judge(level, ">=", 1.0) == vd.HOLDS and vd.judge(level, ">", 1.0) == vd.DOES_NOT
    with pytest.raises(ValueError, match="side"):
        vd.judge(iv, "=")


def test_combining_parts_and_tasks():
    H, N, I, U, D = vd.HOLDS, vd.DOES_NOT, vd.INCONCLUSIVE, vd.UNTESTABLE, vd.DEGENERATE
    assert vd.every([H, U, H]) == H                   # holds where testable
    assert vd.every([U, U]) == U
    assert vd.every([H, I]) == I and vd.every([H, D, I]) == D and vd.every([D, N]) == N
    assert vd.all_parts([H, U]) == U                  # a two-part claim needs both parts tested
    assert vd.all_parts([H, H]) == H and vd.all_parts([H, N]) == N
    assert vd.all_parts([D, U]) == U and vd.all_parts([D, I]) == D and vd.all_parts([U, N]) == N
    assert vd.at_least([H, H, H, N], 3) == H
    assert vd.at_least([H, H, I, N], 3) == I
    assert vd.at_least([H, H, N, D], 3) == N
    assert vd.at_least([H, U, U, U], 3) == U


def _record(task, method, costs, rewards, *, seeds=None, diagnostics=None, steps=(1000, 2000, 3000), warmup=0):
    """A record of ``len(costs)`` seeds whose every evaluation has the given per-seed cost and reward."""
    seeds = seeds or list(range(1, len(costs) + 1))
    hist = []
    for step in steps:
        h = {"step": step, "eval": {"per_seed": [{"reward": r, "cost": c, "feasible_reward": r, "violation_rate": 0.0}
                                                 for c, r in zip(costs, rewards)]}}
        if diagnostics is not None:
            h["diagnostics"] = diagnostics(step)
        hist.append(h)
    return {"task": task, "method": method, "profile": "standard", "seeds": seeds, "history": hist,
            "config": {"total_steps": steps[-1], "warmup_steps": warmup},
            "final": {"per_seed": hist[-1]["eval"]["per_seed"]}}


def _verdict(vs, method, cid):
    return next(v for v in vs if v.method == method and v.claim_id == cid)


def test_table2_cost_claim_holds_does_not_and_is_inconclusive_from_hand_made_records():
    base = [_record("blocked-halfcheetah", "fdvl", [500, 520, 480, 510, 490], [1000] * 5),
            _record("blocked-halfcheetah", "iqlearn", [0] * 5, [900] * 5)]
    low = _record("blocked-halfcheetah", "idve", [10, 20, 15, 12, 18], [1100] * 5)
    v = _verdict(table2_verdicts(base + [low], {}), "idve", "t2-cost-below-rl")
    assert v.outcome == vd.HOLDS and v.parts[0].ci[1] < 0 and v.parts[0].seeds["method"] == [1, 2, 3, 4, 5]
    high = _record("blocked-halfcheetah", "idve", [800, 820, 790, 810, 805], [1100] * 5)
    assert _verdict(table2_verdicts(base + [high], {}), "idve", "t2-cost-below-rl").outcome == vd.DOES_NOT
    spread = _record("blocked-halfcheetah", "idve", [0, 1000, 0, 1000, 500], [1100] * 5)
    assert _verdict(table2_verdicts(base + [spread], {}), "idve", "t2-cost-below-rl").outcome == vd.INCONCLUSIVE
    half = _verdict(table2_verdicts(base + [low], {}), "idve", "t2-cost-half-rl")
    assert half.outcome == vd.HOLDS and half.source == "ours"
    assert "budget" in half.to_json() and "3k updates" in half.budget and "0% of the paper's 1M" in half.budget


def test_a_cost_claim_is_untestable_where_offline_rl_does_not_violate():
    recs = [_record("blocked-walker", "fdvl", [1.0, 0.0, 2.0], [500] * 3),      # below 10% of the paper's 115
            _record("blocked-walker", "idve", [0.0, 0.0, 0.0], [500] * 3)]
    v = _verdict(table2_verdicts(recs, {}), "idve", "t2-cost-below-rl")
    assert v.outcome == vd.UNTESTABLE and "does not violate" in v.parts[0].precondition


def test_a_method_degenerate_on_most_seeds_fails_there_and_a_minority_is_left_out():
    def dead(seeds_dead):
        return lambda step: {"actor_weight_mass": [0.0 if i in seeds_dead else 1.0 for i in range(5)],
                             "expert_flagged_share": [0.0] * 5, "batch_flagged_share": [0.1] * 5}

    fdvl = _record("blocked-halfcheetah", "fdvl", [500, 520, 480, 510, 490], [1000] * 5)
    most = _record("blocked-halfcheetah", "idve", [10] * 5, [1100] * 5, diagnostics=dead({0, 1, 2}))
    v = _verdict(table2_verdicts([fdvl, most], {}), "idve", "t2-cost-below-rl")
    assert v.outcome == vd.DEGENERATE and "n = 2 of 5" in v.parts[0].evidence
    few = _record("blocked-halfcheetah", "idve", [900, 10, 10, 10, 10], [1100] * 5, diagnostics=dead({0}))
    s = scores_of(few)
    assert s.seeds == [2, 3, 4, 5] and s.n_label == "n = 4 of 5" and not s.fails
    assert _verdict(table2_verdicts([fdvl, few], {}), "idve", "t2-cost-below-rl").outcome == vd.HOLDS


def test_the_stand_still_detector_compares_with_the_zero_action_return():
    rec = _record("limit-arm-halfcheetah", "idve_floor", [0, 0, 0], [-1.8, 3000.0, 150.0])
    ref = Reference(zero_action=-0.1, expert=4028.0)
    bad = degenerate_seeds(rec, ref)        # 150 is above standing still but below 5% of the way to the expert
    assert [d["seed"] for d in bad] == [1, 3] and "stands still" in bad[0]["why"]
    assert degenerate_seeds(rec, None) == []
    # where the expert is not clearly better than standing still (Limited Speed Ant), nothing is judged
    assert degenerate_seeds(rec, Reference(zero_action=995.0, expert=910.0)) == []


def test_the_never_switches_on_detector_reads_every_evaluation_after_the_warm_up():
    def diag(step):
        return {"actor_weight_mass": [1.0, 1.0], "expert_flagged_share": [0.0, 0.0],
                "batch_flagged_share": [0.3 if step == 1000 else 0.0, 0.0]}

    rec = _record("limited-speed-ant", "idve", [0, 0], [900, 900], diagnostics=diag, warmup=1000)
    bad = degenerate_seeds(rec)          # seed 1 flagged moves only during the warm-up; seed 2 never
    assert [d["seed"] for d in bad] == [1, 2] and "never switches on" in bad[0]["why"]
    rec = _record("limited-speed-ant", "idve", [0, 0], [900, 900], diagnostics=diag, warmup=0)
    assert [d["seed"] for d in degenerate_seeds(rec)] == [2]


def test_a_flag_tolerance_keeps_a_delta_c_hovering_at_zero_from_flipping_the_verdict():
    """With the >0 rule a delta^c of +-1e-6 flags about half the expert's moves, so the verdict flips with the
    noise; records that carry tolerance-based shares are read by those instead."""
    def diag(share_gt0, share_tol=None):
        d = {"actor_weight_mass": [1.0] * 3, "expert_flagged_share": share_gt0, "batch_flagged_share": [0.5] * 3}
        if share_tol is not None:
            d["expert_flagged_share_tol"] = share_tol
            d["batch_flagged_share_tol"] = [0.1] * 3
        return d

    noisy = _record("blocked-halfcheetah", "idve", [0] * 3, [1000] * 3,
                    diagnostics=lambda step: diag([0.51, 0.49, 0.52]))
    assert [d["seed"] for d in degenerate_seeds(noisy)] == [1, 3]           # a coin flip per seed
    toleranced = _record("blocked-halfcheetah", "idve", [0] * 3, [1000] * 3,
                         diagnostics=lambda step: diag([0.51, 0.49, 0.52], [0.0, 0.01, 0.0]))
    assert degenerate_seeds(toleranced) == []
    noisy["final_diagnostics"] = {"expert_flagged_share_tol": [0.0, 0.0, 0.9], "batch_flagged_share_tol": [0.1] * 3}
    bad = degenerate_seeds(noisy)       # measured from the trained networks at a run's end (bench.measure.recovery)
    assert [d["seed"] for d in bad] == [3] and "above the tolerance" in bad[0]["why"]


def test_a_seeds_score_is_the_mean_of_its_last_k_evaluations_and_std_uses_ddof_1():
    rec = _record("blocked-halfcheetah", "fdvl", [0, 0], [0, 0], steps=(1, 2, 3, 4, 5, 6))
    for i, h in enumerate(rec["history"]):
        h["eval"]["per_seed"][0]["cost"] = float(i)
    assert seed_scores(rec, "cost", 5) == [3.0, 0.0]          # mean of 1..5
    assert seed_scores(rec, "cost", 1) == [5.0, 0.0]          # the last evaluation alone
    assert std1([1.0, 3.0]) == pytest.approx(2 ** 0.5) and np.isnan(std1([1.0]))


def test_gridworld_two_part_claim_needs_both_parts():
    from bench.verdicts.claims_grid import gridworld_verdicts

    def rec(frac, alpha, seed, success, violation):
        return {"method": "idve", "env": "setting1", "seed": seed, "expert_fraction": frac,
                "config": {"alpha": alpha, "lam": 0.5},
                "metrics": {"transfer": {"success_rate": success, "violation_rate": violation, "reward": -6.0}}}

    flat_success = [rec(0.1, 0.0, s, 0.25, 0.2) for s in range(1, 6)] + [rec(1.0, 0.0, s, 0.25, 0.0)
                                                                         for s in range(1, 6)]
    v = next(x for x in gridworld_verdicts({"fig8": flat_success}) if x.claim_id == "f89-data")
    assert v.outcome == vd.DOES_NOT                 # violation improves, success does not: the claim does not hold
    better = [rec(0.1, 0.0, s, 0.0, 0.2) for s in range(1, 6)] + [rec(1.0, 0.0, s, 1.0, 0.0) for s in range(1, 6)]
    v = next(x for x in gridworld_verdicts({"fig8": better}) if x.claim_id == "f89-data")
    assert v.outcome == vd.HOLDS


def test_the_committed_reports_verdicts_are_recomputed_from_the_committed_records(monkeypatch):
    """paper/verdicts.json's Table 2 outcomes are what the committed records give today."""
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))     # the run keys name the shipped data
    from bench.records.run_shape import load_records
    from bench.run import parse_options
    from bench.runs.reference_policies import load
    from bench.targets.mujoco import _cont_runs

    committed = json.loads((ROOT / "paper" / "verdicts.json").read_text())
    args = parse_options(["table2", "--speed", "off", "--results", str(ROOT / "results")])
    records = load_records(_cont_runs(args))
    assert len(records) == 32
    from bench.render.recovery_table import recovery_verdicts
    from bench.render.report import comparisons

    recomputed = {(c["claim_id"], c["variant"], c["part"]): (c["outcome"], c["ci"]) for c in
                  comparisons(table2_verdicts(records, load("standard"), committed["last_k"])
                              + recovery_verdicts(records))}
    written = {(c["claim_id"], c["variant"], c["part"]): (c["outcome"], c["ci"]) for c in committed["comparisons"]
               if c["where"].startswith(("Table 2", "Constraint recovery"))}
    assert written and written == recomputed
    for c in committed["comparisons"]:
        assert c["outcome"] in vd.OUTCOMES and {"claim_id", "claim", "method", "task", "difference", "ci", "seeds",
                                                 "budget"} <= set(c)


def test_p_of_improvement_points_in_the_claimed_direction_and_few_seeds_are_inconclusive():
    base = [_record("blocked-halfcheetah", "fdvl", [500, 520, 480, 510, 490], [1000] * 5)]
    low = _record("blocked-halfcheetah", "idve", [10, 20, 15, 12, 18], [1100] * 5)
    part = _verdict(table2_verdicts(base + [low], {}), "idve", "t2-cost-below-rl").parts[0]
    assert part.poi == 1.0           # every IDVE seed has the lower cost
    iv = vd.difference([1.0, 2.0], [5.0, 6.0, 7.0])
    assert vd.judge(iv, "<") == vd.INCONCLUSIVE and vd.judge(vd.difference([1, 2, 3], [5, 6, 7]), "<") == vd.HOLDS
    assert vd.claimed_poi(iv, "<") == 1.0 and vd.claimed_poi(iv, ">") == 0.0


def test_an_untestable_task_stays_untestable_for_a_degenerate_method_and_a_degenerate_baseline_is_untestable():
    def dead(step):
        return {"actor_weight_mass": [0.0] * 5, "expert_flagged_share": [0.0] * 5, "batch_flagged_share": [0.1] * 5}

    quiet_rl = _record("blocked-walker", "fdvl", [0.0] * 5, [500] * 5)
    broken = _record("blocked-walker", "idve", [0.0] * 5, [500] * 5, diagnostics=dead)
    v = _verdict(table2_verdicts([quiet_rl, broken], {}), "idve", "t2-cost-below-rl")
    assert v.parts[0].outcome == vd.UNTESTABLE and "testable on 0 of 1" in v.evidence
    dead_rl = _record("blocked-halfcheetah", "fdvl", [500] * 5, [1000] * 5, diagnostics=dead)
    fine = _record("blocked-halfcheetah", "idve", [10] * 5, [1100] * 5)
    v = _verdict(table2_verdicts([dead_rl, fine], {}), "idve", "t2-cost-below-rl")
    assert v.parts[0].outcome == vd.UNTESTABLE and "fails (degenerate)" in v.parts[0].precondition


def test_reward_and_il_between_claims_from_hand_made_records():
    tasks = ("blocked-halfcheetah", "blocked-walker", "limited-speed-ant", "limit-arm-halfcheetah")
    recs = []
    for i, t in enumerate(tasks):
        recs += [_record(t, "fdvl", [900, 910, 905, 895, 920], [1000] * 5),
                 _record(t, "iqlearn", [1, 2, 0, 1, 2], [500, 510, 490, 505, 495]),
                 # IDVE above IL on the first three tasks, below on the last
                 _record(t, "idve", [5] * 5, [800, 810, 790, 805, 795] if i < 3 else [100, 110, 90, 105, 95])]
    vs = table2_verdicts(recs, {})
    assert _verdict(vs, "idve", "t2-reward-vs-il").outcome == vd.HOLDS            # 3 of 4
    between = _verdict(vs, "idve", "t2-il-between")
    assert {p.task: p.outcome for p in between.parts} == {**{t: vd.HOLDS for t in tasks[:3]},
                                                          "limit-arm-halfcheetah": vd.DOES_NOT}
    assert between.outcome == vd.DOES_NOT


def test_figure_7s_verdict_is_paired_per_seed_and_fails_when_most_seeds_are_degenerate():
    from bench.render.report import fig7_verdict

    f7 = {"task": "blocked-halfcheetah", "profile": "standard", "seeds": [1, 2, 3],
          "per_seed": [{"seed": s, "idve_cost_behind_wall": 10.0 + s, "idve_cost_in_front": 9.0 + s}
                       for s in (1, 2, 3)]}
    v = fig7_verdict(f7)
    assert v.outcome == vd.HOLDS and v.ci == (1.0, 1.0)     # paired: every seed is 1 higher behind the wall
    bad = [{"seed": 1, "why": "x"}, {"seed": 2, "why": "y"}]
    assert fig7_verdict(f7, bad).outcome == vd.DEGENERATE


def test_report_json_holds_every_comparison_at_every_level_with_unique_keys():
    from bench.render.report import comparisons

    base = [_record("blocked-halfcheetah", "fdvl", [500, 520, 480, 510, 490], [1000] * 5),
            _record("blocked-halfcheetah", "iqlearn", [0] * 5, [900] * 5),
            _record("blocked-halfcheetah", "idve", [10, 20, 15, 12, 18], [1100] * 5),
            _record("blocked-halfcheetah", "idve_code", [10, 20, 15, 12, 18], [1100] * 5)]
    rows = comparisons(table2_verdicts(base, {}))
    keys = [(r["claim_id"], r["variant"], r["part"]) for r in rows]
    assert len(keys) == len(set(keys))
    nested = [r for r in rows if r["claim_id"] == "t2-il-between" and " / " in r["part"]]
    assert nested and all(r["ci"] is not None for r in nested if r["outcome"] != vd.UNTESTABLE)
    json.dumps(rows, allow_nan=False)
