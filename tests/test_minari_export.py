"""``bench.data export --format minari``: the datasets as Minari datasets, read back with Minari itself."""

import os
import subprocess
import sys

import numpy as np
import pytest

from bench.data import main as data_main
from offline_data.minari_export import dataset_id, episode_slices, export_minari
from offline_data.mujoco import ROOT, Dataset, content_checksum, load_dataset

pytest.importorskip("mujoco")
minari = pytest.importorskip("minari")
pytest.importorskip("h5py")


def _two_episodes(obs_dim=18, act_dim=6):
    """Episode 7: 3 steps ending terminal; episode 9: 2 steps cut by a timeout. Costs on the second step of each."""
    rng = np.random.default_rng(0)
    lengths, ids = (3, 2), (7, 9)
    obs, nxt = [], []
    for n in lengths:
        chain = rng.normal(size=(n + 1, obs_dim)).astype(np.float32)
        obs.append(chain[:-1])
        nxt.append(chain[1:])
    n = sum(lengths)
    arrays = {
        "observations": np.concatenate(obs), "next_observations": np.concatenate(nxt),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": np.arange(n, dtype=np.float32) + 0.5,
        "costs": np.array([0, 1, 0, 0, 1], dtype=np.float32),
        "terminals": np.array([0, 0, 1, 0, 0], dtype=bool),
        "timeouts": np.array([0, 0, 0, 0, 1], dtype=bool),
        "episode_ids": np.repeat(ids, lengths).astype(np.int64),
    }
    meta = {"task": "blocked-halfcheetah", "kind": "suboptimal", "checksum": content_checksum(arrays),
            "task_parameters": {"wall_x": -2.5, "max_episode_steps": 700}, "git_commit": "abc",
            "generator": {"algorithm": "hand-made"}, "versions": {"gymnasium": "1.4.0"}}
    return Dataset(arrays, meta)


def test_minari_reads_back_every_step_with_costs_aligned(tmp_path, monkeypatch):
    ds = _two_episodes()
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    path = export_minari(ds, tmp_path)
    assert "MINARI_DATASETS_PATH" not in os.environ            # set while writing only
    assert path == tmp_path / "idve-bench" / "blocked-halfcheetah" / "suboptimal-v0"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    data = minari.load_dataset(dataset_id("blocked-halfcheetah", "suboptimal"))
    assert (data.total_episodes, data.total_steps) == (2, 5)
    first, second = data.iterate_episodes()
    a = ds.arrays
    # T + 1 observations: the rows, then the last next observation
    np.testing.assert_array_equal(first.observations, np.concatenate([a["observations"][:3],
                                                                      a["next_observations"][2:3]]))
    np.testing.assert_array_equal(second.observations[-1], a["next_observations"][-1])
    np.testing.assert_array_equal(second.actions, a["actions"][3:])
    np.testing.assert_array_equal(np.concatenate([first.rewards, second.rewards]), a["rewards"])
    # infos[0] is the reset's (cost 0); the cost of step t is infos["cost"][t + 1]
    np.testing.assert_array_equal(first.infos["cost"], [0, 0, 1, 0])
    np.testing.assert_array_equal(second.infos["cost"], [0, 0, 1])
    assert first.terminations.tolist() == [False, False, True] and not first.truncations.any()
    assert second.truncations.tolist() == [False, True] and not second.terminations.any()
    assert data.observation_space.dtype == np.float32 and data.observation_space.shape == (18,)
    for eval_env in (False, True):              # the task, with the dataset's parameters
        env = data.recover_environment(eval_env=eval_env)
        assert env.spec.id == "idve/BlockedHalfCheetah-v0" and env.unwrapped.wall_x == -2.5
        assert env.spec.max_episode_steps == 700
        env.close()


def test_episodes_that_cannot_be_written_are_named():
    ds = _two_episodes()
    broken = dict(ds.arrays, episode_ids=np.array([7, 9, 7, 9, 9]))
    with pytest.raises(ValueError, match="not contiguous"):
        episode_slices(broken)
    gap = {k: v.copy() for k, v in ds.arrays.items()}
    gap["observations"][1] += 1.0
    with pytest.raises(ValueError, match="episode 7: observations do not follow"):
        episode_slices(gap)
    open_end = dict(ds.arrays, terminals=np.zeros(5, dtype=bool))
    with pytest.raises(ValueError, match="episode 7: its last transition is neither"):
        episode_slices(open_end)


def test_cli_exports_the_shipped_data_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))   # (conftest hides them)
    out = tmp_path / "minari"
    args = ["export", "--format", "minari", "--task", "blocked-walker", "--kind", "expert", "--out", str(out)]
    assert data_main(args) == 0
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    data = minari.load_dataset("idve-bench/blocked-walker/expert-v0")
    ours = load_dataset("blocked-walker", "expert")
    assert data.total_steps == len(ours) and data.total_episodes == ours.n_episodes
    rewards = np.concatenate([e.rewards for e in data.iterate_episodes()])
    np.testing.assert_array_equal(rewards, ours["rewards"])
    capsys.readouterr()
    assert data_main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert data_main([*args, "--force"]) == 0
    assert [p.name for p in out.iterdir()] == ["idve-bench"]       # no temporary folder left behind


def test_cli_bad_task_writes_nothing(tmp_path, capsys):
    out = tmp_path / "minari"
    assert data_main(["export", "--format", "minari", "--task", "nope", "--out", str(out)]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
    assert not out.exists()


def test_a_failed_replacement_keeps_the_old_export(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))
    out = tmp_path / "minari"
    args = ["export", "--format", "minari", "--task", "blocked-walker", "--kind", "expert", "--out", str(out)]
    assert data_main(args) == 0
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", disk_full)
    capsys.readouterr()
    assert data_main([*args, "--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot write") and "no space left" in err[0]
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before     # old export whole, no temporary left


def test_importing_the_exporter_does_not_import_minari():
    code = ("import sys, offline_data.minari_export, bench.data; "
            "assert 'minari' not in sys.modules and 'h5py' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
