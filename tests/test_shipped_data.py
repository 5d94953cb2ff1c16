"""The shipped MuJoCo datasets (datasets/mujoco + manifest.json): present, checked, found without generating."""

import json
import shutil
from pathlib import Path

import pytest

from bench.data import main as data_main
from envs import MUJOCO_TASKS, SETTINGS
from offline_data import mujoco as om

pytest.importorskip("mujoco")
SHIPPED = Path(__file__).resolve().parent.parent / "datasets" / "mujoco"


@pytest.fixture(autouse=True)
def real_shipped_data(monkeypatch):
    """conftest hides the shipped data from other tests; these look at them."""
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(SHIPPED))


def test_all_eight_files_are_shipped_and_match_the_manifest(capsys):
    assert data_main(["verify", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 * len(MUJOCO_TASKS) + 2 * len(SETTINGS) and all(r["ok"] for r in rows)   # arena too
    assert data_main(["info", "--task", "all", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert all(r["present"] and r["checksum_ok"] for r in info)
    manifest = json.loads(om.manifest_path().read_text())
    assert manifest["total_bytes"] == sum(e["bytes"] for e in manifest["files"].values())
    for entry in manifest["files"].values():
        assert entry["command"].startswith("python -m bench.data make") and entry["stats"]["transitions"] > 0


def test_verify_catches_a_replaced_file(tmp_path, monkeypatch, capsys):
    task = "blocked-walker"
    shipped = tmp_path / "shipped"
    shutil.copytree(SHIPPED, shipped, ignore=shutil.ignore_patterns("*.run"))
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(shipped))
    ds = om.read_dataset(shipped / task / "expert.npz", task, "expert")
    arrays = dict(ds.arrays, rewards=ds.arrays["rewards"] + 1.0)   # a self-consistent file with other content
    om.save_dataset(shipped / task / "expert.npz", arrays, ds.metadata)
    assert data_main(["verify", "--task", task]) == 1
    assert "checksum differs from the manifest" in capsys.readouterr().out


def test_loading_reads_the_shipped_file_and_ignores_made_files_in_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("IDVE_DATA", raising=False)
    (tmp_path / "blocked-walker").mkdir()
    monkeypatch.setattr(om, "ROOT", tmp_path)    # a made file in the default cache is not read
    assert om.dataset_path("blocked-walker", "expert") == SHIPPED / "blocked-walker" / "expert.npz"
    assert om.load_dataset("blocked-walker", "expert").metadata["kind"] == "expert"   # no generation needed
