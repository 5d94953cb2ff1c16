"""Issue 31 item 6: does doubling the continuous Table 1's budget change a verdict?

Reads the committed records of ``table1c`` at its canonical profile (``standard``) and at twice its budget
(``double``: ``python -m bench.run table1c --profile double``), judges both with the same claims
(``bench.verdicts.claims_arena.table1c_verdicts``) and writes, side by side, every verdict (each claim's overall one
and each setting's part) and each cell's transfer metrics (mean over seeds)::

    python benchmarks/table1c_doubling.py                          # -> results/arena/doubling.{md,json}
    python benchmarks/table1c_doubling.py --out DIR

Nothing is trained here: a profile with records missing is one line naming the command to run, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROFILES = ("standard", "double")
METRICS = ("success_rate", "violation_rate", "reward")


def verdict_rows(verdicts) -> list[dict]:
    """Each claim's overall verdict, then its per-setting parts (a two-part claim's setting verdict combines its
    levels: the levels are listed too)."""
    rows = []

    def walk(v, depth):
        rows.append({"claim_id": v.claim_id, "method": v.method, "task": v.task, "part": v.claim if depth > 1 else "",
                     "depth": depth, "outcome": v.outcome, "evidence": v.evidence if depth else ""})
        for p in v.parts:
            walk(p, depth + 1)

    for v in verdicts:
        walk(v, 0)
    return rows


def metric_rows(records) -> dict:
    from bench.verdicts.claims_arena import seed_values

    out = {}
    for rec in records:
        for metric in METRICS:
            vals = seed_values(rec, "transfer", metric)
            out[(rec["method"], rec["task"], metric)] = sum(vals) / len(vals)
    return out


def load(profile: str, results: Path):
    from bench.records.run_shape import load_records
    from bench.run import parse_options
    from bench.targets.arena import table1c_runs

    runs = table1c_runs(parse_options(["table1c", "--profile", profile, "--results", str(results), "--speed", "off"]))
    recs = load_records(runs)
    if len(recs) != len(runs):
        raise LookupError(f"profile {profile}: {len(runs) - len(recs)} of {len(runs)} records missing under "
                          f"{results}; run `python -m bench.run table1c --profile {profile}` first")
    return recs


def compare(results: Path) -> dict:
    from bench.verdicts.claims_arena import table1c_verdicts

    recs = {p: load(p, results) for p in PROFILES}
    verdicts = {p: verdict_rows(table1c_verdicts(recs[p])) for p in PROFILES}
    keys = [(r["claim_id"], r["method"], r["task"], r["part"]) for r in verdicts["standard"]]
    if keys != [(r["claim_id"], r["method"], r["task"], r["part"]) for r in verdicts["double"]]:
        raise LookupError("the two profiles' verdicts do not line up (different methods or settings recorded)")
    rows = [{**{k: a[k] for k in ("claim_id", "method", "task", "part", "depth")},
             "standard": a["outcome"], "double": b["outcome"], "same": a["outcome"] == b["outcome"],
             "evidence_standard": a["evidence"], "evidence_double": b["evidence"]}
            for a, b in zip(verdicts["standard"], verdicts["double"])]
    metrics = {p: metric_rows(recs[p]) for p in PROFILES}
    cells = [{"method": m, "task": t, "metric": k, "standard": v, "double": metrics["double"][(m, t, k)]}
             for (m, t, k), v in metrics["standard"].items()]
    top = [r for r in rows if r["depth"] == 0]
    return {"profiles": {p: {"steps": recs[p][0]["config"]["total_steps"], "records": len(recs[p]),
                             "seeds": recs[p][0]["seeds"]} for p in PROFILES},
            "claims_unchanged": sum(r["same"] for r in top), "claims": len(top),
            "verdicts_unchanged": sum(r["same"] for r in rows), "verdicts": len(rows),
            "verdict_rows": rows, "transfer_means": cells}


def markdown(doc: dict) -> str:
    std, dbl = doc["profiles"]["standard"], doc["profiles"]["double"]
    lines = ["# Table 1 (continuous): the canonical budget against twice it (issue 31 item 6)", "",
             f"`standard`: {std['steps']} training + transfer updates; `double`: {dbl['steps']}; "
             f"{len(std['seeds'])} seeds, {std['records']} records each. Written by `benchmarks/table1c_doubling.py` "
             "from the committed records.", "",
             f"**Claims whose verdict is unchanged: {doc['claims_unchanged']} of {doc['claims']}**; every verdict "
             f"(each setting and each part too): {doc['verdicts_unchanged']} of {doc['verdicts']}.", "",
             "| claim | method | setting / part | standard | double | |", "|---|---|---|---|---|---|"]
    for r in doc["verdict_rows"]:
        where = r["task"] if r["depth"] <= 1 else f"{r['task']}: {r['part']}"
        lines.append(f"| {r['claim_id'] if r['depth'] == 0 else ''} | {r['method'] if r['depth'] == 0 else ''} | "
                     f"{'&nbsp;' * 4 * r['depth']}{where} | {r['standard']} | {r['double']} | "
                     f"{'' if r['same'] else 'changed'} |")
    lines += ["", "## Transfer means over seeds", "", "| method | setting | metric | standard | double |",
              "|---|---|---|---|---|"]
    for c in doc["transfer_means"]:
        shown = (lambda x: f"{100 * x:.0f}%") if c["metric"].endswith("rate") else (lambda x: f"{x:.1f}")
        lines.append(f"| {c['method']} | {c['task']} | {c['metric']} | {shown(c['standard'])} | "
                     f"{shown(c['double'])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/table1c_doubling.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(ROOT / "results"), help="the results store (default: the repo's)")
    p.add_argument("--out", default=str(ROOT / "results" / "arena"), help="where doubling.{md,json} go")
    args = p.parse_args(argv)
    from bench.options.checks import check_output_dir
    from core.io import atomic_write_text

    try:
        out = check_output_dir(args.out, create=False)
        doc = compare(Path(args.results).resolve())
    except (LookupError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "doubling.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "doubling.md", markdown(doc))
    print(f"claims unchanged: {doc['claims_unchanged']} of {doc['claims']}; verdicts unchanged: "
          f"{doc['verdicts_unchanged']} of {doc['verdicts']} -> {out / 'doubling.md'}")
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
