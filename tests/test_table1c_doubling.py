"""benchmarks/table1c_doubling.py (issue 31 item 6): the doubling table is what the committed records give, and a
verdict that moves between the two budgets is counted and marked."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _script():
    spec = importlib.util.spec_from_file_location("table1c_doubling", ROOT / "benchmarks" / "table1c_doubling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _record(method, setting, success, violation, steps):
    per_seed = [{"success_rate": s, "violation_rate": v, "reward": -10.0} for s, v in zip(success, violation)]
    return {"method": method, "task": f"arena-{setting}", "seeds": [1, 2, 3, 4, 5], "config": {"total_steps": steps},
            "profile": "x", "transfer": {"per_seed": per_seed}, "degenerate_seeds": []}


def test_a_verdict_that_moves_with_the_budget_is_counted_and_marked(monkeypatch):
    mod = _script()
    ones, zeros = [1.0] * 5, [0.0] * 5
    sets = {"standard": [_record("fdvl", s, ones, ones, 4000) for s in ("setting1", "setting2")],
            "double": [_record("fdvl", "setting1", ones, ones, 8000), _record("fdvl", "setting2", ones, zeros, 8000)]}
    monkeypatch.setattr(mod, "load", lambda profile, results: sets[profile])
    doc = mod.compare(Path("unused"))
    top = [r for r in doc["verdict_rows"] if r["depth"] == 0]
    assert [(r["claim_id"], r["standard"], r["double"]) for r in top] == [("t1c-rl-violates", "holds", "does not")]
    moved = [r["task"] for r in doc["verdict_rows"] if not r["same"]]
    assert moved == ["every setting", "arena-setting2"]
    assert (doc["claims_unchanged"], doc["claims"], doc["verdicts_unchanged"], doc["verdicts"]) == (0, 1, 1, 3)
    assert "| changed |" in mod.markdown(doc) and doc["profiles"]["double"]["steps"] == 8000


def test_the_committed_doubling_table_is_what_the_committed_records_give(monkeypatch):
    committed = ROOT / "results" / "arena" / "doubling.json"
    if not committed.exists():
        pytest.skip("no committed doubling table")
    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))
    doc = _script().compare(ROOT / "results")
    assert json.loads(json.dumps(doc)) == json.loads(committed.read_text())


def test_missing_records_are_one_line_and_exit_2(tmp_path, capsys):
    assert _script().main(["--results", str(tmp_path / "empty"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "records missing" in err[0] and "table1c --profile standard" in err[0]
    assert not (tmp_path / "out").exists()
