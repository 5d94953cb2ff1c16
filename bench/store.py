"""The results store: one JSON record per run under ``results/runs/<algo>/<env>/<seed>/<hash>/``.

The hash covers everything that changes a run's result (method, layout, data, config); records
are written atomically (temporary file, then rename), so a crash never leaves half a record.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import tempfile
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "seaborn", "joblib", "gymnasium", "torch", "idve-bench")


def to_jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def canonical_json(obj) -> str:
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))


def config_hash(key: dict) -> str:
    return hashlib.sha256(canonical_json(key).encode()).hexdigest()[:12]


@lru_cache(maxsize=16)
def code_version(patterns: tuple[str, ...]) -> str:
    """A hash of the source files that decide a run's result (globs relative to the repository):
    editing a solver changes the key of every run it made, so a rerun does not reuse stale records."""
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(root.glob(pattern)):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    here = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        commit = out.stdout.strip() or None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return f"{commit}-dirty" if commit and dirty else commit
    except (OSError, subprocess.SubprocessError):
        return None


@lru_cache(maxsize=1)
def versions() -> dict:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; records are shared (cluster store)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def dumps(record) -> str:
    """JSON with -inf written as -Infinity (Python's json reads it back; it is the reward of a
    rollout that never reaches the goal)."""
    return json.dumps(to_jsonable(record), indent=1, allow_nan=True)


class Store:
    def __init__(self, root: str | Path = "results"):
        self.root = Path(root)

    def path(self, method: str, env: str, seed: int, key_hash: str) -> Path:
        return self.root / "runs" / method / env / f"seed{seed}" / key_hash / "record.json"

    def load(self, path: Path) -> dict | None:
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def save(self, path: Path, record: dict) -> None:
        atomic_write_text(path, dumps(record))

