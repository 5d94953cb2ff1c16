"""The loop of ``GridMDP.value_iteration`` compiled (numba): the same operations on the same floats in the same order
per element (``reward + gamma * value[s']``, a max over the allowed moves, the stuck value, the terminals, the largest
change against ``tol``), so the values are bit for bit the NumPy loop's (``tests/test_gridworld_env.py``) at a few
microseconds an iteration instead of ~15 (the gridworld evaluation runs thousands of iterations per run). Imported
only where it runs (numba compiles on the first call; cached on disk after)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def value_iteration(reward, gamma, next_state, terminal, fixed, moves, tol, max_iter):
    """``reward``, ``moves`` [S, A] (bool), ``next_state`` [S, A], ``terminal`` [S] (bool), ``fixed`` [S]."""
    n_s, n_a = reward.shape
    value = np.zeros(n_s)
    for s in range(n_s):
        if terminal[s]:
            value[s] = fixed[s]
    stuck = -1.0 / (1.0 - gamma)
    new = np.empty(n_s)
    for _ in range(max_iter):
        change = 0.0
        for s in range(n_s):
            if terminal[s]:
                new[s] = fixed[s]
            else:
                best = -np.inf
                for a in range(n_a):
                    if moves[s, a]:
                        q = reward[s, a] + gamma * value[next_state[s, a]]
                        if q > best or np.isnan(q):
                            best = q
                new[s] = best if np.isfinite(best) else stuck
            d = abs(new[s] - value[s])
            if d > change or np.isnan(d):
                change = d
        if change < tol:
            return new
        value[:] = new
    return value
