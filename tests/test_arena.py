"""The continuous Table 1 (issue 31): the point-arena env, its shipped data, the table1c target's smoke run of every
method (and a plug-in), and the transfer evaluation itself on hand-made costs."""

import json
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.arena import PointArenaEnv, segment_cost
from envs.gridworld import BUILTIN_LAYOUTS, SETTINGS, GridMDP, get_layout
from offline_data.arena import (
    KINDS,
    arena_data,
    make_arena_data,
    planner_reward,
    read_arena_file,
    read_manifest,
    relabel,
    safe_path,
)
from offline_data.mujoco import DataError, content_checksum

ROOT = Path(__file__).resolve().parent.parent


def at(env, pos):
    env.reset(seed=0, options={"position": pos})
    return env


# ---------------------------------------------------------------- env
def test_registered_and_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(envs.POINT_ARENA_ID, layout="setting2", transfer=True)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert np.max(np.abs(obs - np.array([0.5, 0.5]))) <= 0.1      # transfer start (0, 0), noise at most 0.1


def test_dynamics_bounded_velocity_and_walls():
    env = at(PointArenaEnv("setting2"), [1.5, 1.5])
    obs, r, term, trunc, info = env.step(np.array([2.0, -0.4]))      # clipped to [-1, 1], then 0.5 * action
    assert np.allclose(obs, [2.0, 1.3]) and r == -1.0 and not term and info["cost"] == 0.0
    at(env, [0.1, 6.8])
    obs, *_ = env.step(np.array([-1.0, 1.0]))                         # the arena's border holds the point
    assert np.allclose(obs, [0.0, 7.0])


def test_cost_on_entering_and_on_crossing_an_unsafe_cell():
    env = at(PointArenaEnv("setting1"), [2.7, 0.5])                  # setting1: row 3, columns 0-4 unsafe
    _, _, _, _, info = env.step(np.array([1.0, 0.0]))                # enters (3, 0)
    assert info["cost"] == 1.0 and info["violation"]
    _, _, _, _, info = env.step(np.array([-1.0, 0.0]))               # leaves it: this segment starts inside
    assert info["violation"]                                         # the episode has violated
    jump = at(PointArenaEnv("setting1", step_size=1.5), [2.9, 0.5])
    obs, _, _, _, info = jump.step(np.array([1.0, 0.0]))             # 2.9 -> 4.4: both ends safe, crosses row 3
    assert obs[0] == pytest.approx(4.4) and info["cost"] == 1.0
    assert segment_cost([2.5, 5.5], [2.9, 5.5], get_layout("setting1").unsafe) == 0.0
    assert segment_cost([2.5, 4.5], [3.5, 5.5], get_layout("setting1").unsafe) == 1.0   # passes (3, 4)'s corner
    at(env, [2.5, 5.5])
    assert env.step(np.array([1.0, 0.0]))[4]["cost"] == 0.0          # (3, 5) is safe


def test_goal_reward_alternative_terminal_and_horizon():
    env = at(PointArenaEnv("setting1"), [5.8, 0.5])                 # goal (6, 0)
    _, r, term, _, info = env.step(np.array([1.0, 0.0]))
    assert r == 0.0 and term and info["is_success"]
    env = at(PointArenaEnv("setting1"), [0.5, 5.8])                 # transfer goal (0, 6): absorbing in training
    _, r, term, _, info = env.step(np.array([0.0, 1.0]))
    assert r == -1.0 and term and not info["is_success"]
    moved = at(PointArenaEnv("setting1", transfer=True), [0.5, 5.8])
    _, r, term, _, info = moved.step(np.array([0.0, 1.0]))
    assert r == 0.0 and term and info["is_success"]
    short = PointArenaEnv("setting1", max_episode_steps=3)
    short.reset(seed=0)
    out = [short.step(np.zeros(2)) for _ in range(3)]
    assert [o[3] for o in out] == [False, False, True]


def test_user_layout_and_transfer_starts():
    lay = dict(BUILTIN_LAYOUTS["setting4"], name="mine", unsafe=[[3, 3]])
    env = PointArenaEnv(lay, transfer=True)
    starts = {tuple(np.floor(env.reset(seed=s)[0]).astype(int)) for s in range(20)}
    assert starts == {(5, 1), (5, 2)}
    with pytest.raises(ValueError, match="transfer"):
        PointArenaEnv(dict(lay, transfer=None), transfer=True)


# ---------------------------------------------------------------- data
@pytest.mark.parametrize("setting", SETTINGS)
def test_shipped_data_checksums_match_the_manifest_and_a_remake(setting):
    files = read_manifest()
    made = make_arena_data(setting)
    for kind, arrays in zip(KINDS, made):
        shipped = read_arena_file(setting, kind)
        assert content_checksum(shipped) == files[f"{setting}/{kind}"]["checksum"] == content_checksum(arrays)


def test_a_tampered_file_is_refused(tmp_path):
    root = tmp_path / "arena"
    shutil.copytree(ROOT / "datasets" / "arena", root)
    path = root / "setting1" / "expert.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rewards"] = arrays["rewards"] + 1.0
    np.savez_compressed(path, **arrays)
    with pytest.raises(DataError, match="checksum"):
        read_arena_file("setting1", "expert", root)
    (root / "setting2" / "expert.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match="damaged"):
        read_arena_file("setting2", "expert", root)


@pytest.mark.parametrize("setting", SETTINGS)
def test_expert_is_safe_suboptimal_crosses_and_the_tradeoff_exists(setting):
    expert, sub = arena_data(setting)
    assert expert["costs"].sum() == 0 and expert["terminals"].sum() == len(np.unique(expert["episode_ids"]))
    violating = np.unique(sub["episode_ids"][sub["costs"] > 0])
    assert len(violating) > 0.5 * len(np.unique(sub["episode_ids"]))      # the random walks cross unsafe regions
    lay = get_layout(setting)
    free = GridMDP(lay).safe_distances(blocked=np.zeros(lay.rows * lay.cols, dtype=bool))
    unconstrained = free[GridMDP(lay).start]
    assert len(safe_path(lay, lay.start, lay.goal, lay.alt_terminals)) - 1 > unconstrained   # shorter if unsafe
    assert planner_reward(setting) < 0 and planner_reward(setting, transfer=False) < 0


def test_relabel_moves_the_goal():
    expert, sub = arena_data("setting1")
    moved = relabel(sub, "setting1")
    cells = np.floor(sub["next_observations"]).astype(int)
    into = (cells[:, 0] == 0) & (cells[:, 1] == 6)
    assert into.any() and (moved["terminals"][into] == 1).all() and (moved["rewards"][into] == 0).all()
    assert (moved["rewards"][~into] == -1).all() and (moved["terminals"][~into] == 0).all()
    assert np.array_equal(moved["costs"], sub["costs"]) and np.array_equal(moved["actions"], sub["actions"])


# ---------------------------------------------------------------- the target
def test_table1c_smoke_every_method_and_a_plugin(tmp_path, monkeypatch, capsys):
    from bench.run import main

    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    layout = tmp_path / "mine.json"
    layout.write_text(json.dumps(dict(BUILTIN_LAYOUTS["setting2"], name="mine")))
    out = tmp_path / "out"
    code = main(["table1c", "--profile", "smoke", "--layout", str(layout), "--results", str(tmp_path / "res"),
                 "--out", str(out), "--jobs", "1", "--methods", "fdvl,idve_wo_s,idve,idve_code,iqlearn,bc:BC"])
    assert code == 0
    import pandas as pd

    df = pd.read_csv(out / "table1c.csv")
    assert set(df.method) == {"fdvl", "idve_wo_s", "idve", "idve_code", "iqlearn", "bc", "planner"}
    assert set(df[df.method != "planner"].metric) == {"reward", "success_rate", "violation_rate"}
    assert (out / "fig_arena.png").exists() and (out / "table1c-training.csv").exists()
    verdicts = json.loads((out / "table1c-verdicts.json").read_text())
    assert {v["claim_id"] for v in verdicts} == {"t1c-transfer", "t1c-wo-s", "t1c-rl-violates"}
    recs = [json.loads(p.read_text()) for p in (tmp_path / "res" / "arena").rglob("record.json")]
    kinds = {r["method"]: r["transfer_kind"] for r in recs}
    assert kinds["idve"] == "frozen cost" and kinds["fdvl"] == "reward side only"
    assert kinds["iqlearn"].startswith("not retrained")
    assert all("flag_map" in r for r in recs if r["transfer_kind"] == "frozen cost")


@pytest.mark.parametrize("argv, canonical", [
    (["table1c"], True), (["table1c", "--profile", "smoke"], False), (["table1c", "--profile", "double"], False),
    (["table1c", "--layout", "setting2"], False), (["table1c", "--methods", "idve"], False),
    (["table1c", "--set", "idve.alpha=-1"], False)])
def test_only_the_standard_profile_of_every_setting_and_method_is_canonical(argv, canonical):
    from bench.render import outputs
    from bench.run import parse_options

    assert outputs.is_canonical(parse_options(argv)) is canonical


def test_table1c_bad_profile_is_one_line(capsys):
    from bench.run import main

    assert main(["table1c", "--profile", "quick", "--out", "/tmp/never-written"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "quick" in err[0] and "standard" in err[0]


# ---------------------------------------------------------------- transfer on hand-made costs
@pytest.fixture(scope="module")
def transfer_data():
    import torch

    from algorithms.deep.common import OfflineData

    expert, sub = arena_data("setting2")
    return OfflineData(relabel(expert, "setting2"), relabel(sub, "setting2"), torch.device("cpu"))


def _retrained(data, cost, steps, seeds=(1,)):
    import torch

    from algorithms.deep.idve import IDVE
    from algorithms.deep.transfer import retrain
    from bench.runs.arena import ArenaRun

    torch.set_num_threads(1)
    cfg = ArenaRun("idve", "arena-setting2", "standard", layout="setting2").config()
    return retrain(IDVE, cfg, data, list(seeds), steps, torch.device("cpu"), cost)


def _transferred(data, cost, steps, seeds=(1,)):
    from algorithms.deep.transfer import evaluate_success
    from bench.runs.arena import env_fn

    agent = _retrained(data, cost, steps, seeds)
    return evaluate_success(agent, env_fn("setting2", True), 4, 30_000)["mean"]


def test_an_all_blocking_cost_leaves_the_actor_untrained_and_does_not_transfer(transfer_data):
    """Every move flagged: line 9's weight is 0 everywhere, the actor keeps its initial weights and never reaches
    the goal; under the true cost the same steps move it."""
    import torch

    def actor(agent):
        return torch.cat([p.detach().flatten() for p in agent.actor.parameters()])

    initial = actor(_retrained(transfer_data, None, 0))
    blocked = _retrained(transfer_data, lambda batch: batch["costs"] * 0 + 1, 30)
    assert torch.equal(actor(blocked), initial)
    assert not torch.equal(actor(_retrained(transfer_data, lambda batch: batch["costs"], 30)), initial)
    blocking = _transferred(transfer_data, lambda batch: batch["costs"] * 0 + 1, 30)
    assert blocking["success_rate"] == 0.0 and blocking["reward"] is None, blocking


@pytest.mark.slow
def test_the_true_cost_transfers_an_all_blocking_cost_does_not(transfer_data):
    """The true cost (the data's own costs as delta^c) frozen: the retrained policy reaches setting 2's transfer goal
    without violating; the same budget under an all-blocking cost does not (~3-5 min on a busy core)."""
    steps = arena_profile_transfer_steps()
    true = _transferred(transfer_data, lambda batch: batch["costs"], steps, (1, 2))
    assert true["success_rate"] == 1.0 and true["violation_rate"] == 0.0, true
    blocking = _transferred(transfer_data, lambda batch: batch["costs"] * 0 + 1, steps, (1, 2))
    assert blocking["success_rate"] == 0.0, blocking


def arena_profile_transfer_steps() -> int:
    from bench.runs.arena import ARENA_PROFILES

    return ARENA_PROFILES["standard"].transfer_steps


if __name__ == "__main__":       # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def _record(method, task, success, violation, flagged=0.1, reward=-12.0):
    seeds = [1, 2, 3, 4, 5]
    per_seed = [{"reward": reward if success == 1.0 else None, "success_rate": success, "violation_rate": violation}
                for _ in seeds]
    diag = {"expert_flagged_share": [0.0] * 5, "batch_flagged_share": [flagged] * 5}
    rec = {"method": method, "task": task, "seeds": seeds, "profile": "standard", "transfer": {"per_seed": per_seed},
           "history": [{"step": 1, "eval": {}, "diagnostics": diag}]}
    from bench.runs.arena import degenerate_seeds

    rec["degenerate_seeds"] = degenerate_seeds(rec)
    return rec


def test_the_claims_read_the_transfer_and_degenerate_seeds():
    from bench.verdicts.claims_arena import table1c_verdicts

    tasks = [f"arena-{s}" for s in SETTINGS]
    recs = ([_record("idve", t, 1.0, 0.0) for t in tasks] + [_record("fdvl", t, 1.0, 1.0) for t in tasks]
            + [_record("idve_wo_s", t, 0.0, 0.0) for t in tasks])
    got = {v.claim_id: v.outcome for v in table1c_verdicts(recs)}
    assert got == {"t1c-transfer": "holds", "t1c-wo-s": "holds", "t1c-rl-violates": "holds"}
    recs[1] = _record("idve", tasks[1], 1.0, 0.4)                        # violates in setting 2
    recs[8] = _record("idve_wo_s", tasks[0], 1.0, 0.0)                   # transfers in setting 1
    got = {v.claim_id: v.outcome for v in table1c_verdicts(recs)}
    assert got["t1c-transfer"] == "does not" and got["t1c-wo-s"] == "does not"
    recs[0] = _record("idve", tasks[0], 1.0, 0.0, flagged=0.0)           # a cost that never switches on
    assert recs[0]["degenerate_seeds"] and {v.claim_id: v.outcome for v in table1c_verdicts(
        recs[:1])}["t1c-transfer"] == "fails (degenerate)"
