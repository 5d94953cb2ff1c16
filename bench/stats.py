"""Aggregate statistics across seeds (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice"): interquartile mean, stratified-bootstrap confidence intervals and the
probability of improvement. Written here rather than taken from rliable, whose 1.2.0 release
breaks with pandas 3 and ignores its random_state argument; every bootstrap is seeded, so the
numbers are the same on every run.
"""

from __future__ import annotations

import numpy as np

BOOTSTRAP_SEED = 20211208
BOOTSTRAP_REPS = 2000


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of the values (scipy's trim_mean(0.25))."""
    from scipy.stats import trim_mean

    v = np.asarray(values, dtype=float).ravel()
    return float(trim_mean(v, 0.25)) if v.size else float("nan")


def stratified_bootstrap_ci(scores: dict, statistic=iqm, reps: int = BOOTSTRAP_REPS, level: float = 0.95,
                            seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """``scores[task] = array of per-seed scores``. Resample seeds with replacement within every
    task (the strata), pool, apply ``statistic``; return (point, low, high) of the percentile CI."""
    tasks = sorted(scores)
    arrays = [np.asarray(scores[t], dtype=float) for t in tasks]
    point = statistic(np.concatenate(arrays))
    rng = np.random.default_rng(seed)
    stats = np.empty(reps)
    for i in range(reps):
        stats[i] = statistic(np.concatenate([a[rng.integers(0, len(a), len(a))] for a in arrays]))
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return point, float(lo), float(hi)


def probability_of_improvement(x: dict, y: dict) -> float:
    """P(X > Y): for each task the Mann-Whitney statistic P(x > y) + 0.5 P(x = y) over all pairs
    of seeds, averaged over tasks."""
    tasks = sorted(set(x) & set(y))
    per_task = []
    for t in tasks:
        a = np.asarray(x[t], dtype=float)[:, None]
        b = np.asarray(y[t], dtype=float)[None, :]
        per_task.append(float(np.mean((a > b) + 0.5 * (a == b))))
    return float(np.mean(per_task)) if per_task else float("nan")


def probability_of_improvement_ci(x: dict, y: dict, reps: int = BOOTSTRAP_REPS, level: float = 0.95,
                                  seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    point = probability_of_improvement(x, y)
    rng = np.random.default_rng(seed)
    tasks = sorted(set(x) & set(y))
    stats = np.empty(reps)
    for i in range(reps):
        xs = {t: np.asarray(x[t])[rng.integers(0, len(x[t]), len(x[t]))] for t in tasks}
        ys = {t: np.asarray(y[t])[rng.integers(0, len(y[t]), len(y[t]))] for t in tasks}
        stats[i] = probability_of_improvement(xs, ys)
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return point, float(lo), float(hi)
