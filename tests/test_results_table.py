"""`bench.run results`: every record as one tidy table; corrupt records listed by path and skipped."""

import importlib.util
import shutil
from pathlib import Path

import pandas as pd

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


def test_parquet_needs_pyarrow(tmp_path, capsys):
    code = main(["results", "--parquet", str(tmp_path / "x.parquet"), "--results", str(tmp_path)])
    if importlib.util.find_spec("pyarrow") is None:
        assert code == 2 and "needs pyarrow" in capsys.readouterr().err
    else:
        assert code == 0 and (tmp_path / "x.parquet").exists()
