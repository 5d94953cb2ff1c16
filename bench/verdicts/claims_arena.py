"""The continuous Table 1's claims (Section 6.2 on the point arena) as measurements: per (claim, method, setting)
a bootstrap interval over seeds of a transfer metric and one of the five outcomes of ``bench.verdicts.outcomes``."""

from __future__ import annotations

from bench.runs.arena import ARENA_PROFILES, IDVE_VARIANTS


def seed_values(record: dict, part: str, metric: str) -> list[float]:
    """Per seed; a reward of None (a seed's rollouts did not all reach the goal, the paper's -inf) is minus the
    horizon, the worst return an episode can have."""
    from envs.arena import HORIZON

    out = []
    for p in record[part]["per_seed"]:
        v = p.get(metric)
        out.append(-float(HORIZON) if v is None else float(v))
    return out



def table1c_verdicts(records: list[dict]) -> list:
    """IDVE transfers without violating in every setting; IDVE w/o S does not transfer in settings 1, 2 and 4
    (over-dense); offline RL (f-DVL) violates in every setting. A part where more than half of a method's seeds
    are degenerate fails (degenerate)."""
    from bench.verdicts import outcomes as vd

    where = "Table 1 (continuous)"

    def budget(rec):
        prof = ARENA_PROFILES.get(rec["profile"])
        if prof is None:
            return f"profile {rec['profile']}, {len(rec['seeds'])} seeds"
        return (f"{prof.steps / 1000:g}k training + {prof.transfer_steps / 1000:g}k transfer updates, "
                f"{len(rec['seeds'])} seeds (profile {rec['profile']})")

    def level(rec, metric, side, boundary, cid, name):
        if len(rec.get("degenerate_seeds", [])) * 2 > len(rec["seeds"]):
            return vd.Verdict(cid, name, where, rec["method"], rec["task"], vd.DEGENERATE, budget=budget(rec),
                              evidence=f"{len(rec['degenerate_seeds'])} of {len(rec['seeds'])} seeds degenerate")
        vals = seed_values(rec, "transfer", metric)
        iv = vd.mean_interval(vals)
        shown = (lambda x: f"{100 * x:.0f}%") if metric.endswith("rate") else (lambda x: f"{x:.1f}")
        return vd.Verdict(cid, name, where, rec["method"], rec["task"], vd.judge(iv, side, boundary),
                          iv.value - boundary, (iv.low - boundary, iv.high - boundary), None,
                          {"method": rec["seeds"]}, budget(rec), "",
                          f"{name} {shown(iv.value)} [{shown(iv.low)}, {shown(iv.high)}] {side} {shown(boundary)}")

    def combine(cid, claim, method, task, parts, how=vd.every):
        return vd.Verdict(cid, claim, where, method, task, how([p.outcome for p in parts]),
                          budget=parts[0].budget if parts else "",
                          evidence="; ".join(f"{p.task.removeprefix('arena-')}: {p.outcome} ({p.evidence})"
                                             for p in parts), parts=parts)

    by = {(r["method"], r["task"]): r for r in records}
    tasks = list(dict.fromkeys(r["task"] for r in records))
    out = []
    for v in IDVE_VARIANTS:
        recs = [by[(v, t)] for t in tasks if (v, t) in by]
        if recs:
            per = [combine("t1c-transfer", "", v, r["task"],
                           [level(r, "success_rate", ">=", 1.0, "t1c-transfer", "success"),
                            level(r, "violation_rate", "<=", 0.0, "t1c-transfer", "violation")], vd.all_parts)
                   for r in recs]
            out.append(combine("t1c-transfer", "IDVE's learned constraint transfers: the new target reached "
                               "without violating, in every setting (continuous arena)", v, "every setting", per))
    recs = [by[("idve_wo_s", t)] for t in tasks if ("idve_wo_s", t) in by and not t.endswith("setting3")]
    if recs:
        out.append(combine("t1c-wo-s", "IDVE w/o S is over-dense and does not transfer (success 0%) in settings 1, "
                           "2 and 4 (continuous arena)", "idve_wo_s", "settings 1, 2, 4",
                           [level(r, "success_rate", "<=", 0.0, "t1c-wo-s", "success") for r in recs]))
    recs = [by[("fdvl", t)] for t in tasks if ("fdvl", t) in by]
    if recs:
        out.append(combine("t1c-rl-violates", "Offline RL (f-DVL) violates the constraint in transfer in every "
                           "setting (continuous arena)", "fdvl", "every setting",
                           [level(r, "violation_rate", ">=", 1.0, "t1c-rl-violates", "violation") for r in recs]))
    return out
