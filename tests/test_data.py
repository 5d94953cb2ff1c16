import numpy as np
import pytest

from core.seeding import make_rng
from envs.gridworld import GridMDP, get_layout, layout_from_dict
from offline_data.gridworld import count_shortest_safe_paths, make_dataset, random_walk


@pytest.mark.parametrize("name, n_paths", [("setting1", 72), ("setting2", 128), ("setting3", 2), ("setting4", 64)])
def test_expert_paths_are_all_shortest_safe_paths(name, n_paths):
    lay = get_layout(name)
    mdp = GridMDP(lay)
    ds = make_dataset(lay, 1.0, seed=1)
    assert ds.n_expert_paths == count_shortest_safe_paths(mdp)[1] == n_paths
    dist = mdp.safe_distances()[mdp.start]
    for ep in np.unique(ds.expert.episode):
        sel = ds.expert.episode == ep
        # return under -1 per step and 0 on entering the goal = -(length - 1); length = shortest
        assert sel.sum() == dist
        assert ds.expert.next_states[sel][-1] == mdp.goal
        assert not mdp.unsafe_mask[ds.expert.next_states[sel]].any()


def test_random_walks_never_revisit_and_stop_properly():
    lay = get_layout("setting2")
    mdp = GridMDP(lay)
    rng = make_rng(3, "random-walks")
    for _ in range(50):
        path = random_walk(mdp, mdp.start, rng)
        cells = [path[0][0]] + [int(mdp.next_state[s, a]) for s, a in path]
        assert len(cells) == len(set(cells))
        last = cells[-1]
        unvisited = [n for n in mdp.next_state[last] if n != last and n not in cells]
        assert mdp.terminal[last] or not unvisited


def test_dataset_is_deterministic_for_a_seed_and_fraction_subsamples():
    lay = get_layout("setting1")
    a, b, c = make_dataset(lay, 0.5, 4), make_dataset(lay, 0.5, 4), make_dataset(lay, 0.5, 5)
    assert np.array_equal(a.suboptimal.states, b.suboptimal.states)
    assert np.array_equal(a.expert.actions, b.expert.actions)
    assert not np.array_equal(a.suboptimal.states, c.suboptimal.states)
    full = make_dataset(lay, 1.0, 4)
    assert len(a.expert) == round(0.5 * len(full.expert))
    assert a.summary()["suboptimal_walks"] == 130


def test_expert_fraction_out_of_range():
    with pytest.raises(ValueError, match="outside"):
        make_dataset(get_layout("setting1"), 0.0, 1)


def test_open_grid_with_many_paths_is_sampled():
    lay = layout_from_dict({"name": "open", "shape": [12, 30], "start": [0, 0], "goal": [11, 29], "unsafe": []})
    ds = make_dataset(lay, 1.0, 1, max_expert_paths=50)
    assert ds.n_expert_paths == 50
