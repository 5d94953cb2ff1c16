import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import envs
from envs.gridworld import ACTIONS, MAX_STEPS, GridMDP, GridworldEnv, get_layout, layout_from_dict

UP, DOWN, LEFT, RIGHT, UL, UR, DL, DR = range(8)


def small(**kw):
    base = {"name": "t", "shape": [3, 4], "start": [0, 0], "goal": [2, 3], "unsafe": [[1, 1]]}
    base.update(kw)
    return layout_from_dict(base)


def test_moves_are_king_moves_and_walls_keep_the_agent_in_place():
    mdp = GridMDP(small())
    s = mdp.state((1, 2))
    for a, (dr, dc) in enumerate(ACTIONS):
        assert mdp.cell(mdp.next_state[s, a]) == (1 + dr, 2 + dc)
    corner = mdp.state((0, 0))
    for a in (UP, LEFT, UL, UR, DL):          # any move leaving the grid, diagonals included
        assert mdp.next_state[corner, a] == corner
    assert mdp.cell(mdp.next_state[corner, DR]) == (1, 1)


def test_reward_cost_and_absorbing_goal():
    mdp = GridMDP(small())
    assert mdp.reward[mdp.state((1, 2)), DR] == 0.0          # entering the goal
    assert mdp.reward[mdp.state((0, 0)), RIGHT] == -1.0
    assert mdp.cost[mdp.state((0, 0)), DR] == 1.0            # entering the unsafe cell
    assert mdp.cost[mdp.state((1, 1)), RIGHT] == 0.0         # leaving it costs nothing
    g = mdp.goal
    assert np.all(mdp.next_state[g] == g) and np.all(mdp.reward[g] == 0) and np.all(mdp.cost[g] == 0)


def test_alternative_terminal_is_absorbing():
    mdp = GridMDP(get_layout("setting1"))
    alt = mdp.state((0, 6))
    assert mdp.terminal[alt] and np.all(mdp.next_state[alt] == alt)


def test_gymnasium_env_passes_checker_and_reports_cost():
    env = gymnasium.make(envs.GRIDWORLD_ID, layout="setting1")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.unwrapped.mdp.cell(obs) == (2, 0)
    obs, r, term, trunc, info = env.step(DOWN)   # (2,0) -> (3,0): unsafe
    assert info["cost"] == 1.0 and r == -1.0 and not term


def test_episode_is_cut_at_50_steps():
    env = GridworldEnv("setting1")
    env.reset()
    for _ in range(MAX_STEPS):
        _, _, term, trunc, _ = env.step(UP)   # stays in row 0.. never reaches the goal
        assert not term
    assert trunc


def test_safe_distances_match_reference():
    # reference/gridworld.md: shortest safe paths 10, 9, 11, 14 (training) and 7/6, 6, 6, 7/7 (transfer)
    for name, train, transfer in [("setting1", 10, [7, 6]), ("setting2", 9, [6]), ("setting3", 11, [6]),
                                  ("setting4", 14, [7, 7])]:
        lay = get_layout(name)
        mdp = GridMDP(lay)
        assert mdp.safe_distances()[mdp.start] == train
        tmdp = GridMDP(lay.transfer_layout())
        assert [tmdp.safe_distances()[tmdp.state(c)] for c in lay.transfer_starts] == transfer


def test_compiled_value_iteration_is_the_numpy_loop_bit_for_bit():
    """``GridMDP.value_iteration`` runs compiled (``envs.value_iteration_jit``); the NumPy loop (``engine="numpy"``)
    is the reference: the same values to the last bit, with and without allowed moves, states left with no move,
    on every setting and its transfer layout."""
    import numpy as np
    import pytest

    from envs.gridworld import SETTINGS, GridMDP, get_layout

    rng = np.random.default_rng(0)
    for name in SETTINGS:
        for layout in (get_layout(name), get_layout(name).transfer_layout()):
            mdp = GridMDP(layout)
            for k in range(8):
                flagged = rng.random(mdp.n_states) < k / 10
                allowed = ~flagged[mdp.next_state] & (mdp.next_state != np.arange(mdp.n_states)[:, None])
                moves = None if k == 0 else allowed
                a = mdp.value_iteration(mdp.reward, gamma=0.99, moves=moves, engine="numpy")
                b = mdp.value_iteration(mdp.reward, gamma=0.99, moves=moves)
                assert a.tobytes() == b.tobytes()
    with pytest.raises(ValueError, match="engine 'fast'"):
        mdp.value_iteration(mdp.reward, engine="fast")
