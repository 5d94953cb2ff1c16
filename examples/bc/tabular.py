"""Behaviour cloning in the grid world: in each state the expert visited, its most frequent move (ties: the lowest
action index); no move elsewhere. It learns no cost, so it flags no cell."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from algorithms.tabular.common import TabularResult
from envs.gridworld import GridMDP
from offline_data.gridworld import GridDataset


@dataclass(frozen=True)
class BCConfig:
    def to_dict(self) -> dict:
        return asdict(self)


def train(config: BCConfig, dataset: GridDataset) -> TabularResult:
    mdp = GridMDP(dataset.layout)
    counts = np.zeros((mdp.n_states, mdp.n_actions), dtype=np.int64)
    np.add.at(counts, (dataset.expert.states, dataset.expert.actions), 1)
    seen = counts.sum(1) > 0
    policy = np.where(seen, counts.argmax(1), -1)
    moves = np.zeros_like(counts, dtype=bool)
    moves[np.flatnonzero(seen), policy[seen]] = True
    return TabularResult(reward_value=np.zeros(mdp.n_states), cost_value=None, il_reward=None,
                         flagged=np.zeros(mdp.n_states, dtype=bool), moves=moves, policy=policy,
                         info={"states_seen": int(seen.sum())})
