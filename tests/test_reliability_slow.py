"""Slow fault cases of issue 15 (opt in with ``-m slow``): real Dask worker processes killed mid-sweep."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_reliability import _pid_run, _specs, by_value  # noqa: F401  (fixture)

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def test_dask_losing_every_worker_mid_sweep_ends_in_one_line_and_keeps_the_finished_runs(monkeypatch, by_value):  # noqa: F811
    distributed = pytest.importorskip("distributed")
    from bench.execution.sweep import BackendError, run_all

    monkeypatch.setenv("IDVE_DASK_WORKER_TIMEOUT", "3")
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        # the README's worker command, without a nanny so that a SIGKILL really loses the worker
        worker = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                cluster.scheduler_address,
                "--nthreads",
                "1",
                "--no-nanny",
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'tests'}"},
        )
        saved = []

        def save(spec, result):
            saved.append(result)
            if len(saved) == 2:
                worker.send_signal(signal.SIGKILL)

        try:
            t0 = time.monotonic()
            with pytest.raises(BackendError, match=r"every Dask worker .* left and none came back in 3 s; "
                                                   r"2 of 8 runs finished and are saved") as err:
                run_all(_pid_run, _specs(8, sleep=0.5), lambda s: True, save, backend="dask",
                        scheduler=cluster.scheduler_address)
            assert time.monotonic() - t0 < 60
        finally:
            if worker.poll() is None:
                worker.kill()
            worker.wait()
    assert "\n" not in str(err.value)
    assert len(saved) == 2 and all(r["pid"] == worker.pid for r in saved)


def test_bench_run_on_a_one_worker_one_thread_cluster_sends_every_run_to_the_worker(tmp_path):
    distributed = pytest.importorskip("distributed")
    from bench.run import main

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        code = main(["table6", "--seeds", "1", "--backend", "dask", "--scheduler", cluster.scheduler_address,
                     "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")])
        assert code == 0
        with distributed.Client(cluster) as client:
            executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    assert list(executed.values()) == [16]    # table6 with one seed: 16 runs, every one on the worker


def test_a_sigkilled_tune_trial_is_failed_on_resume_and_not_counted(tmp_path):
    optuna = pytest.importorskip("optuna")
    res = tmp_path / "res"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "bench.tune", "setting2", "--seeds", "5", "--sampler-seed", "0", "--results", str(res)]
    proc = subprocess.Popen(cmd + ["--n-trials", "20"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and not list(res.glob("runs/**/record.json")):
        time.sleep(0.05)
    assert proc.poll() is None, "bench.tune finished before it could be killed"
    proc.send_signal(signal.SIGKILL)      # mid-trial: the first seed's record is written, four to go
    proc.wait()
    url = f"sqlite:///{res}/optuna.db"
    states = [t.state for t in optuna.load_study(study_name="idve-setting2", storage=url).trials]
    assert states.count(optuna.trial.TrialState.RUNNING) == 1
    out = subprocess.run(cmd + ["--n-trials", "1", "--resume"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert "were left RUNNING by a process that died; marked failed" in out.stderr
    states = [t.state for t in optuna.load_study(study_name="idve-setting2", storage=url).trials]
    assert optuna.trial.TrialState.RUNNING not in states
    best = json.loads((res / "tune" / "idve-setting2.best.json").read_text())
    assert best["n_trials"] == states.count(optuna.trial.TrialState.COMPLETE)
