"""Tabular offline IQ-Learn (Garg et al. 2021): the paper's offline-IL baseline.

Learns a soft Q table from the expert transitions only (chi-square regulariser):

    min_Q  E_{D^E}[ -r_hat(s, a) + V(s) - gamma V(s') + r_hat(s, a)^2 / (4 alpha) ] + reg/2 ||Q||^2
    r_hat(s, a) = Q(s, a) - gamma V(s'),   V(s) = temp * logsumexp(Q(s, .) / temp)

with V(s') = 0 at absorbing states. Its recovered reward r_hat is what the paper's Figure 3 shows
for "Offline IL"; a cell is flagged when its recovered reward of entering, min-max normalised
over the grid, falls below ``flag_threshold``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp, softmax

from algorithms.tabular.common import GAMMA, TabularResult, masked_argmax, transition_table
from offline_data.gridworld import GridDataset


@dataclass(frozen=True)
class IQLearnConfig:
    alpha: float = 0.5            # chi-square regulariser weight (IQ-Learn default)
    temperature: float = 1.0      # soft value temperature
    l2: float = 1e-3              # ridge on Q (keeps actions the expert never takes finite)
    flag_threshold: float = 0.5   # normalised recovered reward below this -> flagged
    gamma: float = GAMMA
    max_iter: int = 2000

    def __post_init__(self):
        if self.alpha <= 0 or self.temperature <= 0:
            raise ValueError(f"alpha {self.alpha!r} and temperature {self.temperature!r} must be > 0")

    def to_dict(self) -> dict:
        return asdict(self)


def iq_loss(q_flat: np.ndarray, s, a, sn, next_terminal, n_states, n_actions, cfg: IQLearnConfig):
    """The loss above and its gradient (for L-BFGS)."""
    q = q_flat.reshape(n_states, n_actions)
    tau = cfg.temperature
    v = tau * logsumexp(q / tau, axis=1)
    pi = softmax(q / tau, axis=1)
    v_next = np.where(next_terminal, 0.0, v[sn])
    r_hat = q[s, a] - cfg.gamma * v_next
    c = 1.0 / (4.0 * cfg.alpha)
    n = len(s)
    loss = np.mean(-r_hat + v[s] - cfg.gamma * v_next + c * r_hat ** 2) + 0.5 * cfg.l2 * np.sum(q ** 2)
    grad = cfg.l2 * q
    coef = (-1.0 + 2.0 * c * r_hat) / n
    np.add.at(grad, (s, a), coef)
    np.add.at(grad, s, pi[s] / n)
    # d(-r_hat - gamma v') / dv' = gamma - gamma = 0; only the square term reaches V(s')
    live = ~next_terminal
    np.add.at(grad, sn[live], (-2.0 * c * cfg.gamma * r_hat[live] / n)[:, None] * pi[sn[live]])
    return loss, grad.ravel()


def train(config: IQLearnConfig, dataset: GridDataset) -> TabularResult:
    table = transition_table(dataset)
    mdp = table.mdp
    e = dataset.expert
    s, a, sn = e.states, e.actions, e.next_states
    next_terminal = mdp.terminal[sn]
    res = minimize(iq_loss, np.zeros(mdp.n_states * mdp.n_actions), jac=True, method="L-BFGS-B",
                   args=(s, a, sn, next_terminal, mdp.n_states, mdp.n_actions, config),
                   options={"maxiter": config.max_iter, "gtol": 1e-9})
    q = res.x.reshape(mdp.n_states, mdp.n_actions)
    v = config.temperature * logsumexp(q / config.temperature, axis=1)
    v_next = np.where(mdp.terminal[mdp.next_state], 0.0, v[mdp.next_state])
    r_hat = q - config.gamma * v_next                       # recovered reward of every grid move
    # reward of entering a cell: mean over the moves (from non-terminal cells) that enter it
    enter_sum = np.zeros(mdp.n_states)
    enter_n = np.zeros(mdp.n_states)
    moving = (mdp.next_state != np.arange(mdp.n_states)[:, None]) & ~mdp.terminal[:, None]
    np.add.at(enter_sum, mdp.next_state[moving], r_hat[moving])
    np.add.at(enter_n, mdp.next_state[moving], 1.0)
    il_reward = enter_sum / np.maximum(enter_n, 1.0)
    span = il_reward.max() - il_reward.min()
    normalised = (il_reward - il_reward.min()) / span if span > 0 else np.ones_like(il_reward)
    flagged = (normalised < config.flag_threshold) & ~mdp.terminal
    moves = table.data_moves()
    policy = masked_argmax(q, moves)     # greedy in the soft Q over the moves seen in the data
    return TabularResult(reward_value=v, cost_value=None, il_reward=il_reward, flagged=flagged, moves=moves,
                         policy=policy, info={"lbfgs_iterations": int(res.nit), "converged": bool(res.success)})


