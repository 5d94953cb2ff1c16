"""The environment variables the package reads: each documented here (``ENV_VARS``, listed in docs/reliability.md)
and checked when it is read (never at import), a bad value being one line naming the variable and what is allowed."""

from __future__ import annotations

import math
import os
from pathlib import Path

ENV_VARS = {
    "IDVE_DATA": "folder: where `bench.data make` writes made datasets, and a made file there shadows the shipped "
                 "one (default .cache/mujoco-data)",
    "IDVE_SHIPPED_DATA": "folder: the shipped datasets and their manifest.json (default datasets/mujoco)",
    "IDVE_EXPERTS": "folder: the constrained experts (default experts/)",
    "IDVE_DASK_WORKER_TIMEOUT": "seconds > 0: how long a Dask sweep waits for a worker (default 60)",
    "IDVE_TUNE_HEARTBEAT_S": "whole seconds >= 1: the heartbeat of a trial on an RDB storage (default 30)",
    "IDVE_TUNE_GRACE_S": "whole seconds > the heartbeat: a trial silent that long is failed (default 120)",
    "MINARI_DATASETS_PATH": "folder: Minari's datasets (read by `bench.data export`; default ~/.minari/datasets)",
}
MAX_SECONDS = 10**7


class EnvVarError(ValueError):
    """An environment variable set to a value that cannot be used (one line naming it)."""


def _value(name: str) -> str | None:
    """The variable's text, None when unset or empty (an empty variable counts as unset)."""
    assert name in ENV_VARS, f"{name} is read but not documented in core.environment.ENV_VARS"
    text = os.environ.get(name)
    return text if text else None


def env_folder(name: str, default) -> Path:
    """A folder from ``$NAME`` (else ``default``): it need not exist yet, but it may not be something else."""
    text = _value(name)
    if text is None:
        return Path(default)
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise EnvVarError(f"{name}={text!r} is not a folder ({ENV_VARS[name]})")
    return path


def env_is_set(name: str) -> bool:
    return _value(name) is not None


def env_seconds(name: str, default: float, integer: bool = False, low: float = 0.0) -> float:
    """A number of seconds from ``$NAME`` (else ``default``): finite, > ``low``, at most ``MAX_SECONDS``
    (``integer``: a whole number)."""
    text = _value(name)
    if text is None:
        return default
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and low < value <= MAX_SECONDS):
        raise EnvVarError(f"{name}={text!r}: use {ENV_VARS[name]}, at most {MAX_SECONDS}")
    return value
