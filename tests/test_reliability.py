"""Faults and hostile files (issue 15): each case answers with one line naming the file or field, and
nothing runs from a file, hangs, or is left behind. docs/reliability.md lists every case with its test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def one_line_error(stderr: str) -> str:
    """The single ``error: ...`` line of a command's stderr (progress lines aside), with no traceback."""
    assert "Traceback" not in stderr, stderr
    errors = [ln for ln in stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, stderr
    return errors[0]


def bench(*args, cwd=ROOT, env=None, timeout=180):
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env=full_env)


# ---------------------------------------------------------------- 1. no code runs from a checkpoint
class _Payload:
    """Unpickling it creates ``marker`` (what a crafted checkpoint would do with a shell command)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _malicious_pt(path: Path, marker: Path, **fields) -> Path:
    torch = pytest.importorskip("torch")
    torch.save({"actor": {}, "obs_dim": 1, "act_dim": 1, "hidden": [4], "env_id": "x", **fields,
                "payload": _Payload(marker)}, path)
    return path


@pytest.mark.parametrize("loader", ["load_actor", "load_checkpoint", "resume"])
def test_a_crafted_checkpoint_is_refused_and_runs_nothing(loader, tmp_path):
    torch = pytest.importorskip("torch")
    from algorithms.sac import CheckpointError

    marker = tmp_path / "pwned"
    path = _malicious_pt(tmp_path / ("state.pt" if loader == "resume" else "actor.pt"), marker)
    with pytest.raises(CheckpointError) as err:
        if loader == "load_actor":
            from algorithms.sac import load_actor

            load_actor(path)
        elif loader == "load_checkpoint":
            from algorithms.deep.common import load_checkpoint

            load_checkpoint(path, torch.device("cpu"))
        else:
            pytest.importorskip("mujoco")
            from algorithms.sac import SACConfig, Trainer

            Trainer("idve/BlockedHalfCheetah-v0", SACConfig(hidden=(8,)), seed=0, checkpoint_dir=tmp_path).resume()
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg and "refused" in msg
    if loader == "resume":
        assert "convert-state" in msg
    assert not marker.exists()


def test_a_crafted_actor_via_eval_expert_cli_is_one_line_and_runs_nothing(tmp_path):
    pytest.importorskip("mujoco")
    marker = tmp_path / "pwned"
    (tmp_path / "experts" / "blocked-halfcheetah").mkdir(parents=True)
    actor = _malicious_pt(tmp_path / "experts" / "blocked-halfcheetah" / "actor.pt", marker)
    out = bench("-m", "bench.data", "eval-expert", "--task", "blocked-halfcheetah", "--episodes", "1",
                env={"IDVE_EXPERTS": str(tmp_path / "experts")})
    assert out.returncode != 0
    assert str(actor) in one_line_error(out.stderr)
    assert not marker.exists()


def test_damaged_checkpoint_is_one_line(tmp_path):
    from algorithms.sac import CheckpointError, load_weights

    bad = tmp_path / "actor.pt"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(CheckpointError, match="damaged or not a torch checkpoint") as err:
        load_weights(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_shipped_actors_and_states_load_with_weights_only(tmp_path):
    pytest.importorskip("torch")
    from algorithms.sac import load_weights, unpack_state

    actors = sorted((ROOT / "experts").glob("*/actor.pt"))
    states = sorted((ROOT / "experts").glob("*/state.pt"))
    assert actors and states
    for path in actors:
        assert {"actor", "env_id", "obs_dim", "act_dim", "hidden"} <= set(load_weights(path))
    for path in states:
        assert unpack_state(load_weights(path), path)["loop"]["step"] > 0


def test_old_format_state_gives_one_line_with_the_converter_and_converts_exactly(tmp_path):
    torch = pytest.importorskip("torch")
    pytest.importorskip("mujoco")
    import numpy as np

    from algorithms.sac import CheckpointError, SACConfig, Trainer, load_weights, unpack_state

    env, kw, cfg = "idve/BlockedHalfCheetah-v0", {"max_episode_steps": 20}, SACConfig(
        hidden=(8,), batch_size=8, start_steps=10, update_after=10)
    tr = Trainer(env, cfg, seed=1, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    tr.train(25, checkpoint_every=0)
    new = unpack_state(load_weights(tmp_path / "state.pt"), "x")
    torch.save(new, tmp_path / "state.pt")      # the old format: one pickle with numpy arrays in it
    again = Trainer(env, cfg, seed=1, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    with pytest.raises(CheckpointError, match="old-format SAC checkpoint.*convert-state") as err:
        again.resume()
    assert "\n" not in str(err.value)
    out = bench("-m", "algorithms.sac", "convert-state", str(tmp_path / "state.pt"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "state.pt.old").exists()
    assert again.resume() and again.state.step == 25
    np.testing.assert_array_equal(again._obs, tr._obs)
    assert again.rng.bit_generator.state == tr.rng.bit_generator.state


# ---------------------------------------------------------------- 2. the Dask backend really uses the cluster
def _pid_run(spec):
    time.sleep(spec.get("sleep", 0.0))
    return {"status": "ok", "pid": os.getpid(), "n": spec["n"]}


def _specs(n, sleep=0.0):
    return [{"n": i, "sleep": sleep} for i in range(n)]


@pytest.fixture
def by_value():
    cloudpickle = pytest.importorskip("cloudpickle")
    module = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(module)
    yield
    cloudpickle.unregister_pickle_by_value(module)


def test_dask_one_worker_cluster_gets_every_run(by_value):
    distributed = pytest.importorskip("distributed")
    from bench.sweep import run_all

    saved = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            worker_pids = set(client.run(os.getpid).values())
        summary = run_all(_pid_run, _specs(3), lambda s: True, lambda s, r: saved.append(r), backend="dask",
                          scheduler=cluster.scheduler_address)
    assert summary == {"ran": 3, "skipped": 0, "failed": 0}
    assert sorted(r["n"] for r in saved) == [0, 1, 2]
    assert {r["pid"] for r in saved} == worker_pids and os.getpid() not in worker_pids


def test_dask_scheduler_without_workers_is_one_line_after_the_timeout(monkeypatch, by_value):
    distributed = pytest.importorskip("distributed")
    from bench.sweep import BackendError, run_all

    monkeypatch.setenv("IDVE_DASK_WORKER_TIMEOUT", "2")
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        t0 = time.monotonic()
        with pytest.raises(BackendError, match=r"has no worker after 2 s") as err:
            run_all(_pid_run, _specs(2), lambda s: True, lambda s, r: None, backend="dask",
                    scheduler=cluster.scheduler_address)
        assert time.monotonic() - t0 < 20
    assert "\n" not in str(err.value)


def _children(pid: int) -> list[int]:
    out = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid):
            out.append(int(status.parent.name))
    return out


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper counts as gone: it holds no memory)."""
    try:
        state = [ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("State:")]
    except OSError:
        return False
    return bool(state) and "Z" not in state[0].split()[1]


SLOW_SWEEP = """
import sys, time
from bench.sweep import run_all
def slow(spec):
    time.sleep(60)
    return {"status": "ok"}
print("started", flush=True)
run_all(slow, list(range(8)), lambda s: True, lambda s, r: None, jobs=2)
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_loky_workers_die_with_a_sigkilled_parent():
    proc = subprocess.Popen([sys.executable, "-c", SLOW_SWEEP], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(ROOT),
                                                            "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 90
        kids = []
        while time.time() < deadline and proc.poll() is None:
            kids = [k for k in _children(proc.pid) if _alive(k)]
            if len(kids) >= 2:
                break
            time.sleep(0.2)
        assert len(kids) >= 2, "the loky workers never started"
        time.sleep(1.0)   # the workers are busy in their 60 s task
        kids = [k for k in _children(proc.pid) if _alive(k)]
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        assert not [k for k in kids if _alive(k)], "loky workers outlived their SIGKILLed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
