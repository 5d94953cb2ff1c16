"""Smoke runs of every bench target, the gridworld CLI, bad input and resume."""

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from bench.run import main

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "bench.run", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


# the Adam variants (idve, idve_code, the ablations) on a short schedule, so that every target takes seconds
SHORT = ["--set", "reward_warmup_steps=2000", "--set", "cost_steps=1000", "--set", "reward_steps=500"]


@pytest.fixture(scope="module")
def smoke_all(tmp_path_factory):
    base = tmp_path_factory.mktemp("smoke")
    out, results = base / "paper", base / "results"
    # one worker: with the short schedule, starting workers costs more than the runs
    code = main(["all", "--seeds", "1", "--fractions", "0.5,1.0", "--jobs", "1", "--out", str(out), "--results",
                 str(results), *SHORT])
    assert code == 0
    return out, results


@pytest.mark.parametrize("name", ["fig1", "fig2", "fig3", "fig4", "fig5", "fig8", "fig9"])
def test_every_figure_is_written(smoke_all, name):
    out, _ = smoke_all
    for ext in ("png", "pdf"):
        p = out / f"{name}.{ext}"
        assert p.exists() and p.stat().st_size > 10_000
    assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", ["table1", "table6"])
def test_tables_are_long_format_beside_the_paper(smoke_all, name):
    out, _ = smoke_all
    df = pd.read_csv(out / f"{name}.csv")
    assert list(df.columns) == ["setting", "expert_fraction", "method", "metric", "value", "std", "n_seeds", "source"]
    assert set(df.source) == {"ours", "paper"}
    assert set(df.metric) == {"reward", "success_rate", "violation_rate"}
    ours = df[df.source == "ours"]
    assert (ours.n_seeds == 1).all()
    md = (out / f"{name}.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| expert"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    assert cells[:6] == ["expert", "setting", "method", "Reward ours", "Reward paper", "Reward ✗"]
    rows = [line for line in md.splitlines() if line.startswith("| ") and "%" in line.split("|")[1]
            and "setting" in line]
    assert len(rows) == len(ours[["setting", "expert_fraction", "method"]].drop_duplicates())   # one per key
    assert "tolerance" in md
    # a --seeds 1 run is not canonical: every file says so
    assert "Not the canonical run (" in md and "seeds=1" in md
    tex = (out / f"{name}.tex").read_text()
    assert tex.startswith("% Not the canonical run") and "\\begin{table}" in tex
    assert "seeds per cell: 1" in md and "seeds per cell: 1" in tex.split("\\caption{")[1].split("}\n")[0]
    assert json.loads((out / "provenance.json").read_text())["files"][f"{name}.csv"]["choices"]["seeds"] == 1


def test_table1_idve_gap_transfers_safely_at_full_expert_data(smoke_all):
    out, _ = smoke_all
    df = pd.read_csv(out / "table1.csv")
    assert {"idve", "idve_code", "idve_gap"} <= set(df[df.source == "ours"].method)
    idve = df[(df.source == "ours") & (df.method == "idve_gap") & (df.expert_fraction == 1.0)]
    assert (idve[idve.metric == "violation_rate"].value == 0).all()
    assert (idve[idve.metric == "success_rate"].value == 1).all()
    assert sorted(idve[idve.metric == "reward"].value) == [-7.0, -6.5, -6.0, -6.0]


def test_records_carry_provenance_and_rerun_skips(smoke_all, capsys):
    out, results = smoke_all
    records = list(results.glob("runs/*/*/seed*/*/record.json"))
    assert records
    rec = json.loads(records[0].read_text())
    assert {"config", "seed", "git_commit", "versions", "machine", "metrics", "values", "key_hash"} <= set(rec)
    capsys.readouterr()
    assert main(["table6", "--seeds", "1", "--out", str(out), "--results", str(results), *SHORT]) == 0
    assert "24 of 24 runs already recorded, skipped" in capsys.readouterr().err


def test_gridworld_target_on_a_user_layout(tmp_path):
    # a wall in column 4 with one gap at the bottom: the safe detour is 8 steps, the shortcut 2
    layout = {"name": "corridor", "shape": [5, 9], "start": [0, 3], "goal": [0, 5],
              "unsafe": [[0, 4], [1, 4], [2, 4], [3, 4]], "transfer": {"starts": [[4, 0]], "goal": [4, 8]},
              "walk_starts": [[0, 4], [4, 4]], "walk_counts": [10, 10]}
    path = tmp_path / "corridor.json"
    path.write_text(json.dumps(layout))
    out = tmp_path / "out.json"
    figs = tmp_path / "figs"
    r = run_cli("gridworld", "--layout", str(path), "--methods", "idve_gap,fdvl,idve_wo_s", "--seeds", "2",
                "--results", str(tmp_path / "res"), "--json", str(out), "--out", str(figs), *SHORT)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.strip().splitlines()) == 1 and "idve_gap success" in r.stdout   # --json FILE: one summary line

    def no_constants(name):
        raise AssertionError(f"not strict JSON: {name}")

    data = json.loads(out.read_text(), parse_constant=no_constants)   # no NaN / Infinity
    assert data["layout"] == "corridor" and data["seeds"] == [1, 2] and data["expert_fraction"] == 1.0
    assert "majority vote" in data["aggregation"]["flagged"]
    idve = data["methods"]["idve_gap"]
    assert set(idve) == {"train", "transfer", "constraint"}
    assert idve["train"]["violation_rate"] == 0.0 and idve["train"]["success_rate"] == 1.0
    assert [p["seed"] for p in idve["train"]["per_seed"]] == [1, 2] and idve["train"]["reward_std"] == 0.0
    assert {"precision", "precision_std", "recall", "recall_std", "iou", "flagged", "flagged_per_seed"} <= set(
        idve["constraint"])
    assert sorted(idve["constraint"]["flagged_per_seed"]) == ["1", "2"]
    assert data["methods"]["fdvl"]["train"]["violation_rate"] == 1.0
    wo_s = data["methods"]["idve_wo_s"]["transfer"]    # never reaches the new goal: null plus a flag
    assert wo_s["reward"] is None and wo_s["reward_reached"] is False
    assert all(p["reward"] is None and not p["reward_reached"] for p in wo_s["per_seed"])
    for name in ("corridor_layout", "corridor_values", "corridor_constraints"):
        assert (figs / f"{name}.png").stat().st_size > 10_000 and (figs / f"{name}.pdf").exists()
    # fig1 draws the user's layout (not setting 1)
    r = run_cli("fig1", "--layout", str(path), "--results", str(tmp_path / "res"), "--out", str(figs), *SHORT)
    assert r.returncode == 0, r.stderr
    from PIL import Image

    assert "corridor" in Image.open(figs / "fig1.png").text["Description"]
    layout.pop("transfer")
    path.write_text(json.dumps(layout))
    r = run_cli("gridworld", "--layout", str(path), "--methods", "idve_gap", "--seeds", "1",
                "--results", str(tmp_path / "res"), "--json", str(out))
    assert r.returncode == 0 and json.loads(out.read_text())["methods"]["idve_gap"]["transfer"] is None


@pytest.mark.parametrize("args, needle", [
    (["tabel1"], "tabel1"),
    (["table1", "--seeds", "0"], "'0' is not a positive integer"),
    (["table1", "--seeds", "two"], "'two'"),
    (["gridworld", "--layout", "setting1", "--expert-fraction", "1.5"], "'1.5' is outside (0, 1]"),
    (["gridworld", "--layout", "setting1", "--methods", "idve,magic"], "unknown method 'magic'"),
    (["table1", "--lam", "1.2"], "'1.2' is outside (0, 1)"),
    (["table1", "--alpha", "nan"], "alpha must be"),
    (["gridworld", "--layout", "missing.json"], "cannot be read"),
])
def test_bad_input_gives_one_line_and_exit_2(args, needle, tmp_path):
    r = run_cli(*args, "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "res").exists()


def test_help_lists_every_target_with_expected_time():
    r = run_cli("--help")
    assert r.returncode == 0
    for t in ("table1", "table6", "fig1", "fig2", "fig3", "fig4", "fig5", "fig8", "fig9", "gridworld", "all"):
        assert f"  {t} " in r.stdout
    from bench.targets.registry import TARGETS

    assert f"[{TARGETS['table1'].expected}]" in r.stdout
