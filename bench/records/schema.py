"""The schema of a run record, checked on read: field types, ranges and finite numbers. A record of the right key
whose fields are not what a run writes (a seed ``"x"``, metrics a string, a NaN success rate) counts as corrupt
(``bench.records.run_shape.run_state``) and is rerun, instead of breaking a target later with a traceback.

:func:`record_problem` returns the first problem in one line, or None for a valid record; it knows the two kinds
a run writes (gridworld: ``env`` and ``seed``; continuous: ``task`` and ``seeds``).
"""

from __future__ import annotations

import math

from core.io import canonical_json

RATES = ("success_rate", "violation_rate", "safe_success_rate")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v) -> bool:
    return _is_number(v) and math.isfinite(v)


def _numbers(value, where: str, allow_none: bool = False) -> str | None:
    """Every leaf of ``value`` (dicts, lists) a finite number (or None where allowed)."""
    stack = [(value, where)]
    while stack:
        v, at = stack.pop()
        if isinstance(v, dict):
            stack.extend((x, f"{at}.{k}") for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, f"{at}[{i}]") for i, x in enumerate(v))
        elif v is None and allow_none:
            continue
        elif not _finite(v):
            return f"{at} is {v!r}, not a finite number"
    return None


def _grid_block(block, where: str) -> str | None:
    if block is None:
        return None
    if not isinstance(block, dict):
        return f"{where} is a {type(block).__name__}, not an object"
    for k, v in block.items():
        if k == "reward":       # -inf: a rollout that never reaches the goal
            if not (_is_number(v) and not math.isnan(v) and v != math.inf):
                return f"{where}.reward is {v!r}, not a number or -inf"
        elif not _finite(v):
            return f"{where}.{k} is {v!r}, not a finite number"
        elif k in RATES and not 0.0 <= v <= 1.0:
            return f"{where}.{k} is {v!r}, outside [0, 1]"
    return None


def _grid_ok(rec: dict) -> str | None:
    metrics = rec.get("metrics")
    if not isinstance(metrics, dict):
        return f"metrics is {type(metrics).__name__}, not an object"
    for part in ("train", "transfer"):
        if (p := _grid_block(metrics.get(part), f"metrics.{part}")) is not None:
            return p
    constraint = metrics.get("constraint")
    if not isinstance(constraint, dict):
        return "metrics.constraint is not an object"
    if (p := _numbers(constraint, "metrics.constraint", allow_none=True)) is not None:
        return p
    values = rec.get("values")
    if not isinstance(values, dict):
        return f"values is {type(values).__name__}, not an object"
    for k in ("reward_value", "cost_value", "il_reward"):
        v = values.get(k)
        if v is None:
            continue
        if not isinstance(v, list):
            return f"values.{k} is not a list of numbers"
        if (p := _numbers(v, f"values.{k}")) is not None:
            return p
    flagged = values.get("flagged")
    if not (isinstance(flagged, list) and all(isinstance(c, list) and len(c) == 2 and all(map(_is_int, c))
                                              for c in flagged)):
        return "values.flagged is not a list of [row, column] cells"
    return None


def _evaluation(block, where: str) -> str | None:
    """``{per_seed: [{metric: number}], mean: {metric: number}}`` (None where a seed has no value), rates in [0, 1]."""
    if not (isinstance(block, dict) and isinstance(block.get("per_seed"), list) and isinstance(block.get("mean"), dict)
            and all(isinstance(s, dict) for s in block["per_seed"])):
        return f"{where} is not an object with per_seed and mean"
    if (p := _numbers([block["per_seed"], block["mean"]], where, allow_none=True)) is not None:
        return p
    for s in [*block["per_seed"], block["mean"]]:
        for k in RATES:
            if s.get(k) is not None and not 0.0 <= s[k] <= 1.0:
                return f"{where}: {k} is {s[k]!r}, outside [0, 1]"
    return None


def recovery_history_problem(history) -> str | None:
    """The recovery scores of the evaluations (``bench.recovery_record``: ``recovery.json`` and the record's)."""
    if not (isinstance(history, list) and all(isinstance(h, dict) and _is_int(h.get("step"))
                                              and isinstance(h.get("in_sample"), list) for h in history)):
        return "recovery history is not a list of {step, in_sample} entries"
    return _scores([s for h in history for s in h["in_sample"]], "recovery history")


def _scores(per_seed, where: str) -> str | None:
    if not (isinstance(per_seed, list) and all(isinstance(s, dict) and _is_int(s.get("seed")) for s in per_seed)):
        return f"{where} is not a list of per-seed scores"
    for s in per_seed:
        for k, v in s.items():
            if k != "seed" and v is not None and not (_finite(v) and 0.0 <= v <= 1.0):
                return f"{where}: {k} is {v!r}, not a score in [0, 1]"
    return None


def _recovery(r) -> str | None:
    if not (isinstance(r, dict) and isinstance(r.get("final"), dict) and isinstance(r.get("labels"), dict)):
        return "recovery is not an object with final and labels"
    for sample in ("in_sample", "heldout"):
        if (p := _scores(r["final"].get(sample), f"recovery.final.{sample}")) is not None:
            return p
        labels = r["labels"].get(sample)
        if not (isinstance(labels, dict) and all(_is_int(labels.get(k)) and labels[k] >= 0
                                                 for k in ("transitions", "unsafe", "entering"))):
            return f"recovery.labels.{sample} is not counts of transitions, unsafe and entering"
    return recovery_history_problem(r.get("history", []))


def _cont_ok(rec: dict) -> str | None:
    if (p := _evaluation(rec.get("final"), "final")) is not None:
        return p
    history = rec.get("history")
    if not isinstance(history, list) or not all(isinstance(h, dict) and _is_int(h.get("step"))
                                                and isinstance(h.get("eval"), dict) for h in history):
        return "history is not a list of {step, eval} entries"
    for h in history:
        if (p := _evaluation(h["eval"], f"history step {h['step']}: eval")) is not None:
            return p
    if "recovery" in rec and (p := _recovery(rec["recovery"])) is not None:
        return p
    degenerate = rec.get("degenerate_seeds", [])
    if not (isinstance(degenerate, list) and all(isinstance(d, dict) and _is_int(d.get("seed")) for d in degenerate)):
        return "degenerate_seeds is not a list of {seed, why} entries"
    return None


def _cell(c) -> bool:
    return isinstance(c, list) and len(c) == 2 and all(map(_is_int, c))


def _arena_ok(rec: dict, run=None) -> str | None:
    """What ``table1c`` and ``fig_arena`` read of an arena record (``bench.arena``)."""
    layout = rec.get("layout")
    if not (isinstance(layout, dict) and isinstance(layout.get("shape"), list) and len(layout["shape"]) == 2
            and all(_is_int(n) and n > 0 for n in layout["shape"]) and isinstance(layout.get("unsafe"), list)
            and all(map(_cell, layout["unsafe"])) and _cell(layout.get("start")) and _cell(layout.get("goal"))):
        return "layout is not a layout (shape, unsafe, start, goal)"
    if run is not None and hasattr(run, "layout_json") and canonical_json(layout) != canonical_json(run.layout_json()):
        return "layout is not the run's layout"
    for part in ("training", "transfer"):
        if (p := _evaluation(rec.get(part), part)) is not None:
            return p
    planner = rec.get("planner")
    if not (isinstance(planner, dict) and all(_finite(planner.get(k)) for k in ("training", "transfer"))):
        return "planner is not an object of a training and a transfer reward"
    flags = rec.get("flag_map", [])
    if not (isinstance(flags, list) and all(isinstance(row, list) and all(_finite(v) and 0.0 <= v <= 1.0 for v in row)
                                            for row in flags)):
        return "flag_map is not rows of shares in [0, 1]"
    return None


def record_problem(rec: dict, run=None) -> str | None:
    """The first way ``rec`` is not a record a run writes (``run``: the run it should be), in one line; None if
    it is one."""
    status = rec.get("status")
    if status not in ("ok", "failed"):
        return f"status is {status!r}, not 'ok' or 'failed'"
    if not isinstance(rec.get("method"), str) or (run is not None and rec["method"] != run.method):
        return f"method is {rec.get('method')!r}"
    for k in ("wall_s", "train_wall_s"):
        if k in rec and not (_finite(rec[k]) and rec[k] >= 0):
            return f"{k} is {rec[k]!r}, not a number of seconds"
    continuous = "task" in rec
    if continuous:
        seeds = rec.get("seeds")
        if not (isinstance(seeds, list) and seeds and all(_is_int(s) and s >= 0 for s in seeds)):
            return f"seeds is {seeds!r}, not a list of seeds"
        if run is not None and hasattr(run, "seeds") and seeds != run.seeds():
            return f"seeds is {seeds!r}, not {run.seeds()!r}"
    else:
        seed = rec.get("seed")
        if not (_is_int(seed) and seed >= 0):
            return f"seed is {seed!r}, not a non-negative integer"
        if run is not None and getattr(run, "seed", seed) != seed:
            return f"seed is {seed!r}, not {run.seed!r}"
    if status == "failed":
        return None if isinstance(rec.get("error", ""), str) else "error is not a string"
    if not isinstance(rec.get("config"), dict):
        return "config is not an object"
    if not continuous:
        return _grid_ok(rec)
    if str(rec["task"]).startswith("arena-"):
        return _cont_ok(rec) or _arena_ok(rec, run)
    return _cont_ok(rec)
