"""Aggregate statistics across seeds (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice"): interquartile mean, stratified-bootstrap confidence intervals and the
probability of improvement. Written here rather than taken from rliable, whose 1.2.0 release
breaks with pandas 3 and ignores its random_state argument; every bootstrap is seeded, so the
numbers are the same on every run. Resamples are vectorised (one sort of a [reps, n] matrix).
"""

from __future__ import annotations

import numpy as np

BOOTSTRAP_SEED = 20211208
BOOTSTRAP_REPS = 2000


def _iqm_rows(x: np.ndarray) -> np.ndarray:
    """IQM of each row: sort, drop int(0.25 n) values at each end (scipy's trim_mean(0.25)), mean."""
    n = x.shape[-1]
    cut = int(0.25 * n)
    return np.sort(x, axis=-1)[..., cut:n - cut].mean(axis=-1)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of the values."""
    v = np.asarray(values, dtype=float).ravel()
    return float(_iqm_rows(v[None])[0]) if v.size else float("nan")


def _mean_rows(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=-1)


def _resample(scores: dict, reps: int, rng) -> np.ndarray:
    """[reps, N]: every task's seeds resampled with replacement (the strata), concatenated."""
    parts = []
    for t in sorted(scores):
        a = np.asarray(scores[t], dtype=float)
        parts.append(a[rng.integers(0, len(a), size=(reps, len(a)))])
    return np.concatenate(parts, axis=1)


def stratified_bootstrap_ci(scores: dict, statistic: str = "iqm", reps: int = BOOTSTRAP_REPS, level: float = 0.95,
                            seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """``scores[task] = per-seed scores``; ``statistic`` "iqm" or "mean". Returns (point, low, high)
    of the percentile interval over stratified resamples."""
    fn = {"iqm": _iqm_rows, "mean": _mean_rows}[statistic]
    pooled = np.concatenate([np.asarray(scores[t], dtype=float) for t in sorted(scores)])
    point = float(fn(pooled[None])[0])
    stats = fn(_resample(scores, reps, np.random.default_rng(seed)))
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return point, float(lo), float(hi)


def _poi(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """P(a > b) + 0.5 P(a = b) over all pairs, for a [..., n] and b [..., m]."""
    x, y = a[..., :, None], b[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-1, -2))


def probability_of_improvement(x: dict, y: dict) -> float:
    """P(X > Y): per task the Mann-Whitney statistic over all pairs of seeds, averaged over tasks."""
    tasks = sorted(set(x) & set(y))
    vals = [float(_poi(np.asarray(x[t], float), np.asarray(y[t], float))) for t in tasks]
    return float(np.mean(vals)) if vals else float("nan")


def probability_of_improvement_ci(x: dict, y: dict, reps: int = BOOTSTRAP_REPS, level: float = 0.95,
                                  seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    point = probability_of_improvement(x, y)
    rng = np.random.default_rng(seed)
    per_task = []
    for t in sorted(set(x) & set(y)):
        a, b = np.asarray(x[t], float), np.asarray(y[t], float)
        ra = a[rng.integers(0, len(a), size=(reps, len(a)))]
        rb = b[rng.integers(0, len(b), size=(reps, len(b)))]
        per_task.append(_poi(ra, rb))
    stats = np.mean(per_task, axis=0)
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return point, float(lo), float(hi)
