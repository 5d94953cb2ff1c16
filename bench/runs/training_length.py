"""What a training-length run (``benchmarks/training_length.py``) trains, and whether a curve on disk is of it.

A curve keeps the config it was trained with. When a method's definition changes (a new version in the registry:
another config class or other defaults), the curves of the earlier definition stay valid evidence of that
definition, not of today's: ``is_current`` tells them apart by comparing the recorded config with the one a run
would train now, so neither the benchmark (which would take such a curve for done) nor the report (which would show
it as today's method) mistakes one for the other.
"""

from __future__ import annotations

import json

STANDARD_STEPS = 20_000       # the standard profile's updates: warm-up and refresh periods are shares of these


def curve_config(method: str, task: str, steps: int):
    """The config a training-length run of ``method`` on ``task`` for ``steps`` updates trains: the standard
    profile's (its networks, Table 4 values and the task's overrides), ``total_steps`` = ``steps`` and the warm-up and
    refresh periods kept at their share of training."""
    from bench.options import overrides as config_mod
    from bench.runs import continuous as cont

    cfg = config_mod.apply(method, cont.ContinuousRun(method, task, "standard").config(), {"total_steps": steps})
    shares = {k: round(getattr(cfg, k) * steps / STANDARD_STEPS) for k in ("warmup_steps", "refresh_every")
              if hasattr(cfg, k)}
    return config_mod.apply(method, cfg, shares)


def is_current(curve: dict) -> bool:
    """Whether ``curve`` (a ``curve.json``) was trained with the config its method, task and steps give today
    (compared as JSON, the form the curve keeps it in)."""
    today = curve_config(curve["method"], curve["task"], int(curve["steps"])).to_dict()
    return curve.get("config") == json.loads(json.dumps(today))
