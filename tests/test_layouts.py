import json

import pytest

from envs.gridworld import GridMDP, LayoutError, layout_from_dict, load_layout

BASE = {"name": "room", "shape": [5, 8], "start": [0, 0], "goal": [4, 7], "unsafe": [[2, 3], [2, 4]],
        "transfer": {"starts": [[4, 0]], "goal": [0, 7]}, "walk_starts": [[1, 1]], "walk_counts": [5]}


def with_(**kw):
    d = json.loads(json.dumps(BASE))
    d.update(kw)
    return d


def test_valid_non_square_layout_round_trips():
    lay = layout_from_dict(BASE)
    assert lay.shape == (5, 8) and lay.transfer_goal == (0, 7) and lay.walk_starts == (((1, 1), 5),)
    assert layout_from_dict(lay.to_json()) == lay


@pytest.mark.parametrize("data, field", [
    (with_(start=[5, 0]), "start"),
    (with_(unsafe=[[0, 9]]), "unsafe[0]"),
    (with_(start=[2, 3]), "start"),
    (with_(goal=[2, 4]), "goal"),
    (with_(shape=[5]), "shape"),
    (with_(transfer={"starts": [[9, 9]], "goal": [0, 7]}), "transfer.starts[0]"),
    (with_(walk_counts=[1, 2]), "walk_counts"),
    ({k: v for k, v in BASE.items() if k != "goal"}, "'goal'"),
])
def test_malformed_layouts_name_the_field(data, field):
    with pytest.raises(LayoutError) as err:
        layout_from_dict(data)
    msg = str(err.value)
    assert field in msg and "\n" not in msg


def test_goal_unreachable_without_violating_is_refused():
    wall = [[r, 4] for r in range(5)]
    with pytest.raises(LayoutError, match="goal.*cannot be reached"):
        layout_from_dict(with_(unsafe=wall))


def test_load_layout_from_file(tmp_path):
    p = tmp_path / "room.json"
    p.write_text(json.dumps(BASE))
    lay = load_layout(p)
    assert GridMDP(lay).n_states == 40
    p.write_text("{not json")
    with pytest.raises(LayoutError, match="not valid JSON"):
        load_layout(p)


@pytest.mark.parametrize("data, needle", [
    (with_(transfer={"starts": [[4, 0]], "goal": [0, 7], "start": [1, 1]}), "transfer: unknown field 'start'"),
    (with_(walk_starts=[[4, 7]], walk_counts=[3]), "walk_starts[0]: [4, 7] is a terminal cell"),
    (with_(shape=[101, 100]), "at most 10000"),
    (with_(transfer={"starts": [[4, 0]], "goal": [0, 0]}), "equals the training start"),
    (with_(unsafe=[[r, 6] for r in range(4)], transfer={"starts": [[0, 0]], "goal": [4, 6]}),
     "passing an alternative terminal"),
])
def test_more_malformed_layouts(data, needle):
    with pytest.raises(LayoutError) as err:
        layout_from_dict(data)
    assert needle in str(err.value)


def test_gym_reset_refuses_a_start_outside_the_grid():
    from envs.gridworld import GridworldEnv

    env = GridworldEnv(BASE)
    with pytest.raises(LayoutError, match="outside the 5x8 grid"):
        env.reset(options={"start": [9, 9]})
    obs, _ = env.reset(options={"start": [1, 2]})
    assert obs == 1 * 8 + 2
