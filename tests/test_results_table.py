"""`bench.run results`: every record as one tidy table; corrupt records listed by path and skipped."""

import importlib.util
import shutil
from pathlib import Path

import pandas as pd
import pytest

from bench.run import main

ROOT = Path(__file__).resolve().parent.parent


def test_every_record_as_one_tidy_table(tmp_path, capsys):
    res = tmp_path / "res"
    assert main(["fig1", "--results", str(res), "--out", str(tmp_path / "out")]) == 0     # one gridworld run
    committed = sorted(ROOT.glob("results/continuous/idve/blocked-halfcheetah/seeds1-3/*/record.json"))[0]
    cont = res / "continuous" / "idve" / "blocked-halfcheetah" / "seeds1-3" / committed.parent.name
    cont.mkdir(parents=True)
    shutil.copy(committed, cont / "record.json")
    bad = res / "runs" / "idve" / "setting1" / "seed9" / "0123456789ab" / "record.json"
    bad.parent.mkdir(parents=True)
    bad.write_text("{truncated")
    capsys.readouterr()
    csv = tmp_path / "all.csv"
    assert main(["results", "--csv", str(csv), "--results", str(res)]) == 0
    err = capsys.readouterr().err
    assert f"corrupt: {bad}" in err and "2 records" in err
    df = pd.read_csv(csv)
    assert list(df.columns[:12]) == ["kind", "method", "setting", "task", "expert_fraction", "profile", "seed",
                                     "metric", "value", "key_hash", "status", "path"]
    assert "config.lam" in df.columns and "config.alpha" in df.columns
    grid = df[df.kind == "gridworld"]
    assert set(grid.setting) == {"setting1"} and set(grid.seed) == {1} and set(grid.method) == {"idve"}
    import json

    (rec_path,) = [q for q in res.glob("runs/idve/setting1/seed1/*/record.json")]
    rec = json.loads(rec_path.read_text())
    assert grid.set_index("metric").loc["transfer.success_rate", "value"] == rec["metrics"]["transfer"]["success_rate"]
    cont_rows = df[df.kind == "continuous"]
    assert sorted(set(cont_rows.seed)) == [1, 2, 3] and set(cont_rows.profile) == {"quick"}
    assert len(cont_rows) == 3 * 4 and set(cont_rows.metric) == {"reward", "cost", "feasible_reward", "violation_rate"}
    assert len(set(df.key_hash)) == 2


def test_the_committed_arena_records_are_exported_too(tmp_path, capsys):
    """``results --csv`` read only ``runs/`` and ``continuous/``: the committed arena records (``table1c``) were left
    out without a word."""
    import json

    committed = sorted(ROOT.glob("results/arena/**/record.json"))
    assert len(committed) >= 40
    res = tmp_path / "res"
    for rec_path in committed[:2]:
        copy = res / rec_path.relative_to(ROOT / "results")
        copy.parent.mkdir(parents=True)
        shutil.copy(rec_path, copy)
    csv = tmp_path / "all.csv"
    assert main(["results", "--csv", str(csv), "--results", str(res)]) == 0
    assert "2 records" in capsys.readouterr().err
    df = pd.read_csv(csv)
    assert set(df.kind) == {"arena"} and df.path.nunique() == 2
    rec = json.loads(committed[0].read_text())
    rows = df[df.path == str(res / committed[0].relative_to(ROOT / "results"))]
    assert set(rows.task) == {rec["task"]} and set(rows.setting) == {rec["layout"]["name"]}
    assert set(rows.method) == {rec["method"]} and set(rows.profile) == {rec["profile"]}
    by = rows.set_index(["metric", "seed"]).value
    seed = rec["seeds"][1]
    assert by[("transfer.success_rate", seed)] == pytest.approx(rec["transfer"]["per_seed"][1]["success_rate"])
    assert by[("training.return", seed)] == pytest.approx(rec["training"]["per_seed"][1]["return"])
    assert by[("reward", seed)] == pytest.approx(rec["final"]["per_seed"][1]["reward"])
    planner = rows[rows.metric == "planner.transfer"]
    assert len(planner) == 1 and planner.seed.isna().all() and planner.value.iloc[0] == rec["planner"]["transfer"]
    assert "config.lam" in df.columns


def test_parquet_needs_pyarrow(tmp_path, capsys):
    code = main(["results", "--parquet", str(tmp_path / "x.parquet"), "--results", str(tmp_path)])
    if importlib.util.find_spec("pyarrow") is None:
        assert code == 2 and "needs pyarrow" in capsys.readouterr().err
    else:
        assert code == 0 and (tmp_path / "x.parquet").exists()
