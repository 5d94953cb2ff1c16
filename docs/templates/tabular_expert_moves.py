"""Template of a gridworld method: follow the expert's moves, flag nothing (copy it to algorithms/tabular/).

Register it with one line in ``algorithms/tabular/registry.py``:

    Method("expert_moves", "Expert moves", 1, "tabular", "algorithms.tabular.expert_moves", "train",
           "ExpertMovesConfig"),
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from algorithms.tabular.common import GAMMA, TabularResult, greedy_actions, solve_reward_value, transition_table
from offline_data.gridworld import GridDataset


@dataclass(frozen=True)
class ExpertMovesConfig:
    lam: float = 0.5
    gamma: float = GAMMA

    def to_dict(self) -> dict:
        return asdict(self)


def train(config: ExpertMovesConfig, dataset: GridDataset) -> TabularResult:
    """V^r of Eq 13 on the data, then a greedy policy restricted to the moves the expert made."""
    table = transition_table(dataset)
    mdp = table.mdp
    value = solve_reward_value(table, config.lam, gamma=config.gamma).value
    moves = np.zeros((mdp.n_states, mdp.n_actions), dtype=bool)
    moves[dataset.expert.states, dataset.expert.actions] = True
    return TabularResult(reward_value=value, cost_value=None, il_reward=None,
                         flagged=np.zeros(mdp.n_states, dtype=bool), moves=moves,
                         policy=greedy_actions(mdp, value, moves, config.gamma), info={})
