"""A long table's done records at a glance while it is being made.

``python -m bench.run status table2 --profile standard --markdown``: one Markdown row per task, one column per
method, each cell the ``reward / cost`` of its done record (means over its kept seeds of each seed's mean over its
last evaluations, as Table 2 scores them: ``bench.measure.seed_scores``), ``⚠`` with the degenerate seeds (left out of
the means: shown, never hidden), ``-`` where the record is not there yet. The README's progress table of the
standard profile is this output, regenerated when records land (``tests/test_help.py`` checks that it matches the
committed records).
"""

from __future__ import annotations

from bench.measure.seed_scores import LAST_K, reference_of, scores_of
from bench.records.run_shape import read_record, run_state
from bench.runs.reference_policies import load


def _num(v: float) -> str:
    return f"{v:.0f}" if v == 0 or abs(v) >= 10 else f"{v:.1f}"


def _cell(run) -> str:
    if run_state(run) != "done":
        return "-"
    rec = read_record(run.path())
    s = scores_of(rec, reference_of(load(run.profile).get(run.task)))
    text = (f"{_num(sum(s.scores['reward']) / len(s.seeds))} / {_num(sum(s.scores['cost']) / len(s.seeds))}"
            if s.seeds else "no kept seed")
    bad = [d["seed"] for d in s.degenerate]
    if bad:
        which = "all seeds" if len(bad) == len(rec["seeds"]) else "seeds " + ", ".join(map(str, bad))
        text += f" ⚠ ({which})"
    return text


def snapshot_markdown(runs) -> str:
    """The matrix of ``runs`` (continuous runs of one profile and seed range): tasks as rows, methods as columns,
    both in the order the runs come, under a line saying how many are done."""
    tasks = list(dict.fromkeys(r.task for r in runs))
    methods = list(dict.fromkeys(r.method for r in runs))
    by_key = {(r.task, r.method): r for r in runs}
    done = sum(run_state(r) == "done" for r in runs)
    profiles = sorted({r.profile for r in runs})
    seeds = runs[0].seeds() if runs else []
    seed_text = f"seeds {seeds[0]}-{seeds[-1]}" if seeds else "no seeds"
    lines = [f"{done} of {len(runs)} runs done ({', '.join(profiles)} profile, {seed_text}). Reward / cost, mean over "
             f"the kept seeds of each seed's last {LAST_K} evaluations;",
             "⚠: degenerate seeds, left out (a dead actor, most expert moves flagged, no better than standing still, a "
             "learned cost that never switches on); -: not run yet.", "",
             "| task | " + " | ".join(f"`{m}`" for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for task in tasks:
        cells = [_cell(by_key[(task, m)]) if (task, m) in by_key else "" for m in methods]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
