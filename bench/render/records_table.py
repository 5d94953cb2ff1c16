"""``python -m bench.run results --csv FILE [--parquet FILE] [--results DIR]``: every run record as one tidy table.

Every record under ``runs/`` (gridworld), ``continuous/`` (Table 2) and ``arena/`` (the continuous Table 1,
``table1c``). One row per (record, metric) and, for continuous and arena records (seeds stacked in one run), per
seed: kind (gridworld / continuous / arena), method, setting (gridworld: the setting; arena: the layout's name) or
task (continuous, arena), expert fraction, profile, seed, metric, value, key hash, status, path and the config fields
flattened (``config.lam``). An arena record gives the final evaluation's metrics (as a continuous record), each seed's
``training.METRIC`` and ``transfer.METRIC`` (return, success rate, violation rate, cost, reward) and, with no seed,
``planner.training`` / ``planner.transfer`` (the planner's rewards). Records that cannot be read are listed on stderr
as corrupt, by path, and skipped.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from bench.options.checks import UsageError
from bench.records.run_shape import read_record
from bench.records.schema import record_problem

if TYPE_CHECKING:
    import pandas as pd

COLUMNS = ["kind", "method", "setting", "task", "expert_fraction", "profile", "seed", "metric", "value", "key_hash",
           "status", "path"]
CONT_METRICS = ("reward", "cost", "feasible_reward", "violation_rate")


def _flat(prefix: str, obj) -> dict:
    """``{"a": {"b": 1}}`` -> ``{"prefix.a.b": 1}``; lists as JSON text."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            out.update(_flat(f"{prefix}.{k}", v))
        return out
    return {prefix: json.dumps(obj) if isinstance(obj, list) else obj}


def _value(v):
    if v is None or isinstance(v, bool):
        return None if v is None else float(v)
    if isinstance(v, (int, float)):
        return float(v)
    if v in ("-inf", "-Infinity"):
        return -math.inf
    return None


def record_rows(rec: dict, path: Path) -> list[dict]:
    """The tidy rows of one record (none for a failed run: its status is counted instead)."""
    config = _flat("config", rec.get("config") or {})
    if "task" in rec:
        arena = str(rec["task"]).startswith("arena-")
        base = {"kind": "arena" if arena else "continuous", "method": rec["method"],
                "setting": (rec.get("layout") or {}).get("name") if arena else None, "task": rec["task"],
                "expert_fraction": None, "profile": rec.get("profile"), "key_hash": rec.get("key_hash"),
                "status": rec.get("status"), "path": str(path), **config}
        per_seed = (rec.get("final") or {}).get("per_seed") or []
        rows = [{**base, "seed": seed, "metric": m, "value": _value(p.get(m))}
                for seed, p in zip(rec.get("seeds", []), per_seed) for m in CONT_METRICS if m in p]
        return rows + _arena_rows(rec, base) if arena else rows
    base = {"kind": "gridworld", "method": rec["method"], "setting": rec.get("env"), "task": None,
            "expert_fraction": rec.get("expert_fraction"), "profile": None, "seed": rec.get("seed"),
            "key_hash": rec.get("key_hash"), "status": rec.get("status"), "path": str(path), **config}
    rows = []
    for metric, v in _flat("", rec.get("metrics") or {}).items():
        if v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            rows.append({**base, "metric": metric.lstrip("."), "value": _value(v)})
    return rows


def _arena_rows(rec: dict, base: dict) -> list[dict]:
    """An arena record's own rows: each seed's training and transfer evaluation, the planner's two rewards."""
    rows = [{**base, "seed": seed, "metric": f"{part}.{m}", "value": _value(v)}
            for part in ("training", "transfer")
            for seed, p in zip(rec.get("seeds", []), (rec.get(part) or {}).get("per_seed") or [])
            for m, v in p.items()]
    return rows + [{**base, "seed": None, "metric": f"planner.{part}", "value": _value(v)}
                   for part, v in (rec.get("planner") or {}).items()]


def collect(results: str | Path, err=None) -> tuple[pd.DataFrame, dict]:
    """All records under ``results`` (``runs/``, ``continuous/`` and ``arena/``) as one frame, plus counts."""
    err = err or sys.stderr
    root = Path(results)
    rows, counts = [], {"records": 0, "corrupt": 0, "failed": 0}
    for path in sorted(p for room in ("runs", "continuous", "arena") for p in root.glob(f"{room}/**/record.json")):
        rec = read_record(path)
        problem = "unreadable" if rec is None else (
            "no method, task or env" if "method" not in rec or not ({"task", "env"} & set(rec))
            else record_problem(rec))
        if problem is not None:
            counts["corrupt"] += 1
            print(f"corrupt: {path}: {problem}", file=err)
            continue
        counts["records"] += 1
        counts["failed"] += rec.get("status") != "ok"
        rows += record_rows(rec, path)
    import pandas as pd  # here, not at import: every command line imports this module

    df = pd.DataFrame(rows)
    config_cols = sorted(c for c in df.columns if c.startswith("config."))
    df = df.reindex(columns=COLUMNS + config_cols)
    return df, counts


def results_table(args, records=None) -> dict:
    """The ``results`` target: write the table to ``--csv`` and / or ``--parquet``."""
    if not args.csv and not args.parquet:
        raise UsageError("results: give --csv FILE and / or --parquet FILE")
    if args.parquet:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("results: --parquet needs pyarrow (pip install pyarrow); --csv works without it") from None
    if not Path(args.results).is_dir():
        raise UsageError(f"results: {args.results!r} is not a folder (--results DIR)")
    df, counts = collect(args.results)
    out = {}
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        df.to_csv(args.csv, index=False, float_format="%.6g")
        out["csv"] = args.csv
    if args.parquet:
        Path(args.parquet).parent.mkdir(parents=True, exist_ok=True)
        df.to_parquet(args.parquet, index=False)
        out["parquet"] = args.parquet
    print(f"results: {len(df)} rows from {counts['records']} records ({counts['failed']} failed, "
          f"{counts['corrupt']} corrupt) under {args.results}/", file=sys.stderr)
    return {**out, "rows": len(df), **counts}
