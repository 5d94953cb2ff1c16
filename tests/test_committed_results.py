"""The committed Table 2 is complete for the profile whose records are committed, and paper/ was made from it."""

import json
from pathlib import Path

import pandas as pd

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import tagged
from bench.render import outputs
from bench.run import main
from envs import MUJOCO_TASKS

ROOT = Path(__file__).resolve().parent.parent
N_RUNS = len(MUJOCO_TASKS) * len(tagged(DEEP_METHODS, "table2"))     # every task x every method tagged for Table 2


def test_every_run_of_the_committed_profile_is_recorded_and_current(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))     # the run keys name the shipped data
    assert main(["status", "table2", "--profile", outputs.COMMITTED_PROFILE, "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts == {"total": N_RUNS, "done": N_RUNS, "missing": 0, "failed": 0, "corrupt": 0, "stale": 0}


def test_paper_table2_is_rendered_from_the_committed_profile():
    table = pd.read_csv(ROOT / outputs.PAPER_DIR / "table2.csv")
    ours = table[table.source == "ours"]
    assert set(ours.profile) == {outputs.COMMITTED_PROFILE}
    assert ours.groupby(["task", "method"]).ngroups == N_RUNS
