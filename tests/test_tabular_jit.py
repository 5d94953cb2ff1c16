"""The compiled Adam loops of tabular IDVE (algorithms/tabular/adam_jit.py) against the NumPy reference
(``engine="numpy"``: ``idve.adam`` on the dense gradients), on real transition tables.

They sum in another order, so they agree to rounding while no kink of the objective (max(x, 0), the clip at
alpha) flips between them: over the first hundreds of steps. Over thousands, a rounding-sized difference can
flip one and the paths part by ~1e-4; what both reach is then compared by the objective's value."""

import math

import numpy as np
import pytest

pytest.importorskip("numba")

from algorithms.tabular import idve  # noqa: E402
from algorithms.tabular.adam_jit import free_index  # noqa: E402
from algorithms.tabular.common import TransitionTable, terminal_values, transition_table  # noqa: E402
from bench.runs.gridworld import make_dataset  # noqa: E402
from envs import get_layout  # noqa: E402


def _problem(setting, fraction, seed):
    cfg = idve.IDVEConfig()
    ds = make_dataset(get_layout(setting), fraction, seed)
    table = transition_table(ds, expert_weight=cfg.expert_weight)
    mu0 = idve.initial_weights(table, cfg.initial, cfg.gamma)
    rv = idve.solve_reward_value_adam(table, terminal_values(table.mdp, cfg.gamma), cfg.lam, mu0,
                                      cfg.reward_warmup_steps, cfg.lr, gamma=cfg.gamma)   # (the input: any V^r)
    expert_w, sub_w = idve.part_weights(table, ds, cfg.expert_weight)
    return cfg, table, mu0, rv, expert_w, sub_w


@pytest.mark.parametrize("setting,fraction,seed", [("setting1", 0.5, 1), ("setting3", 1.0, 2), ("setting4", 0.2, 3)])
def test_reward_phase_matches_numpy(setting, fraction, seed):
    cfg, table, mu0, rv, _, _ = _problem(setting, fraction, seed)
    mask = np.arange(len(table.states)) % 3 != 0          # Eq 13's mask, and the code's shift, both honoured
    shift = -0.1 * (np.arange(len(table.states)) % 2)
    start = terminal_values(table.mdp, cfg.gamma)
    for kw in ({}, {"mask": mask}, {"shift": shift}):
        def solve(init, steps, engine, kw=kw):
            return idve.solve_reward_value_adam(table, init, cfg.lam, mu0, steps, cfg.lr, gamma=cfg.gamma,
                                                engine=engine, **kw)
        a, b = solve(start, 300, "numpy"), solve(start, 300, "jit")
        assert np.abs(a - start).max() > 1.0               # it moved
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(b[table.mdp.terminal], start[table.mdp.terminal])   # terminals held
        a, b = solve(rv, 3000, "numpy"), solve(rv, 3000, "jit")
        loss_a, loss_b = (idve.reward_value_loss(x, table, cfg.lam, mu0, kw.get("mask"), kw.get("shift"), cfg.gamma)
                          for x in (a, b))
        assert abs(loss_b - loss_a) <= 1e-6 * abs(loss_a)


@pytest.mark.parametrize("objective", ["paper", "code"])
@pytest.mark.parametrize("alpha", [1.0, 0.0, -math.inf])
def test_cost_phase_matches_numpy(objective, alpha):
    cfg, table, _, rv, expert_w, sub_w = _problem("setting1", 0.5, 1)
    delta_r = idve.reward_advantage(table, rv, cfg.gamma)
    violations = idve.paper_violation_set(table)
    args = (table, delta_r, alpha, 5000, cfg.lr, objective, table.expert, violations, expert_w, sub_w * violations,
            cfg.expert_weight, cfg.gamma)
    a = idve.solve_cost_value_adam(*args, engine="numpy")
    b = idve.solve_cost_value_adam(*args, engine="jit")
    assert np.abs(a).max() > 1.0
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    assert np.all(b[table.mdp.terminal] == 0.0)


def test_free_index_marks_terminals():
    free = np.array([True, False, True, True, False])
    np.testing.assert_array_equal(free_index(np.array([0, 1, 2, 3, 4, 2]), free), [0, -1, 1, 2, -1, 1])


@pytest.mark.parametrize("objective", ["paper", "code"])
def test_cost_kernel_from_anywhere_matches_numpy(objective):
    """From a random V^c and random delta^r, so that delta^c takes both signs and the clip at alpha binds on
    some transitions and not on others (the solver itself always starts at V^c = 0; where delta^c < 0 the clip
    has no effect, its gradient being multiplied by the kink's 0)."""
    from algorithms.tabular import adam_jit

    cfg, table, _, _, expert_w, sub_w = _problem("setting1", 0.5, 1)
    rng = np.random.default_rng(0)
    alpha = 1.0
    delta_r = alpha + rng.normal(size=len(table.states))
    violations = idve.paper_violation_set(table)
    grad, free = idve.cost_value_grad(table, delta_r, alpha, objective, table.expert, violations, expert_w,
                                      sub_w * violations, cfg.expert_weight, cfg.gamma)
    x0 = rng.normal(size=int(free.sum()))
    used = table.expert | violations
    q = np.zeros(table.n_states)
    q[free] = x0
    dc = idve.cost_advantage(table, q, cfg.gamma)[used]
    assert (dc < 0).any() and (dc > 0).any()
    code = objective == "code"
    ew = expert_w[used] if code else np.zeros(int(used.sum()))
    b = adam_jit.adam_cost(x0, 50, cfg.lr, free_index(table.next_states[used], free),
                           free_index(table.states[used], free), cfg.gamma, delta_r[used], alpha, False, code,
                           np.where(table.expert[used], 1.0, -1.0), ew, (10.0 / cfg.expert_weight) * ew,
                           (sub_w * violations)[used] if code else np.zeros(int(used.sum())))
    a = idve.adam(grad, x0, 50, cfg.lr)
    assert np.abs(a - x0).max() > 0.1
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_self_loops_and_terminals_match_numpy():
    """A hand-made table over setting 1's MDP: self-loops (s' = s), moves into and out of terminal states, and
    a clip that binds on some rows (the real datasets hold no self-loop)."""
    cfg, table, mu0, _, _, _ = _problem("setting1", 0.5, 1)
    mdp = table.mdp
    rng = np.random.default_rng(1)
    terminal = np.flatnonzero(mdp.terminal)
    free = np.flatnonzero(~mdp.terminal)
    n = 120
    states = rng.choice(free, n)
    nxt = rng.choice(free, n)
    nxt[:30] = states[:30]                                   # self-loops
    nxt[30:45] = rng.choice(terminal, 15)                    # into a terminal
    states[45:55] = rng.choice(terminal, 10)                 # out of one
    synthetic = TransitionTable(mdp=mdp, states=states, actions=rng.integers(0, mdp.n_actions, n), next_states=nxt,
                                rewards=rng.normal(size=n), weight=rng.random(n) / n, expert=rng.random(n) < 0.4,
                                expert_states=np.zeros(mdp.n_states, dtype=bool))
    start = terminal_values(mdp, cfg.gamma) + np.where(mdp.terminal, 0.0, rng.normal(size=mdp.n_states))
    a, b = (idve.solve_reward_value_adam(synthetic, start, cfg.lam, mu0, 300, cfg.lr, gamma=cfg.gamma, engine=e)
            for e in ("numpy", "jit"))
    assert np.abs(a - start).max() > 1.0
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    delta_r = 1.0 + rng.normal(size=n)
    violations = ~synthetic.expert
    for objective in ("paper", "code"):
        args = (synthetic, delta_r, 1.0, 300, cfg.lr, objective, synthetic.expert, violations,
                synthetic.weight, synthetic.weight * violations, cfg.expert_weight, cfg.gamma)
        a, b = (idve.solve_cost_value_adam(*args, engine=e) for e in ("numpy", "jit"))
        assert np.abs(a).max() > 1e-3                   # (the code's l1 term holds delta^c near 0)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_an_unknown_engine_is_refused():
    cfg, table, mu0, rv, _, _ = _problem("setting1", 0.5, 1)
    with pytest.raises(ValueError, match="engine 'numba'"):
        idve.solve_reward_value_adam(table, rv, cfg.lam, mu0, 10, cfg.lr, engine="numba")
