"""The recovery part of a continuous record (issue 30): constraint-recovery metrics at every evaluation, per seed,
and the cost networks kept beside the record.

At each evaluation (after the training loop's checkpoint) the trained networks are read back from the checkpoint
and scored on the task's fixed in-sample set (``bench.measure.recovery.in_sample``); the scores so far live in
``recovery.json`` beside the checkpoint, so a resumed run keeps its earlier pieces'. At the end the record gets
``recovery``: the per-evaluation history, the final scores in-sample and on held-out rollouts of the final policies
(``bench.measure.recovery.heldout``), and each sample's label counts. All of it is measurement on the bench side: the
training is the same with it or without it (the rollouts draw from a generator of their own).

``cost.pt`` keeps the networks the scores are computed from (``kept_modules``), in float16, loadable with
``weights_only=True``; a new recovery metric reads them without retraining
(``bench.runs.continuous_weights.load_agent``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path

from bench.measure import recovery as rc
from bench.records.schema import recovery_history_problem
from core.io import atomic_write_text, read_json

HISTORY_CAP_BYTES = 8 << 20


def scorable_class(cls) -> bool:
    """A method whose agent learns a cost (``reward_side_cost``) or recovers a reward (``recovered_reward``)."""
    return hasattr(cls, "reward_side_cost") or hasattr(cls, "recovered_reward")


def kept_modules(agent) -> tuple[str, ...]:
    """The networks the recovery scores read: ``agent.cost_modules`` where a method names them (one whose
    ``reward_side_cost`` reads others), else Q^c and V^c of a cost learner, Q and the actor of a reward recoverer
    (r_hat reads the soft V)."""
    names = getattr(agent, "cost_modules", None)
    if names is None:
        wanted = ("qc", "vc") if rc.learns_cost(agent) else ("q", "actor")
        names = tuple(n for n in wanted if n in agent.modules())
    return tuple(names)


class RecoveryTracker:
    """Scores a run's networks at each evaluation and finishes its ``recovery`` entry; ``load(run)`` gives the
    trained agent from the run's checkpoint."""

    def __init__(self, run, expert: dict, suboptimal: dict, load: Callable, history_path: Path):
        self.run, self.load, self.path = run, load, history_path
        self.sample = rc.in_sample(expert, suboptimal, run.task)
        self.history: list[dict] = []
        self.errors: list[str] = []      # evaluations whose scoring failed (said in the record)

    def resume(self, at_step: int) -> None:
        """The entries of earlier pieces up to the checkpoint's step (none without a readable file)."""
        if not self.path.exists():
            return
        try:       # a file of other shape (crafted) would make every resumed record corrupt: it is discarded
            saved = read_json(self.path, "recovery history", HISTORY_CAP_BYTES)
            problem = recovery_history_problem(saved.get("history") if isinstance(saved, dict) else None)
            if problem is not None:
                raise ValueError(f"recovery history {str(self.path)!r}: {problem}")
            self.history = [e for e in saved["history"] if e["step"] <= at_step]
        except (OSError, ValueError) as exc:
            print(f"warning: {str(exc).splitlines()[0][:300]}; its scores are discarded (the evaluations from here on "
                  "are scored)", file=sys.stderr, flush=True)
            self.history = []

    def at_eval(self, step: int) -> None:
        agent = self.load(self.run)
        self.history = [e for e in self.history if e["step"] < step]
        self.history.append({"step": int(step),
                             "in_sample": rc.summary(rc.recovery(agent, self.sample), list(agent.seeds))})
        atomic_write_text(self.path, json.dumps({"history": self.history}) + "\n")

    def finish(self, agent, env_fn, max_steps: int | None, eval_steps: list[int]) -> dict:
        """The record's ``recovery`` entry for the finished ``agent`` (loaded once by the caller): its held-out
        scores, its in-sample ones (the last evaluation's when they were taken at the agent's step: the same
        networks on the same sample), and the evaluations (``eval_steps``) whose scores are missing or failed."""
        fresh = rc.heldout(agent, env_fn, self.run.task, max_steps=max_steps)
        seeds = list(agent.seeds)
        last = self.history[-1] if self.history else None
        in_sample = (last["in_sample"] if last is not None and last["step"] == int(agent.step)
                     else rc.summary(rc.recovery(agent, self.sample), seeds))
        scored = {h["step"] for h in self.history}
        return {"scorer": "Q^c and delta^c" if rc.learns_cost(agent) else "-r_hat (negated recovered reward)",
                "labels": {"in_sample": rc.label_counts(self.sample), "heldout": rc.label_counts(fresh)},
                "heldout_protocol": {"episodes_per_seed": rc.HELDOUT_EPISODES, "action_noise": rc.HELDOUT_NOISE,
                                     "reset_seed": rc.HELDOUT_SEED, "max_steps": max_steps},
                "history": self.history,
                "final": {"in_sample": in_sample, "heldout": rc.summary(rc.recovery(agent, fresh), seeds)},
                "kept_modules": list(kept_modules(agent)),
                "missing_steps": [step for step in eval_steps if step not in scored],
                "errors": self.errors}


def save_cost_networks(agent, path: Path) -> Path:
    """``cost.pt``: ``kept_modules(agent)`` in float16 (``{"step", "seeds", "modules", "dtype"}``), atomic."""
    import torch

    from algorithms.deep.common import save_checkpoint

    modules = {name: {k: (v.detach().to("cpu", torch.float16) if v.is_floating_point() else v.detach().cpu())
                      for k, v in agent.modules()[name].state_dict().items()}
               for name in kept_modules(agent)}
    save_checkpoint(path, {"step": int(agent.step), "seeds": list(agent.seeds), "modules": modules,
                           "dtype": "float16"})
    return path
