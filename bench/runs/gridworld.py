"""Gridworld experiments: one run = (method, layout, expert fraction, seed, config); see ``bench.records.run_shape``."""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from algorithms.tabular.evaluate import EVAL_VERSION, constraint_metrics, evaluate_train, evaluate_transfer
from algorithms.tabular.registry import get_method
from bench.options import overrides as config_mod
from bench.records.run_shape import (  # noqa: F401
    RunBase,
    describe_run,
    load_records,
    lock_holder,
    needs_run,
    read_record,
    run_state,
    save_record,
    status_counts,
    try_lock,
)
from core.io import config_hash
from core.provenance import git_commit, machine, versions
from envs.gridworld import ENV_VERSION, GridMDP, get_layout, layout_from_dict
from offline_data.gridworld import DATA_VERSION, make_dataset

RECORD_KEYS = ("method", "env", "seed", "config", "key_hash", "status", "git_commit", "versions")


@dataclass(frozen=True)
class GridRun(RunBase):
    method: str
    layout: str               # a setting name or a JSON layout path
    expert_fraction: float
    seed: int
    overrides: tuple = ()     # ((field, value), ...) applied to the method's default config
    results: str = "results"
    force: bool = False
    layout_json: str = field(default="", compare=False)
    source: str = field(default="", compare=False)   # MODULE:ATTR of a method from outside the package, else ""

    HARNESS_MODULES = ("algorithms.tabular.evaluate", "envs.gridworld", "envs.value_iteration_jit",
                       "offline_data.gridworld", "core.seeding")

    def passport(self):
        return get_method(self.method, self.source)

    def code_module(self) -> str:
        return self.passport().module

    def layout_obj(self):
        return _layout(self.layout, self.layout_json)

    def config(self):
        return config_mod.apply(self.method, self.passport().default_config(), dict(self.overrides))

    def key(self) -> dict:
        return {"method": self.method, "version": self.passport().version,
                "layout": self.layout_obj().to_json(), "expert_fraction": float(self.expert_fraction),
                "seed": int(self.seed), "config": self.config().to_dict(),
                "harness": {"env": ENV_VERSION, "data": DATA_VERSION, "eval": EVAL_VERSION}}

    def key_hash(self) -> str:
        return _key_hash(self)

    def folder(self) -> Path:
        return (Path(self.results) / "runs" / self.method / self.layout_obj().name / f"seed{self.seed}"
                / self.key_hash())

    def execute(self) -> dict:
        return execute(self)


@lru_cache(maxsize=256)
def _layout(name: str, layout_json: str):
    if layout_json:
        return layout_from_dict(json.loads(layout_json), source=name)
    return get_layout(name)


@lru_cache(maxsize=65536)
def _key_hash(run: GridRun) -> str:
    return config_hash(run.key())


SHARED_WAIT_S = 600.0     # the longest a run waits for another process computing the same run
RECORD_GRACE_S = 5.0      # after that process lets go: how long its record may take to land (its sweep saves it)


def execute(run: GridRun) -> dict:
    """The record of one run (see :func:`compute`). While another process computes the same run (it holds the
    run's ``run.lock``: two identical sweeps on one store), this one waits for it and takes the record it writes,
    instead of computing it twice; it computes the run itself when none comes."""
    lock = try_lock(run.folder())
    if lock is None:
        before = _mtime(run.path())
        print(f"[{run.method}] {describe_run(run)}: another process (pid {lock_holder(run.folder()) or '?'}) is "
              "computing this run; waiting for its record", file=sys.stderr, flush=True)
        deadline = time.monotonic() + SHARED_WAIT_S
        while lock is None and time.monotonic() < deadline:
            time.sleep(0.2)
            lock = try_lock(run.folder())
        grace = time.monotonic() + RECORD_GRACE_S
        while time.monotonic() < grace:
            if _mtime(run.path()) != before and run_state(run) in ("done", "failed"):
                if lock is not None:
                    lock.close()
                return read_record(run.path())
            time.sleep(0.1)
    if lock is None:        # still held after SHARED_WAIT_S: compute it here as well
        return compute(run)
    with lock:
        return compute(run)


def _mtime(path: Path) -> int | None:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return None


def compute(run: GridRun) -> dict:
    """Train and evaluate one run; returns its record (status "ok" or "failed"). A failed run
    (an exception, a non-finite value) is a record too, with its error: it does not stop a sweep."""
    return execute_stack((run,))[0]


@dataclass(frozen=True)
class GridStack:
    """Runs of one layout trained as one stacked problem (the passport's ``train_stacked``); a sweep's task."""

    runs: tuple

    def execute(self) -> list[dict]:
        """The stack's records: the runs this process can lock are solved together; a run another process computes
        now (it holds its ``run.lock``) is waited for and its record taken, as :func:`execute` does for one run."""
        locks = [try_lock(r.folder()) for r in self.runs]
        mine = [i for i, lock in enumerate(locks) if lock is not None]
        records: list = [None] * len(self.runs)
        try:
            if mine:
                for i, rec in zip(mine, execute_stack(tuple(self.runs[i] for i in mine))):
                    records[i] = rec
        finally:
            for lock in locks:
                if lock is not None:
                    lock.close()
        for i, rec in enumerate(records):
            if rec is None:
                records[i] = execute(self.runs[i])
        return records


MAX_STACK = 64     # problems per stacked solve: more gain nothing (the per-problem step is flat from ~16 up)


def stacks(runs: list, workers: int = 1) -> list:
    """``runs`` as sweep tasks: the gridworld runs whose methods stack (the passport's ``stack_key``) grouped by
    layout and stack key into :class:`GridStack` s of at most :data:`MAX_STACK`, split further so that there are at
    least ``workers`` tasks where that is possible; every other run is a task of its own."""
    groups, single = {}, []
    for run in runs:
        method = run.passport() if isinstance(run, GridRun) else None
        key = method.stack_key_of(run.config()) if method is not None else None
        if key is None:
            single.append(run)
        else:
            groups.setdefault((method.stacked_entry_point(), run.layout, run.layout_json, key), []).append(run)
    sizes = {k: -(-len(g) // MAX_STACK) for k, g in groups.items()}      # chunks per group
    while groups and sum(sizes.values()) < workers:
        k = max(groups, key=lambda k: len(groups[k]) / sizes[k])
        if len(groups[k]) <= sizes[k]:
            break
        sizes[k] += 1
    tasks = []
    for k, group in groups.items():
        n = sizes[k]
        tasks += [GridStack(tuple(group[i::n])) for i in range(n)]
    return tasks + single


def _header(run: GridRun, layout, cfg) -> dict:
    return {
        "method": run.method, "env": layout.name, "seed": run.seed, "expert_fraction": run.expert_fraction,
        "config": cfg.to_dict(), "layout": layout.to_json(), "key_hash": run.key_hash(), "key": run.key(),
        "code_hash": run.code_hash(), "git_commit": git_commit(), "versions": versions(),
        "machine": machine(),
    }


def _failed(record: dict, exc: Exception) -> None:
    record.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})


def execute_stack(runs: tuple) -> list[dict]:
    """Records of ``runs`` (one layout; all of one method, or stackable together, see :func:`stacks`): trained
    together by the method's ``train_stacked`` where there is one and more than one run, else one by one.
    ``wall_s`` of a stacked run is its share of the stacked training plus its own evaluation."""
    layout = runs[0].layout_obj()
    methods = [r.passport() for r in runs]
    cfgs = [r.config() for r in runs]
    records = [_header(r, layout, c) for r, c in zip(runs, cfgs)]
    t0 = time.perf_counter()
    results, shares = [None] * len(runs), [0.0] * len(runs)
    try:
        datasets = [make_dataset(layout, r.expert_fraction, r.seed) for r in runs]
    except Exception as exc:  # a failed run is recorded and does not stop the sweep
        for rec in records:
            _failed(rec, exc)
            rec["wall_s"] = (time.perf_counter() - t0) / len(runs)
        return records
    if len(runs) > 1 and methods[0].train_stacked is not None:
        try:
            results = methods[0].stacked_entry_point()(cfgs, datasets)
        except Exception as exc:  # noqa: BLE001  (every run of the stack failed alike)
            for rec in records:
                _failed(rec, exc)
        shares = [(time.perf_counter() - t0) / len(runs)] * len(runs)
    for i, (method, cfg, dataset, record) in enumerate(zip(methods, cfgs, datasets, records)):
        if "status" in record:
            record["wall_s"] = shares[i]
            continue
        t1 = time.perf_counter()
        try:
            result = results[i] if results[i] is not None else method.entry_point()(cfg, dataset)
            record.update(_evaluated(result, layout, dataset))
        except Exception as exc:  # a failed run is recorded and does not stop the sweep
            _failed(record, exc)
        record["wall_s"] = shares[i] + time.perf_counter() - t1 + (t1 - t0 if len(runs) == 1 else 0.0)
    return records


def _evaluated(result, layout, dataset) -> dict:
    """The record's results part of a trained run: metrics on both halves, learned values, solver info."""
    mdp = GridMDP(layout)
    train_metrics = evaluate_train(result, layout)
    transfer_metrics = evaluate_transfer(result, layout)
    for name, v in (("reward_value", result.reward_value), ("cost_value", result.cost_value),
                    ("il_reward", result.il_reward)):
        if v is not None and not np.all(np.isfinite(v)):
            raise FloatingPointError(f"{name} has non-finite entries")
    return {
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
    }


def aggregate(records: list[dict], part: str) -> dict:
    """Mean over seeds of a metrics block (``train`` or ``transfer``); reward is -inf when any
    seed's reward is; std over seeds with ddof = 1 (NaN when a reward is -inf or with one seed)."""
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
            out[metric + "_std"] = float(vals.std(ddof=1)) if len(vals) > 1 else math.nan
        else:
            out[metric] = -math.inf
            out[metric + "_std"] = math.nan
    return out


def alpha_of(record: dict) -> float:
    """IDVE's sparsity alpha from a run record's config (stored as the string "-inf" for -inf)."""
    alpha = record["config"]["alpha"]
    return -math.inf if alpha == "-inf" else float(alpha)
