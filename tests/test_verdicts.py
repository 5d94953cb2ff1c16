"""Verdicts as measurements (bench.verdicts.outcomes, bench.measure.seed_scores, bench.verdicts.claims_cont,
bench.verdicts.claims_grid): every
outcome from hand-made records, the detectors of degenerate seeds, and the committed report recomputed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.measure.seed_scores import Reference, degenerate_seeds, reference_of, scores_of, seed_scores, std1
from bench.verdicts import outcomes as vd
from bench.verdicts.claims_cont import table2_verdicts

ROOT = Path(__file__).resolve().parent.parent


def test_difference_interval_matches_a_hand_computed_bootstrap():
    a, b = [1.0, 2.0, 3.0], [9.0, 11.0]            # both sides vary: each is resampled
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
    assert vd.at_least([D, D, D, D], 3) == D and vd.at_least([H, H, D, U], 3) == D   # degeneracy rules it out
    assert vd.at_least([H, D, D, I], 3) == D and vd.at_least([H, I, I, D], 3) == I
    assert vd.at_least([H, D, D, N], 3) == N                  # a part that does not decides, as in every()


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
    # its interval above 0 is not enough: the mean must reach the stated minimum (10% of the paper's 115.32)
    recs[0] = _record("blocked-walker", "fdvl", [5.0, 6.0, 7.0], [500] * 3)
    v = _verdict(table2_verdicts(recs, {}), "idve", "t2-cost-below-rl")
    assert v.outcome == vd.UNTESTABLE and "below the minimum 11.5" in v.parts[0].precondition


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

    # the verdict itself: two draws of the same noise flip it under the > 0 rule, not under the tolerance
    fdvl = _record("blocked-halfcheetah", "fdvl", [500, 520, 480, 510, 490], [1000] * 5)

    def outcome(share_gt0, share_tol=None):
        d = {"actor_weight_mass": [1.0] * 5, "expert_flagged_share": share_gt0, "batch_flagged_share": [0.5] * 5}
        if share_tol is not None:
            d |= {"expert_flagged_share_tol": share_tol, "batch_flagged_share_tol": [0.1] * 5}
        idve = _record("blocked-halfcheetah", "idve", [10, 20, 15, 12, 18], [1100] * 5, diagnostics=lambda step: d)
        return _verdict(table2_verdicts([fdvl, idve], {}), "idve", "t2-cost-below-rl").outcome

    draws = ([0.51, 0.49, 0.52, 0.49, 0.49], [0.51, 0.51, 0.52, 0.49, 0.49])
    assert [outcome(d) for d in draws] == [vd.HOLDS, vd.DEGENERATE]
    assert [outcome(d, t) for d, t in zip(draws, ([0.0, 0.01, 0.0, 0.0, 0.0], [0.01, 0.0, 0.0, 0.0, 0.0]))] == \
        [vd.HOLDS, vd.HOLDS]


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


def test_the_committed_reports_figure_7_and_continuous_table_1_verdicts_are_recomputed(monkeypatch):
    """The other verdicts whose inputs are committed (paper/fig7.json, results/arena/) are what they give today."""
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))
    from bench.records.run_shape import load_records
    from bench.render.report import comparisons, fig7_verdict
    from bench.run import parse_options
    from bench.runs.reference_policies import load
    from bench.targets.arena import table1c_runs
    from bench.targets.mujoco import _cont_runs
    from bench.verdicts.claims_arena import table1c_verdicts

    def outcomes(rows):        # every row's (claim, variant, outcome, interval), whatever its part is labelled
        return sorted((c["claim_id"], c["variant"], c["outcome"], repr(c["ci"])) for c in rows)

    committed = json.loads((ROOT / "paper" / "verdicts.json").read_text())
    args = parse_options(["table1c", "--speed", "off", "--results", str(ROOT / "results")])
    verdicts = table1c_verdicts(load_records(table1c_runs(args)))
    f7 = json.loads((ROOT / "paper" / "fig7.json").read_text())
    rec = next(r for r in load_records(_cont_runs(args)) if (r["task"], r["method"]) == (f7["task"], f7["method"]))
    degenerate = degenerate_seeds(rec, reference_of(load("standard").get(rec["task"])), committed["last_k"])
    recomputed = outcomes(comparisons([*verdicts, fig7_verdict(f7, degenerate)]))
    written = outcomes(c for c in committed["comparisons"] if c["where"].startswith(("Figure 7", "Table 1 (cont")))
    assert len(recomputed) > 20 and written == recomputed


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


def test_the_reward_claim_against_a_degenerate_iq_learn_is_untestable_even_for_a_degenerate_idve():
    def dead(step):
        return {"actor_weight_mass": [0.0] * 5, "expert_flagged_share": [0.0] * 5, "batch_flagged_share": [0.1] * 5}

    t = "blocked-halfcheetah"
    rl = _record(t, "fdvl", [900] * 5, [1000] * 5)
    outcomes = {}
    for il_dead in (False, True):
        for idve_dead in (False, True):
            il = _record(t, "iqlearn", [1] * 5, [500] * 5, diagnostics=dead if il_dead else None)
            me = _record(t, "idve", [5] * 5, [800] * 5, diagnostics=dead if idve_dead else None)
            v = _verdict(table2_verdicts([rl, il, me], {}), "idve", "t2-reward-vs-il")
            outcomes[il_dead, idve_dead] = v.parts[0].outcome
    assert outcomes == {(False, False): vd.HOLDS, (False, True): vd.DEGENERATE,
                        (True, False): vd.UNTESTABLE, (True, True): vd.UNTESTABLE}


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
    assert all(set(r["seeds"]) == {"method", "baseline"} for r in rows)     # item 7's shape, also with no comparison
    json.dumps(rows, allow_nan=False)


def test_the_variant_tables_put_the_mujoco_claims_under_the_mujoco_variants(tmp_path):
    """Constraint recovery and Figure 7 are MuJoCo claims: judged for `idve_floor`, not `idve_gap` (issue 28, 11)."""
    from bench.options.run_options import RunOptions
    from bench.render.report import write_report

    recs = [_record("blocked-halfcheetah", m, [500] * 5 if m == "fdvl" else [10] * 5, [1000] * 5)
            for m in ("fdvl", "iqlearn", "idve", "idve_floor")]
    write_report({"table2": recs}, tmp_path, RunOptions())
    text = (tmp_path / "README.md").read_text()
    head = "### Which gridworld IDVE meets each claim"
    grid = text.split(head)[1].split("### Which MuJoCo")[0] if head in text else ""
    mujoco = text.split("### Which MuJoCo IDVE meets each claim")[1].split("\n## ")[0]
    assert "Constraint recovery" not in grid
    row = next(line for line in mujoco.splitlines() if "Constraint recovery" in line)
    assert [c.strip() for c in row.strip("|").split("|")][2:] == ["untestable", "-", "untestable"]


def test_the_reference_returns_are_measured_recorded_and_validated(tmp_path):
    """The stand-still detector's zero-action return (issue 28 item 4) is measured with the evaluator and recorded
    per task; episodes split at terminals and timeouts; a malformed file is refused with one line."""
    from bench import reference_policies as command
    from bench.runs import reference_policies as rp
    from core.io import JSONFileError

    data = {"rewards": np.arange(1.0, 7.0), "terminals": np.array([0, 1, 0, 0, 0, 1], bool),
            "timeouts": np.array([0, 0, 0, 1, 0, 0], bool)}
    assert rp.episode_returns(data).tolist() == [3.0, 7.0, 11.0]
    assert command.main(["--profile", "smoke", "--tasks", "point-wall", "--results", str(tmp_path)]) == 0
    got = rp.load("smoke", tmp_path)["point-wall"]
    assert got["zero_action"]["reward"] == 0.0 and got["expert_return"] > 10      # standing still earns nothing
    rp.path_for("smoke", tmp_path).write_text('{"tasks": {"point-wall": {"zero_action": {}}}}')
    with pytest.raises(JSONFileError, match="reference-policy file .*remake it"):
        rp.load("smoke", tmp_path)


def test_an_untestable_gridworld_cell_still_names_its_budget():
    from bench.verdicts.claims_grid import gridworld_verdicts

    recs = [{"method": m, "env": s, "seed": seed, "expert_fraction": 1.0, "config": {"alpha": 0.0, "lam": 0.5},
             "metrics": {"transfer": {"success_rate": 1.0, "violation_rate": 1.0, "reward": -6.0}}}
            for m in ("fdvl", "idve_wo_s", "idve") for s in ("setting1", "setting2", "setting3", "setting4")
            for seed in (1, 2, 3)]
    v = next(x for x in gridworld_verdicts({"table1": recs}) if x.claim_id == "t1-best-safe")
    assert {p.outcome for p in v.parts} == {vd.UNTESTABLE}        # no policy is safe anywhere
    assert all(p.budget == "tabular, the default configuration; 3 seeds per cell" for p in v.parts)


def test_report_json_keys_are_unique_for_the_gridworld_and_arena_claims_too():
    """Two parts of one task (success, violation) get their own key (issue 28 item 7): they shared one."""
    from bench.render.report import comparisons
    from bench.verdicts.claims_arena import table1c_verdicts
    from bench.verdicts.claims_grid import gridworld_verdicts

    def grid(method, env, frac, alpha, seed):
        return {"method": method, "env": env, "seed": seed, "expert_fraction": frac,
                "config": {"alpha": alpha, "lam": 0.5},
                "metrics": {"transfer": {"success_rate": 1.0, "violation_rate": 0.0, "reward": -6.0}}}

    settings = ("setting1", "setting2", "setting3", "setting4")
    t1 = [grid(m, s, 1.0, 0.0, seed) for m in ("fdvl", "idve_wo_s", "idve") for s in settings for seed in (1, 2, 3)]
    f8 = [grid("idve", "setting1", f, a, seed) for f in (0.1, 1.0) for a in (0.0, -1.0) for seed in (1, 2, 3)]
    arena = {"method": "idve", "task": "arena-setting1", "seeds": [1, 2, 3], "profile": "standard", "history": [],
             "degenerate_seeds": [], "transfer": {"per_seed": [{"reward": -12.0, "success_rate": 1.0,
                                                                "violation_rate": 0.0}] * 3}}
    rows = comparisons(gridworld_verdicts({"table1": t1, "fig8": f8}) + table1c_verdicts([arena]))
    keys = [(r["claim_id"], r["variant"], r["part"]) for r in rows]
    assert len(rows) > 30 and sorted(k for k in set(keys) if keys.count(k) > 1) == []


def test_the_report_reads_table_2_records_without_measuring_this_machines_speed(monkeypatch, tmp_path):
    """The report only reads records: it keys the standard profile's runs without ``--speed auto``'s measurement
    (~5 s of updates and a cache file under ``results/speed/``), which only a run that trains needs."""
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))
    from bench.execution import machine_speed
    from bench.run import parse_options
    from bench.targets.report_inputs import _table2_part

    def measured(*a, **k):
        raise AssertionError("the report measured the machine's speed")

    monkeypatch.setattr(machine_speed, "choose", measured)
    args = parse_options(["report", "--results", str(ROOT / "results"), "--out", str(tmp_path / "out")])
    assert args.speed == "auto" and args.profile == "standard"
    records, why = _table2_part(args)
    assert len(records) == 32 and why == ""
    assert not (tmp_path / "out").exists()
