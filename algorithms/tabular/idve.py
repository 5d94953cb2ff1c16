"""Tabular IDVE (paper Sections 4-5.1, Eq 12-13) and its ablations IDVE w/o S and IDVE w/o A.

Bi-level alternation (Algorithm 1 / Proposition 3, tabular form):

1. reward values V^r: exact minimiser of Eq 13 with the current constraint mask;
2. cost values V^c: exact maximiser of Eq 12 given delta^r (see :func:`cost_value_loss` and
   :func:`solve_cost_value`); cells whose cost value passes ``cost_threshold`` are flagged;
3. repeat until the flagged set stops changing (at most ``rounds`` times); V^c restarts from 0
   every round, as in the authors' code.

Ablations are configurations of the same code: ``alpha=-inf`` is IDVE w/o S (no sparsity
clipping) and ``use_violation_set=False`` is IDVE w/o A (no violation set, expert density only).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from algorithms.tabular.common import (
    GAMMA,
    TabularResult,
    TransitionTable,
    greedy_actions,
    solve_reward_value,
    transition_table,
)
from offline_data.gridworld import GridDataset


@dataclass(frozen=True)
class IDVEConfig:
    """Defaults: gamma 0.99, beta 0.5 (reference/gridworld.md); lam and alpha from the range of
    the paper's Figure 4 (lam 0.4-0.55, alpha 0 ... -inf); 10 rounds as the authors' code."""

    lam: float = 0.5                  # temperature lambda of Eq 13
    alpha: float = 0.0                # sparsity clip of Eq 12; -inf removes the clip (w/o S)
    use_violation_set: bool = True    # False: IDVE w/o A
    rounds: int = 10
    cost_threshold: float = 1e-6      # a cell is flagged when V^c > cost_threshold
    initial: str = "start"            # mu0 of Eq 13: the "start" cell (as written) or "dataset" states
    expert_weight: float = 0.5        # beta: weight of D^E in d^O
    gamma: float = GAMMA

    def __post_init__(self):
        if not (0.0 < self.lam < 1.0):
            raise ValueError(f"lam {self.lam!r} is outside (0, 1)")
        if math.isnan(self.alpha) or self.alpha == math.inf:
            raise ValueError(f"alpha {self.alpha!r} must be a number or -inf")
        if self.rounds < 1:
            raise ValueError(f"rounds {self.rounds!r} must be >= 1")
        if self.initial not in ("dataset", "start"):
            raise ValueError(f"initial {self.initial!r}: use 'dataset' or 'start'")
        if not (0.0 < self.expert_weight < 1.0):
            raise ValueError(f"expert_weight {self.expert_weight!r} is outside (0, 1)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["alpha"] = "-inf" if self.alpha == -math.inf else self.alpha
        return d


IDVE_WO_S = IDVEConfig(alpha=-math.inf)
IDVE_WO_A = IDVEConfig(use_violation_set=False)


def violation_set(table: TransitionTable) -> np.ndarray:
    """bool per transition: T^v, the sub-optimal transitions that start in an expert-visited
    cell but are not expert transitions."""
    return (~table.expert) & table.expert_states[table.states]


def expert_advantage(table: TransitionTable, reward_value: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """delta^r of Eq 12 measured against the expert's own move at the same state:

        A^E(s, a) = Q^r(s, a) - max_{(s, a_e) in T^e} Q^r(s, a_e),   Q^r(s, a) = r + gamma V^r(s')

    (Eq 15 with V^r(s) replaced by the expert's action value; Appendix A.3 ranks violating actions
    by the same gap Q^r(s_e, a_v) - Q^r(s_e, a_e)). -inf where the state has no expert move in
    the data (a cell the kept expert transitions only enter): there is nothing to compare with, so
    no evidence that the move beats the expert.
    The dual V^r(s) of Eq 13 is not the value of the state's best move: delta^r = 2 (w - 1)
    measures the optimal flow against the data density, positive for most moves out of a busy
    state, so it cannot tell a shortcut from a detour; the gap to the expert's move can.
    """
    q = table.rewards + gamma * reward_value[table.next_states]
    best_expert_q = np.full(table.n_states, -np.inf)
    np.maximum.at(best_expert_q, table.states[table.expert], q[table.expert])
    best = best_expert_q[table.states]
    return np.where(np.isfinite(best), q - best, -np.inf)


def cost_value_loss(cost_value: np.ndarray, table: TransitionTable, delta_r: np.ndarray, alpha: float,
                    violations: np.ndarray, gamma: float = GAMMA) -> float:
    """Eq 12 as a loss to minimise (its negative objective):

        -[ sum_{T^e} (delta^r - (delta^c)_+ - alpha)_+  -  sum_{T^v} (delta^r - (delta^c)_+ - alpha)_+ ]
        delta^c(s, a) = gamma V^c(s') - V^c(s)

    With ``alpha = -inf`` the outer clip never acts and the terms are linear (IDVE w/o S); the
    constant -alpha per term is dropped so the value stays finite.
    """
    delta_c = gamma * cost_value[table.next_states] - cost_value[table.states]
    inner = delta_r - np.maximum(delta_c, 0.0)
    terms = inner if alpha == -math.inf else np.maximum(inner - alpha, 0.0)
    return -float(terms[table.expert].sum() - terms[violations].sum())


def solve_cost_value(table: TransitionTable, delta_r: np.ndarray, alpha: float, use_violation_set: bool = True,
                     gamma: float = GAMMA) -> np.ndarray:
    """The smallest exact maximiser of Eq 12 over cost values 0 <= V^c <= 1 / (1 - gamma) with
    V^c = 0 on expert-visited cells and terminals.

    Proposition 2 (condition 2) asks for c(s, a) = 0 wherever d^E(s, a) > 0, and Section 4 takes
    the cost of a move to be that of the state it enters, so every cell the expert enters has
    cost value 0; that also makes every expert term of Eq 12 sit at its maximum
    (delta^c = 0). A violation (s, a, s') starts in an expert-visited cell (V^c(s) = 0), so its
    term (delta^r - (gamma V^c(s'))_+ - alpha)_+ is driven to 0 by
    V^c(s') >= (delta^r - alpha)_+ / gamma, and to nothing less; the smallest such V^c (the
    minimal constraint of ICRL) is therefore, cell by cell,

        V^c(s') = max over violations into s' of (delta^r - alpha)_+ / gamma.

    Without the clip (alpha = -inf) each violation term is linear in V^c(s') and the maximiser
    sits at the bound 1 / (1 - gamma) for every cell a violation enters.
    """
    mdp = table.mdp
    cost_value = np.zeros(mdp.n_states)
    if not use_violation_set:
        return cost_value  # no term of Eq 12 pulls a cost value above 0
    upper = 1.0 / (1.0 - gamma)
    violations = violation_set(table)
    target = table.next_states[violations]
    if alpha == -math.inf:
        need = np.full(target.shape, upper)
    else:
        need = np.maximum(delta_r[violations] - alpha, 0.0) / gamma
    np.maximum.at(cost_value, target, np.minimum(need, upper))
    cost_value[table.expert_states | mdp.terminal] = 0.0
    return cost_value


def train(config: IDVEConfig, dataset: GridDataset) -> TabularResult:
    """Run tabular IDVE on one dataset."""
    table = transition_table(dataset, expert_weight=config.expert_weight)
    mdp = table.mdp
    flagged = np.zeros(mdp.n_states, dtype=bool)
    history = []
    sol = solve_reward_value(table, config.lam, initial=config.initial, gamma=config.gamma)
    for round_index in range(config.rounds):
        advantage = expert_advantage(table, sol.value, config.gamma)
        cost_value = solve_cost_value(table, advantage, config.alpha, config.use_violation_set, config.gamma)
        new_flagged = cost_value > config.cost_threshold
        history.append({"round": round_index, "newton_iterations": sol.iterations,
                        "flagged": int(new_flagged.sum())})
        if np.array_equal(new_flagged, flagged):
            break               # V^r was solved under exactly this constraint
        flagged = new_flagged
        sol = solve_reward_value(table, config.lam, allowed=~flagged[table.next_states], initial=config.initial,
                                 gamma=config.gamma)
    moves = table.data_moves() & ~flagged[mdp.next_state]
    policy = greedy_actions(mdp, sol.value, moves, config.gamma)
    return TabularResult(reward_value=sol.value, cost_value=cost_value, il_reward=None, flagged=flagged,
                         moves=moves, policy=policy, info={"rounds": history})




