"""Tabular IDVE's stacked solve (``idve.train_stacked``, ``adam_jit.adam_*_stacked``): many Adam-solved problems of
one layout as one problem, bit for bit the numbers of each solved alone through the one-problem compiled loops
(``adam_jit.adam_reward`` / ``adam_cost``); and the sweep's grouping of runs into stacks (``bench.runs.gridworld``)."""

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("numba")

from algorithms.tabular import idve  # noqa: E402
from algorithms.tabular.common import terminal_values, transition_table  # noqa: E402
from algorithms.tabular.registry import get_method  # noqa: E402
from bench.runs.gridworld import GridRun, GridStack, execute, execute_stack, make_dataset, stacks  # noqa: E402
from envs import get_layout  # noqa: E402

SHORT = {"rounds": 2, "reward_warmup_steps": 400, "cost_steps": 300, "reward_steps": 200}


def one_by_one(config, dataset):
    """The authors' schedule for one problem on the one-problem kernels (``solve_*_value_adam``, engine "jit"):
    the reference the stacked solve must equal."""
    table = transition_table(dataset, expert_weight=config.expert_weight)
    gamma, paper = config.gamma, config.objective == "paper"
    violations = idve.paper_violation_set(table) if config.use_violation_set else np.zeros_like(table.expert)
    expert_w, sub_w = idve.part_weights(table, dataset, config.expert_weight)
    mu0 = idve.initial_weights(table, config.initial, gamma)
    rv = idve.solve_reward_value_adam(table, terminal_values(table.mdp, gamma), config.lam, mu0,
                                      config.reward_warmup_steps, config.lr, gamma=gamma)
    history = []
    for round_index in range(config.rounds):
        delta_r = idve.reward_advantage(table, rv, gamma)
        vc = idve.solve_cost_value_adam(table, delta_r, config.alpha, config.cost_steps, config.lr, config.objective,
                                        table.expert, violations, expert_w, sub_w * violations,
                                        config.expert_weight, gamma)
        if paper:
            mask, shift = idve.eq13_mask(table, vc, gamma), None
            loss = idve.cost_value_loss(vc, table, delta_r, config.alpha, violations, gamma)
        else:
            mask, shift = None, -np.maximum(idve.cost_advantage(table, vc, gamma), 0.0)
            loss = idve.code_cost_loss(vc, table, delta_r, config.alpha, expert_w, sub_w * violations,
                                       config.expert_weight, gamma)
        rv = idve.solve_reward_value_adam(table, rv, config.lam, mu0, config.reward_steps, config.lr, mask=mask,
                                          shift=shift, gamma=gamma)
        history.append({"round": round_index, "cost_loss": loss,
                        "reward_loss": idve.reward_value_loss(rv, table, config.lam, mu0, mask, shift, gamma),
                        "flagged": int(np.sum(vc > config.cost_threshold)),
                        "masked_transitions": int(np.sum(~idve.eq13_mask(table, vc, gamma)))})
    return rv, vc, history


def _short(method, **extra):
    return dataclasses.replace(get_method(method).default_config(), **{**SHORT, **extra})


# the paper's objective with and without the clip, the authors' code, w/o A, another lambda; data sets with different
# transitions (10% expert data leaves some moves out), so rows are missing from some problems of the stack
CASES = [("idve", {}, 0.1, 1), ("idve_wo_s", {}, 0.1, 2), ("idve_code", {}, 0.5, 3), ("idve_wo_a", {}, 1.0, 1),
         ("idve", {"lam": 0.5, "alpha": -1.0}, 0.3, 4), ("idve_code", {"alpha": -math.inf}, 0.1, 5),
         ("idve", {}, 1.0, 2)]


@pytest.mark.parametrize("setting", ["setting1", "setting4"])
def test_stacked_solve_equals_each_problem_alone_bit_for_bit(setting):
    configs = [_short(m, **extra) for m, extra, _, _ in CASES]
    datasets = [make_dataset(get_layout(setting), f, seed) for _, _, f, seed in CASES]
    assert len({len(transition_table(d).states) for d in datasets}) > 1     # the stack has rows some lack
    results = idve.train_stacked(configs, datasets)
    for cfg, ds, res in zip(configs, datasets, results):
        rv, vc, history = one_by_one(cfg, ds)
        assert res.reward_value.tobytes() == rv.tobytes()
        assert res.cost_value.tobytes() == vc.tobytes()
        assert res.info["rounds"] == history
        assert np.array_equal(res.flagged, vc > cfg.cost_threshold)
    # and the one-problem train is the stack of one
    alone = idve.train(configs[2], datasets[2])
    assert alone.reward_value.tobytes() == results[2].reward_value.tobytes()
    assert np.array_equal(alone.policy, results[2].policy)


def test_stacks_need_one_schedule_and_one_layout():
    ds1 = make_dataset(get_layout("setting1"), 0.5, 1)
    with pytest.raises(ValueError, match="one schedule"):
        idve.train_stacked([_short("idve"), _short("idve", cost_steps=7)], [ds1, ds1])
    with pytest.raises(ValueError, match="one schedule"):
        idve.train_stacked([get_method("idve_gap").default_config()], [ds1])
    with pytest.raises(ValueError, match="one layout"):
        idve.train_stacked([_short("idve")] * 2, [ds1, make_dataset(get_layout("setting2"), 0.5, 1)])


def test_stacks_group_stackable_runs_by_layout_and_schedule(tmp_path):
    res = str(tmp_path)
    runs = ([GridRun(m, s, 0.5, seed, results=res) for m in ("idve", "idve_wo_s", "idve_code")
             for s in ("setting1", "setting2") for seed in (1, 2)]
            + [GridRun("idve", "setting1", 0.5, 3, (("cost_steps", 10),), results=res)]
            + [GridRun(m, "setting1", 0.5, 1, results=res) for m in ("fdvl", "idve_gap", "iqlearn")])
    tasks = stacks(runs, workers=2)
    stacked = [t for t in tasks if isinstance(t, GridStack)]
    assert sorted(len(t.runs) for t in stacked) == [1, 6, 6]
    for t in stacked:
        assert len({r.layout for r in t.runs}) == 1
        assert len({idve.schedule(r.config()) for r in t.runs}) == 1
    assert {r.method for r in tasks if isinstance(r, GridRun)} == {"fdvl", "idve_gap", "iqlearn"}
    assert sorted(r.key_hash() for t in tasks for r in (t.runs if isinstance(t, GridStack) else [t])) == \
        sorted(r.key_hash() for r in runs)
    # too few groups for the workers: the biggest is split
    assert len(stacks(runs[:6], workers=4)) == 4


def test_a_stacked_runs_record_is_its_record_alone(tmp_path):
    over = tuple(SHORT.items())
    runs = tuple(GridRun(m, "setting2", f, seed, over, results=str(tmp_path))
                 for m, f, seed in (("idve", 0.1, 1), ("idve_code", 0.5, 2), ("idve_wo_s", 1.0, 3)))
    together = execute_stack(runs)
    for run, rec in zip(runs, together):
        alone = execute(run)
        assert rec["status"] == alone["status"] == "ok"
        assert rec["wall_s"] > 0
        for rec_ in (rec, alone):
            rec_.pop("wall_s")
        assert repr(rec) == repr(alone)


def test_the_set_up_warm_up_compiles_every_cached_kernel_the_runs_use():
    """``make setup`` runs ``bench.warm_kernels``: afterwards numba's cache holds the Adam kernels and the
    value iteration (their index files beside the modules), so a fresh clone's first ``table1`` compiles nothing."""
    from pathlib import Path

    from bench import warm_kernels

    root = Path(__file__).resolve().parent.parent
    assert "$(PY) -m bench.warm_kernels" in (root / "Makefile").read_text()       # in the set-up recipe
    assert warm_kernels.main([]) == 0
    cached = {p.name.split("-")[0] for part in ("algorithms", "envs")
              for p in (root / part).glob("**/__pycache__/*.nbi")}
    assert {"adam_jit.adam_reward_stacked", "adam_jit.adam_cost_stacked", "adam_jit._adam_state",
            "adam_jit.adam_reward", "adam_jit.adam_cost",
            "value_iteration_jit.value_iteration"} <= cached, cached


def test_a_stack_is_padded_to_whole_vector_blocks_only_where_its_remainder_is_large():
    from algorithms.tabular.adam_jit import COST_BLOCK, REWARD_BLOCK, pad_lanes, padded_lanes

    assert [padded_lanes(n, 16) for n in (1, 5, 6, 15, 16, 17, 22, 45, 48)] == [1, 5, 16, 16, 16, 17, 32, 48, 48]
    assert [padded_lanes(n, 8) for n in (1, 2, 3, 7, 9, 11)] == [1, 2, 8, 8, 9, 16]
    # the bit-for-bit test above stacks len(CASES) problems: padded in both phases, so padding is what it checks
    assert padded_lanes(len(CASES), REWARD_BLOCK) > len(CASES) and padded_lanes(len(CASES), COST_BLOCK) > len(CASES)
    a = np.arange(6.0).reshape(2, 3)
    padded = pad_lanes(a, 5)
    assert padded.shape == (2, 5) and padded.flags.c_contiguous
    assert np.array_equal(padded[:, :3], a) and not padded[:, 3:].any()
    with pytest.raises(ValueError, match="width 2 is below the 3 problems"):
        pad_lanes(a, 2)
