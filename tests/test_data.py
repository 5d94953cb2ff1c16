import os
import subprocess
import sys
from pathlib import Path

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


def test_cached_seed_data_equals_a_fresh_build_and_is_read_only():
    """A sweep makes a seed's walks once (``_seed_data``): the datasets equal those of an empty cache, the walks
    are the same for every expert fraction of a seed, and no caller can change the shared arrays."""
    from offline_data import gridworld as og

    lay = get_layout("setting3")
    warm = [make_dataset(lay, f, 2) for f in (0.1, 1.0)]
    og._seed_data.cache_clear()
    cold = [make_dataset(lay, f, 2) for f in (0.1, 1.0)]
    for w, c in zip(warm, cold):
        for part in ("expert", "suboptimal"):
            for name in ("states", "actions", "next_states", "episode"):
                assert np.array_equal(getattr(getattr(w, part), name), getattr(getattr(c, part), name))
    assert warm[0].suboptimal.states is warm[1].suboptimal.states
    with pytest.raises(ValueError, match="read-only"):
        warm[0].suboptimal.states[0] = 0


def test_limit_threads_does_not_load_torch_but_a_later_import_gets_one_thread():
    code = ("import sys; from core.runtime import limit_threads; limit_threads(1); "
            "assert 'torch' not in sys.modules; import torch; print(torch.get_num_threads())")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                         cwd=str(Path(__file__).resolve().parent.parent))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"
