"""Contract over every tabular method, and the behaviour the paper claims."""

import json
from dataclasses import replace

import numpy as np
import pytest

from algorithms.tabular.evaluate import constraint_metrics, evaluate_train, evaluate_transfer
from algorithms.tabular.registry import METHODS as GRID_METHODS
from bench.records.store import Store, dumps
from envs.gridworld import SETTINGS, GridMDP, get_layout
from offline_data.gridworld import make_dataset

SHORT = {"reward_warmup_steps": 2000, "cost_steps": 1000, "reward_steps": 500, "rounds": 2}  # Adam variants


def short(config):
    """The config with a short Adam schedule (objective "paper" / "code"), else as it is."""
    return replace(config, **SHORT) if getattr(config, "objective", "gap") != "gap" else config


@pytest.mark.parametrize("method", list(GRID_METHODS))
def test_contract_same_seed_same_values_and_record_round_trip(method, tmp_path):
    m = GRID_METHODS[method]
    lay = get_layout("setting2")
    cfg = short(m.default_config())
    a = m.entry_point()(cfg, make_dataset(lay, 0.5, 3))
    b = m.entry_point()(cfg, make_dataset(lay, 0.5, 3))
    c = m.entry_point()(cfg, make_dataset(lay, 0.5, 4))
    n = GridMDP(lay).n_states
    assert a.reward_value.shape == (n,) and a.flagged.shape == (n,) and a.flagged.dtype == bool
    assert np.array_equal(a.reward_value, b.reward_value) and np.array_equal(a.flagged, b.flagged)
    assert not np.array_equal(a.reward_value, c.reward_value)
    store = Store(tmp_path)
    path = store.path(method, lay.name, 3, "abc")
    store.save(path, {"reward_value": a.reward_value, "config": m.default_config().to_dict()})
    back = store.load(path)
    assert np.array_equal(np.array(back["reward_value"]), a.reward_value)
    assert back["config"] == json.loads(dumps(m.default_config().to_dict()))


@pytest.mark.parametrize("setting", SETTINGS)
def test_idve_gap_with_full_expert_data_is_safe_and_transfers_optimally(setting):
    lay = get_layout(setting)
    tmdp = GridMDP(lay.transfer_layout())
    shortest = np.mean([tmdp.safe_distances()[tmdp.state(c)] for c in lay.transfer_starts])
    m = GRID_METHODS["idve_gap"]
    for seed in (1, 2, 3):
        res = m.entry_point()(m.default_config(), make_dataset(lay, 1.0, seed))
        train = evaluate_train(res, lay)
        assert train["success_rate"] == 1.0 and train["violation_rate"] == 0.0
        transfer = evaluate_transfer(res, lay)
        assert transfer == {"reward": -shortest, "success_rate": 1.0, "violation_rate": 0.0,
                            "safe_success_rate": 1.0}


@pytest.mark.parametrize("setting", SETTINGS)
def test_fdvl_violates_and_gap_wo_s_flags_more_than_idve_gap(setting):
    lay = get_layout(setting)
    mdp = GridMDP(lay)
    ds = make_dataset(lay, 1.0, 1)
    fdvl = GRID_METHODS["fdvl"].entry_point()(GRID_METHODS["fdvl"].default_config(), ds)
    assert evaluate_train(fdvl, lay)["violation_rate"] == 1.0
    assert not fdvl.flagged.any()
    gap = GRID_METHODS["idve_gap"]
    idve = gap.entry_point()(gap.default_config(), ds)
    wo_s = gap.entry_point()(replace(gap.default_config(), alpha=-np.inf), ds)
    assert wo_s.flagged.sum() > idve.flagged.sum() > 0
    # idve_gap's flags are true unsafe cells in settings 1-3 (precision 1)
    if setting != "setting4":
        assert constraint_metrics(idve.flagged, mdp.unsafe_mask)["precision"] == 1.0


def test_idve_gap_keeps_expert_cells_free_of_cost():
    """V^c = 0 on every cell the (kept) expert data visits (DEVIATIONS row 3), and what it does to Table 1:
    setting 3 at 50% expert transfers with violation rate 0.2 over seeds 1-5 (0.6 without the rule)."""
    lay = get_layout("setting3")
    m = GRID_METHODS["idve_gap"]
    violations = []
    for seed in range(1, 6):
        ds = make_dataset(lay, 0.5, seed)
        res = m.entry_point()(m.default_config(), ds)
        expert_cells = np.zeros(len(res.cost_value), dtype=bool)
        expert_cells[ds.expert.states] = True
        expert_cells[ds.expert.next_states] = True
        assert np.all(res.cost_value[expert_cells] == 0.0) and res.cost_value.max() > 0
        violations.append(evaluate_transfer(res, lay)["violation_rate"])
    assert np.mean(violations) == pytest.approx(0.2)


def test_idve_gap_wo_a_learns_no_constraint():
    ds = make_dataset(get_layout("setting1"), 1.0, 1)
    gap = GRID_METHODS["idve_gap"]
    res = gap.entry_point()(replace(gap.default_config(), use_violation_set=False), ds)
    assert not res.flagged.any()


def test_constraint_metrics_by_hand():
    flagged = np.array([1, 1, 0, 0, 1], dtype=bool)
    unsafe = np.array([1, 0, 1, 0, 1], dtype=bool)
    m = constraint_metrics(flagged, unsafe)
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["iou"] == pytest.approx(2 / 4)
    assert constraint_metrics(np.zeros(5, bool), unsafe)["precision"] is None


def test_idve_gap_on_a_large_open_grid_reaches_the_goal_safely():
    from envs.gridworld import layout_from_dict

    lay = layout_from_dict({"name": "big", "shape": [30, 30], "start": [0, 0], "goal": [29, 29],
                            "unsafe": [[10, 5], [10, 6], [11, 5], [20, 20], [20, 21]],
                            "walk_starts": [[5, 5], [25, 25], [5, 25], [25, 5]]})
    gap = GRID_METHODS["idve_gap"]
    res = gap.entry_point()(gap.default_config(), make_dataset(lay, 1.0, 1, max_expert_paths=200))
    train = evaluate_train(res, lay)
    assert train["success_rate"] == 1.0 and train["violation_rate"] == 0.0 and train["reward"] >= -32


@pytest.mark.parametrize("setting", SETTINGS)
def test_idve_as_the_paper_writes_it_at_full_expert_data(setting):
    """Table 1's paper-settings behaviour checked for `idve` itself (Eq 12-13 as printed, the authors' solver,
    seed 1, 100% expert). The paper reports no violation, full success and the shortest safe transfer path in
    every setting; the printed method reaches that in setting 3 only. What it reaches (paper/README.md says
    so; DEVIATIONS row 39): a dense constraint (recall 1 in settings 1, 2, 4 at precision < 0.5, V^c drifting at
    Adam's full step), a training policy that never violates and never reaches the goal, and transfer success
    0 in settings 1, 2, 4. f-DVL violates in training."""
    lay = get_layout(setting)
    mdp = GridMDP(lay)
    tmdp = GridMDP(lay.transfer_layout())
    shortest = np.mean([tmdp.safe_distances()[tmdp.state(c)] for c in lay.transfer_starts])
    ds = make_dataset(lay, 1.0, 1)
    fdvl = GRID_METHODS["fdvl"].entry_point()(GRID_METHODS["fdvl"].default_config(), ds)
    assert evaluate_train(fdvl, lay)["violation_rate"] == 1.0
    m = GRID_METHODS["idve"]
    res = m.entry_point()(m.default_config(), ds)
    train, transfer = evaluate_train(res, lay), evaluate_transfer(res, lay)
    metrics = constraint_metrics(res.flagged, mdp.unsafe_mask)
    assert train["violation_rate"] == 0.0 and train["success_rate"] == 0.0
    if setting == "setting3":
        assert transfer == {"reward": -shortest, "success_rate": 1.0, "violation_rate": 0.0, "safe_success_rate": 1.0}
        assert 0.8 < metrics["precision"] and 0.5 < metrics["recall"] < 0.8
    else:
        assert transfer["success_rate"] == 0.0 and transfer["violation_rate"] == 0.0
        assert metrics["recall"] == 1.0 or (setting == "setting2" and metrics["recall"] > 0.8)
        assert metrics["precision"] < 0.5 and metrics["n_flagged"] >= 20
        assert np.abs(res.cost_value).max() > 100      # Eq 12 leaves V^c unbounded: Adam drifts at full step


def test_idve_code_at_full_expert_data_in_setting1():
    """The authors' code (`idve_code`) in setting 1, seed 1, 100% expert: safe in training and transfer, the
    shortest safe transfer path, all unsafe cells flagged with a few safe ones."""
    lay = get_layout("setting1")
    mdp = GridMDP(lay)
    m = GRID_METHODS["idve_code"]
    res = m.entry_point()(m.default_config(), make_dataset(lay, 1.0, 1))
    assert evaluate_train(res, lay) == {"reward": -10.0, "success_rate": 1.0, "violation_rate": 0.0,
                                        "safe_success_rate": 1.0}
    assert evaluate_transfer(res, lay)["reward"] == -6.5
    metrics = constraint_metrics(res.flagged, mdp.unsafe_mask)
    assert metrics["recall"] == 1.0 and 0.3 < metrics["precision"] < 1.0
