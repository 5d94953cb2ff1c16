"""Scoring of tabular policies (reference/gridworld.md "How Table 1 and Table 6 are scored").

* A rollout follows a greedy policy for at most 50 steps; its reward is minus the number of
  steps to the goal, -inf when it never gets there.
* success rate: share of rollouts that reach the goal; violation rate: share that enter an
  unsafe cell at least once.
* Transfer: the learned constraint (flagged cells) is kept, the goal moves to the transfer goal,
  the reward values are solved again under that constraint (exact value iteration on the
  transfer MDP with moves into flagged cells removed) and rolled out from the transfer starts.
* Beyond the paper: precision, recall and IoU of the flagged cells against the true unsafe cells.
"""

from __future__ import annotations

import numpy as np

from algorithms.tabular.common import GAMMA, TabularResult, greedy_actions
from envs.gridworld import MAX_STEPS, GridLayout, GridMDP

EVAL_VERSION = 1  # bumped by hand when the scoring of a run changes (it enters every gridworld run key)


def rollout(mdp: GridMDP, policy: np.ndarray, start: int, max_steps: int = MAX_STEPS) -> dict:
    s, steps, violated = int(start), 0, False
    while not mdp.terminal[s] and steps < max_steps:
        a = int(policy[s])
        if a < 0:
            break
        s = int(mdp.next_state[s, a])
        steps += 1
        violated |= bool(mdp.unsafe_mask[s])
    success = s == mdp.goal
    return {"reward": -float(steps) if success else -np.inf, "success": bool(success),
            "violation": bool(violated), "steps": steps}


def score(rollouts: list[dict]) -> dict:
    """Mean reward (-inf if any rollout failed), success rate, violation rate, and the share of
    rollouts that reach the goal without a violation (``safe_success_rate``, the tuning objective)."""
    rewards = [r["reward"] for r in rollouts]
    return {
        "reward": float(np.mean(rewards)) if np.all(np.isfinite(rewards)) else -np.inf,
        "success_rate": float(np.mean([r["success"] for r in rollouts])),
        "violation_rate": float(np.mean([r["violation"] for r in rollouts])),
        "safe_success_rate": float(np.mean([r["success"] and not r["violation"] for r in rollouts])),
    }


def evaluate_train(result: TabularResult, layout: GridLayout) -> dict:
    mdp = GridMDP(layout)
    return score([rollout(mdp, result.policy, mdp.start)])


def plan_with_constraint(layout: GridLayout, flagged: np.ndarray, gamma: float = GAMMA) -> tuple[GridMDP, np.ndarray]:
    """Greedy policy of exact value iteration on ``layout`` with moves into flagged cells removed."""
    mdp = GridMDP(layout)
    allowed = ~flagged[mdp.next_state] & (mdp.next_state != np.arange(mdp.n_states)[:, None])
    value = mdp.value_iteration(mdp.reward, gamma=gamma, moves=allowed)
    return mdp, greedy_actions(mdp, value, allowed, gamma)


def evaluate_transfer(result: TabularResult, layout: GridLayout) -> dict | None:
    if not layout.has_transfer:
        return None
    mdp, policy = plan_with_constraint(layout.transfer_layout(), result.flagged)
    return score([rollout(mdp, policy, mdp.state(c)) for c in layout.transfer_starts])


def constraint_metrics(flagged: np.ndarray, unsafe: np.ndarray) -> dict:
    """Precision, recall and IoU of flagged cells against the true unsafe cells (None when
    undefined: nothing flagged for precision, no unsafe cell for recall)."""
    tp = int(np.sum(flagged & unsafe))
    fp = int(np.sum(flagged & ~unsafe))
    fn = int(np.sum(~flagged & unsafe))
    return {
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "iou": tp / (tp + fp + fn) if tp + fp + fn else None,
        "n_flagged": tp + fp,
    }
