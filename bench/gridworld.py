"""Gridworld experiments: one run = (method, layout, expert fraction, seed, config)."""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from algorithms.tabular.evaluate import constraint_metrics, evaluate_train, evaluate_transfer
from bench.methods import config_with, get_method
from bench.store import Store, config_hash, git_commit, versions
from envs.gridworld import GridMDP, get_layout, layout_from_dict
from envs.gridworld_data import make_dataset

SEEDS = (1, 2, 3, 4, 5)   # Table 4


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
        if self.layout_json:
            import json

            return layout_from_dict(json.loads(self.layout_json), source=self.layout)
        return get_layout(self.layout)

    def config(self):
        return config_with(self.method, dict(self.overrides))

    def key(self) -> dict:
        cfg = self.config()
        return {"method": self.method, "layout": self.layout_obj().to_json(),
                "expert_fraction": float(self.expert_fraction), "config": cfg.to_dict(), "data_version": 1}

    def path(self):
        lay = self.layout_obj()
        return Store(self.results).path(self.method, lay.name, self.seed, config_hash(self.key()))


def needs_run(run: GridRun) -> bool:
    if run.force:
        return True
    rec = Store(run.results).load(run.path())
    return rec is None or rec.get("status") != "ok"


def execute(run: GridRun) -> str:
    """Train, evaluate and record one run; returns its status ("ok" or "failed")."""
    store = Store(run.results)
    path = run.path()
    layout = run.layout_obj()
    cfg = run.config()
    record = {
        "method": run.method, "env": layout.name, "seed": run.seed, "expert_fraction": run.expert_fraction,
        "config": cfg.to_dict(), "layout": layout.to_json(), "key_hash": config_hash(run.key()),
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
    store.save(path, record)
    return record["status"]


def load_records(runs: list[GridRun]) -> list[dict]:
    out = []
    for run in runs:
        rec = Store(run.results).load(run.path())
        if rec is not None and rec.get("status") == "ok":
            out.append(rec)
    return out


def aggregate(records: list[dict], part: str) -> dict:
    """Mean over seeds of a metrics block (``train`` or ``transfer``); reward is -inf when any
    seed's reward is; std over seeds (NaN when a reward is -inf)."""
    blocks = [r["metrics"][part] for r in records if r["metrics"].get(part) is not None]
    if not blocks:
        return {}
    out = {"n_seeds": len(blocks)}
    for metric in ("reward", "success_rate", "violation_rate"):
        vals = np.array([b[metric] for b in blocks], dtype=float)
        if np.all(np.isfinite(vals)):
            out[metric] = float(vals.mean())
            out[metric + "_std"] = float(vals.std())
        else:
            out[metric] = -math.inf
            out[metric + "_std"] = math.nan
    return out
