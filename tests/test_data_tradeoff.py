"""benchmarks/data_tradeoff.py: the issue's goal from the paper's numbers, validation seeds only, and a candidate
buffer in --data-dir read in place of the shipped one."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("data_tradeoff", ROOT / "benchmarks" / "data_tradeoff.py")
dt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dt)

TASK = "blocked-walker"


def test_the_goal_is_a_third_of_the_papers_fdvl_cost_or_over_the_budget():
    assert dt.goal("blocked-walker") == (">= 38 (a third of the paper's f-DVL cost 115.32)", pytest.approx(38.44))
    assert dt.goal("blocked-halfcheetah")[1] == pytest.approx(902.1 / 3, abs=0.1)
    assert dt.goal("limit-arm-halfcheetah") == ("> 100 (the budget)", 100.0)


@pytest.mark.parametrize("argv, says", [(["--task", "nope"], "unknown task 'nope'"),
                                        (["--task", TASK, "--first-seed", "3"], "seeds 1-5 are the reported"),
                                        (["--task", TASK, "--data-dir", "/no/such"], "--data-dir /no/such")])
def test_bad_input_is_one_line_and_exit_2(argv, says, capsys):
    assert dt.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err


def test_a_candidate_buffer_replaces_the_shipped_one_on_validation_seeds(tmp_path, monkeypatch, capsys):
    from offline_data import mujoco as om

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))   # conftest hides it
    monkeypatch.setenv("IDVE_DATA", str(tmp_path / "unused"))     # restored after the test (main sets it)
    shipped = om.load_dataset(TASK, "suboptimal")
    arrays = {k: v[:3000] for k, v in shipped.arrays.items()}       # another buffer: the first 3,000 steps
    arrays["timeouts"] = arrays["timeouts"].copy()
    arrays["timeouts"][-1] = True
    om.save_dataset(om.data_path(TASK, "suboptimal", tmp_path / "cand"), arrays, dict(shipped.metadata))
    argv = ["--task", TASK, "--profile", "smoke", "--results", str(tmp_path / "res"), "--json"]
    assert dt.main([*argv, "--data-dir", str(tmp_path / "cand")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["seeds"] == [101] and out["data"]["suboptimal"] == om.content_checksum(arrays)
    assert out["data"]["suboptimal"] != shipped.metadata["checksum"]
    assert out["goal"].startswith(">= 38") and out["meets_goal"] == (out["cost"] >= 38.44)
    assert np.isfinite(out["reward"])
    assert Path(out["record"]).is_file() and Path(out["record"]).is_relative_to(tmp_path / "res")
    # the expert part is the shipped one (no expert.npz in --data-dir)
    assert out["data"]["expert"] == om.stored_checksum(TASK, "expert")
