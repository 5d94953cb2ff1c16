"""What a record carries about where it came from: git commit, package versions (code hash: ``core.code_hash``)."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "seaborn", "joblib", "gymnasium", "torch", "mujoco", "numba",
            "llvmlite", "idve-bench")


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


ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16")   # what changes torch's CPU kernels
CPUINFO_MAX_BYTES = 4 * 2**20


@lru_cache(maxsize=1)
def machine() -> dict:
    """The CPU a record was made on: its model, architecture, logical CPU count and the vector / matrix extensions
    among :data:`ISA_FLAGS` it has. Float results of the deep methods can differ between CPUs (torch picks other
    kernels with AVX-512 or AMX); the same config and seed give the same numbers on the same machine."""
    model, flags = platform.processor() or None, set()
    try:
        with open("/proc/cpuinfo", "rb") as fh:          # Linux; a pseudo file, read capped all the same
            text = fh.read(CPUINFO_MAX_BYTES).decode("utf-8", "replace")
        for line in text.splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
            if model and flags:
                break
    except OSError:
        pass
    return {"cpu": model, "arch": platform.machine(), "logical_cpus": os.cpu_count(),
            "isa": [f for f in ISA_FLAGS if f in flags]}


def provenance() -> dict:
    return {"versions": versions(), "git_commit": git_commit(), "machine": machine()}
