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


def test_old_format_state_is_refused_in_one_line_and_never_unpickled(tmp_path):
    torch = pytest.importorskip("torch")
    pytest.importorskip("mujoco")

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


def test_two_long_runs_go_to_two_workers_and_a_few_short_ones_stay_in_this_process():
    from bench.execution.sweep import run_all

    saved = []
    run_all(_pid_run, _specs(2, sleep=0.5), lambda s: True, lambda s, r: saved.append(r), jobs=2, serial_below=2)
    assert len({r["pid"] for r in saved}) == 2 and os.getpid() not in {r["pid"] for r in saved}
    saved.clear()
    run_all(_pid_run, _specs(3), lambda s: True, lambda s, r: saved.append(r), jobs=2)
    assert {r["pid"] for r in saved} == {os.getpid()}


def test_dask_one_worker_cluster_gets_every_run(by_value):
    distributed = pytest.importorskip("distributed")
    from bench.execution.sweep import run_all

    saved = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            worker_pids = set(client.run(os.getpid).values())
        summary = run_all(_pid_run, _specs(3), lambda s: True, lambda s, r: saved.append(r), backend="dask",
                          scheduler=cluster.scheduler_address)
    assert summary == {"ran": 3, "skipped": 0, "failed": 0, "busy": 0}
    assert sorted(r["n"] for r in saved) == [0, 1, 2]
    assert {r["pid"] for r in saved} == worker_pids and os.getpid() not in worker_pids


def test_dask_scheduler_without_workers_is_one_line_after_the_timeout(monkeypatch, by_value):
    distributed = pytest.importorskip("distributed")
    from bench.execution.sweep import BackendError, run_all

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
from bench.execution.sweep import run_all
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


# ---------------------------------------------------------------- 3. bench.tune: killed trials, unsafe names
def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def test_tune_resume_fails_a_trial_left_running_by_a_dead_process_and_does_not_count_it(tmp_path):
    import socket

    import optuna

    from bench.tune import open_storage

    res = tmp_path / "res"
    storage = open_storage(f"sqlite:///{res}/optuna.db")
    study = optuna.create_study(study_name="idve-setting1", storage=storage, direction="maximize")
    ghost = study.ask()        # RUNNING, its process SIGKILLed
    ghost.set_user_attr("worker", f"{socket.gethostname()}:{_dead_pid()}")
    del storage, study
    out = bench("-m", "bench.tune", "setting1", "--n-trials", "1", "--seeds", "1", "--resume", "--sampler-seed", "0",
                "--results", str(res), timeout=300)
    assert out.returncode == 0, out.stderr
    assert "trials 0 were left RUNNING by a process that died; marked failed" in out.stderr
    study = optuna.load_study(study_name="idve-setting1", storage=f"sqlite:///{res}/optuna.db")
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL and optuna.trial.TrialState.RUNNING not in states
    best = json.loads((res / "tune" / "idve-setting1.best.json").read_text())
    assert best["n_trials"] == sum(s == optuna.trial.TrialState.COMPLETE for s in states) == 1


@pytest.mark.parametrize("study", ["..", ".", "a/b", "a\0b", "x y", "é", "a" * 101])
def test_tune_refuses_an_unsafe_study_name_before_writing_anything(study, tmp_path, capsys):
    from bench.tune import main

    res = tmp_path / "res"
    with pytest.raises(SystemExit) as exc:
        main(["setting1", "--n-trials", "1", "--study", study, "--results", str(res)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "A-Z a-z 0-9 . _ -" in err
    assert not res.exists()


def test_tune_refuses_a_layout_name_with_a_nul_byte_before_writing_anything(tmp_path):
    layout = json.loads(json.dumps(__import__("envs.gridworld", fromlist=["x"]).BUILTIN_LAYOUTS["setting1"]))
    layout["name"] = "bad\u0000name"
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(layout))
    res = tmp_path / "res"
    out = bench("-m", "bench.tune", str(path), "--n-trials", "1", "--results", str(res))
    assert out.returncode == 2
    assert "name" in one_line_error(out.stderr)
    assert not res.exists()


# ---------------------------------------------------------------- 4. layouts: limits, duplicates, reachability, names
LAYOUT = {"name": "room", "shape": [5, 8], "start": [0, 0], "goal": [4, 7], "unsafe": [[2, 3], [2, 4]],
          "transfer": {"starts": [[4, 0]], "goal": [0, 7]}, "walk_starts": [[1, 1]], "walk_counts": [5]}


def _layout(**kw):
    d = json.loads(json.dumps(LAYOUT))
    d.update(kw)
    return d


@pytest.mark.parametrize("data, needle", [
    (_layout(walks_from_start=2_000_000), "walks_from_start: expected an integer in 0..10000"),
    (_layout(walk_counts=[10_001]), "walk_counts: expected 1 integers in 0..10000"),
    (_layout(walk_starts=[[1, 1], [1, 2], [3, 3], [3, 4], [1, 5], [0, 6], [3, 6], [4, 3], [4, 4], [4, 5], [0, 3]],
             walk_counts=[10_000] * 11), "at most 100000 are allowed"),
    (_layout(shape=[101, 100]), "at most 10000"),
    (_layout(unsafe=[[2, 3], [2, 4], [2, 3]]), "unsafe[2]: cell [2, 3] is listed twice (also unsafe[0])"),
    (_layout(transfer={"starts": [[4, 0], [4, 0]], "goal": [0, 7]}), "transfer.starts[1]: cell [4, 0] is listed twice"),
    (_layout(walk_starts=[[1, 1], [1, 1]], walk_counts=[5, 5]), "walk_starts[1]: cell [1, 1] is listed twice"),
    (_layout(alt_terminals=[[0, 7], [0, 7]]), "alt_terminals[1]: cell [0, 7] is listed twice"),
    (_layout(unsafe=[[0, 1]] * 41), "41 cells listed, more than the 40 of the grid"),
    (_layout(shape=[1, 60], start=[0, 0], goal=[0, 59], unsafe=[], transfer=None, walk_starts=[], walk_counts=[]),
     "goal: [0, 59] is 59 steps from the start [0, 0] without entering an unsafe cell; episodes are cut at 50 steps"),
    (_layout(shape=[3, 60], start=[0, 0], goal=[0, 10], unsafe=[], walk_starts=[], walk_counts=[],
             transfer={"starts": [[2, 0]], "goal": [2, 59]}),
     "transfer.goal: [2, 59] is 59 steps from transfer.starts[0] [2, 0]"),
    (_layout(name=".."), "field 'name' '..' is not allowed"),
    (_layout(name="."), "field 'name' '.' is not allowed"),
    (_layout(name="a/b"), "field 'name' 'a/b' is not allowed"),
    (_layout(name="bad\x00name"), "field 'name' 'bad\\x00name' is not allowed"),
    (_layout(name="x" * 101), "is not allowed: use 1-100 characters"),
    (_layout(unsafe=[[[[[[1]]]]]]), "unsafe[0]: expected a cell [row, col] of two integers"),
    (_layout(unsafe=list(range(100_000))), "unsafe: 100000 cells listed"),
])
def test_bad_layouts_are_one_line_naming_the_field(data, needle):
    from envs.gridworld import LayoutError, layout_from_dict

    with pytest.raises(LayoutError) as err:
        layout_from_dict(data)
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert len(str(err.value)) < 300


def test_a_goal_at_the_cap_is_accepted():
    from envs.gridworld import layout_from_dict

    layout_from_dict(_layout(shape=[1, 51], start=[0, 0], goal=[0, 50], unsafe=[], transfer=None, walk_starts=[],
                             walk_counts=[]))


@pytest.mark.parametrize("content, needle", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (b"\xff\xfe{}", "is not UTF-8 text"),
])
def test_layout_files_deep_or_not_utf8_are_one_line(content, needle, tmp_path):
    from envs.gridworld import LayoutError, load_layout

    path = tmp_path / "layout.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(LayoutError) as err:
        load_layout(path)
    assert needle in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_layout_named_dotdot_never_reaches_the_results_store(tmp_path):
    path = tmp_path / "dots.json"
    path.write_text(json.dumps(_layout(name="..")))
    out = bench("-m", "bench.run", "gridworld", "--layout", str(path), "--seeds", "1", "--methods", "fdvl",
                "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    assert "field 'name' '..' is not allowed" in one_line_error(out.stderr)
    assert not (tmp_path / "res").exists()


def test_a_goal_beyond_the_cap_via_the_cli_is_one_line_rc2(tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps(_layout(shape=[1, 60], start=[0, 0], goal=[0, 59], unsafe=[], transfer=None,
                                       walk_starts=[], walk_counts=[])))
    out = bench("-m", "bench.run", "gridworld", "--layout", str(path), "--seeds", "1", "--methods", "fdvl",
                "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    assert "episodes are cut at 50 steps" in one_line_error(out.stderr)


# ---------------------------------------------------------------- 5. bench.options.checks helpers: reading JSON,
# writing paths
@pytest.mark.parametrize("content, needle", [
    (None, "cannot be read: no such file or directory"),
    (b"\xff\xfe{}", "is not UTF-8 text (bad byte at offset 0)"),
    (b'{"lam": 0.4', "is not valid JSON"),
    (b"[" * 100_000 + b"]" * 100_000, "is nested too deeply"),
    (b"[" * 65 + b"]" * 65, "is nested too deeply (at most 64 levels are allowed)"),
    (b" " * 2000, "is larger than 1000 bytes"),
])
def test_read_json_is_one_line_naming_the_file(content, needle, tmp_path):
    from bench.options.checks import InputError, read_json, read_json_or_none

    path = tmp_path / "f.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_json(path, "config file", max_bytes=1000 if len(content or b"") == 2000 else 64 * 2**20)
    msg = str(err.value)
    assert msg.startswith(f"config file {str(path)!r}") and needle in msg and "\n" not in msg
    if len(content or b"") != 2000:
        assert read_json_or_none(path)[0] is None and needle in read_json_or_none(path)[1]


def test_read_json_reads_what_the_store_writes(tmp_path):
    import math

    from bench.options.checks import read_json
    from bench.records.store import dumps

    path = tmp_path / "record.json"
    path.write_text(dumps({"reward": -math.inf, "a": [[1, 2], [3]]}))
    assert read_json(path) == {"reward": -math.inf, "a": [[1, 2], [3]]}


def _readonly_dir(tmp_path) -> Path:
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        return ro / "out"
    probe = Path("/sys/idve-write-check")
    try:
        probe.mkdir()
    except OSError:
        return probe        # /sys refuses new entries even to root: a read-only stand-in
    probe.rmdir()
    pytest.skip("no read-only place to write to")


def test_check_output_dir_is_one_line_for_read_only_impossible_and_full(tmp_path, monkeypatch):
    from bench.options import checks as cli

    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(cli.OutputError, match=r"^cannot write .*afile/out: a parent is not a directory$"):
        cli.check_output_dir(afile / "out")
    ro = _readonly_dir(tmp_path)
    with pytest.raises(cli.OutputError, match=rf"^cannot write {ro}: (permission denied|operation not permitted|"
                                              rf"read-only file system)$"):
        cli.check_output_dir(ro)
    with pytest.raises(cli.OutputError, match="NUL byte"):
        cli.check_output_dir(tmp_path / "a\0b")
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    ok = cli.check_output_dir(tmp_path / "fine")
    assert ok.is_dir() and not list(ok.iterdir())          # the probe file is gone
    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(cli.OutputError, match=r"^cannot write .*full: no space left on device$"):
        cli.check_output_dir(tmp_path / "full")
    with pytest.raises(cli.OutputError, match=r"^cannot write .*t.json: no space left on device$"):
        cli.write_text_atomic(tmp_path / "t.json", "{}")
    assert not list((tmp_path).glob("*.tmp")) and not (tmp_path / "t.json").exists()   # nothing half-written


@pytest.mark.parametrize("value, ok", [(0.45, True), ("0.45", False), (True, False), (None, False), ([0.4], False)])
def test_config_number_takes_json_numbers_only(value, ok):
    import argparse

    from bench.options import checks as cli

    if ok:
        assert cli.config_number(value, "lam", cli.lam) == 0.45
    else:
        with pytest.raises(argparse.ArgumentTypeError, match="expected a JSON number"):
            cli.config_number(value, "lam", cli.lam)
    assert cli.config_number("-inf", "alpha", cli.alpha) == float("-inf")


# ---------------------------------------------------------------- 6. the command lines
GRID = ["gridworld", "--layout", "setting1", "--seeds", "1", "--methods", "fdvl"]


def test_results_store_on_an_impossible_path_is_one_line(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = bench("-m", "bench.run", *GRID, "--results", str(afile / "res"), "--out", str(tmp_path / "out"))
    assert out.returncode != 0
    assert "cannot write" in one_line_error(out.stderr) and "a parent is not a directory" in out.stderr


@pytest.mark.parametrize("where", ["impossible", "read-only"])
def test_out_on_a_read_only_or_impossible_path_is_one_line(where, tmp_path):
    if where == "impossible":
        (tmp_path / "afile").write_text("x")
        out_dir = tmp_path / "afile" / "out"
    else:
        out_dir = _readonly_dir(tmp_path)
    out = bench("-m", "bench.run", *GRID, "--results", str(tmp_path / "res"), "--out", str(out_dir),
                "--json", str(out_dir / "g.json"))
    assert out.returncode != 0
    assert f"cannot write {out_dir}" in one_line_error(out.stderr)


def test_a_non_utf8_record_is_reported_corrupt_and_the_rest_goes_on(tmp_path):
    res = tmp_path / "res"
    first = bench("-m", "bench.run", *GRID, "--seeds", "2", "--results", str(res), "--out", str(tmp_path / "out"))
    assert first.returncode == 0, first.stderr
    records = sorted(res.glob("runs/**/record.json"))
    assert len(records) == 2
    records[0].write_bytes(b"\xff\xfe" + records[0].read_bytes()[2:])
    status = bench("-m", "bench.run", "status", *GRID, "--seeds", "2", "--results", str(res), "--json")
    assert status.returncode == 0 and "Traceback" not in status.stderr, status.stderr
    assert json.loads(status.stdout)["corrupt"] == 1
    again = bench("-m", "bench.run", *GRID, "--seeds", "2", "--results", str(res), "--out", str(tmp_path / "out"))
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr
    assert json.loads(records[0].read_text())["status"] == "ok"       # rerun and rewritten


def test_a_string_for_a_float_in_a_config_file_is_refused(tmp_path):
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"lam": "0.45"}')
    out = bench("-m", "bench.run", *GRID, "--config", str(cfg), "--results", str(tmp_path / "res"),
                "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    msg = one_line_error(out.stderr)
    assert "lam" in msg and "expected a number" in msg
    assert not (tmp_path / "res").exists()


def test_a_deeply_nested_config_file_is_one_line(tmp_path):
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"lam": ' + "[" * 100_000 + "]" * 100_000 + "}")
    out = bench("-m", "bench.run", *GRID, "--config", str(cfg), "--results", str(tmp_path / "res"),
                "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    assert str(cfg) in one_line_error(out.stderr)


def _tiny_dataset(root: Path, seed: int = 0):
    import numpy as np

    from offline_data import mujoco as md

    rng = np.random.default_rng(seed)
    n = 400
    arrays = {"observations": rng.normal(size=(n, 3)), "actions": rng.normal(size=(n, 2)).astype(np.float32),
              "rewards": rng.normal(size=n), "costs": np.zeros(n), "next_observations": rng.normal(size=(n, 3)),
              "terminals": np.zeros(n, bool), "timeouts": np.zeros(n, bool), "episode_ids": np.repeat(np.arange(8), 50)}
    path = md.data_path("blocked-halfcheetah", "suboptimal", root)
    md.save_dataset(path, arrays, {"task": "blocked-halfcheetah", "kind": "suboptimal", "obs_dim": 3, "act_dim": 2})
    return path


def _zlib_flip(path: Path) -> bytes | None:
    """A single-byte flip of ``path`` that makes numpy's read raise zlib.error (the issue's 4 in 300)."""
    import zlib

    import numpy as np

    good = path.read_bytes()
    for pos in range(60, len(good), 7):
        data = bytearray(good)
        data[pos] ^= 0xFF
        path.write_bytes(bytes(data))
        try:
            with np.load(path, allow_pickle=False) as z:
                for k in z.files:
                    z[k]
        except zlib.error:
            return bytes(data)
        except Exception:  # noqa: BLE001  (other damage: already a DataError)
            pass
    path.write_bytes(good)
    return None


def test_a_bit_flipped_dataset_is_reported_damaged_in_one_line(tmp_path):
    pytest.importorskip("mujoco")
    path = _tiny_dataset(tmp_path / "data")
    if _zlib_flip(path) is None:
        pytest.skip("no single-byte flip of this file reaches zlib")
    out = bench("-m", "bench.data", "info", "--task", "blocked-halfcheetah", env={"IDVE_DATA": str(tmp_path / "data")})
    assert "Traceback" not in out.stderr and "zlib" not in out.stderr, out.stderr
    assert "damaged" in out.stdout + out.stderr and str(path) in out.stdout + out.stderr


def test_a_busy_result_is_counted_not_saved(capsys):
    from bench.execution.sweep import run_all

    def fn(spec):
        return {"status": "busy", "method": "m", "task": f"t{spec}", "holder": 42} if spec % 2 else {"status": "ok"}

    saved = []
    summary = run_all(fn, [0, 1, 2, 3], lambda s: True, lambda s, r: saved.append(s), jobs=1, label="x")
    assert saved == [0, 2]
    assert summary == {"ran": 2, "skipped": 0, "failed": 0, "busy": 2}
    assert "[x] m t1: another process (pid 42) is running it now" in capsys.readouterr().err


def test_a_sweep_shows_the_given_estimate_before_its_first_run_ends(capsys):
    from bench.execution.sweep import run_all

    left = iter([7200.0, None])         # runs 1/2 is not shown (one line a second at most)
    seen = []
    run_all(lambda s: {"status": "ok"}, [0, 1], lambda s: True, lambda s, r: None, jobs=1, label="x",
            estimate=lambda unfinished: seen.append(list(unfinished)) or next(left))
    assert seen == [[0, 1], []]          # what is still to come, each time
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("[x] runs")]
    assert "runs 0/2" in lines[0] and "ETA  7200s (from measured run times)" in lines[0]
    assert "runs 2/2" in lines[-1] and "ETA --" in lines[-1]       # None: the sweep's own rate (too soon here)


def _lock_holder_process(folder):
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from bench.records.run_shape import try_lock; h = try_lock(sys.argv[1]); "
         "print('held' if h else 'not', flush=True); sys.stdin.readline(); h.close(); print('released', flush=True); "
         "sys.stdin.read()", str(folder)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parent.parent)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_the_run_lock_is_exclusive_probed_without_locking_and_freed_by_release_or_death(tmp_path):
    import signal

    from bench.records.run_shape import lock_holder, try_lock

    folder = tmp_path / "run"
    holder = _lock_holder_process(folder)
    try:
        for _ in range(3):         # a probe (bench.run status) must not turn a worker away
            assert lock_holder(folder) == holder.pid
        assert try_lock(folder) is None
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "released"
        assert lock_holder(folder) is None        # released: its line is cleared while the process lives on
        mine = try_lock(folder)
        assert mine is not None and lock_holder(folder) is not None
        mine.close()
    finally:
        holder.communicate("")
    killed = _lock_holder_process(folder)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert lock_holder(folder) is None            # its line is left, but the process is gone
    with try_lock(folder) as again:
        assert again is not None


def test_a_busy_result_is_never_written_as_a_record(tmp_path):
    from bench.runs import continuous as cont

    run = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=str(tmp_path))
    with pytest.raises(ValueError, match="busy"):
        cont.save_record(run, {"status": "busy", "holder": 1})
    assert not run.path().exists()
