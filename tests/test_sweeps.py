"""Orchestration: status counts, failures, resume after SIGKILL, determinism, Dask, optuna."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from algorithms.tabular import registry
from bench.run import main as run_main

ROOT = Path(__file__).resolve().parent.parent
# These tests are about orchestration, not about the methods: the gridworld IDVE variants run a short Adam
# schedule (the full one takes ~7 s a run), passed like any user override.
SHORT = ["--set", "reward_warmup_steps=2000", "--set", "cost_steps=1000", "--set", "reward_steps=500"]
GRID_TARGETS = {"table1", "table6", "fig1", "fig3", "fig4", "fig8", "fig9", "report", "gridworld"}


def short(args):
    args = list(args)
    target = args[1] if args[:1] == ["status"] and len(args) > 1 else (args[0] if args else None)
    return [*args, *SHORT] if target in GRID_TARGETS else args


def main(argv):
    return run_main(short(argv))


def cli(module, *args, timeout=600):
    args = short(args) if module == "bench.run" else list(args)
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def status(results, target, *extra):
    r = cli("bench.run", "status", target, *extra, "--json", "--results", str(results))
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def records(results):
    return sorted(Path(results).glob("runs/*/*/seed*/*/record.json"))


def test_status_counts_done_missing_failed_corrupt(tmp_path):
    res = tmp_path / "res"
    assert status(res, "table6", "--seeds", "1") == {
        "total": 24,
        "done": 0,
        "missing": 24,
        "failed": 0,
        "corrupt": 0,
        "stale": 0,
    }
    assert main(["table6", "--seeds", "1", "--jobs", "1", "--results", str(res), "--out", str(tmp_path / "out")]) == 0
    recs = records(res)
    assert len(recs) == 24
    recs[0].write_text(recs[0].read_text()[:100])                     # truncated
    rec = json.loads(recs[1].read_text())
    rec["status"] = "failed"
    recs[1].write_text(json.dumps(rec))
    assert status(res, "table6", "--seeds", "1") == {
        "total": 24,
        "done": 22,
        "missing": 0,
        "failed": 1,
        "corrupt": 1,
        "stale": 0,
    }
    # a rerun redoes exactly the two bad ones
    r = cli("bench.run", "table6", "--seeds", "1", "--jobs", "1", "--results", str(res), "--out", str(tmp_path / "out"))
    assert "22 of 24 runs already recorded, skipped" in r.stderr
    assert status(res, "table6", "--seeds", "1")["done"] == 24


def test_a_failing_run_is_recorded_and_does_not_stop_the_sweep(tmp_path, monkeypatch):
    def broken(config, dataset):
        raise FloatingPointError("loss turned NaN")

    monkeypatch.setitem(registry.METHODS, "idve", replace(registry.METHODS["idve"], entry=broken,
                                                          train_stacked=lambda configs, datasets: broken(None, None)))
    res = tmp_path / "res"
    # the sweep goes on; the table is not written with holes (exit 2, the missing runs named)
    assert main(["table6", "--seeds", "1", "--jobs", "1", "--results", str(res), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o" / "table6.md").exists()
    failed = [json.loads(p.read_text()) for p in records(res)]
    bad = [r for r in failed if r["status"] == "failed"]
    assert len(bad) == 4 and all(r["method"] == "idve" and "NaN" in r["error"] for r in bad)
    assert sum(r["status"] == "ok" for r in failed) == 20


def test_force_reruns_recorded_runs(tmp_path):
    res = tmp_path / "res"
    args = ["fig1", "--seeds", "1", "--results", str(res), "--out", str(tmp_path / "o")]
    assert main(args) == 0
    before = json.loads(records(res)[0].read_text())["wall_s"]
    assert main(args + ["--force"]) == 0
    after = json.loads(records(res)[0].read_text())
    assert after["status"] == "ok" and after["wall_s"] != before


def test_sigkill_halfway_then_resume_records_every_run_exactly_once(tmp_path):
    res = tmp_path / "res"
    args = ["fig8", "--seeds", "2", "--fractions", "0.3,0.6,1.0", "--results", str(res), "--out", str(tmp_path / "o")]
    total = status(res, "fig8", *args[1:5])["total"]
    proc = subprocess.Popen([sys.executable, "-m", "bench.run", *short(args)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while len(records(res)) < total // 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed; make it longer"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    half = status(res, "fig8", *args[1:5])
    assert 0 < half["done"] < total and half["corrupt"] == 0
    r = cli("bench.run", *args)
    assert r.returncode == 0, r.stderr
    assert f"{half['done']} of {total} runs already recorded, skipped" in r.stderr
    final = status(res, "fig8", *args[1:5])
    assert final == {"total": total, "done": total, "missing": 0, "failed": 0, "corrupt": 0, "stale": 0}
    assert len(records(res)) == total


def test_same_sweep_twice_gives_the_same_numbers(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        assert main(["table6", "--seeds", "2", "--results", str(tmp_path / f"res{k}"), "--out", str(out)]) == 0
        outs.append(out)
    for name in ("table6.csv", "table6.md", "table6_stats.csv"):
        assert (outs[0] / name).read_text() == (outs[1] / name).read_text()


def test_dask_backend_on_a_local_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res = tmp_path / "res"
        code = main(["table6", "--seeds", "1", "--backend", "dask", "--scheduler", cluster.scheduler_address,
                     "--results", str(res), "--out", str(tmp_path / "o")])
        assert code == 0
    assert status(res, "table6", "--seeds", "1")["done"] == 24
    local = tmp_path / "local"
    assert main(["table6", "--seeds", "1", "--results", str(local), "--out", str(tmp_path / "o2")]) == 0
    assert (tmp_path / "o" / "table6.csv").read_text() == (tmp_path / "o2" / "table6.csv").read_text()


def test_two_tuning_workers_share_one_study(tmp_path):
    optuna = pytest.importorskip("optuna")
    args = ["bench.tune", "setting1", "--n-trials", "3", "--seeds", "2", "--results", str(tmp_path), "--resume",
            "--study", "shared"]
    procs = [subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    study = optuna.load_study(study_name="shared", storage=f"sqlite:///{tmp_path}/optuna.db")
    states = [t.state for t in study.trials]
    assert len(states) == 6
    assert all(s in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED) for s in states)
    best = json.loads((tmp_path / "tune" / "shared.best.json").read_text())
    assert set(best["overrides"]) == {"lam", "alpha"}
    # the best-parameter file is a config bench.run accepts
    r = cli("bench.run", "fig1", "--seeds", "1", "--config", str(tmp_path / "tune" / "shared.best.json"),
            "--results", str(tmp_path / "res"), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    rec = json.loads(records(tmp_path / "res")[0].read_text())
    assert rec["config"]["lam"] == pytest.approx(best["overrides"]["lam"])


def test_journal_storage_and_resume(tmp_path):
    journal = f"journal:{tmp_path}/study.log"
    base = ["bench.tune", "setting2", "--seeds", "1", "--storage", journal, "--study", "j", "--results", str(tmp_path)]
    assert cli(*base, "--n-trials", "2").returncode == 0
    again = cli(*base, "--n-trials", "1")
    assert again.returncode == 2 and "pass --resume" in again.stderr
    assert cli(*base, "--n-trials", "1", "--resume").returncode == 0
    import optuna

    from bench.tune import open_storage

    assert len(optuna.load_study(study_name="j", storage=open_storage(journal)).trials) == 3


def _config(tmp_path, text):
    p = tmp_path / "cfg.json"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    "module, args, needle",
    [
        ("bench.run", ["table1", "--backend", "spark"], "invalid choice: 'spark'"),
        (
            "bench.run",
            ["table6", "--backend", "dask", "--scheduler", "tcp://127.0.0.1:1"],
            "cannot reach the Dask scheduler",
        ),
        ("bench.run", ["table6", "--backend", "dask"], "needs --scheduler"),
        ("bench.run", ["status", "tabel1"], "unknown target 'tabel1'"),
        ("bench.run", ["table1", "--config", 'CFG:{"lam": 2}'], "lam 2.0 is outside (0, 1)"),
        ("bench.run", ["table1", "--config", 'CFG:{"lamda": 0.5}'], "unknown config field 'lamda'"),
        ("bench.run", ["table1", "--config", "CFG:{not json"], "is not valid JSON"),
        ("bench.run", ["table1", "--config", 'CFG:{"alpha": "inf"}'], "must be a number or -inf"),
        ("bench.run", ["table1", "--config", 'CFG:{"lam": "0.45"}'], "expected a number"),
        ("bench.run", ["table1", "--set", "hidden=[64,64]"], "no method here"),
        ("bench.run", ["table1", "--set", "idve.rounds=2.5"], "idve.rounds=2.5: expected an integer"),
        ("bench.run", ["table1", "--set", "idvee.lam=0.4"], "unknown method 'idvee'"),
        ("bench.run", ["table1", "--set", "iqlearn.lam=0.4"], "does not run"),
        ("bench.tune", ["setting9", "--n-trials", "2"], "unknown target 'setting9'"),
        ("bench.tune", ["point-wall", "--n-trials", "2", "--profile", "huge"], "unknown profile 'huge'"),
        ("bench.tune", ["point-wall", "--n-trials", "2", "--max-violation", "1.5"], "outside [0, 1]"),
        ("bench.tune", ["setting1", "--n-trials", "0"], "'0' is not a positive integer"),
        ("bench.tune", ["setting1", "--n-trials", "1", "--seeds", "-3"], "'-3' is not a positive integer"),
        ("bench.tune", ["setting1", "--n-trials", "1", "--expert-fraction", "0"], "'0' is outside (0, 1]"),
        ("bench.tune", ["setting1", "--n-trials", "1", "--storage", "nosuchdb://x"], "cannot open optuna storage"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(module, args, needle, tmp_path):
    args = [_config(tmp_path, a[4:]) if a.startswith("CFG:") else a for a in args]
    res, out = tmp_path / "res", tmp_path / "out"
    extra = ["--results", str(res)] + (["--out", str(out)] if module == "bench.run" else [])
    r = cli(module, *args, *extra, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not out.exists() and not list(Path(tmp_path).glob("res/**/record.json"))
    assert not list(Path(tmp_path).glob("**/*.db"))                      # no optuna storage either


def test_records_are_readable_by_others_and_keys_carry_the_code_version(tmp_path):
    res = tmp_path / "res"
    old = os.umask(0o022)
    try:
        assert main(["fig1", "--seeds", "1", "--results", str(res), "--out", str(tmp_path / "o")]) == 0
    finally:
        os.umask(old)
    rec_path = records(res)[0]
    assert rec_path.stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "o" / "fig1.png").stat().st_mode & 0o044 == 0o044
    from bench.runs.gridworld import GridRun

    run = GridRun("idve", "setting1", 1.0, 1)
    assert "code" not in run.key() and run.key()["version"] >= 1       # the key holds the method's version ...
    assert json.loads(rec_path.read_text())["code_hash"] == run.code_hash()   # ... the record the source hash


def test_a_tuned_config_changes_idve_only(tmp_path):
    cfg = tmp_path / "best.json"
    cfg.write_text(json.dumps({"methods": ["idve", "idve_wo_s", "idve_wo_a"], "overrides": {"lam": 0.42}}))
    res = tmp_path / "res"
    assert main(["table6", "--seeds", "1", "--jobs", "1", "--config", str(cfg), "--results", str(res),
                 "--out", str(tmp_path / "o")]) == 0
    lams = {json.loads(p.read_text())["method"]: json.loads(p.read_text())["config"].get("lam") for p in records(res)}
    assert lams["idve"] == 0.42 and lams["idve_wo_s"] == 0.42 and lams["fdvl"] == 0.5


def test_scheduler_without_dask_backend_is_refused(tmp_path, capsys):
    assert main(["table6", "--scheduler", "tcp://127.0.0.1:8786", "--results", str(tmp_path)]) == 2
    assert "only used with --backend dask" in capsys.readouterr().err


def test_tuning_a_continuous_task_with_a_violation_constraint(tmp_path):
    optuna = pytest.importorskip("optuna")
    r = cli("bench.tune", "point-wall", "--n-trials", "3", "--profile", "smoke", "--results", str(tmp_path),
            "--sampler-seed", "0", "--plot", str(tmp_path / "plots"), "--methods", "idve,fdvl")
    assert r.returncode == 0, r.stderr
    # equal budgets on validation seeds: 3 trials of each method, every run on seed 101, none on a reported seed
    folders = {(p.parts[-5], p.parts[-3]) for p in (tmp_path).glob("continuous/*/point-wall/*/*/record.json")}
    assert {m for m, _ in folders} == {"idve", "fdvl"} and {s for _, s in folders} == {"seeds101-101"}
    fdvl_study = optuna.load_study(study_name="fdvl-point-wall", storage=f"sqlite:///{tmp_path}/optuna.db")
    assert len(fdvl_study.trials) == 3 and set(fdvl_study.trials[0].params) == {"lam", "awr_temperature"}
    fdvl_best = json.loads((tmp_path / "tune" / "fdvl-point-wall.best.json").read_text())
    assert fdvl_best["methods"] == ["fdvl"] and fdvl_best["validation_seeds"] == [101]
    for name in ("history", "importances", "contour_lam_alpha"):          # optuna's matplotlib plots
        assert (tmp_path / "plots" / f"idve-point-wall_{name}.png").stat().st_size > 5_000, r.stderr
    best = json.loads((tmp_path / "tune" / "idve-point-wall.best.json").read_text())
    assert set(best["overrides"]) == {"lam", "alpha"} and "violation rate <= 0.1" in best["objective"]
    study = optuna.load_study(study_name="idve-point-wall", storage=f"sqlite:///{tmp_path}/optuna.db")
    assert len(study.trials) == 3
    assert all("constraint" in t.user_attrs for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE)
    # the tuned values reach IDVE's continuous runs through --config
    r = cli("bench.run", "table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "idve,fdvl",
            "--config", str(tmp_path / "tune" / "idve-point-wall.best.json"), "--results", str(tmp_path / "res"),
            "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    recs = {json.loads(p.read_text())["method"]: json.loads(p.read_text())
            for p in (tmp_path / "res").glob("continuous/*/point-wall/*/*/record.json")}
    assert recs["idve"]["config"]["lam"] == pytest.approx(best["overrides"]["lam"])
    assert recs["fdvl"]["config"]["lam"] == 0.8


def test_stale_records_are_counted_kept_and_rerun_on_request(tmp_path):
    """A record made by other code (its code_hash differs) is still found (run keys hold no source hash),
    counted as stale, and rerun only with --rerun-stale."""
    res = tmp_path / "res"
    args = ["fig1", "--seeds", "1", "--results", str(res), "--out", str(tmp_path / "o")]
    assert main(args) == 0
    (path,) = records(res)
    rec = json.loads(path.read_text())
    rec["code_hash"] = "0" * 12
    path.write_text(json.dumps(rec))
    assert status(res, "fig1", "--seeds", "1") == {"total": 1, "done": 1, "missing": 0, "failed": 0, "corrupt": 0,
                                                  "stale": 1}
    assert main(args) == 0 and json.loads(path.read_text())["code_hash"] == "0" * 12     # kept
    assert main(args + ["--rerun-stale"]) == 0
    assert json.loads(path.read_text())["code_hash"] != "0" * 12
    assert status(res, "fig1", "--seeds", "1")["stale"] == 0


def test_every_config_field_is_reachable_from_the_command_line(tmp_path):
    res = tmp_path / "res"
    assert main(["fig1", "--seeds", "1", "--set", "rounds=3", "--set", "idve.cost_threshold=0.001",
                 "--results", str(res), "--out", str(tmp_path / "o")]) == 0
    cfg = json.loads(records(res)[0].read_text())["config"]
    assert cfg["rounds"] == 3 and cfg["cost_threshold"] == 0.001
