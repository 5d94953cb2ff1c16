"""Pinned numbers of one smoke run per method (both halves), for ``tests/test_regression.py``.

    python tests/regression/pins.py --write      # after a deliberate change of a method's maths

A change that alters any method's numbers then shows up as a failing test (bump the method's ``version``
in its registry too, so its old records are not reused), not as a silent rerun.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PINS = Path(__file__).with_name("pins.json")


def grid_pins() -> dict:
    import numpy as np

    from algorithms.tabular.registry import METHODS
    from bench.runs.gridworld import GridRun

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in METHODS:
            rec = GridRun(name, "setting1", 0.5, 1, results=tmp).execute()
            assert rec["status"] == "ok", rec.get("error")
            m = rec["metrics"]
            vals = rec["values"]
            out[name] = {
                "train_reward": m["train"]["reward"], "train_violation": m["train"]["violation_rate"],
                "transfer_success": m["transfer"]["success_rate"],
                "transfer_violation": m["transfer"]["violation_rate"],
                "n_flagged": len(vals["flagged"]),
                "reward_value_sum": float(np.sum(vals["reward_value"])),
                "cost_value_sum": float(np.sum(vals["cost_value"])) if vals["cost_value"] is not None else None,
                "il_reward_sum": float(np.sum(vals["il_reward"])) if vals["il_reward"] is not None else None,
            }
    return out


def deep_pins() -> dict:
    from algorithms.deep.registry import METHODS
    from bench.runs.continuous import ContinuousRun

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in METHODS:
            rec = ContinuousRun(name, "point-wall", "smoke", results=tmp).execute()
            assert rec["status"] == "ok", rec.get("error")
            first = rec["history"][0]
            out[name] = {"first_eval_losses": first["losses"], "final": rec["final"]["mean"]}
    return out


def compute() -> dict:
    from core.runtime import limit_threads

    limit_threads(1)
    return {"gridworld": grid_pins(), "continuous": deep_pins()}


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if "--write" in sys.argv:
        PINS.write_text(json.dumps(compute(), indent=1, sort_keys=True, allow_nan=True) + "\n")
        print(f"wrote {PINS}")
    else:
        print(json.dumps(compute(), indent=1, sort_keys=True, allow_nan=True))
