"""What a record carries about where it came from: git commit, package versions, source hashes."""

from __future__ import annotations

import hashlib
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "seaborn", "joblib", "gymnasium", "torch", "mujoco", "numba",
            "llvmlite", "idve-bench")


@lru_cache(maxsize=32)
def code_version(patterns: tuple[str, ...]) -> str:
    """A hash of the source files matching ``patterns`` (globs relative to the repository). Stored in
    records as provenance (``code_hash``): a record whose hash differs from the code now is *stale*,
    shown by ``bench.run status`` and rerun by ``--rerun-stale``; it is not part of the run key."""
    digest = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(ROOT.glob(pattern)):
            digest.update(path.relative_to(ROOT).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        commit = out.stdout.strip() or None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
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


def provenance() -> dict:
    return {"versions": versions(), "git_commit": git_commit()}
