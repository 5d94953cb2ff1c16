"""Explicit random generators, one per purpose, derived from a run's seed."""

from __future__ import annotations

import zlib

import numpy as np


def purpose_key(purpose: str) -> int:
    """A stable 32-bit integer for a purpose name (Python's ``hash`` is salted per process)."""
    return zlib.crc32(purpose.encode("utf-8"))


def make_rng(seed: int, purpose: str) -> np.random.Generator:
    """A NumPy generator for ``purpose`` (e.g. ``"random-walks"``) under ``seed``.

    Generators for different purposes are independent, so adding a draw for one purpose never
    shifts the numbers another purpose sees.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed {seed!r} must be a non-negative integer")
    return np.random.default_rng(np.random.SeedSequence([int(seed), purpose_key(purpose)]))
