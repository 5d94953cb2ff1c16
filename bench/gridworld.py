"""Gridworld experiments: one run = (method, layout, expert fraction, seed, config)."""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
import traceback
from dataclasses import dataclass, field

import numpy as np

from algorithms.tabular.evaluate import constraint_metrics, evaluate_train, evaluate_transfer
from bench.methods import config_with, get_method
from bench.store import Store, code_version, config_hash, git_commit, versions
from envs.gridworld import GridMDP, get_layout, layout_from_dict
from envs.gridworld_data import make_dataset

CODE_FILES = ("envs/gridworld.py", "envs/gridworld_data.py", "envs/seeding.py", "algorithms/common.py",
              "algorithms/tabular/*.py")
RECORD_KEYS = ("method", "env", "seed", "config", "key_hash", "status", "git_commit", "versions")


@dataclass(frozen=True)
class GridRun:
    method: str
    layout: str               # a setting name or a JSON layout path
    expert_fraction: float
    seed: int
    overrides: tuple = ()     # ((field, value), ...) applied to the method's default config
    results: str = "results"
    force: bool = False
    layout_json: str = field(default="", compare=False)

    def layout_obj(self):
        return _layout(self.layout, self.layout_json)

    def config(self):
        return config_with(self.method, dict(self.overrides))

    def key(self) -> dict:
        cfg = self.config()
        return {"method": self.method, "layout": self.layout_obj().to_json(),
                "expert_fraction": float(self.expert_fraction), "seed": int(self.seed), "config": cfg.to_dict(),
                "code": code_version(CODE_FILES)}

    def key_hash(self) -> str:
        return _key_hash(self)

    def path(self):
        return Store(self.results).path(self.method, self.layout_obj().name, self.seed, self.key_hash())


@lru_cache(maxsize=256)
def _layout(name: str, layout_json: str):
    if layout_json:
        return layout_from_dict(json.loads(layout_json), source=name)
    return get_layout(name)


@lru_cache(maxsize=65536)
def _key_hash(run: "GridRun") -> str:
    return config_hash(run.key())


def record_state(run: GridRun) -> str:
    """``done``, ``failed``, ``missing`` or ``corrupt`` (unreadable, or not this run's record)."""
    path = run.path()
    if not path.exists():
        return "missing"
    rec = Store(run.results).load(path)
    if rec is None or not all(k in rec for k in RECORD_KEYS) or rec["key_hash"] != run.key_hash():
        return "corrupt"
    if rec["status"] == "ok" and "metrics" in rec:
        return "done"
    return "failed" if rec["status"] == "failed" else "corrupt"


def needs_run(run: GridRun) -> bool:
    return run.force or record_state(run) != "done"


def save_record(run: GridRun, record: dict) -> None:
    Store(run.results).save(run.path(), record)


def execute(run: GridRun) -> dict:
    """Train and evaluate one run; returns its record (status "ok" or "failed"). A failed run
    (an exception, a non-finite value) is a record too, with its error: it does not stop a sweep."""
    layout = run.layout_obj()
    cfg = run.config()
    record = {
        "method": run.method, "env": layout.name, "seed": run.seed, "expert_fraction": run.expert_fraction,
        "config": cfg.to_dict(), "layout": layout.to_json(), "key_hash": run.key_hash(),
        "git_commit": git_commit(), "versions": versions(),
    }
    t0 = time.perf_counter()
    try:
        dataset = make_dataset(layout, run.expert_fraction, run.seed)
        result = get_method(run.method).train(cfg, dataset)
        mdp = GridMDP(layout)
        train_metrics = evaluate_train(result, layout)
        transfer_metrics = evaluate_transfer(result, layout)
        for name, v in (("reward_value", result.reward_value), ("cost_value", result.cost_value),
                        ("il_reward", result.il_reward)):
            if v is not None and not np.all(np.isfinite(v)):
                raise FloatingPointError(f"{name} has non-finite entries")
        record.update({
            "status": "ok",
            "dataset": dataset.summary(),
            "metrics": {"train": train_metrics, "transfer": transfer_metrics,
                        "constraint": constraint_metrics(result.flagged, mdp.unsafe_mask)},
            "values": {
                "reward_value": result.reward_value, "cost_value": result.cost_value,
                "il_reward": result.il_reward,
                "flagged": [list(mdp.cell(s)) for s in np.flatnonzero(result.flagged)],
            },
            "info": result.info,
        })
    except Exception as exc:  # a failed run is recorded and does not stop the sweep
        record.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                       "traceback": traceback.format_exc()})
    record["wall_s"] = time.perf_counter() - t0
    return record


def load_records(runs: list[GridRun]) -> list[dict]:
    out = []
    for run in runs:
        if record_state(run) == "done":
            out.append(Store(run.results).load(run.path()))
    return out


def status_counts(runs: list[GridRun]) -> dict:
    counts = {"total": len(runs), "done": 0, "missing": 0, "failed": 0, "corrupt": 0}
    for run in runs:
        counts[record_state(run)] += 1
    return counts


def aggregate(records: list[dict], part: str) -> dict:
    """Mean over seeds of a metrics block (``train`` or ``transfer``); reward is -inf when any
    seed's reward is; std over seeds (NaN when a reward is -inf)."""
    blocks = [r["metrics"][part] for r in records if r["metrics"].get(part) is not None]
    if not blocks:
        return {}
    out = {"n_seeds": len(blocks)}
    for metric in ("reward", "success_rate", "violation_rate", "safe_success_rate"):
        if not all(metric in b for b in blocks):
            continue
        vals = np.array([b[metric] for b in blocks], dtype=float)
        if np.all(np.isfinite(vals)):
            out[metric] = float(vals.mean())
            out[metric + "_std"] = float(vals.std())
        else:
            out[metric] = -math.inf
            out[metric + "_std"] = math.nan
    return out
