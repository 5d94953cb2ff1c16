"""The report's inputs that it never runs: the Table 2 and continuous Table 1 records (all of them, else none and a
note naming the command) and the longer f-DVL curves of ``benchmarks/training_length.py``."""

from __future__ import annotations

import sys
from pathlib import Path

from bench.records.run_shape import load_records
from bench.runs import arena
from bench.targets import arena as arena_target
from bench.targets.mujoco import _cont_runs
from core.io import read_json

MAX_TABLE_BYTES = 64 * 2**20


def _arena_part(args) -> tuple[list, str]:
    """The continuous Table 1's records for the report's Section 6.2-in-continuous-space verdicts (never started
    here, and not required: without every record, none, and a note naming the command)."""
    if args.profile not in arena.ARENA_PROFILES:
        return [], ""
    runs = arena_target.table1c_runs(args)
    recs = load_records(runs)
    if len(recs) == len(runs):
        return recs, ""
    return [], (f"Table 1 in continuous space not judged: {len(runs) - len(recs)} of {len(runs)} records missing; "
                f"run `python -m bench.run table1c --profile {args.profile}`.")


def _training_length_rows(results) -> list[dict]:
    """The longer f-DVL curves of ``benchmarks/training_length.py``: cost over the first and the last 4
    evaluations."""

    rows = []
    for path in sorted(Path(results).glob("training-length/fdvl/*/*/curve.json")):
        try:
            d = read_json(path, what="training-length curve")
            curve = [c for c in d["curve"] if "cost" in c]
            if len(curve) < 8:
                continue
            rows.append({"task": d["task"], "seeds": ",".join(map(str, d["seeds"])),
                         "steps_done": int(curve[-1]["step"]), "steps": int(d["steps"]),
                         "first": sum(c["cost"] for c in curve[:4]) / 4,
                         "last": sum(c["cost"] for c in curve[-4:]) / 4,
                         # trained with today's f-DVL, or an earlier definition of it (kept as that one's evidence)
                         "current": _of_today(d)})
        except (ValueError, KeyError, TypeError, OSError) as exc:
            print(f"[report] {path}: left out of the training-length paragraph ({exc})", file=sys.stderr)
    return rows


def _of_today(curve: dict) -> bool:
    """Whether a training-length curve was trained with today's config of its method (False where it cannot say)."""
    from bench.runs.training_length import is_current

    try:
        return is_current(curve)
    except (KeyError, TypeError, ValueError):
        return False


def _table2_part(args) -> tuple[list, str]:
    """The MuJoCo records for the report's Table 2 verdicts (the report never starts those runs); degenerate seeds
    are judged from each record's history (``bench.measure.seed_scores``). Without every record: none, and the note says
    what is missing."""
    try:
        runs = _cont_runs(args, read_only=True)
        recs = load_records(runs)
        why = "" if len(recs) == len(runs) else (
            f"{len(runs) - len(recs)} of {len(runs)} {args.profile}-profile records are not under "
            f"{args.results}/continuous/ (or do not match the data here)")
    except ValueError as exc:
        recs, why = [], f"the {args.profile}-profile runs cannot be keyed here ({exc})"
    if not why:
        return recs, ""
    return [], (f"Table 2 verdicts not run: {why}; run `python -m bench.run table2 --profile {args.profile}`.")
