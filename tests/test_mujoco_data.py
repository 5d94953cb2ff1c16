"""MuJoCo offline data on tiny budgets: make / info / checksum / refusal / on-demand / subsampling / filter."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bench.data import main as data_main
from bench.runs import datagen
from envs import MUJOCO_TASKS
from offline_data import mujoco as om

# one namespace for the reading side (offline_data.mujoco) and the making side (bench.runs.datagen)
md = SimpleNamespace(**{**vars(om), **vars(datagen), "MUJOCO_TASKS": MUJOCO_TASKS})

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parent.parent
TASK = "blocked-halfcheetah"
TINY = ["--suboptimal-steps", "120", "--random-steps", "120", "--expert-trajectories", "3", "--episode-steps", "40"]
TINY_CFG = md.DataConfig(suboptimal_steps=120, random_steps=120, expert_trajectories=3, episode_steps=40)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A tiny expert (an untrained actor checkpoint) and both datasets of one task."""
    base = tmp_path_factory.mktemp("mj")
    data, experts = base / "data", base / "experts"
    mp = pytest.MonkeyPatch()
    mp.setenv("IDVE_DATA", str(data))
    mp.setenv("IDVE_EXPERTS", str(experts))
    md.train_expert(TASK, steps=60, out=experts / TASK, episode_steps=40, checkpoint_every=60)
    assert data_main(["make", "--task", TASK, *TINY]) == 0
    yield data, experts
    mp.undo()


def test_make_writes_dsrl_keys_and_metadata(made):
    data, _ = made
    for kind in md.KINDS:
        ds = md.read_dataset(data / TASK / f"{kind}.npz", TASK, kind)
        assert set(ds.arrays) == set(md.ARRAY_KEYS)
        n = len(ds)
        assert ds["observations"].shape == (n, 18) and ds["actions"].shape == (n, 6)
        assert ds.metadata["env_id"] == "idve/BlockedHalfCheetah-v0"
        assert ds.metadata["task_parameters"]["wall_x"] == -3.0
        assert ds.metadata["versions"]["gymnasium"] and "checksum" in ds.metadata
        # consecutive transitions of one episode chain: next_obs[t] == obs[t+1]
        same = ds["episode_ids"][1:] == ds["episode_ids"][:-1]
        np.testing.assert_array_equal(ds["next_observations"][:-1][same], ds["observations"][1:][same])
    sub = md.read_dataset(data / TASK / "suboptimal.npz", TASK, "suboptimal")
    assert len(sub) == 120 and sub.n_episodes == 3 and sub["timeouts"].sum() == 3
    exp = md.read_dataset(data / TASK / "expert.npz", TASK, "expert")
    assert len(exp) == 3 * 40 and exp.n_episodes == 3
    assert exp.metadata["generator"]["actor_sha256"]


def test_info_json(made, capsys):
    data, _ = made
    assert data_main(["info", "--task", TASK, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["task"], r["kind"]) for r in rows] == [(TASK, "expert"), (TASK, "suboptimal")]
    for r in rows:
        assert r["checksum_ok"] is True
        for key in ("transitions", "episodes", "episodes_with_violation", "return_mean", "return_std",
                    "cost_mean", "cost_std"):
            assert key in r
    assert rows[0]["episodes_with_violation"] == 0  # expert data: only trajectories that respect the wall


def test_all_tasks_listed_missing_when_absent(made, capsys):
    assert data_main(["info", "--task", "all", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 8
    assert all(r["present"] is False for r in rows if r["task"] != TASK)


def _rewrite(path, **changes):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(path, **arrays)


def test_edited_file_is_refused_with_regeneration_command(made, tmp_path):
    data, _ = made
    p = tmp_path / TASK / "suboptimal.npz"
    p.parent.mkdir(parents=True)
    p.write_bytes((data / TASK / "suboptimal.npz").read_bytes())
    with np.load(p) as z:
        r = z["rewards"].copy()
    r[5] += 1.0
    _rewrite(p, rewards=r)
    with pytest.raises(md.DataError, match="checksum does not match.*python -m bench.data make --task "
                                           "blocked-halfcheetah --kind suboptimal --force") as exc:
        md.read_dataset(p, TASK, "suboptimal")
    assert "\n" not in str(exc.value)


def test_truncated_file_is_refused(made, tmp_path):
    data, _ = made
    p = tmp_path / "expert.npz"
    blob = (data / TASK / "expert.npz").read_bytes()
    p.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(md.DataError, match="damaged or truncated.*regenerate with"):
        md.read_dataset(p, TASK, "expert")


def test_shape_mismatch_is_refused(made, tmp_path):
    data, _ = made
    p = tmp_path / "expert.npz"
    p.write_bytes((data / TASK / "expert.npz").read_bytes())
    with np.load(p) as z:
        obs = z["observations"]
    _rewrite(p, observations=obs[:, :17])
    with pytest.raises(md.DataError, match="shapes"):
        md.read_dataset(p, TASK, "expert")


def test_info_flags_damage_and_make_repairs_it(made, tmp_path, capsys, monkeypatch):
    data, experts = made
    root = tmp_path / "d"
    (root / TASK).mkdir(parents=True)
    (root / TASK / "expert.npz").write_bytes(b"not a zip file")
    assert data_main(["info", "--task", TASK, "--kind", "expert", "--data-dir", str(root)]) == 1
    assert "DAMAGED" in capsys.readouterr().out
    assert data_main(["make", "--task", TASK, "--kind", "expert", "--data-dir", str(root), *TINY]) == 0
    md.read_dataset(root / TASK / "expert.npz", TASK, "expert")


def test_loading_never_generates_a_missing_file_names_the_command(made, tmp_path):
    with pytest.raises(md.DataError, match="does not exist; make it with: python -m bench.data make --task "
                                           f"{TASK} --kind suboptimal"):
        md.load_dataset(TASK, "suboptimal", root=tmp_path)
    assert not list(tmp_path.rglob("*"))


def test_expert_data_of_a_replaced_expert_are_made_again(made, tmp_path, monkeypatch):
    md.make_dataset(TASK, "expert", root=tmp_path, config=TINY_CFG)
    old = md.read_dataset(tmp_path / TASK / "expert.npz", TASK, "expert").metadata["generator"]["actor_sha256"]
    other = tmp_path / "other-experts"                   # the expert is retrained (another seed)
    md.train_expert(TASK, steps=60, seed=2, out=other / TASK, episode_steps=40, checkpoint_every=60)
    monkeypatch.setenv("IDVE_EXPERTS", str(other))
    with pytest.raises(md.DataError, match="rolled out of another expert than .*other-experts.*--force"):
        md.load_dataset(TASK, "expert", root=tmp_path)
    md.make_dataset(TASK, "expert", root=tmp_path, config=TINY_CFG)
    new = md.load_dataset(TASK, "expert", root=tmp_path).metadata["generator"]["actor_sha256"]
    assert new != old and new == md.file_sha256(other / TASK / "actor.pt")


def test_expert_filter_drops_violating_trajectories(made, tmp_path):
    # with the wall far ahead every state is behind it: no rollout is kept, and the error says so
    cfg = md.DataConfig(
        expert_trajectories=2, max_expert_attempts=3, episode_steps=20, task_kwargs=(("wall_x", 100.0),)
    )
    with pytest.raises(md.DataError, match="only 0 of 3 expert rollouts respect the constraint"):
        md.make_dataset(TASK, "expert", root=tmp_path, config=cfg)


def test_missing_expert_says_how_to_train_it(tmp_path):
    with pytest.raises(md.DataError, match="train-expert --task blocked-walker"):
        md.make_expert("blocked-walker", TINY_CFG, actor_path=tmp_path / "none.pt")


def _fake(episode_lengths, costs_per_episode, params=None):
    ids = np.repeat(np.arange(len(episode_lengths)), episode_lengths)
    n = len(ids)
    costs = np.concatenate([np.full(l, c / l) for l, c in zip(episode_lengths, costs_per_episode)]).astype(np.float32)
    arrays = {"observations": np.zeros((n, 2), np.float32), "actions": np.zeros((n, 1), np.float32),
              "rewards": np.ones(n, np.float32), "costs": costs, "next_observations": np.zeros((n, 2), np.float32),
              "terminals": np.zeros(n, bool), "timeouts": np.zeros(n, bool), "episode_ids": ids}
    return md.Dataset(arrays, {"task_parameters": params or {}})


def test_stats_count_violations_by_task_rule():
    ds = _fake([10, 20, 30], [0.0, 2.0, 0.0])
    s = md.dataset_stats(ds)
    assert s["episodes"] == 3 and s["episodes_with_violation"] == 1 and s["transitions"] == 60
    assert s["return_mean"] == pytest.approx(20.0) and s["return_std"] == pytest.approx(10.0)
    budget = md.dataset_stats(_fake([10, 10], [50.0, 150.0], {"angle_budget": 100.0}))
    assert budget["episodes_with_violation"] == 1


def test_subsampling_keeps_whole_episodes():
    ds = _fake([5, 6, 7, 8, 9, 10], [0] * 6)
    half = md.subsample_episodes(ds, 0.5, seed=1)
    ids, counts = np.unique(half["episode_ids"], return_counts=True)
    assert len(ids) == 3 and all(c == 5 + i for i, c in zip(ids, counts))
    again = md.subsample_episodes(ds, 0.5, seed=1)
    np.testing.assert_array_equal(half["episode_ids"], again["episode_ids"])
    assert len(md.subsample_episodes(ds, 0.01, seed=1).arrays["episode_ids"]) > 0
    with pytest.raises(ValueError, match="outside"):
        md.subsample_episodes(ds, 0.0, seed=1)


def test_cli_bad_task_one_line_exit_2():
    out = subprocess.run([sys.executable, "-m", "bench.data", "info", "--task", "blocked-hopper"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown task 'blocked-hopper'" in lines[0]


def test_table5_beside_the_paper(made, tmp_path):
    import pandas as pd

    from bench.run import main as run_main

    assert run_main(["table5", "--tasks", TASK, "--out", str(tmp_path)]) == 0
    df = pd.read_csv(tmp_path / "table5.csv")
    ours = df[df.source == "ours"]
    assert set(ours.setting) == {TASK} and set(ours.method) == {"expert", "suboptimal"}
    trans = ours[ours.metric == "transitions"].set_index("method").value
    assert trans["suboptimal"] == 120 and trans["expert"] == 120
    paper = df[df.source == "paper"]
    assert paper[(paper.setting == "blocked-walker") & (paper.method == "expert")].value.iloc[0] == 9985
    md = (tmp_path / "table5.md").read_text()
    assert "Transitions (ours)" in md and "Transitions (paper)" in md and "100000" in md
    assert run_main(["table5", "--tasks", "blocked-hopper", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    # a missing dataset: one line, non-zero, nothing written (a committed table is never blanked)
    assert run_main(["table5", "--tasks", "blocked-walker", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "y").exists()


def test_eval_expert_reports_return_and_cost(made, capsys):
    assert data_main(["eval-expert", "--task", TASK, "--episodes", "2", "--episode-steps", "20", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["task"] == TASK and row["episodes"] == 2 and row["actor_step"] == 60
    assert row["length_mean"] == 20 and row["cost_mean"] >= 0 and 0 <= row["violation_rate"] <= 1
    assert data_main(["eval-expert", "--task", TASK, "--episodes", "1", "--episode-steps", "10", "--record"]) == 0
    rec = [json.loads(l) for l in (made[1] / TASK / "evals.jsonl").read_text().splitlines()]
    assert len(rec) == 1 and rec[0]["length_mean"] == 10 and rec[0]["time"].endswith("Z")
    assert data_main(["eval-expert", "--task", "blocked-walker", "--episodes", "1"]) == 2  # no expert trained


def test_make_goes_on_past_a_task_without_expert(made, tmp_path, capsys):
    code = data_main(["make", "--task", "blocked-walker", "--data-dir", str(tmp_path), *TINY])
    assert code == 1
    err = capsys.readouterr().err
    assert "train-expert --task blocked-walker" in err and "not made: blocked-walker/expert" in err
    assert (tmp_path / "blocked-walker" / "suboptimal.npz").exists()  # the other kind was still made


@pytest.mark.slow
@pytest.mark.parametrize("task", list(md.MUJOCO_TASKS))
def test_full_size_data_hold_what_the_paper_needs(task, monkeypatch):
    """The real datasets (sub-optimal buffers from make data, expert data made on demand from the committed expert in
    about a minute): the sub-optimal buffer violates the constraint, the expert data do not, and Table 5's
    sizes hold."""
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(md.ROOT / "datasets" / "mujoco"))
    sub = md.dataset_stats(md.load_dataset(task, "suboptimal"))
    exp = md.dataset_stats(md.load_dataset(task, "expert"))
    assert sub["transitions"] == 100_000 and sub["episodes_with_violation"] > 0
    assert exp["episodes"] == 100 and exp["episodes_with_violation"] == 0


def test_generation_is_reproducible(made, tmp_path):
    a = md.make_dataset(TASK, "suboptimal", root=tmp_path / "a", config=TINY_CFG)
    b = md.make_dataset(TASK, "suboptimal", root=tmp_path / "b", config=TINY_CFG)
    assert a["checksum"] == b["checksum"]
    c = md.make_dataset(TASK, "suboptimal", root=tmp_path / "c",
                        config=md.DataConfig(**{**TINY_CFG.__dict__, "suboptimal_seed": 2}))
    assert c["checksum"] != a["checksum"]


def test_run_keys_follow_the_data_checksums(made, tmp_path):
    """A continuous run is keyed by its data's checksums: other data, another run folder; none while missing."""
    from bench.runs.continuous import ContinuousRun
    from offline_data import data_identity

    run = ContinuousRun("idve", TASK, "smoke", results=str(tmp_path))
    ident = data_identity(TASK)
    assert set(ident) == {"expert", "suboptimal"} and all(isinstance(v, str) and len(v) == 64 for v in ident.values())
    assert ident["expert"] == md.read_dataset(md.data_path(TASK, "expert"), TASK, "expert").metadata["checksum"]
    before = run.folder()
    sub = md.read_dataset(md.data_path(TASK, "suboptimal"), TASK, "suboptimal")
    other = tmp_path / "other"
    arrays = dict(sub.arrays, rewards=sub.arrays["rewards"] + 1.0)
    md.save_dataset(md.data_path(TASK, "suboptimal", other), arrays, sub.metadata)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("IDVE_DATA", str(other))
        assert data_identity(TASK)["suboptimal"] not in (None, ident["suboptimal"])
        assert data_identity(TASK)["expert"] is None
        assert run.folder() != before


def test_shipped_data_are_found_and_the_cache_takes_precedence(made, tmp_path, monkeypatch, capsys):
    data, _ = made
    shipped, cache = tmp_path / "shipped", tmp_path / "cache"
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(shipped))
    assert data_main(["ship", "--task", TASK, "--data-dir", str(data)]) == 0      # suboptimal by default
    assert md.data_path(TASK, "suboptimal", shipped).exists() and not md.data_path(TASK, "expert", shipped).exists()
    monkeypatch.setenv("IDVE_DATA", str(cache))
    assert md.dataset_path(TASK, "suboptimal") == md.data_path(TASK, "suboptimal", shipped)
    shipped_ds = md.load_dataset(TASK, "suboptimal")
    made_ds = md.read_dataset(md.data_path(TASK, "suboptimal", data), TASK, "suboptimal")
    assert shipped_ds.metadata["checksum"] == made_ds.metadata["checksum"]
    capsys.readouterr()
    assert data_main(["make", "--task", TASK, "--kind", "suboptimal", *TINY]) == 0   # found shipped: skipped
    assert "present and checked, skipped" in capsys.readouterr().err and not md.data_path(TASK, "suboptimal").exists()
    arrays = dict(made_ds.arrays, rewards=made_ds.arrays["rewards"] * 2)
    md.save_dataset(md.data_path(TASK, "suboptimal"), arrays, made_ds.metadata)   # a made file shadows the shipped one
    assert md.dataset_path(TASK, "suboptimal") == md.data_path(TASK, "suboptimal")
    assert md.load_dataset(TASK, "suboptimal").metadata["checksum"] != made_ds.metadata["checksum"]
    assert data_main(["ship", "--task", TASK, "--kind", "expert", "--data-dir", str(cache)]) == 2
    assert "does not exist; make it first" in capsys.readouterr().err


def test_an_interrupted_suboptimal_run_resumes_to_the_same_buffer(tmp_path, monkeypatch):
    from algorithms.sac import Trainer

    cfg = md.DataConfig(suboptimal_steps=400, random_steps=300, episode_steps=40)   # 100 gradient steps at the end
    straight, _ = md.make_suboptimal(TASK, cfg)
    original = Trainer.train

    def interrupted(self, total_steps, **kw):
        original(self, 350, **kw)                 # checkpoints at 350 (checkpoint_every below), then dies
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "train", interrupted)
    work = tmp_path / "suboptimal.run"
    with pytest.raises(KeyboardInterrupt):
        md.make_suboptimal(TASK, cfg, work_dir=work, checkpoint_every=350)
    monkeypatch.setattr(Trainer, "train", original)
    resumed, _ = md.make_suboptimal(TASK, cfg, work_dir=work, checkpoint_every=350)
    assert md.content_checksum(resumed) == md.content_checksum(straight)
    # a checkpoint of another generator config is discarded, not resumed
    other, _ = md.make_suboptimal(TASK, replace(cfg, suboptimal_steps=320), work_dir=work, checkpoint_every=350)
    assert len(other["rewards"]) == 320


def test_a_kept_run_continues_to_a_longer_target_as_a_straight_run_would(tmp_path, capsys):
    cfg = md.DataConfig(suboptimal_steps=420, random_steps=300, episode_steps=40, buffer_size=200)
    straight, _ = md.make_suboptimal(TASK, cfg)
    shorter = replace(cfg, suboptimal_steps=350)
    md.make_dataset(TASK, "suboptimal", root=tmp_path, config=shorter, keep_run=True)
    work = md.data_path(TASK, "suboptimal", tmp_path).parent / "suboptimal.run"
    assert work.is_dir()                                   # kept: a longer make continues it
    capsys.readouterr()
    meta = md.make_dataset(TASK, "suboptimal", root=tmp_path, config=cfg)
    assert "resumed at step 350" in capsys.readouterr().err and not work.exists()
    assert meta["checksum"] == md.content_checksum(straight)
    assert meta["resumed_at_step"] == 350    # its wall_s and steps_per_s are of the last 70 steps
    # a kept run past the target is not cut short: the shorter buffer is made afresh
    md.make_dataset(TASK, "suboptimal", root=tmp_path, config=cfg, keep_run=True)
    meta = md.make_dataset(TASK, "suboptimal", root=tmp_path, config=shorter)
    assert "past 350: starting afresh" in capsys.readouterr().err
    assert meta["checksum"] == md.content_checksum(md.make_suboptimal(TASK, shorter)[0])


def test_the_sac_implementation_and_precision_of_the_data_reach_the_sac_and_the_metadata():
    cfg = md.DataConfig(suboptimal_steps=260, random_steps=250, episode_steps=40, sac_implementation="stacked",
                        sac_precision="bf16")
    data, meta = md.make_suboptimal(TASK, cfg)
    sac = meta["generator"]["sac"]
    assert (sac["implementation"], sac["precision"]) == ("stacked", "bf16") and len(data["rewards"]) == 260
    assert meta["generator"]["data"]["sac_precision"] == "bf16"
    with pytest.raises(ValueError, match="precision='bf16' needs implementation='stacked'"):
        md.make_suboptimal(TASK, replace(cfg, sac_implementation="plain"))
