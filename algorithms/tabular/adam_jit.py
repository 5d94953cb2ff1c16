"""Compiled full-batch Adam loops for tabular IDVE's value phases (``algorithms/tabular/idve.py``).

The same maths as ``idve.adam`` on the gradients of ``idve.reward_value_grad`` / ``idve.cost_value_grad``, one
compiled loop per phase (numba), so a step costs a few microseconds instead of the ~35 of a dozen small NumPy
calls. The dense ``d delta / d V`` matrix of the NumPy path has two entries per transition (``gamma`` at the next
state, ``-1`` at the state), so the kernels gather and scatter over those two indices instead; a free-state
index of -1 marks a terminal (held, no entry). Sums come in another order than NumPy's BLAS, so results agree
to rounding (``tests/test_tabular_jit.py``), not bit for bit: Adam's update is written in NumPy's order of
operations, but ``b ** step`` is numba's integer power (repeated squaring, not libm's ``pow``: within ~2e-14),
and there is no fused multiply-add (numba's default ``fastmath=False``). With plain scalar arithmetic and no BLAS
the results do not depend on the CPU's BLAS kernels. IDVE's values are sensitive to rounding over 10^5 steps
(a kink can flip): the same data with the transitions in another order give setting-1 value sums that differ by
~2% and one flagged cell more or less (``paper/DEVIATIONS.md`` row 30).

Imported only where a solver runs; numba compiles each kernel on its first call and caches it on disk
(``cache=True``; ``make setup`` compiles them: ``bench.warm_kernels``). The helpers are inlined
by hand: as numba functions (even ``inline="always"``) they made a step 8x slower.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def adam_reward(x0, steps, lr, nxt, cur, gamma, half_base, coef, linear, b1=0.9, b2=0.999, eps=1e-8):
    """Adam on Eq 13's gradient (``idve.reward_value_grad``): A^T (coef * max(0, half_base + A p / 2)) + linear."""
    x = x0.copy()
    m = np.zeros_like(x)
    v = np.zeros_like(x)
    g = np.empty_like(x)
    h = np.empty(half_base.shape[0])
    for step in range(1, steps + 1):
        for t in range(h.shape[0]):                 # h = coef * max(0, half_base + (gamma p[s'] - p[s]) / 2)
            a = 0.0
            if nxt[t] >= 0:
                a += gamma * x[nxt[t]]
            if cur[t] >= 0:
                a -= x[cur[t]]
            h[t] = max(half_base[t] + 0.5 * a, 0.0) * coef[t]
        for i in range(g.shape[0]):                 # g = linear + A^T h
            g[i] = linear[i]
        for t in range(h.shape[0]):
            if nxt[t] >= 0:
                g[nxt[t]] += gamma * h[t]
            if cur[t] >= 0:
                g[cur[t]] -= h[t]
        c1 = lr / (1.0 - b1 ** step)                # Adam, in idve.adam's order
        c2 = 1.0 - b2 ** step
        for i in range(x.shape[0]):
            m[i] = m[i] * b1 + (1.0 - b1) * g[i]
            v[i] = v[i] * b2 + ((1.0 - b2) * g[i]) * g[i]
            x[i] -= c1 * m[i] / (np.sqrt(v[i] / c2) + eps)
    return x


@njit(cache=True)
def adam_cost(x0, steps, lr, nxt, cur, gamma, dr, alpha, no_clip, code, sign, ew, l1, vw,
              b1=0.9, b2=0.999, eps=1e-8):
    """Adam on Eq 12's gradient (``code=False``: ``sign`` +1 on T^e, -1 on T^v) or the authors' ``dualV``
    (``code=True``: weights ``ew``, ``l1``, ``vw``), as ``idve.cost_value_grad``; rows are the used transitions.
    Kinks take the gradient 1/2 (``idve.kink_grad``: 0.5 + 0.5 sign)."""
    x = x0.copy()
    m = np.zeros_like(x)
    v = np.zeros_like(x)
    g = np.empty_like(x)
    coef = np.empty(dr.shape[0])
    for step in range(1, steps + 1):
        for t in range(coef.shape[0]):
            dc = 0.0                                # delta^c = gamma q[s'] - q[s]
            if nxt[t] >= 0:
                dc += gamma * x[nxt[t]]
            if cur[t] >= 0:
                dc -= x[cur[t]]
            h = 0.5 + 0.5 * np.sign(dc)
            clip = 1.0 if no_clip else 0.5 + 0.5 * np.sign(dr[t] - max(dc, 0.0) - alpha)
            if code:
                coef[t] = ew[t] * h + l1[t] * np.sign(dc) - vw[t] * h * clip
            else:
                coef[t] = sign[t] * h * clip
        for i in range(g.shape[0]):                 # g = A^T coef
            g[i] = 0.0
        for t in range(coef.shape[0]):
            if nxt[t] >= 0:
                g[nxt[t]] += gamma * coef[t]
            if cur[t] >= 0:
                g[cur[t]] -= coef[t]
        c1 = lr / (1.0 - b1 ** step)
        c2 = 1.0 - b2 ** step
        for i in range(x.shape[0]):
            m[i] = m[i] * b1 + (1.0 - b1) * g[i]
            v[i] = v[i] * b2 + ((1.0 - b2) * g[i]) * g[i]
            x[i] -= c1 * m[i] / (np.sqrt(v[i] / c2) + eps)
    return x


def free_index(states: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Per transition: the position of ``states[t]`` among the free states, -1 where it is a terminal."""
    pos = np.full(free.shape[0], -1, dtype=np.int64)
    pos[free] = np.arange(int(free.sum()))
    return pos[states]



# ---------------------------------------------------------------- stacked: B independent problems on one layout
# The arithmetic of adam_reward / adam_cost, element for element and in the same order for each problem, with the
# problems along the last (contiguous) axis, so the compiled loops run across them in SIMD lanes. Rows are the union of
# the problems' transitions in the tables' own order (by state, then action); a row a problem lacks has weight 0 there,
# so it adds +-0.0 to that problem's gradient, which leaves every float as it is: a gradient entry starts at +0.0 or at
# a linear term that is never -0.0, and a sum is -0.0 only when both terms are, so it is never -0.0 and x + 0.0 = x.
# Terminals point at an extra last row of x held at +0.0 (gamma * 0.0 and - 0.0 change nothing either), so the loops
# have no branch. error_model="numpy" drops the divide-by-zero check that keeps a loop from vectorising (no divisor
# here can be 0). Each problem's result is bit for bit its own adam_reward / adam_cost result
# (tests/test_tabular_stacked.py).
# LLVM vectorises the problem loop in blocks (here, AVX2: 8 problems in adam_reward_stacked, 16 in
# adam_cost_stacked); the problems past the last whole block run one at a time, ~3x slower each (measured: the cost
# kernel at 15 problems 13.4 ns a problem and transition, at 16 4.6 ns). So a stack is padded with idle problems
# (all weights 0: their x, m, v stay 0) up to a whole block when its remainder is more than a third of one.
REWARD_BLOCK, COST_BLOCK = 8, 16


def padded_lanes(n: int, block: int) -> int:
    """How many problems to solve ``n`` of them in: ``n``, or ``n`` up to a whole ``block`` when its remainder
    (one problem at a time, ~3x the cost of a vectorised one) is more than a third of a block."""
    rest = n % block
    return n if 3 * rest <= block else n + block - rest


def pad_lanes(a: np.ndarray, width: int) -> np.ndarray:
    """``a`` with its last (problem) axis zero-padded to ``width``, C-contiguous."""
    extra = width - a.shape[-1]
    if extra < 0:
        raise ValueError(f"pad_lanes: width {width} is below the {a.shape[-1]} problems")
    return np.ascontiguousarray(a if extra == 0 else np.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, extra)]))


@njit(error_model="numpy", cache=True)
def adam_reward_stacked(x0, steps, lr, nxt, cur, gamma, half_base, coef, linear, b1=0.9, b2=0.999, eps=1e-8):
    """``adam_reward`` for ``x0`` [F + 1, B] (row F: terminals, 0); ``nxt``, ``cur`` [T] row indices (uint64);
    ``half_base``, ``coef`` [T, B] (``coef`` 0 where a problem lacks the row); ``linear`` [F, B]."""
    n_f, n_b = x0.shape[0] - 1, x0.shape[1]
    x, m, v, g = _adam_state(x0)
    for step in range(1, steps + 1):
        g[:n_f, :] = linear
        for t in range(nxt.shape[0]):
            n, c = nxt[t], cur[t]
            for b in range(n_b):
                h = max(half_base[t, b] + 0.5 * ((0.0 + gamma * x[n, b]) - x[c, b]), 0.0) * coef[t, b]
                g[n, b] += gamma * h
                g[c, b] -= h
        _adam_rows(x, m, v, g, n_f, lr, step, b1, b2, eps)
    return x


@njit(error_model="numpy", cache=True)
def adam_cost_stacked(x0, steps, lr, nxt, cur, gamma, dr, alpha, ew, l1, vw, b1=0.9, b2=0.999, eps=1e-8):
    """``adam_cost`` for ``x0`` [F + 1, B] as :func:`adam_reward_stacked`, every problem in the ``code`` form
    ``ew h + l1 sign(dc) - vw h clip``: ``dr``, ``ew``, ``l1``, ``vw`` [T, B] (0 where the row is not one of the
    problem's used transitions); ``alpha`` [B]. The paper's form ``sign h clip`` is ``ew = l1 = 0``, ``vw = -sign``
    (the same float up to the sign of a zero), and no clip is ``alpha = -inf`` (``clip`` is then exactly 1)."""
    n_f, n_b = x0.shape[0] - 1, x0.shape[1]
    x, m, v, g = _adam_state(x0)
    for step in range(1, steps + 1):
        g[:n_f, :] = 0.0
        for t in range(nxt.shape[0]):
            n, c = nxt[t], cur[t]
            for b in range(n_b):
                dc = (0.0 + gamma * x[n, b]) - x[c, b]
                # np.sign as selects (it would not vectorise); a zero keeps its sign here, which changes no sum
                sign_dc = 1.0 if dc > 0.0 else (-1.0 if dc < 0.0 else dc)
                h = 0.5 + 0.5 * sign_dc
                above = dr[t, b] - max(dc, 0.0) - alpha[b]
                clip = 0.5 + 0.5 * (1.0 if above > 0.0 else (-1.0 if above < 0.0 else above))
                k = ew[t, b] * h + l1[t, b] * sign_dc - vw[t, b] * h * clip
                g[n, b] += gamma * k
                g[c, b] -= k
        _adam_rows(x, m, v, g, n_f, lr, step, b1, b2, eps)
    return x


@njit(cache=True)
def _adam_state(x0):
    """x (a copy of x0), Adam's m and v, the gradient g: zeros like x0."""
    return x0.copy(), np.zeros_like(x0), np.zeros_like(x0), np.zeros_like(x0)


@njit(error_model="numpy", inline="always", cache=True)
def _adam_rows(x, m, v, g, n_f, lr, step, b1, b2, eps):
    """One Adam step on rows 0..n_f-1 of x [F + 1, B], in ``idve.adam``'s order."""
    c1 = lr / (1.0 - b1 ** step)
    c2 = 1.0 - b2 ** step
    for i in range(n_f):
        for b in range(x.shape[1]):
            gb = g[i, b]
            mb = m[i, b] * b1 + (1.0 - b1) * gb
            vb = v[i, b] * b2 + ((1.0 - b2) * gb) * gb
            m[i, b] = mb
            v[i, b] = vb
            x[i, b] = x[i, b] - c1 * mb / (np.sqrt(vb / c2) + eps)
