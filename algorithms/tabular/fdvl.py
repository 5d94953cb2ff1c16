"""Tabular f-DVL (Sikchi et al. 2023, "Dual RL"): the paper's offline-RL baseline.

The reward-only dual value learner: V^r is the exact minimiser of Eq 13 with no constraint mask
(chi-square f), and the policy is greedy in Q^r(s, a) = r + gamma V^r(s') over the moves seen in
the data. It ignores costs, so it flags no cell.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from algorithms.tabular.common import GAMMA, TabularResult, greedy_actions, solve_reward_value, transition_table
from offline_data.gridworld import GridDataset


@dataclass(frozen=True)
class FDVLConfig:
    lam: float = 0.5              # temperature lambda (same default as IDVE so the two compare)
    initial: str = "start"        # mu0 of Eq 13: the "start" cell (as written) or "dataset" states
    expert_weight: float = 0.5
    gamma: float = GAMMA

    def __post_init__(self):
        if not (0.0 < self.lam < 1.0):
            raise ValueError(f"lam {self.lam!r} is outside (0, 1)")
        if self.initial not in ("dataset", "start"):
            raise ValueError(f"initial {self.initial!r}: use 'dataset' or 'start'")

    def to_dict(self) -> dict:
        return asdict(self)


def train(config: FDVLConfig, dataset: GridDataset) -> TabularResult:
    table = transition_table(dataset, expert_weight=config.expert_weight)
    mdp = table.mdp
    sol = solve_reward_value(table, config.lam, initial=config.initial, gamma=config.gamma)
    moves = table.data_moves()
    return TabularResult(
        reward_value=sol.value, cost_value=None, il_reward=None,
        flagged=np.zeros(mdp.n_states, dtype=bool), moves=moves,
        policy=greedy_actions(mdp, sol.value, moves, config.gamma),
        info={"newton_iterations": sol.iterations},
    )
