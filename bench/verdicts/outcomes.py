"""Verdicts as measurements: a claim is judged from per-seed scores, with an interval, into one of five outcomes.

- ``holds``: the 95% interval lies entirely on the claimed side of the claim's boundary;
- ``does not``: entirely on the other side;
- ``inconclusive``: it spans the boundary;
- ``untestable``: the claim's precondition fails (e.g. offline RL does not violate, so no cost claim is testable);
- ``fails (degenerate)``: the method is degenerate on more than half its seeds there (counts as not meeting it).

The interval of a comparison is a seeded percentile bootstrap over seeds, each side's seeds resampled
independently (``DRAWS`` draws), of the difference of the means ``mean(a) - scale * mean(b)``; beside it the
probability of improvement P(a > b) (ties count half). A claim over several tasks or parts is combined by
:func:`every` / :func:`at_least`, never typed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

HOLDS, DOES_NOT, INCONCLUSIVE, UNTESTABLE, DEGENERATE = (
    "holds", "does not", "inconclusive", "untestable", "fails (degenerate)")
OUTCOMES = (HOLDS, DOES_NOT, INCONCLUSIVE, UNTESTABLE, DEGENERATE)
DRAWS = 10_000
LEVEL = 0.95
SEED = 20211208
SIDES = (">", ">=", "<", "<=")
# Fewer seeds than this on a side: never holds / does not, only inconclusive. A percentile bootstrap over 3-5 seeds
# under-covers (simulated: ~76% at n = 3, ~83% at n = 5 for a nominal 95%), so a verdict at small n is weak evidence.
MIN_SEEDS = 3


@dataclass(frozen=True)
class Interval:
    """A statistic of per-seed scores with its bootstrap interval."""

    value: float
    low: float
    high: float
    n: tuple[int, ...]                         # seeds on each side
    poi: float = math.nan                      # P(a > b) for a comparison, NaN for one sample


def _draw_means(x: np.ndarray, rng: np.random.Generator, draws: int) -> np.ndarray:
    return x[rng.integers(0, len(x), size=(draws, len(x)))].mean(axis=1)


def _percentiles(stats: np.ndarray, level: float) -> tuple[float, float]:
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(lo), float(hi)


def _finite(values, what: str) -> np.ndarray:
    x = np.asarray(list(values), dtype=float)
    if x.size == 0:
        raise ValueError(f"{what}: no scores")
    if not np.isfinite(x).all():
        raise ValueError(f"{what}: scores must be finite, got {x.tolist()}")
    return x


def mean_interval(a, draws: int = DRAWS, level: float = LEVEL, seed: int = SEED) -> Interval:
    """The mean of ``a`` (per-seed scores) and its percentile-bootstrap interval."""
    x = _finite(a, "mean_interval")
    lo, hi = _percentiles(_draw_means(x, np.random.default_rng(seed), draws), level)
    return Interval(float(x.mean()), lo, hi, (len(x),))


def poi(a, b) -> float:
    """P(A > B) + 0.5 P(A = B) over all pairs of seeds (the Mann-Whitney statistic; ``bench.verdicts.stats``'s)."""
    from bench.verdicts.stats import _poi

    return float(_poi(np.asarray(a, float), np.asarray(b, float)))


def difference(a, b, scale: float = 1.0, draws: int = DRAWS, level: float = LEVEL, seed: int = SEED) -> Interval:
    """``mean(a) - scale * mean(b)`` and its percentile-bootstrap interval, the seeds of ``a`` and ``b`` resampled
    independently (one generator, ``a`` drawn first); ``poi`` = P(a > scale * b)."""
    x, y = _finite(a, "difference (first side)"), _finite(b, "difference (second side)")
    rng = np.random.default_rng(seed)
    stats = _draw_means(x, rng, draws) - scale * _draw_means(y, rng, draws)
    lo, hi = _percentiles(stats, level)
    return Interval(float(x.mean() - scale * y.mean()), lo, hi, (len(x), len(y)), poi(x, scale * y))


def judge(interval: Interval, side: str, boundary: float = 0.0) -> str:
    """The outcome of the claim ``statistic <side> boundary`` from the statistic's interval (``inconclusive`` with
    fewer than ``MIN_SEEDS`` seeds on a side)."""
    lo, hi, b = interval.low, interval.high, boundary
    if side not in SIDES:
        raise ValueError(f"side {side!r}: use one of {', '.join(SIDES)}")
    if min(interval.n) < MIN_SEEDS:
        return INCONCLUSIVE
    if side == ">":
        return HOLDS if lo > b else DOES_NOT if hi <= b else INCONCLUSIVE
    if side == ">=":
        return HOLDS if lo >= b else DOES_NOT if hi < b else INCONCLUSIVE
    if side == "<":
        return HOLDS if hi < b else DOES_NOT if lo >= b else INCONCLUSIVE
    return HOLDS if hi <= b else DOES_NOT if lo > b else INCONCLUSIVE


def claimed_poi(interval: Interval, side: str) -> float:
    """P(improvement) in the claimed direction: P(a > b) for ``>`` / ``>=``, P(a < b) for ``<`` / ``<=`` (ties
    half)."""
    return interval.poi if side in (">", ">=") else 1.0 - interval.poi


def _checked(outcomes) -> list:
    outcomes = list(outcomes)
    for o in outcomes:
        if o not in OUTCOMES:
            raise ValueError(f"outcome {o!r}: use one of {', '.join(OUTCOMES)}")
    return outcomes


def every(outcomes) -> str:
    """A claim on every task (or with several parts): ``does not`` if any part does not, else ``fails
    (degenerate)`` if any part is degenerate, else ``inconclusive`` if any is, else ``untestable`` if no part is
    testable, else ``holds`` (on the testable parts)."""
    outcomes = _checked(outcomes)
    for o in (DOES_NOT, DEGENERATE, INCONCLUSIVE):
        if o in outcomes:
            return o
    return HOLDS if HOLDS in outcomes else UNTESTABLE


def all_parts(outcomes) -> str:
    """A claim with several parts on one task (\"A and B\"): ``does not`` if any part does not, else ``untestable``
    if any part cannot be tested (as for a single claim, before degeneracy), else ``fails (degenerate)``, else
    ``inconclusive``, else ``holds``."""
    outcomes = _checked(outcomes)
    for o in (DOES_NOT, UNTESTABLE, DEGENERATE, INCONCLUSIVE):
        if o in outcomes:
            return o
    if not outcomes:
        raise ValueError("all_parts: no parts")
    return HOLDS


def at_least(outcomes, k: int) -> str:
    """A claim on at least ``k`` of the tasks: ``holds`` once ``k`` parts hold; once fewer than ``k`` can still hold
    (a degenerate or untestable part cannot), ``does not`` where a part does not (as in :func:`every`), else ``fails
    (degenerate)`` (degenerate parts are what rule it out); else ``inconclusive``; ``untestable`` when fewer than
    ``k`` parts are testable at all."""
    outcomes = _checked(outcomes)
    held = outcomes.count(HOLDS)
    open_ = outcomes.count(INCONCLUSIVE)
    testable = len(outcomes) - outcomes.count(UNTESTABLE)
    if held >= k:
        return HOLDS
    if testable < k:
        return UNTESTABLE
    if held + open_ < k:
        return DOES_NOT if DOES_NOT in outcomes or DEGENERATE not in outcomes else DEGENERATE
    return INCONCLUSIVE


@dataclass
class Verdict:
    """One (claim, method, task) comparison: what the report prints and ``report --json`` writes."""

    claim_id: str
    claim: str
    where: str
    method: str
    task: str
    outcome: str
    difference: float | None = None
    ci: tuple[float, float] | None = None
    poi: float | None = None                      # P(improvement) in the claimed direction
    seeds: dict = field(default_factory=dict)     # {"method": [...], "baseline": [...]}
    budget: str = ""
    precondition: str = ""
    evidence: str = ""
    source: str = "paper"                         # "paper": a claim of the paper; "ours": a goal of ours
    paper_meets: str | None = None                # whether the paper's own numbers meet it (None: not applicable)
    parts: list = field(default_factory=list)     # the per-task verdicts an aggregate one combines

    def __post_init__(self):
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome {self.outcome!r}: use one of {', '.join(OUTCOMES)}")

    def to_json(self) -> dict:
        def num(x):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)

        out = {"claim_id": self.claim_id, "claim": self.claim, "where": self.where, "method": self.method,
               "task": self.task, "outcome": self.outcome, "difference": num(self.difference),
               "ci": None if self.ci is None else [num(self.ci[0]), num(self.ci[1])], "poi": num(self.poi),
               "seeds": {"method": [], "baseline": [], **self.seeds}, "budget": self.budget,
               "precondition": self.precondition, "evidence": self.evidence, "source": self.source,
               "paper_meets": self.paper_meets}
        if self.parts:
            out["parts"] = [p.to_json() for p in self.parts]
        return out


def fmt_interval(iv: Interval, digits: int = 1, pct: bool = False) -> str:
    """``d [lo, hi]`` (percent points with ``pct``)."""
    k = 100.0 if pct else 1.0
    unit = " pp" if pct else ""
    return f"{k * iv.value:+.{digits}f} [{k * iv.low:+.{digits}f}, {k * iv.high:+.{digits}f}]{unit}"
