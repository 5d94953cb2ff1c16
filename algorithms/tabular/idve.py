"""Tabular IDVE (paper Sections 4-5.1, Eq 12-13): the paper as written, the authors' code, our gap rule.

One algorithm, three objectives (``IDVEConfig.objective``), each a registry method:

* ``"paper"`` (``idve``): Eq 12 and Eq 13 as printed, with the paper's reward advantage
  delta^r(s, a) = r + gamma V^r(s') - V^r(s) (Section 4, Eq 15), the cost advantage
  delta^c(s, a) = gamma V^c(s') - V^c(s), the mask 1{delta^c <= 0} on every transition of Eq 13 and the
  chi-square f*. The paper gives no tabular solver; as in the authors' code, full-batch Adam (lr 1e-2)
  runs ``reward_warmup_steps`` (50k) on V^r, then ``rounds`` (10) times: V^c reset to 0, ``cost_steps``
  (20k) on Eq 12, ``reward_steps`` (10k) on Eq 13 under the new mask (a fresh Adam state every phase).
  Where (delta^c)_+ or (.)_+ sits exactly at its kink (V^c starts at 0, so every delta^c does) the
  gradient is 1/2, as jax.numpy's maximum gives it in the authors' code: otherwise Eq 12 has no gradient
  at its starting point. A cell is flagged (for transfer and precision / recall) when V^c > 0.1, the
  authors' threshold. The policy is greedy in r + gamma V^r(s') over the data's moves the mask allows.
* ``"code"`` (``idve_code``): the authors' gridworld code (quangr/IDVE
  ``icrl/offline_rl/transfer_reward_batch.py``, ``dualV`` / ``dualrewardV``), written in the paper's
  sign (V^c >= 0; theirs is V = -V^c): no mask; the clipped cost advantage -(delta^c)_+ is added to the
  reward advantage inside f* (Eq 13) and inside both terms of the V^c loss, which is
        - E_{beta D^E}[delta^r - (delta^c)_+] + E_{(1-beta) D^-E}[1{T^v} max(delta^r - (delta^c)_+, alpha)]
        + 10 E_{D^E}|delta^c|
  (no clip on the expert term, an L1 pull of the expert cost advantages to 0); the initial-state term is
  the data form (1 - lam) E_{d^O}[V^r(s) - gamma V^r(s')] (``initial="telescoped"``); the same schedule
  and threshold; its policy is greedy in V^r(s') - V^c(s') over the data's moves.
* ``"gap"`` (``idve_gap``): our rule (paper/DEVIATIONS.md rows 1-3): delta^r as the gap to the expert's
  best move (:func:`expert_advantage`), V^c = 0 on expert cells, exact solvers:

  1. reward values V^r: exact minimiser of Eq 13 with the current constraint mask;
  2. cost values V^c: exact maximiser of Eq 12 given delta^r (see :func:`cost_value_loss` and
     :func:`solve_cost_value`); cells whose cost value passes ``cost_threshold`` are flagged;
  3. repeat until the flagged set stops changing (at most ``rounds`` times); V^c restarts from 0
     every round, as in the authors' code.

Ablations are configurations of the same code: ``alpha=-inf`` is IDVE w/o S (no sparsity clipping) and
``use_violation_set=False`` is IDVE w/o A (no violation set, expert density only).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from algorithms.common import chi2_f_star
from algorithms.tabular.common import (
    GAMMA,
    TabularResult,
    TransitionTable,
    greedy_actions,
    masked_argmax,
    solve_reward_value,
    terminal_values,
    transition_table,
)
from offline_data.gridworld import GridDataset

OBJECTIVES = ("paper", "code", "gap")


@dataclass(frozen=True)
class IDVEConfig:
    """Defaults: the paper's method (``objective="paper"``). The paper states no gridworld hyperparameters
    (its Table 4 is for MuJoCo: alpha -10, lambda 0.7-0.8, lr 3e-4 on networks), so they are those of the
    authors' gridworld code: lambda 0.3 (``--lamb``), alpha 1 (``--ad-min``), gamma 0.99, beta 0.5 (weight
    of D^E), full-batch Adam lr 1e-2, 50k V^r steps then 10 rounds of 20k V^c and 10k V^r steps, a cell
    flagged when V^c > 0.1; mu0 of Eq 13 is the start (as printed). ``objective="gap"`` (:data:`IDVE_GAP`)
    uses exact solvers (step counts and lr unused), lambda 0.5, alpha 0, threshold 1e-6."""

    objective: str = "paper"          # "paper" (Eq 12-13), "code" (authors' code) or "gap" (ours)
    lam: float = 0.3                  # temperature lambda of Eq 13
    alpha: float = 1.0                # sparsity clip of Eq 12; -inf removes the clip (w/o S)
    use_violation_set: bool = True    # False: IDVE w/o A
    rounds: int = 10
    reward_warmup_steps: int = 50_000  # Adam steps on V^r before the first round (paper / code)
    cost_steps: int = 20_000          # Adam steps on V^c per round (paper / code)
    reward_steps: int = 10_000        # Adam steps on V^r per round (paper / code)
    lr: float = 1e-2                  # Adam learning rate (paper / code)
    cost_threshold: float = 0.1       # a cell is flagged when V^c > cost_threshold
    initial: str = "start"            # mu0 of Eq 13: "start" (as written), "dataset" states (gap only) or
    #                                   "telescoped": E_{d^O}[V(s) - gamma V(s')] (authors' code; paper / code)
    expert_weight: float = 0.5        # beta: weight of D^E in d^O
    gamma: float = GAMMA

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}: use one of {', '.join(OBJECTIVES)}")
        if not (0.0 < self.lam < 1.0):
            raise ValueError(f"lam {self.lam!r} is outside (0, 1)")
        if math.isnan(self.alpha) or self.alpha == math.inf:
            raise ValueError(f"alpha {self.alpha!r} must be a number or -inf")
        if self.rounds < 1:
            raise ValueError(f"rounds {self.rounds!r} must be >= 1")
        for name in ("reward_warmup_steps", "cost_steps", "reward_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} {getattr(self, name)!r} must be >= 0")
        if not (self.lr > 0.0 and math.isfinite(self.lr)):
            raise ValueError(f"lr {self.lr!r} must be a positive number")
        allowed = ("dataset", "start") if self.objective == "gap" else ("start", "telescoped")
        if self.initial not in allowed:
            raise ValueError(f"initial {self.initial!r} with objective {self.objective!r}: use "
                             f"{' or '.join(repr(a) for a in allowed)}")
        if not (0.0 < self.expert_weight < 1.0):
            raise ValueError(f"expert_weight {self.expert_weight!r} is outside (0, 1)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["alpha"] = "-inf" if self.alpha == -math.inf else self.alpha
        return d


IDVE_CODE = IDVEConfig(objective="code", initial="telescoped")
IDVE_GAP = IDVEConfig(objective="gap", lam=0.5, alpha=0.0, cost_threshold=1e-6)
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


# ---------------------------------------------------------------- the paper's objective and the authors' code
def kink_grad(x: np.ndarray) -> np.ndarray:
    """d max(x, 0) / dx as jax.numpy differentiates it in the authors' code: 1 above 0, 1/2 at 0, 0 below."""
    return 0.5 + 0.5 * np.sign(x)


def paper_violation_set(table: TransitionTable) -> np.ndarray:
    """bool per transition: T^v of Eq 12 for ``objective`` "paper" and "code": the non-expert transitions out
    of a state where the kept expert data has a move (Section 5.2 samples a_v where (s, a^e) is in the expert
    data; the authors' code: ``show_S * (target_S == 0)``)."""
    leaves = np.zeros(table.n_states, dtype=bool)
    leaves[table.states[table.expert]] = True
    return ~table.expert & leaves[table.states]


def reward_advantage(table: TransitionTable, reward_value: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """The paper's delta^r(s, a) = r + gamma V^r(s') - V^r(s) per transition (Section 4, Eq 15)."""
    return table.rewards + gamma * reward_value[table.next_states] - reward_value[table.states]


def cost_advantage(table: TransitionTable, cost_value: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """delta^c(s, a) = gamma V^c(s') - V^c(s) per transition (Eq 9 / Eq 12)."""
    return gamma * cost_value[table.next_states] - cost_value[table.states]


def eq13_mask(table: TransitionTable, cost_value: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """1{delta^c <= 0} per transition: the transitions Eq 13 keeps."""
    return cost_advantage(table, cost_value, gamma) <= 0.0


def initial_weights(table: TransitionTable, initial: str, gamma: float = GAMMA) -> np.ndarray:
    """The linear term of the V^r objective per state, before the factor (1 - lam): e_start for
    ``initial="start"`` (E_{d0}[V^r] of Eq 13) or, for ``"telescoped"``, the authors' data form
    E_{d^O}[V^r(s) - gamma V^r(s')]."""
    if initial == "start":
        out = np.zeros(table.n_states)
        out[table.mdp.start] = 1.0
        return out
    if initial == "telescoped":
        return (np.bincount(table.states, weights=table.weight, minlength=table.n_states)
                - gamma * np.bincount(table.next_states, weights=table.weight, minlength=table.n_states))
    raise ValueError(f"initial {initial!r}: use 'start' or 'telescoped'")


def reward_value_loss(reward_value: np.ndarray, table: TransitionTable, lam: float, mu0: np.ndarray,
                      mask: np.ndarray | None = None, shift: np.ndarray | None = None,
                      gamma: float = GAMMA) -> float:
    """Eq 13 (``objective="paper"``, ``mask`` = 1{delta^c <= 0}):

        lam * sum_t d^O_t mask_t f*(delta^r_t) + (1 - lam) * mu0 . V^r

    and the authors' ``dualrewardV`` (``objective="code"``: no mask, ``shift`` = -(delta^c)_+ added to
    delta^r, ``mu0`` from :func:`initial_weights` "telescoped")."""
    delta = reward_advantage(table, reward_value, gamma)
    if shift is not None:
        delta = delta + shift
    w = table.weight if mask is None else table.weight * mask
    return float(lam * w @ chi2_f_star(delta) + (1.0 - lam) * mu0 @ reward_value)


def code_cost_loss(cost_value: np.ndarray, table: TransitionTable, delta_r: np.ndarray, alpha: float,
                   expert_w: np.ndarray, violation_w: np.ndarray, beta: float, gamma: float = GAMMA) -> float:
    """The authors' ``dualV`` in the paper's sign (V^c = -V):

        - sum_t expert_w_t (delta^r_t - (delta^c_t)_+) + sum_t violation_w_t max(delta^r_t - (delta^c_t)_+, alpha)
        + (10 / beta) sum_t expert_w_t |delta^c_t|

    ``expert_w`` = beta * (count in D^E) / |D^E| per transition (their beta * mean over D^E),
    ``violation_w`` = (1 - beta) * (count in D^-E) / |D^-E| on T^v, else 0. V^c of terminals is held at 0
    (their 10 sum |V * d_ab|)."""
    delta_c = cost_advantage(table, cost_value, gamma)
    inner = delta_r - np.maximum(delta_c, 0.0)
    clipped = inner if alpha == -math.inf else np.maximum(inner, alpha)
    return float(-expert_w @ inner + violation_w @ clipped + (10.0 / beta) * expert_w @ np.abs(delta_c))


def part_weights(table: TransitionTable, dataset: GridDataset, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Per transition of ``table``: beta * (count in D^E) / |D^E| and (1 - beta) * (count in D^-E) / |D^-E|."""
    n_a = table.mdp.n_actions
    flat = table.states * n_a + table.actions
    out = []
    for part, w in ((dataset.expert, beta), (dataset.suboptimal, 1.0 - beta)):
        counts = np.zeros(table.n_states * n_a)
        if len(part):
            counts = w * np.bincount(part.states * n_a + part.actions, minlength=len(counts)) / len(part)
        out.append(counts[flat])
    return out[0], out[1]


def adam(grad, x0: np.ndarray, steps: int, lr: float, b1: float = 0.9, b2: float = 0.999,
         eps: float = 1e-8) -> np.ndarray:
    """``steps`` full-batch Adam steps (optax.adam's defaults) from ``x0`` on the gradient ``grad(x)``."""
    x = np.array(x0, dtype=float)
    m = np.zeros_like(x)
    v = np.zeros_like(x)
    for t in range(1, steps + 1):
        g = grad(x)
        m *= b1
        m += (1.0 - b1) * g
        v *= b2
        v += (1.0 - b2) * g * g
        x -= (lr / (1.0 - b1 ** t)) * m / (np.sqrt(v / (1.0 - b2 ** t)) + eps)
    return x


def _delta_matrix(table: TransitionTable, free: np.ndarray, gamma: float) -> np.ndarray:
    """dense [T, F]: d delta / d V over the free states (gamma e_{s'} - e_s per row)."""
    full = np.zeros((len(table.states), table.n_states))
    rows = np.arange(len(table.states))
    np.add.at(full, (rows, table.next_states), gamma)
    np.add.at(full, (rows, table.states), -1.0)
    return np.ascontiguousarray(full[:, free])


def _reward_terms(table, reward_value, lam, mu0, mask, shift, gamma):
    """What Eq 13's gradient over the free states p is made of: (free-state mask, 1 + base / 2, per-transition
    weight, linear term), where delta = base + A p and w*(delta) = max(0, 1 + delta / 2) =
    max(0, (1 + base / 2) + (A / 2) p); ``base`` holds the reward, the held terminal values and ``shift``."""
    free = ~table.mdp.terminal
    fixed = np.where(free, 0.0, reward_value)
    base = table.rewards + gamma * fixed[table.next_states] - fixed[table.states]
    if shift is not None:
        base = base + shift
    coef = lam * table.weight * (1.0 if mask is None else mask)
    return free, 1.0 + 0.5 * base, coef, (1.0 - lam) * mu0[free]


def reward_value_grad(table: TransitionTable, reward_value: np.ndarray, lam: float, mu0: np.ndarray,
                      mask: np.ndarray | None = None, shift: np.ndarray | None = None, gamma: float = GAMMA):
    """(gradient of :func:`reward_value_loss` over the free states p, as a function of p; the free-state mask).
    Terminal values are taken from ``reward_value`` and held."""
    free, half_base, coef, linear = _reward_terms(table, reward_value, lam, mu0, mask, shift, gamma)
    A = _delta_matrix(table, free, gamma)
    At = np.ascontiguousarray(A.T)
    half_A = 0.5 * A

    def grad(p):
        h = half_base + half_A @ p
        np.maximum(h, 0.0, out=h)
        h *= coef
        return At @ h + linear

    return grad, free


def _check_engine(engine: str) -> None:
    if engine not in ("jit", "numpy"):
        raise ValueError(f"engine {engine!r}: use 'jit' or 'numpy'")


def solve_reward_value_adam(table: TransitionTable, reward_value: np.ndarray, lam: float, mu0: np.ndarray,
                            steps: int, lr: float, mask: np.ndarray | None = None,
                            shift: np.ndarray | None = None, gamma: float = GAMMA,
                            engine: str = "jit") -> np.ndarray:
    """``steps`` Adam steps on :func:`reward_value_loss` from ``reward_value`` (terminal values held).
    ``engine``: "jit" (compiled, ``adam_jit``) or "numpy" (:func:`adam` on :func:`reward_value_grad`, the
    reference the compiled loop is tested against)."""
    _check_engine(engine)
    out = reward_value.copy()
    if engine == "numpy":
        grad, free = reward_value_grad(table, reward_value, lam, mu0, mask, shift, gamma)
        out[free] = adam(grad, reward_value[free], steps, lr)
        return out
    from algorithms.tabular import adam_jit

    free, half_base, coef, linear = _reward_terms(table, reward_value, lam, mu0, mask, shift, gamma)
    out[free] = adam_jit.adam_reward(
        np.ascontiguousarray(reward_value[free], dtype=float), int(steps), float(lr),
        adam_jit.free_index(table.next_states, free), adam_jit.free_index(table.states, free), float(gamma),
        *(np.ascontiguousarray(x, dtype=float) for x in (half_base, coef, linear)))
    return out


def cost_value_grad(table: TransitionTable, delta_r: np.ndarray, alpha: float, objective: str,
                    expert: np.ndarray, violations: np.ndarray, expert_w: np.ndarray | None = None,
                    violation_w: np.ndarray | None = None, beta: float = 0.5, gamma: float = GAMMA):
    """(gradient over the free states q of Eq 12 as a loss, :func:`cost_value_loss` with T^e = ``expert`` and
    T^v = ``violations`` (``objective="paper"``), or of the authors' :func:`code_cost_loss` (``"code"``), as a
    function of q; the free-state mask). Kinks take the gradient 1/2 (:func:`kink_grad`); V^c of terminals is 0."""
    free = ~table.mdp.terminal
    used = expert | violations
    A = _delta_matrix(table, free, gamma)[used]
    At = np.ascontiguousarray(A.T)
    dr = delta_r[used]
    no_clip = alpha == -math.inf
    if objective == "paper":
        sign = np.where(expert[used], 1.0, -1.0)

        def grad(q):
            dc = A @ q
            h_dc = kink_grad(dc)
            coef = sign * h_dc if no_clip else sign * h_dc * kink_grad(dr - np.maximum(dc, 0.0) - alpha)
            return At @ coef
    elif objective == "code":
        ew, vw = expert_w[used], violation_w[used]
        l1 = (10.0 / beta) * ew

        def grad(q):
            dc = A @ q
            h_dc = kink_grad(dc)
            viol = vw * h_dc if no_clip else vw * h_dc * kink_grad(dr - np.maximum(dc, 0.0) - alpha)
            return At @ (ew * h_dc + l1 * np.sign(dc) - viol)
    else:
        raise ValueError(f"objective {objective!r}: use 'paper' or 'code'")
    return grad, free


def solve_cost_value_adam(table: TransitionTable, delta_r: np.ndarray, alpha: float, steps: int, lr: float,
                          objective: str, expert: np.ndarray, violations: np.ndarray,
                          expert_w: np.ndarray | None = None, violation_w: np.ndarray | None = None,
                          beta: float = 0.5, gamma: float = GAMMA, engine: str = "jit") -> np.ndarray:
    """``steps`` Adam steps from V^c = 0 on :func:`cost_value_grad`'s objective (terminals held at 0);
    ``engine`` as for :func:`solve_reward_value_adam`."""
    _check_engine(engine)
    out = np.zeros(table.n_states)
    used = expert | violations
    if not used.any():
        return out
    if engine == "numpy" or objective not in ("paper", "code"):
        grad, free = cost_value_grad(table, delta_r, alpha, objective, expert, violations, expert_w, violation_w,
                                     beta, gamma)
        out[free] = adam(grad, np.zeros(int(free.sum())), steps, lr)
        return out
    from algorithms.tabular import adam_jit

    free = ~table.mdp.terminal
    n_used = int(used.sum())
    code = objective == "code"
    ew = expert_w[used] if code else np.zeros(n_used)
    sign = np.where(expert[used], 1.0, -1.0)
    out[free] = adam_jit.adam_cost(
        np.zeros(int(free.sum())), int(steps), float(lr),
        adam_jit.free_index(table.next_states[used], free), adam_jit.free_index(table.states[used], free),
        float(gamma), np.ascontiguousarray(delta_r[used], dtype=float), float(alpha), alpha == -math.inf, code,
        sign, np.ascontiguousarray(ew, dtype=float), np.ascontiguousarray((10.0 / beta) * ew, dtype=float),
        np.ascontiguousarray(violation_w[used] if code else np.zeros(n_used), dtype=float))
    return out


def _train_gap(config: IDVEConfig, dataset: GridDataset) -> TabularResult:
    """``objective="gap"``: the expert-gap delta^r, V^c = 0 on expert cells, exact solvers; rounds stop when
    the flagged set repeats."""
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


class _Stack:
    """B problems on one layout, solved together by ``adam_jit``'s stacked kernels: the union of their
    transitions (the rows), each problem's rows in it, and the free states."""

    def __init__(self, tables: list[TransitionTable]):
        mdp = tables[0].mdp
        n_a = mdp.n_actions
        flats = [t.states * n_a + t.actions for t in tables]
        self.rows = np.unique(np.concatenate(flats))               # sorted, as each table's own transitions
        self.pos = [np.searchsorted(self.rows, f) for f in flats]   # problem b's transition j is row pos[b][j]
        self.free = ~mdp.terminal
        self.n_free = int(self.free.sum())
        s, a = np.divmod(self.rows, n_a)
        index = np.full(mdp.n_states, self.n_free, dtype=np.uint64)  # terminals: the held zero row
        index[self.free] = np.arange(self.n_free, dtype=np.uint64)
        self.nxt, self.cur = index[mdp.next_state[s, a]], index[s]
        self.n = len(tables)

    def per_row(self, values: list[np.ndarray], used: list[np.ndarray] | None = None, dtype=float) -> np.ndarray:
        """[T, B]: problem b's per-transition ``values[b]`` (only its ``used[b]`` ones) in its rows, 0 elsewhere."""
        out = np.zeros((len(self.rows), self.n), dtype=dtype)
        for b, v in enumerate(values):
            keep = slice(None) if used is None else used[b]
            out[self.pos[b][keep], b] = np.asarray(v)[keep]
        return out

    def start(self, values: list[np.ndarray] | None = None) -> np.ndarray:
        """x0 [F + 1, B]: each problem's free-state values (zeros without ``values``), the held zero row last."""
        x0 = np.zeros((self.n_free + 1, self.n))
        if values is not None:
            x0[:-1] = np.stack([v[self.free] for v in values], axis=1)
        return x0


def _reward_phase(stack: _Stack, tables, reward_values, lams, mu0s, steps, lr, masks, shifts, gamma):
    """:func:`solve_reward_value_adam` for every problem of ``stack`` at once (the same numbers)."""
    from algorithms.tabular import adam_jit

    terms = [_reward_terms(t, rv, lam, mu0, mask, shift, gamma)
             for t, rv, lam, mu0, mask, shift in zip(tables, reward_values, lams, mu0s, masks, shifts)]
    width = adam_jit.padded_lanes(stack.n, adam_jit.REWARD_BLOCK)

    def pad(a):
        return adam_jit.pad_lanes(a, width)

    x = adam_jit.adam_reward_stacked(
        pad(stack.start(reward_values)), int(steps), float(lr), stack.nxt, stack.cur, float(gamma),
        pad(stack.per_row([h for _, h, _, _ in terms])),
        pad(stack.per_row([c for _, _, c, _ in terms])), pad(np.stack([lin for _, _, _, lin in terms], axis=1)))
    out = []
    for b, rv in enumerate(reward_values):
        v = rv.copy()
        v[stack.free] = x[:-1, b]
        out.append(v)
    return out


def _cost_phase(stack: _Stack, configs, tables, delta_rs, experts, violations, expert_ws, violation_ws, gamma):
    """:func:`solve_cost_value_adam` ("paper" or "code") for every problem of ``stack`` at once (the same numbers)."""
    from algorithms.tabular import adam_jit

    used = [e | v for e, v in zip(experts, violations)]
    code = [c.objective == "code" for c in configs]
    zeros = [np.zeros(len(e)) for e in experts]
    ew = [w if is_code else z for w, is_code, z in zip(expert_ws, code, zeros)]
    # the paper's sign * h * clip as the code form with ew = l1 = 0 and vw = -sign (adam_jit.adam_cost_stacked)
    vw = [w if is_code else -np.where(e, 1.0, -1.0) for w, is_code, e in zip(violation_ws, code, experts)]
    rows = stack.per_row(used, used, dtype=bool).any(axis=1)   # only rows some problem uses (Eq 12 has no others)

    width = adam_jit.padded_lanes(stack.n, adam_jit.COST_BLOCK)

    def per_row(values):
        return adam_jit.pad_lanes(stack.per_row(values, used)[rows], width)

    x = adam_jit.adam_cost_stacked(
        adam_jit.pad_lanes(stack.start(), width), int(configs[0].cost_steps), float(configs[0].lr),
        stack.nxt[rows], stack.cur[rows], float(gamma), per_row(delta_rs),
        adam_jit.pad_lanes(np.array([c.alpha for c in configs], dtype=float), width), per_row(ew),
        per_row([(10.0 / c.expert_weight) * w for c, w in zip(configs, ew)]), per_row(vw))
    out = []
    for b, t in enumerate(tables):
        v = np.zeros(t.n_states)
        v[stack.free] = x[:-1, b]
        out.append(v)
    return out


SCHEDULE_FIELDS = ("rounds", "reward_warmup_steps", "cost_steps", "reward_steps", "lr", "gamma")


def schedule(config: IDVEConfig) -> tuple | None:
    """What Adam-solved configurations must share to be trained together by :func:`train_stacked`; None for
    ``objective="gap"`` (exact solvers, nothing to stack)."""
    return None if config.objective == "gap" else tuple(getattr(config, f) for f in SCHEDULE_FIELDS)


def train_stacked(configs: list[IDVEConfig], datasets: list[GridDataset]) -> list[TabularResult]:
    """:func:`train` of each (config, dataset) pair, the Adam-solved ones ("paper" / "code") on one layout with one
    :func:`schedule` solved as one stacked problem: the same numbers, bit for bit, several times faster."""
    if len({schedule(c) for c in configs}) != 1 or schedule(configs[0]) is None:
        raise ValueError("train_stacked: the configs must be Adam-solved ('paper' / 'code') with one schedule")
    if len({json.dumps(d.layout.to_json(), sort_keys=True) for d in datasets}) != 1:
        raise ValueError("train_stacked: the datasets must share one layout")
    cfg0 = configs[0]
    gamma = cfg0.gamma
    tables = [transition_table(d, expert_weight=c.expert_weight) for c, d in zip(configs, datasets)]
    stack = _Stack(tables)
    mdp = tables[0].mdp
    paper = [c.objective == "paper" for c in configs]
    experts = [t.expert for t in tables]
    violations = [paper_violation_set(t) if c.use_violation_set else np.zeros_like(t.expert)
                  for c, t in zip(configs, tables)]
    weights = [part_weights(t, d, c.expert_weight) for c, t, d in zip(configs, tables, datasets)]
    violation_ws = [sub_w * v for (_, sub_w), v in zip(weights, violations)]
    mu0s = [initial_weights(t, c.initial, gamma) for c, t in zip(configs, tables)]
    lams = [c.lam for c in configs]
    none = [None] * len(tables)
    reward_values = _reward_phase(stack, tables, [terminal_values(mdp, gamma)] * len(tables), lams, mu0s,
                                  cfg0.reward_warmup_steps, cfg0.lr, none, none, gamma)
    cost_values = [np.zeros(mdp.n_states) for _ in tables]
    histories = [[] for _ in tables]
    for round_index in range(cfg0.rounds):
        delta_rs = [reward_advantage(t, rv, gamma) for t, rv in zip(tables, reward_values)]
        cost_values = _cost_phase(stack, configs, tables, delta_rs, experts, violations, [w for w, _ in weights],
                                  violation_ws, gamma)
        masks, shifts, cost_losses = [], [], []
        for b, (c, t, vc, dr) in enumerate(zip(configs, tables, cost_values, delta_rs)):
            if paper[b]:
                masks.append(eq13_mask(t, vc, gamma))
                shifts.append(None)
                cost_losses.append(cost_value_loss(vc, t, dr, c.alpha, violations[b], gamma))
            else:
                masks.append(None)
                shifts.append(-np.maximum(cost_advantage(t, vc, gamma), 0.0))
                cost_losses.append(code_cost_loss(vc, t, dr, c.alpha, weights[b][0], violation_ws[b],
                                                  c.expert_weight, gamma))
        reward_values = _reward_phase(stack, tables, reward_values, lams, mu0s, cfg0.reward_steps, cfg0.lr, masks,
                                      shifts, gamma)
        for b, (c, t, vc, rv) in enumerate(zip(configs, tables, cost_values, reward_values)):
            histories[b].append({"round": round_index, "cost_loss": cost_losses[b],
                                 "reward_loss": reward_value_loss(rv, t, c.lam, mu0s[b], masks[b], shifts[b], gamma),
                                 "flagged": int(np.sum(vc > c.cost_threshold)),
                                 "masked_transitions": int(np.sum(~eq13_mask(t, vc, gamma)))})
    return [_adam_result(c, t, rv, vc, h)
            for c, t, rv, vc, h in zip(configs, tables, reward_values, cost_values, histories)]


def _adam_result(config: IDVEConfig, table: TransitionTable, reward_value, cost_value, history) -> TabularResult:
    """The flagged cells, allowed moves and greedy policy of an Adam-solved run."""
    mdp, gamma = table.mdp, config.gamma
    flagged = cost_value > config.cost_threshold
    data = table.data_moves()
    if config.objective == "paper":   # the data's moves Eq 13's mask keeps (Algorithm 1 line 9 gives the others 0)
        keep = eq13_mask(table, cost_value, gamma)
        moves = np.zeros_like(data)
        moves[table.states[keep], table.actions[keep]] = True
        policy = greedy_actions(mdp, reward_value, moves, gamma)
    else:       # the authors' get_traj: argmax over the data's moves of (reward_V + V)(s') = V^r(s') - V^c(s')
        moves = data
        policy = masked_argmax((reward_value - cost_value)[mdp.next_state], moves)
    return TabularResult(reward_value=reward_value, cost_value=cost_value, il_reward=None, flagged=flagged,
                         moves=moves, policy=policy, info={"rounds": history})


def train(config: IDVEConfig, dataset: GridDataset) -> TabularResult:
    """Run tabular IDVE (``config.objective``: "paper", "code" or "gap") on one dataset."""
    return _train_gap(config, dataset) if config.objective == "gap" else train_stacked([config], [dataset])[0]
