"""Losses and solvers against hand computations."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from algorithms.common import chi2_f, chi2_f_star, chi2_w_star
from algorithms.tabular.common import TransitionTable, solve_reward_value, transition_table
from algorithms.tabular.idve import cost_value_loss, expert_advantage, solve_cost_value, violation_set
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
