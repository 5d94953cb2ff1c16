"""Shared pieces of the tabular solvers: the weighted transition table of an offline dataset,
the exact solver of the dual reward-value problem (Eq 13), and greedy policies.

Moves are deterministic, so Q(s, a) = r(s, a) + gamma V(s') and delta^r(s, a) = Q(s, a) - V(s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from algorithms.common import chi2_f_star, chi2_f_star_second, chi2_w_star
from envs.gridworld import GridLayout, GridMDP
from offline_data.gridworld import GridDataset

GAMMA = 0.99


@dataclass(frozen=True)
class TransitionTable:
    """Unique transitions (s, a) of D^O with their weights d^O(s, a) and the MDP they live in.

    ``weight`` = beta * (frequency in D^E) / |D^E| + (1 - beta) * (frequency in D^-E) / |D^-E|.
    ``expert`` marks the pairs in D^E (the set T^e of Eq 12).
    """

    mdp: GridMDP
    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rewards: np.ndarray
    weight: np.ndarray
    expert: np.ndarray
    expert_states: np.ndarray  # bool [S]: start of the expert data and every cell it enters

    @property
    def n_states(self) -> int:
        return self.mdp.n_states

    def data_moves(self) -> np.ndarray:
        """bool [S, A]: the moves seen in the data."""
        moves = np.zeros((self.mdp.n_states, self.mdp.n_actions), dtype=bool)
        moves[self.states, self.actions] = True
        return moves

    def state_distribution(self) -> np.ndarray:
        """sum_a d^O(s, a) over states."""
        return np.bincount(self.states, weights=self.weight, minlength=self.mdp.n_states)


def transition_table(
    dataset: GridDataset, layout: GridLayout | None = None, expert_weight: float = 0.5
) -> TransitionTable:
    """Build the weighted table of a dataset, in the MDP of ``layout`` (default the dataset's own;
    the transfer test passes the transfer layout so that rewards and terminals are relabelled)."""
    mdp = GridMDP(layout if layout is not None else dataset.layout)
    n_sa = mdp.n_states * mdp.n_actions
    weight = np.zeros(n_sa)
    expert = np.zeros(n_sa, dtype=bool)
    for part, beta, is_expert in (
        (dataset.expert, expert_weight, True),
        (dataset.suboptimal, 1 - expert_weight, False),
    ):
        if len(part) == 0:
            continue
        flat = part.states * mdp.n_actions + part.actions
        weight += beta * np.bincount(flat, minlength=n_sa) / len(part)
        if is_expert:
            expert[flat] = True
    # transitions out of a terminal of this MDP cannot happen in it: drop them
    flat_all = np.flatnonzero(weight > 0)
    s, a = np.divmod(flat_all, mdp.n_actions)
    keep = ~mdp.terminal[s]
    flat_all, s, a = flat_all[keep], s[keep], a[keep]
    expert_states = np.zeros(mdp.n_states, dtype=bool)
    if len(dataset.expert):
        expert_states[dataset.expert.states] = True
        expert_states[dataset.expert.next_states] = True
    return TransitionTable(
        mdp=mdp, states=s, actions=a, next_states=mdp.next_state[s, a], rewards=mdp.reward[s, a],
        weight=weight[flat_all] / weight[flat_all].sum(), expert=expert[flat_all], expert_states=expert_states,
    )


def terminal_values(mdp: GridMDP, gamma: float = GAMMA) -> np.ndarray:
    """Fixed values of absorbing states: 0 at the goal; an alternative terminal ends the episode
    without the goal: a sink valued -1 / (1 - gamma)^2, below any value the dual objective gives
    a state that reaches the goal. (The authors' code uses -1 / (1 - gamma), the value of never
    reaching the goal; the dual values of Eq 13 carry a conservative offset that can put states
    on the expert path below that, so the greedy policy would step into the sink; see
    paper/DEVIATIONS.md.)"""
    values = np.zeros(mdp.n_states)
    values[mdp.alt_terminal_states] = -1.0 / (1.0 - gamma) ** 2
    return values


@dataclass
class TabularResult:
    """What every tabular solver returns."""

    reward_value: np.ndarray            # V^r [S] (for IQ-Learn: its soft value)
    cost_value: np.ndarray | None       # V^c [S] (None where the method has none)
    il_reward: np.ndarray | None        # IQ-Learn's recovered reward of entering each cell [S]
    flagged: np.ndarray                 # bool [S]: cells the method flags as constrained
    moves: np.ndarray                   # bool [S, A]: moves the learned policy may take
    policy: np.ndarray                  # int [S]: greedy action, -1 where none
    info: dict


@dataclass(frozen=True)
class RewardValueSolution:
    value: np.ndarray        # V^r [S]
    delta: np.ndarray        # delta^r per transition of the table
    iterations: int
    objective: float


def solve_reward_value(
    table: TransitionTable,
    lam: float,
    allowed: np.ndarray | None = None,
    initial: str = "start",
    gamma: float = GAMMA,
    ridge: float = 1e-8,
    tol: float = 1e-10,
    max_iter: int = 200,
) -> RewardValueSolution:
    """Exact minimiser of the dual reward-value objective (Eq 13, chi-square f):

        min_V  lam * sum_t d^O_t 1[allowed_t] f*(delta^r_t) + (1 - lam) * E_{s ~ mu0}[V(s)]
        delta^r_t = r_t + gamma V(s'_t) - V(s_t)

    ``allowed`` (bool per transition) is the 1{delta^c <= 0} mask; ``initial`` picks mu0: the
    state distribution of the data (``"dataset"``, the practical f-DVL form) or the setting's
    start (``"start"``, Eq 13 as written). The objective is convex and piecewise quadratic, so
    a generalised Newton method with backtracking converges in a few steps. States without any
    allowed outgoing transition get no initial mass, and a tiny ridge towards -1/(1-gamma) gives
    them (and states outside the data) the value of never reaching the goal, unless a
    transition into them pins them higher.
    """
    mdp = table.mdp
    n = mdp.n_states
    fixed = terminal_values(mdp, gamma)
    free = ~mdp.terminal
    floor = -1.0 / (1.0 - gamma)
    allowed = np.ones(len(table.states), dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool)
    w = lam * table.weight * allowed
    if initial == "dataset":
        mu0 = table.state_distribution()
    elif initial == "start":
        mu0 = np.zeros(n)
        mu0[mdp.start] = 1.0
    else:
        raise ValueError(f"initial {initial!r}: use 'dataset' or 'start'")
    # a state with no allowed way out cannot be a source of the flow: its initial mass is dropped
    # (otherwise only the ridge would hold its value, at floor - (1 - lam) mu0 / ridge)
    has_way_out = np.bincount(table.states[allowed], minlength=n) > 0
    mu0 = (1.0 - lam) * mu0 * free * has_way_out

    s, sn, r = table.states, table.next_states, table.rewards
    # G[t] = d delta_t / d V = gamma e_{s'} - e_s (sparse: two entries a row)
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    rows = np.concatenate([np.arange(len(s)), np.arange(len(s))])
    cols = np.concatenate([sn, s])
    vals = np.concatenate([np.full(len(s), gamma), np.full(len(s), -1.0)])
    G = sparse.csr_matrix((vals, (rows, cols)), shape=(len(s), n))[:, np.flatnonzero(free)]
    eye = sparse.identity(G.shape[1], format="csr")

    def objective(v):
        delta = r + gamma * v[sn] - v[s]
        return float(w @ chi2_f_star(delta) + mu0 @ v + 0.5 * ridge * np.sum((v[free] - floor) ** 2)), delta

    v = fixed.copy()
    v[free] = floor
    obj, delta = objective(v)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007  (the count is read after the loop)
        grad = G.T @ (w * chi2_w_star(delta)) + mu0[free] + ridge * (v[free] - floor)
        if np.max(np.abs(grad)) < tol:
            break
        h = w * chi2_f_star_second(delta)
        H = (G.T @ sparse.diags(h) @ G + ridge * eye).tocsc()
        step = spsolve(H, grad) * -1.0
        # states that only the ridge holds give huge steps: cap them (values live within ~1/(1-gamma))
        biggest = np.max(np.abs(step))
        if biggest > 1.0 / (1.0 - gamma):
            step *= (1.0 / (1.0 - gamma)) / biggest
        t = 1.0
        slope = grad @ step
        while True:
            cand = v.copy()
            cand[free] = v[free] + t * step
            cand_obj, cand_delta = objective(cand)
            if cand_obj <= obj + 1e-4 * t * slope or t < 1e-10:
                break
            t *= 0.5
        if obj - cand_obj < 1e-15 * max(1.0, abs(obj)) and t < 1e-10:
            break
        v, obj, delta = cand, cand_obj, cand_delta
    return RewardValueSolution(value=v, delta=delta, iterations=it, objective=obj)


def masked_argmax(scores: np.ndarray, moves: np.ndarray) -> np.ndarray:
    """argmax over the allowed ``moves`` [S, A] of ``scores`` [S, A] (ties: lowest action index);
    -1 where a state has no allowed move."""
    best = np.argmax(np.where(moves, scores, -np.inf), axis=1)
    best[~moves.any(axis=1)] = -1
    return best


def greedy_actions(mdp: GridMDP, value: np.ndarray, moves: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """argmax_a r(s, a) + gamma V(s') over the allowed ``moves`` [S, A]; -1 where none."""
    return masked_argmax(mdp.reward + gamma * value[mdp.next_state], moves)
