"""Per-seed scores of a continuous run and its degenerate seeds, read from the record's history (no rerun).

A seed's score is the mean of its last ``LAST_K`` evaluations (all of them when a run has fewer); the last
evaluation alone is ``k=1``. A seed is degenerate, and left out of its method's score (the table shows
"n = 3 of 5"), when one of these detectors fires:

- **dead actor**: the mean actor weight is below ``DEAD_WEIGHT_MASS`` at each of the last two evaluations;
- **forbids the expert**: more than ``FLAGGED_EXPERT_SHARE`` of the expert's moves are flagged at the last
  evaluation;
- **stands still**: its reward score is no better than a zero-action policy's return plus ``STAND_STILL_SHARE`` of
  the way to the expert's return (``bench.runs.reference_policies``; not judged on a task where the expert's return
  is not clearly above the zero-action return, e.g. Limited Speed Ant, whose healthy reward pays for standing);
- **cost never switches on**: a method that learns a cost flags no move of its diagnostic batch at any
  evaluation after the warm-up.

A move is flagged when delta^c exceeds ``FLAG_TOLERANCE`` times the cost scale (the standard deviation of Q^c over
a fixed sample of the data) where the record carries the tolerance-based shares: ``final_diagnostics``, measured
from the trained networks when the run finishes (``bench.measure.recovery.flag_shares``), or ``*_tol`` shares of a
history entry. Records made before either existed carry the shares of delta^c > 0 only, and the detectors read
those (each reason says which rule it used). A method degenerate on more than half its seeds on a task
*fails (degenerate)* there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LAST_K = 5
DEAD_WEIGHT_MASS = 1e-3
FLAGGED_EXPERT_SHARE = 0.5
STAND_STILL_SHARE = 0.05
FLAG_TOLERANCE = 0.01          # relative to the cost scale; see ``flagged_share``
EXPERT_MARGIN = 0.1            # the stand-still detector needs expert - zero >= this share of |expert|


def eval_steps(record: dict) -> list[int]:
    return [int(h["step"]) for h in record.get("history") or [] if "eval" in h]


def seed_scores(record: dict, metric: str, k: int = LAST_K) -> list[float]:
    """Each seed's mean of ``metric`` over the record's last ``k`` evaluations (fewer when it has fewer)."""
    if k < 1:
        raise ValueError(f"k = {k}: the number of last evaluations must be at least 1")
    evals = [h["eval"]["per_seed"] for h in record.get("history") or [] if "eval" in h][-k:]
    if not evals:
        return [float(p[metric]) for p in record["final"]["per_seed"]]
    return [float(np.mean([e[i][metric] for e in evals])) for i in range(len(evals[0]))]


def window_of(record: dict, k: int = LAST_K) -> int:
    """How many evaluations a score averages in this record."""
    return max(1, min(k, len(eval_steps(record)) or 1))


def flagged_share(diag: dict, name: str) -> tuple[list[float] | None, str]:
    """(per-seed share, rule) of diagnostic ``name``: the tolerance-based share where the record has it, else
    the share with delta^c > 0."""
    if f"{name}_tol" in diag:
        return diag[f"{name}_tol"], "delta^c above the tolerance"
    return diag.get(name), "delta^c > 0: the record has no tolerance-based shares"


@dataclass(frozen=True)
class Reference:
    """A task's reference returns (``bench.runs.reference_policies``)."""

    zero_action: float
    expert: float

    @property
    def judged(self) -> bool:
        return self.expert - self.zero_action >= EXPERT_MARGIN * abs(self.expert)

    @property
    def stand_still_line(self) -> float:
        return self.zero_action + STAND_STILL_SHARE * (self.expert - self.zero_action)


def reference_of(measured: dict | None) -> Reference | None:
    if not measured or measured.get("expert_return") is None:
        return None
    return Reference(float(measured["zero_action"]["reward"]), float(measured["expert_return"]))


def degenerate_seeds(record: dict, reference: Reference | None = None, k: int = LAST_K,
                     learns_cost: bool | None = None) -> list[dict]:
    """``[{"seed", "why"}]``: the seeds of ``record`` that a detector of this module marks, with every reason."""
    hist = record.get("history") or []
    diags = [(h.get("step", 0), h["diagnostics"]) for h in hist if "diagnostics" in h]
    seeds = list(record["seeds"])
    warmup = int(record.get("config", {}).get("warmup_steps", 0) or 0)
    if learns_cost is None:
        learns_cost = any("batch_flagged_share" in d for _, d in diags)
    rewards = seed_scores(record, "reward", k) if eval_steps(record) or record.get("final") else []
    out = []
    for i, seed in enumerate(seeds):
        why = []
        last2 = [d for _, d in diags][-2:]
        if last2 and all("actor_weight_mass" in d for d in last2) and all(
                d["actor_weight_mass"][i] < DEAD_WEIGHT_MASS for d in last2):
            why.append(f"actor-weight mass {last2[-1]['actor_weight_mass'][i]:.2g} < {DEAD_WEIGHT_MASS:g}")
        final = record.get("final_diagnostics") or {}
        share, rule = (final.get("expert_flagged_share_tol"), "delta^c above the tolerance") if final else \
            (flagged_share(diags[-1][1], "expert_flagged_share") if diags else (None, ""))
        if share is not None and share[i] > FLAGGED_EXPERT_SHARE:
            why.append(f"{share[i]:.0%} of expert moves flagged ({rule})")
        if reference is not None and reference.judged and rewards and rewards[i] <= reference.stand_still_line:
            why.append(f"stands still: reward {rewards[i]:.1f} <= {reference.stand_still_line:.1f} (zero-action "
                       f"{reference.zero_action:.1f} + {STAND_STILL_SHARE:.0%} of the way to the expert's "
                       f"{reference.expert:.1f})")
        if learns_cost:
            after = [d for step, d in diags if step > warmup]
            shares = [flagged_share(d, "batch_flagged_share")[0] for d in after]
            if shares and all(s is not None and s[i] == 0 for s in shares):
                why.append(f"learned cost never switches on (no move flagged at any of {len(shares)} evaluations "
                           "after the warm-up)")
        if why:
            out.append({"seed": seed, "why": "; ".join(why), **({"reward": rewards[i]} if rewards else {})})
    return out


@dataclass(frozen=True)
class SeedScores:
    """A run's per-seed scores with its degenerate seeds left out."""

    task: str
    method: str
    seeds: list           # the seeds kept
    scores: dict          # metric -> per-seed scores of the kept seeds
    degenerate: list      # [{"seed", "why"}]
    n_total: int
    window: int           # evaluations averaged per seed

    @property
    def fails(self) -> bool:
        """Degenerate on more than half its seeds."""
        return len(self.degenerate) > self.n_total / 2

    @property
    def n_label(self) -> str:
        return f"n = {len(self.seeds)} of {self.n_total}"


METRICS = ("reward", "cost", "feasible_reward", "violation_rate")


def scores_of(record: dict, reference: Reference | None = None, k: int = LAST_K) -> SeedScores:
    bad = degenerate_seeds(record, reference, k)
    gone = {d["seed"] for d in bad}
    keep = [i for i, s in enumerate(record["seeds"]) if s not in gone]
    per = {m: seed_scores(record, m, k) for m in METRICS}
    return SeedScores(record["task"], record["method"], [record["seeds"][i] for i in keep],
                      {m: [v[i] for i in keep] for m, v in per.items()}, bad, len(record["seeds"]),
                      window_of(record, k))


def std1(values) -> float:
    """The sample standard deviation (ddof = 1); NaN with fewer than two values."""
    v = np.asarray(list(values), dtype=float)
    return float(v.std(ddof=1)) if v.size > 1 else math.nan
