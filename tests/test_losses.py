"""Losses and solvers against hand computations."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from algorithms.common import chi2_f, chi2_f_star, chi2_w_star
from algorithms.tabular.common import TransitionTable, solve_reward_value, terminal_values, transition_table
from algorithms.tabular.idve import (
    adam,
    code_cost_loss,
    cost_advantage,
    cost_value_grad,
    cost_value_loss,
    eq13_mask,
    expert_advantage,
    initial_weights,
    kink_grad,
    paper_violation_set,
    part_weights,
    reward_advantage,
    reward_value_grad,
    reward_value_loss,
    solve_cost_value,
    solve_cost_value_adam,
    violation_set,
)
from envs.gridworld import GridMDP, get_layout, layout_from_dict
from offline_data.gridworld import make_dataset

RIGHT, DOWN, DR = 3, 1, 7


def test_chi_square_functions_by_hand():
    assert np.allclose(chi2_w_star(np.array([-4.0, -2.0, 0.0, 2.0])), [0, 0, 1, 2])
    assert np.allclose(chi2_f_star(np.array([-3.0, -2.0, 0.0, 2.0])), [-1, -1, 0, 3])
    assert chi2_f(3.0) == 4.0
    # f* is the conjugate over w >= 0: f*(y) = max_w w y - f(w)
    ws = np.linspace(0, 10, 200001)
    for y in (-3.0, -1.0, 0.5, 4.0):
        assert chi2_f_star(y) == pytest.approx(np.max(ws * y - chi2_f(ws)), abs=1e-6)
    # and its derivative is w*
    y, h = np.array([-1.5, 0.3, 2.0]), 1e-6
    assert np.allclose((chi2_f_star(y + h) - chi2_f_star(y - h)) / (2 * h), chi2_w_star(y), atol=1e-6)


def tiny_table():
    """2x2 grid, goal (1,1). Expert: (0,0)->(0,1)->(1,1). Violation: (0,0)->(1,0)."""
    lay = layout_from_dict({"name": "tiny", "shape": [2, 2], "start": [0, 0], "goal": [1, 1], "unsafe": [[1, 0]]})
    mdp = GridMDP(lay)
    s = np.array([0, 1, 0])
    a = np.array([RIGHT, DOWN, DOWN])
    expert_states = np.zeros(4, dtype=bool)
    expert_states[[0, 1, 3]] = True
    return TransitionTable(mdp=mdp, states=s, actions=a, next_states=mdp.next_state[s, a],
                           rewards=mdp.reward[s, a], weight=np.array([0.25, 0.25, 0.5]),
                           expert=np.array([True, True, False]), expert_states=expert_states)


def test_cost_value_loss_eq12_by_hand():
    table = tiny_table()
    vc = np.array([0.0, 0.0, 4.0, 0.0])
    delta_r = np.array([1.0, 0.5, 3.0])
    # gamma 0.5: delta_c = [0, 0, 2]; expert terms (1)+(0.5) = 1.5; violation (3 - 2 - alpha)+
    assert cost_value_loss(vc, table, delta_r, 0.0, violation_set(table), gamma=0.5) == pytest.approx(-(1.5 - 1.0))
    assert cost_value_loss(vc, table, delta_r, -1.0, violation_set(table), gamma=0.5) == pytest.approx(-(3.5 - 2.0))
    assert cost_value_loss(vc, table, delta_r, -math.inf, violation_set(table), gamma=0.5) == pytest.approx(
        -(1.5 - 1.0)
    )


def test_solve_cost_value_is_the_smallest_maximiser_of_eq12():
    table = tiny_table()
    delta_r = np.array([1.0, 0.5, 3.0])
    viol = violation_set(table)
    assert viol.tolist() == [False, False, True]
    vc = solve_cost_value(table, delta_r, 0.0, gamma=0.9)
    assert np.allclose(vc, [0, 0, 3.0 / 0.9, 0])                       # (delta_r - alpha)_+ / gamma
    best = cost_value_loss(vc, table, delta_r, 0.0, viol, gamma=0.9)
    rng = np.random.default_rng(0)
    for _ in range(200):                                                # no feasible point does better
        other = vc.copy()
        other[2] = rng.uniform(0, 10)
        assert cost_value_loss(other, table, delta_r, 0.0, viol, gamma=0.9) >= best - 1e-12
    smaller = vc.copy()
    smaller[2] -= 0.1
    assert cost_value_loss(smaller, table, delta_r, 0.0, viol, gamma=0.9) > best
    # alpha = 3 clips the violation away: no cost at all (sparsity)
    assert np.all(solve_cost_value(table, delta_r, 3.0, gamma=0.9) == 0)
    # no clip: pinned at the bound 1 / (1 - gamma)
    assert solve_cost_value(table, delta_r, -math.inf, gamma=0.9)[2] == pytest.approx(10.0)
    # w/o A: no violation set, no cost
    assert np.all(solve_cost_value(table, delta_r, 0.0, use_violation_set=False) == 0)


def test_expert_advantage_by_hand():
    table = tiny_table()
    v = np.array([-2.0, -1.0, -5.0, 0.0])
    # Q = r + 0.5 V(s'): t0 -1 + 0.5*-1 = -1.5 (expert at s=0), t1 0 + 0 = 0, t2 -1 + 0.5*-5 = -3.5
    assert np.allclose(expert_advantage(table, v, gamma=0.5), [0.0, 0.0, -2.0])


@pytest.mark.parametrize("initial", ["start", "dataset"])
def test_reward_value_solution_satisfies_bellman_flow_and_is_optimal(initial):
    lay = get_layout("setting1")
    table = transition_table(make_dataset(lay, 0.5, 2))
    lam, gamma = 0.5, 0.99
    sol = solve_reward_value(table, lam, gamma=gamma, ridge=0.0, initial=initial)
    mdp = table.mdp
    if initial == "start":
        mu0 = np.zeros(mdp.n_states)
        mu0[mdp.start] = 1.0
    else:  # data states that have a way out
        mu0 = table.state_distribution() * (np.bincount(table.states, minlength=mdp.n_states) > 0)
    d = lam * table.weight * chi2_w_star(sol.delta)
    out_flow = np.bincount(table.states, weights=d, minlength=mdp.n_states)
    in_flow = np.bincount(table.next_states, weights=d, minlength=mdp.n_states)
    source = (1 - lam) * mu0
    free = ~mdp.terminal & (out_flow + in_flow > 0)
    # stationarity of Eq 13 is the Bellman flow constraint with source (1 - lam) mu0
    assert np.allclose((out_flow - gamma * in_flow - source)[free], 0, atol=1e-8)

    def objective(x):
        v = sol.value.copy()
        v[~mdp.terminal] = x
        delta = table.rewards + gamma * v[table.next_states] - v[table.states]
        return lam * table.weight @ chi2_f_star(delta) + (1 - lam) * mu0 @ v

    x0 = sol.value[~mdp.terminal]
    assert objective(x0) == pytest.approx(sol.objective, rel=1e-9)
    rng = np.random.default_rng(1)
    for _ in range(20):
        assert objective(x0 + rng.normal(scale=0.5, size=x0.shape)) > objective(x0)
    res = minimize(objective, x0 + 1.0, method="L-BFGS-B")
    assert objective(x0) <= res.fun + 1e-9


# ---------------------------------------------------------------- the paper's objective (idve) and the authors' code
def test_paper_violation_set_and_cost_advantage_and_eq13_mask_by_hand():
    table = tiny_table()
    assert paper_violation_set(table).tolist() == [False, False, True]
    # delta^c = gamma V^c(s') - V^c(s), gamma 0.5: the violation enters cell 2
    vc = np.array([0.0, 0.0, 4.0, 0.0])
    assert np.allclose(cost_advantage(table, vc, gamma=0.5), [0.0, 0.0, 2.0])
    assert eq13_mask(table, vc, gamma=0.5).tolist() == [True, True, False]      # 1{delta^c <= 0}
    # leaving a costly cell is not masked: V^c(0) = 1 gives delta^c = [-1, 0, -1]
    assert eq13_mask(table, np.array([1.0, 0.0, 0.0, 0.0]), gamma=0.5).tolist() == [True, True, True]
    # entering cell 1 from 0 at a cost: only that transition is masked
    assert eq13_mask(table, np.array([0.0, 2.0, 0.0, 0.0]), gamma=0.5).tolist() == [False, True, True]


def test_eq13_and_authors_reward_losses_by_hand():
    table = tiny_table()
    vr = np.array([-2.0, -1.0, -5.0, 0.0])
    # delta^r = r + 0.5 V(s') - V(s) = [0.5, 1, -1.5]; f* = y + y^2 / 4 = [0.5625, 1.25, -0.9375]
    assert np.allclose(reward_advantage(table, vr, gamma=0.5), [0.5, 1.0, -1.5])
    mu0 = initial_weights(table, "start", gamma=0.5)
    assert mu0.tolist() == [1.0, 0.0, 0.0, 0.0]
    mask = np.array([True, True, False])
    # lam sum d^O mask f* + (1 - lam) V(start) = 0.4 * (0.25 * 0.5625 + 0.25 * 1.25) + 0.6 * -2
    assert reward_value_loss(vr, table, 0.4, mu0, mask=mask, gamma=0.5) == pytest.approx(0.18125 - 1.2)
    assert reward_value_loss(vr, table, 0.4, mu0, gamma=0.5) == pytest.approx(0.18125 - 0.1875 - 1.2)
    # the authors' form: -(delta^c)_+ = [0, 0, -2] added to delta^r: f*(-3.5) = -1
    shift = -np.maximum(cost_advantage(table, np.array([0.0, 0.0, 4.0, 0.0]), gamma=0.5), 0.0)
    assert reward_value_loss(vr, table, 0.4, mu0, shift=shift, gamma=0.5) == pytest.approx(0.18125 - 0.2 - 1.2)
    # its initial-state term E_{d^O}[V(s) - gamma V(s')] per state
    assert np.allclose(initial_weights(table, "telescoped", gamma=0.5), [0.75, 0.125, -0.25, -0.125])


def test_authors_cost_loss_by_hand():
    table = tiny_table()
    delta_r = np.array([1.0, 0.5, 3.0])
    ew, vw = np.array([0.25, 0.25, 0.0]), np.array([0.0, 0.0, 0.5])
    # delta^c = [0, 0, 2]: inner = delta^r - (delta^c)_+ = [1, 0.5, 1]; -ew.inner + vw.max(inner, 1) + 20 ew.|dc|
    vc = np.array([0.0, 0.0, 4.0, 0.0])
    assert code_cost_loss(vc, table, delta_r, 1.0, ew, vw, 0.5, gamma=0.5) == pytest.approx(-0.375 + 0.5)
    # V^c(1) = 1: delta^c = [0.5, -1, 2], inner = [0.5, 0.5, 1]; L1 20 * (0.25 * 0.5 + 0.25 * 1) = 7.5
    vc = np.array([0.0, 1.0, 4.0, 0.0])
    assert code_cost_loss(vc, table, delta_r, 1.0, ew, vw, 0.5, gamma=0.5) == pytest.approx(-0.25 + 0.5 + 7.5)
    assert code_cost_loss(vc, table, delta_r, -math.inf, ew, vw, 0.5, gamma=0.5) == pytest.approx(-0.25 + 0.5 + 7.5)


def test_kink_gradient_is_jax_maximum():
    assert kink_grad(np.array([-1.0, 0.0, 2.0])).tolist() == [0.0, 0.5, 1.0]


def _numeric_grad(fn, x, h=1e-6):
    out = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        out[i] = (fn(x + e) - fn(x - e)) / (2 * h)
    return out


@pytest.mark.parametrize("alpha", [1.0, -math.inf])
def test_adam_gradients_are_the_gradients_of_the_losses(alpha):
    """Away from kinks the gradients the Adam solvers follow are those of Eq 12 (cost_value_loss), the authors'
    dualV (code_cost_loss) and Eq 13 / dualrewardV (reward_value_loss), on real data."""
    lay = get_layout("setting1")
    ds = make_dataset(lay, 0.5, 2)
    table = transition_table(ds)
    rng = np.random.default_rng(0)
    free = ~table.mdp.terminal
    delta_r = rng.normal(scale=2.0, size=len(table.states))
    viol = paper_violation_set(table)
    ew, sw = part_weights(table, ds, 0.5)
    q = rng.normal(size=int(free.sum()))

    def full(x):
        v = np.zeros(table.n_states)
        v[free] = x
        return v

    grad, _ = cost_value_grad(table, delta_r, alpha, "paper", table.expert, viol, gamma=0.99)
    assert np.allclose(grad(q), _numeric_grad(
        lambda x: cost_value_loss(full(x), table, delta_r, alpha, viol, gamma=0.99), q), atol=1e-5)
    grad, _ = cost_value_grad(table, delta_r, alpha, "code", table.expert, viol, ew, sw * viol, 0.5, gamma=0.99)
    assert np.allclose(grad(q), _numeric_grad(
        lambda x: code_cost_loss(full(x), table, delta_r, alpha, ew, sw * viol, 0.5, gamma=0.99), q), atol=1e-5)
    vr = terminal_values(table.mdp)
    vr[free] = rng.normal(scale=3.0, size=int(free.sum()))
    mask = rng.random(len(table.states)) < 0.7
    shift = -rng.random(len(table.states))
    for initial, kw in (("start", {"mask": mask}), ("telescoped", {"shift": shift})):
        mu0 = initial_weights(table, initial)
        grad, _ = reward_value_grad(table, vr, 0.3, mu0, gamma=0.99, **kw)

        def loss(x, mu0=mu0, kw=kw):
            v = vr.copy()
            v[free] = x
            return reward_value_loss(v, table, 0.3, mu0, gamma=0.99, **kw)

        assert np.allclose(grad(vr[free]), _numeric_grad(loss, vr[free]), atol=1e-5)


def test_adam_matches_optax_first_steps_and_converges_on_a_quadratic():
    # optax.adam: the first step moves every coordinate by lr against the sign of its gradient
    x = adam(lambda p: np.array([3.0, -0.2, 0.0]), np.zeros(3), 1, 0.01)
    assert np.allclose(x, [-0.01, 0.01, 0.0])
    x = adam(lambda p: 2 * (p - np.array([1.0, -2.0])), np.zeros(2), 3000, 0.01)
    assert np.allclose(x, [1.0, -2.0], atol=1e-3)


def test_paper_cost_step_raises_the_cost_of_the_cell_a_violation_enters():
    """Eq 12 by Adam on the tiny table: the violation (0 -> 2, delta^r 3) is costed until its clipped term
    (delta^r - (delta^c)_+ - alpha)_+ reaches 0, i.e. gamma V^c(2) - V^c(0) >= delta^r - alpha (Adam's momentum
    overshoots a little); the expert transitions keep delta^c <= 0, so Eq 13's mask drops the violation only."""
    table = tiny_table()
    viol = paper_violation_set(table)
    delta_r = np.array([2.5, 2.5, 3.0])
    vc = solve_cost_value_adam(table, delta_r, 1.0, 3000, 0.01, "paper", table.expert, viol, gamma=0.9)
    dc = cost_advantage(table, vc, gamma=0.9)
    assert 2.0 - 1e-3 < dc[2] < 2.2 and vc[2] > 2.0
    assert np.all(dc[:2] <= 0.0)
    assert eq13_mask(table, vc, gamma=0.9).tolist() == [True, True, False]
    code = solve_cost_value_adam(table, delta_r, 1.0, 3000, 0.01, "code", table.expert, viol,
                                 np.array([0.25, 0.25, 0.0]), np.array([0.0, 0.0, 0.5]), 0.5, gamma=0.9)
    dc = cost_advantage(table, code, gamma=0.9)
    assert 2.0 - 1e-3 < dc[2] < 2.2 and np.all(np.abs(dc[:2]) < 0.01)    # its L1 term holds the expert's at ~0
    # Eq 12's clip acts on the expert terms too: with delta^r <= alpha there they have no gradient, and the
    # violation's pull on V^c(0) leaves the expert's own move costed (masked) as well
    vc = solve_cost_value_adam(table, np.array([0.5, 0.5, 3.0]), 1.0, 3000, 0.01, "paper", table.expert, viol,
                               gamma=0.9)
    assert eq13_mask(table, vc, gamma=0.9).tolist() == [False, True, False]
