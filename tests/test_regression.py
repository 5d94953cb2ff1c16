"""Every method's smoke run reproduces its pinned numbers (tests/regression/pins.json).

Gridworld solvers are exact (SciPy) or compiled full-batch Adam in plain scalar arithmetic (no BLAS, no fused
multiply-add), so their numbers match to 1e-8. The continuous smoke runs train tiny
networks for 40 updates; their losses and evaluations match to a relative 1e-3 (room for another CPU's float
rounding, far below what a change of a loss does)."""

import json
import math
from pathlib import Path

import pytest

from tests.regression.pins import PINS, deep_pins, grid_pins

PINNED = json.loads(Path(PINS).read_text())


def close(a, b, rel, abs_):
    if a is None or b is None:
        return a is b
    if isinstance(a, dict):
        return set(a) == set(b) and all(close(a[k], b[k], rel, abs_) for k in a)
    if isinstance(a, float) and math.isinf(a):
        return a == b
    return math.isclose(a, b, rel_tol=rel, abs_tol=abs_)


def test_gridworld_methods_match_their_pins():
    now = grid_pins()
    assert set(now) == set(PINNED["gridworld"]), "a method was added or removed: rewrite the pins"
    for name, values in now.items():
        assert close(values, PINNED["gridworld"][name], 1e-8, 1e-8), (name, values, PINNED["gridworld"][name])


def test_continuous_methods_match_their_pins():
    pytest.importorskip("torch")
    now = deep_pins()
    assert set(now) == set(PINNED["continuous"]), "a method was added or removed: rewrite the pins"
    for name, values in now.items():
        assert close(values, PINNED["continuous"][name], 1e-3, 1e-4), (name, values, PINNED["continuous"][name])
