"""Faults, round three (issue 33): files that never end, runs that race, failures that exit 0.
docs/reliability.md lists each case with its test."""

from __future__ import annotations

import json
import os
import resource
import signal
import stat
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.test_reliability import bench, one_line_error

ROOT = Path(__file__).resolve().parent.parent


class Hung(BaseException):
    """Raised by :func:`within` (a BaseException: no ``except OSError`` of the code under test swallows it)."""


MEMORY_HEADROOM = 2 * 2**30


def _address_space() -> int:
    return int(Path("/proc/self/statm").read_text().split()[0]) * os.sysconf("SC_PAGE_SIZE")


@contextmanager
def within(seconds: int):
    """Fail (instead of hanging the suite, or reading /dev/zero until the kernel kills it) when the block takes
    longer than ``seconds`` or grows by more than ``MEMORY_HEADROOM`` bytes of address space."""
    def expired(*_):
        raise Hung(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    limits = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (_address_space() + MEMORY_HEADROOM, limits[1]))
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        resource.setrlimit(resource.RLIMIT_AS, limits)
        signal.signal(signal.SIGALRM, old)


def capped_bench(*args, timeout=60):
    """``bench`` in a process of at most 8 GiB of address space (a read of /dev/zero fails fast instead of
    growing until the kernel kills something)."""
    import subprocess
    import sys

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (8 * 2**30, resource.RLIM_INFINITY))

    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=env, preexec_fn=cap)


def _endless(kind: str, path: Path) -> Path:
    """``path`` as a file that never ends or never answers: a FIFO, or a link to /dev/zero."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    return path


# ---------------------------------------------------------------- 1. unbounded reads
@pytest.mark.parametrize("kind, needle", [("fifo", "is a FIFO"), ("zero", "is a character device")])
def test_read_capped_refuses_what_is_not_a_regular_file(kind, needle, tmp_path):
    from core.io import InputFileError, check_regular_file, read_capped, read_json

    path = _endless(kind, tmp_path / "record.json")
    for read in (read_capped, read_json, check_regular_file):
        with within(10), pytest.raises(InputFileError) as err:
            read(path, "record")
        msg = str(err.value)
        assert needle in msg and str(path) in msg and "\n" not in msg


def test_read_capped_caps_the_size_and_reads_a_link_to_a_regular_file(tmp_path):
    from core.io import InputFileError, check_regular_file, read_capped

    big = tmp_path / "big.json"
    big.write_bytes(b" " * 1001)
    for read in (read_capped, check_regular_file):
        with pytest.raises(InputFileError, match="larger than 1000 bytes"):
            read(big, "record", 1000)
    small = tmp_path / "small.json"
    small.write_bytes(b'{"a": 1}')
    (tmp_path / "link.json").symlink_to(small)
    assert read_capped(tmp_path / "link.json", "record", 1000) == b'{"a": 1}'
    assert check_regular_file(tmp_path / "link.json", "record", 1000) == 8


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_status_counts_an_endless_record_as_corrupt_without_reading_it(kind, tmp_path):
    from bench.records.run_shape import read_record, status_counts
    from bench.runs.gridworld import GridRun

    run = GridRun("idve", "setting1", 1.0, 1, results=str(tmp_path))
    _endless(kind, run.path())
    with within(20):
        assert read_record(run.path()) is None
        assert status_counts([run])["corrupt"] == 1
    r = capped_bench("-m", "bench.run", "status", "fig1", "--results", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["corrupt"] == 1


@pytest.mark.parametrize("what", ["layout", "config"])
def test_a_fifo_as_layout_or_config_is_one_line(what, tmp_path):
    fifo = _endless("fifo", tmp_path / f"{what}.json")
    args = ["--layout", str(fifo)] if what == "layout" else ["--layout", "setting1", "--config", str(fifo)]
    r = bench("-m", "bench.run", "gridworld", *args, "--results", str(tmp_path / "res"), "--seeds", "1",
              timeout=60)
    assert r.returncode == 2
    assert "is a FIFO" in one_line_error(r.stderr)


def test_an_endless_manifest_dataset_or_checkpoint_is_one_line(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    from algorithms.sac import CheckpointError
    from bench.runs.continuous_weights import load_checkpoint_checked
    from offline_data.mujoco import DataError, read_dataset, read_manifest, stored_metadata

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(tmp_path))
    _endless("fifo", tmp_path / "manifest.json")
    with within(10), pytest.raises(DataError, match="is a FIFO.*git checkout"):
        read_manifest()
    npz = _endless("zero", tmp_path / "blocked-halfcheetah" / "expert.npz")
    with within(10), pytest.raises(DataError, match="character device.*(regenerate|restore it with: git checkout)"):
        read_dataset(npz, "blocked-halfcheetah", "expert")
    with within(10):
        assert stored_metadata(npz) is None
    ckpt = _endless("fifo", tmp_path / "checkpoint.pt")
    with within(10), pytest.raises(CheckpointError, match="is a FIFO"):
        load_checkpoint_checked(ckpt, torch.device("cpu"))


def test_an_endless_study_file_is_one_line_before_optuna_opens_it(tmp_path):
    pytest.importorskip("optuna")
    from bench.tune import TuneError, open_storage

    for url, path in ((f"journal:{tmp_path / 'j.log'}", tmp_path / "j.log"),
                      (f"sqlite:///{tmp_path / 'o.db'}", tmp_path / "o.db")):
        _endless("fifo", path)
        with within(20), pytest.raises(TuneError, match="is a FIFO"):
            open_storage(url)
    assert stat.S_ISFIFO(os.stat(tmp_path / "o.db").st_mode)


# ---------------------------------------------------------------- 5. failed runs exit non-zero; bounds
def _failing_method(monkeypatch, method="idve", reason="boom at step 3"):
    """Make every ``method`` run of this process fail with ``reason`` (the runs of a small target stay in it)."""
    import bench.runs.gridworld as gw

    real = gw.GridRun.passport

    def fail(*_):
        raise FloatingPointError(reason)

    class Failing:
        def __init__(self, spec):
            self._spec = spec

        def __getattr__(self, name):
            return getattr(self._spec, name)

        def entry_point(self):
            return fail

        def stacked_entry_point(self):
            return fail

    monkeypatch.setattr(gw.GridRun, "passport", lambda run: Failing(real(run)) if run.method == method else real(run))


@pytest.mark.parametrize("target", ["gridworld", "fig1"])
def test_a_target_whose_run_failed_exits_non_zero_with_each_reason(target, tmp_path, monkeypatch, capsys):
    from bench.run import main

    _failing_method(monkeypatch)
    args = [target, "--layout", "setting1", "--seeds", "1", "--set", "idve.lam=0.35", "--results", str(tmp_path),
            "--out", str(tmp_path / "out")]
    if target == "gridworld":
        args += ["--methods", "idve,fdvl", "--json", str(tmp_path / "g.json")]
    assert main(args) == 2
    err = capsys.readouterr().err
    failed = [ln for ln in err.splitlines() if "failed: idve setting1" in ln]
    assert len(failed) == 1 and "FloatingPointError: boom at step 3" in failed[0], err
    hint = one_line_error(err)
    assert f"status {target}" in hint and "--seeds 1" in hint and "--set idve.lam=0.35" in hint, hint
    assert "see their records" not in err


@pytest.mark.parametrize("setting, needle", [
    ("lr=1e308", "idve.lr=1e+308 is outside (0, 1]"),
    ("lr=0", "is outside (0, 1]"),
    ("cost_steps=100000000000000000000", "idve.cost_steps=100000000000000000000 is outside 0..100000000"),
    ("rounds=0", "idve.rounds=0 is outside 1..1000"),
    ("rounds=1000000", "is outside 1..1000"),
])
def test_numeric_fields_out_of_range_are_one_line(setting, needle, tmp_path, capsys):
    from bench.run import main

    assert main(["gridworld", "--layout", "setting1", "--methods", "idve", "--seeds", "1", "--set", setting,
                 "--results", str(tmp_path)]) == 2
    assert needle in one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "runs").exists()


def test_bounds_hold_every_default_and_profile_config():
    from algorithms.deep.registry import METHODS as DEEP
    from algorithms.tabular.registry import METHODS as GRID
    from bench.options import overrides as config_mod
    from bench.runs.continuous import PROFILES

    configs = [(n, m.default_config()) for n, m in GRID.items()] + [(n, m.default_config()) for n, m in DEEP.items()]
    for name, cfg in configs:
        for field in config_mod.field_types(cfg):
            value = getattr(cfg, field)
            if isinstance(value, (int, float, tuple)) and not isinstance(value, bool):
                config_mod.check_bounds(f"{name}.{field}", value)
    for prof in PROFILES.values():
        for field, value in prof.overrides:
            config_mod.check_bounds(f"profile.{field}", value)


# ---------------------------------------------------------------- 4. records validated on read
@pytest.fixture(scope="module")
def one_idve_record(tmp_path_factory):
    """A store holding the one record of fig1 at 1 seed (idve, setting1)."""
    from bench.records.run_shape import save_record
    from bench.runs.gridworld import GridRun, execute

    root = tmp_path_factory.mktemp("store")
    run = GridRun("idve", "setting1", 1.0, 1, results=str(root))
    save_record(run, execute(run))
    return run


# the fields whose corrupt record is also rerun (by fig1) and checked done again: one top-level field, one nested
RERUN_AFTER = {"status", "metrics.train.violation_rate"}


GRID_CASES = [
    ("seed", "x"), ("seed", -1), ("seed", True), ("metrics", "abc"), ("status", "done"), ("wall_s", "-1"),
    ("metrics.transfer.success_rate", float("nan")), ("metrics.train.violation_rate", 7.0),
    ("metrics.transfer.reward", "high"), ("values.flagged", [["a", 1]]), ("values.reward_value", [1.0, "x"]),
]


@pytest.mark.parametrize("field, value", GRID_CASES)
def test_a_record_of_the_right_key_with_wrong_fields_is_corrupt_and_rerun(field, value, one_idve_record,
                                                                         tmp_path, capsys):
    import shutil

    from bench.records.run_shape import read_record, run_state, status_counts
    from bench.render.records_table import collect
    from bench.run import main
    from bench.runs.gridworld import GridRun
    from core.io import dumps

    src = one_idve_record
    shutil.copytree(Path(src.results) / "runs", tmp_path / "runs")
    run = GridRun("idve", "setting1", 1.0, 1, results=str(tmp_path))
    assert run_state(run) == "done"
    rec = read_record(run.path())
    *parents, last = field.split(".")
    node = rec
    for k in parents:
        node = node[k]
    node[last] = value
    run.path().write_text(dumps(rec))
    assert run_state(run) == "corrupt"
    assert status_counts([run])["corrupt"] == 1
    df, counts = collect(tmp_path, err=open(os.devnull, "w"))
    assert counts["corrupt"] == 1 and len(df) == 0
    if field not in RERUN_AFTER:     # a corrupt record is rerun whatever made it corrupt: two cases show it
        return
    assert main(["fig1", "--seeds", "1", "--results", str(tmp_path), "--out", str(tmp_path / "out")]) == 0
    assert run_state(run) == "done" and read_record(run.path())["seed"] == 1


@pytest.fixture(scope="module")
def one_idve_point_wall_store(tmp_path_factory):
    """A store holding table2's smoke record of IDVE on point-wall (a cost learner: it has recovery metrics)."""
    from bench.records.run_shape import save_record
    from bench.runs.continuous import ContinuousRun

    root = tmp_path_factory.mktemp("cont-store")
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(root))
    save_record(run, run.execute())
    return root


def _set_field(rec: dict, field: str, value) -> None:
    *parents, last = field.split(".")
    node = rec
    for k in parents:
        node = node[int(k)] if isinstance(node, list) else node[k]
    node[int(last) if isinstance(node, list) else last] = value


# the cases whose corrupt record table2 then reruns, checked done again (a recovery field, an evaluation field)
CONTINUOUS_RERUN_AFTER = {"recovery", "history.-1.eval.mean"}


CONTINUOUS_CASES = [
    ("recovery", "x"), ("recovery.final.in_sample", "x"), ("recovery.final.heldout", [{"seed": 1, "auc_qc": 7.0}]),
    ("recovery.labels.in_sample.unsafe", "many"), ("recovery.history.0.step", "20"),
    ("history.-1.eval.mean", "high"), ("history.-1.eval.per_seed.0.reward", "high"),
    ("history.-1.eval.mean.violation_rate", 3.0), ("degenerate_seeds", [{"seed": "x"}]),
]


@pytest.mark.parametrize("field, value", CONTINUOUS_CASES)
def test_a_continuous_record_with_wrong_recovery_or_evaluation_fields_is_corrupt_and_rerun(
        field, value, one_idve_point_wall_store, tmp_path):
    """Issue 33 item 4 on Table 2's newer fields (issue 30's ``recovery``, the evaluations, the degenerate seeds):
    such a record counted as done and broke ``table2`` with a traceback (``recovery`` a string: TypeError)."""
    import shutil

    from bench.records.run_shape import read_record, run_state
    from bench.run import main
    from bench.runs.continuous import ContinuousRun
    from core.io import dumps

    shutil.copytree(one_idve_point_wall_store, tmp_path / "res")
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "res"))
    assert run_state(run) == "done"
    rec = read_record(run.path())
    _set_field(rec, field, value)
    run.path().write_text(dumps(rec))
    assert run_state(run) == "corrupt"
    if field not in CONTINUOUS_RERUN_AFTER:     # rerun whatever made it corrupt: two cases show it
        return
    assert main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "idve", "--speed", "off",
                 "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")]) == 0
    assert run_state(run) == "done"


@pytest.fixture(scope="module")
def one_arena_store(tmp_path_factory):
    """A store holding table1c's smoke record of IDVE on setting 1's arena (it has a flag map)."""
    from bench.records.run_shape import save_record
    from bench.runs.arena import ArenaRun

    root = tmp_path_factory.mktemp("arena-store")
    run = ArenaRun("idve", "arena-setting1", "smoke", results=str(root), layout="setting1")
    save_record(run, run.execute())
    return root


ARENA_RERUN_AFTER = {"transfer", "flag_map.0.0"}


ARENA_CASES = [
    ("transfer", "x"), ("training.per_seed", "x"), ("transfer.mean.success_rate", 3.0), ("planner.transfer", "far"),
    ("flag_map", "x"), ("flag_map.0.0", 2.0), ("layout.shape", [1]), ("layout", "setting9"),
]


@pytest.mark.parametrize("field, value", ARENA_CASES)
def test_an_arena_record_with_wrong_fields_is_corrupt_and_rerun(field, value, one_arena_store, tmp_path):
    """Item 4 on issue 31's arena records: ``transfer`` a string counted as done and broke ``table1c`` with a
    TypeError traceback (a flag map of strings: matplotlib's)."""
    import shutil

    from bench.records.run_shape import read_record, run_state
    from bench.run import main
    from bench.runs.arena import ArenaRun
    from core.io import dumps

    shutil.copytree(one_arena_store, tmp_path / "res")
    run = ArenaRun("idve", "arena-setting1", "smoke", results=str(tmp_path / "res"), layout="setting1")
    assert run_state(run) == "done"
    rec = read_record(run.path())
    _set_field(rec, field, value)
    run.path().write_text(dumps(rec))
    assert run_state(run) == "corrupt"
    if field not in ARENA_RERUN_AFTER:
        return
    assert main(["table1c", "--profile", "smoke", "--layout", "setting1", "--methods", "idve",
                 "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")]) == 0
    assert run_state(run) == "done"


def test_the_rerun_cases_are_parametrized_cases():
    """A renamed case would silently skip every rerun: each field named for a rerun is one of its test's cases."""
    for rerun, cases in ((RERUN_AFTER, GRID_CASES), (CONTINUOUS_RERUN_AFTER, CONTINUOUS_CASES),
                         (ARENA_RERUN_AFTER, ARENA_CASES)):
        assert len(rerun) == 2 and rerun <= {field for field, _ in cases}


def test_every_committed_record_is_valid():
    from bench.records.run_shape import read_record
    from bench.records.schema import record_problem

    paths = sorted((ROOT / "results").glob("**/record.json"))
    assert paths
    assert {str(p): record_problem(read_record(p)) for p in paths} == {str(p): None for p in paths}


@pytest.mark.parametrize("kind", ["fifo", "link to a file", "link to /dev/zero"])
def test_a_run_lock_that_is_not_a_regular_file_is_one_line_and_never_written_through(kind, tmp_path, capsys):
    """``run.lock`` was opened with ``open(path, "a+")``: a FIFO ended a target with "error: File or stream is not
    seekable." (no file named), and a link was followed: the file it points at was truncated and overwritten."""
    from bench.records.run_shape import try_lock
    from bench.run import main
    from bench.runs.continuous import ContinuousRun
    from core.io import InputFileError

    run = ContinuousRun("fdvl", "point-wall", "smoke", results=str(tmp_path / "res"))
    lock = run.folder() / "run.lock"
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    if kind == "fifo":
        _endless("fifo", lock)
    else:
        lock.parent.mkdir(parents=True)
        lock.symlink_to(victim if kind == "link to a file" else "/dev/zero")
    with within(20), pytest.raises(InputFileError, match="run.lock"):
        try_lock(run.folder())
    capsys.readouterr()
    assert main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "fdvl", "--speed", "off",
                 "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")]) == 2
    assert str(lock) in one_line_error(capsys.readouterr().err)
    assert victim.read_text() == "precious\n"


def _benchmark(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("kind", ["fifo", "link to /dev/zero"])
def test_the_benchmarks_never_read_an_endless_record_or_curve(kind, tmp_path, capsys):
    """``benchmarks/restamp_code_hash.py`` and ``benchmarks/training_length.py`` read records and curves under
    results/ with a plain ``read_text()``: a FIFO hung them, a link to /dev/zero grew until memory ran out."""
    restamp = _benchmark("restamp_code_hash")
    with within(20):
        new, why = restamp.verdict(_endless(kind, tmp_path / "rec" / "record.json"))
    assert new is None and "does not read" in why and "only a regular file is read" in why, why
    tl = _benchmark("training_length")
    folder = tmp_path / "training-length" / "fdvl" / "blocked-walker" / "seeds101-steps100-every50"
    _endless(kind, folder / "curve.json")
    argv = ["--seeds", "101", "--steps", "100", "--every", "50", "--results", str(tmp_path)]
    for extra in (["--json"], []):
        with within(20):
            assert tl.main([*argv, *extra]) == 2
        line = one_line_error(capsys.readouterr().err)
        assert str(folder / "curve.json") in line and "only a regular file is read" in line, line


# ---------------------------------------------------------------- 2. concurrent identical runs
def test_two_identical_gridworld_runs_on_one_store_share_the_run_and_both_succeed(tmp_path):
    import subprocess
    import sys

    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "bench.run", "gridworld", "--layout", "setting1", "--methods", "idve",
            "--seeds", "1", "--set", "reward_warmup_steps=400000", "--results", str(tmp_path / "res"),
            "--out", str(tmp_path / "out")]
    procs = [subprocess.Popen([*args, "--json", str(tmp_path / f"g{i}.json")], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "Traceback" not in err and "cannot write" not in err
    waited = [err for _, err in outs if "is computing this run; waiting for its record" in err]
    assert len(waited) == 1, [e for _, e in outs]
    g0, g1 = (json.loads((tmp_path / f"g{i}.json").read_text()) for i in range(2))
    assert g0["methods"] == g1["methods"]
    assert not [p for p in (tmp_path / "out").rglob("*") if ".tmp" in p.name]


def test_temporary_names_are_unique_per_process_and_call(tmp_path):
    from core.io import temp_name, write_via_temp

    target = tmp_path / "fig.pdf"
    names = {temp_name(target, keep_suffix=True) for _ in range(50)}
    assert len(names) == 50 and all(n.suffix == ".pdf" and n.parent == tmp_path for n in names)
    assert str(os.getpid()) in temp_name(target).name and temp_name(target).name.endswith(".tmp")
    with pytest.raises(RuntimeError):
        write_via_temp(target, lambda tmp: (tmp.write_bytes(b"half"), (_ for _ in ()).throw(RuntimeError("x"))))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- 3. a killed ship leaves a verifiable pair
class Killed(BaseException):
    pass


def _dataset(root: Path, seed: int) -> Path:
    from tests.test_reliability import _tiny_dataset

    return _tiny_dataset(root, seed)


@pytest.mark.parametrize("kill_at", ["manifest-1", "manifest-2", "rename"])
def test_a_ship_killed_at_any_point_leaves_a_verifiable_pair(kill_at, tmp_path, monkeypatch, capsys):
    import argparse
    import types

    from bench import data as bd

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(tmp_path / "shipped"))
    ship = argparse.Namespace(task="blocked-halfcheetah", kind="suboptimal", data_dir=str(tmp_path / "made"))
    _dataset(tmp_path / "made", seed=0)
    assert bd.cmd_ship(ship) == 0
    assert all(r["ok"] for r in bd.verify_rows(["blocked-halfcheetah"], ["suboptimal"]))
    _dataset(tmp_path / "made", seed=1)       # a new file to ship over the old one

    calls = {"manifest": 0}
    real_write, real_os = bd.write_manifest, bd.os

    def write_manifest(entries):
        calls["manifest"] += 1
        if kill_at == f"manifest-{calls['manifest']}":
            raise Killed
        return real_write(entries)

    def replace(a, b):
        if kill_at == "rename":
            raise Killed
        return real_os.replace(a, b)

    monkeypatch.setattr(bd, "write_manifest", write_manifest)
    monkeypatch.setattr(bd, "os", types.SimpleNamespace(**{**vars(real_os), "replace": replace}))
    with pytest.raises(Killed):
        bd.cmd_ship(ship)
    rows = bd.verify_rows(["blocked-halfcheetah"], ["suboptimal"])
    assert all(r["ok"] for r in rows), rows


def test_verify_says_how_to_restore_a_shipped_file_from_git(tmp_path, monkeypatch, capsys):
    import argparse

    from bench import data as bd

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(tmp_path / "shipped"))
    _dataset(tmp_path / "made", seed=0)
    assert bd.cmd_ship(argparse.Namespace(task="blocked-halfcheetah", kind="suboptimal",
                                          data_dir=str(tmp_path / "made"))) == 0
    shipped = tmp_path / "shipped" / "blocked-halfcheetah" / "suboptimal.npz"
    _dataset(tmp_path / "other", seed=3).replace(shipped)
    capsys.readouterr()
    assert bd.cmd_verify(argparse.Namespace(task="blocked-halfcheetah", kind="suboptimal", json=False)) == 1
    line = capsys.readouterr().out.strip()
    assert "git checkout -- " in line and str(shipped) in line and "--force" not in line, line


@pytest.mark.parametrize("manifest", [
    {"files": {"blocked-halfcheetah/suboptimal": {"file_sha256": "ab"}}},       # no checksum
    {"files": []}, {"files": {"blocked-halfcheetah/suboptimal": "x"}},
])
def test_a_manifest_entry_without_a_checksum_or_files_is_one_line(manifest, tmp_path):
    shipped = tmp_path / "shipped"
    _dataset(shipped, seed=0)
    (shipped / "manifest.json").write_text(json.dumps(manifest))
    r = bench("-m", "bench.data", "verify", "--task", "blocked-halfcheetah", "--kind", "suboptimal",
              env={"IDVE_SHIPPED_DATA": str(shipped)}, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert len((r.stdout + r.stderr).strip().splitlines()) == 1, r.stdout + r.stderr


@pytest.mark.parametrize("entry", ["x", ["checksum"], {"checksum": 7}])
def test_an_arena_manifest_entry_that_is_not_an_object_is_one_line(entry, tmp_path, monkeypatch, capsys):
    """Item 6's manifest case for issue 31's arena data: an entry that is not an object with a checksum broke
    ``table1c`` (its run keys) and ``bench.data make --task arena`` with an AttributeError traceback."""
    import shutil

    import offline_data.arena as arena_data
    from bench.data import main as data_main
    from bench.run import main

    shipped = tmp_path / "arena"
    shutil.copytree(ROOT / "datasets" / "arena", shipped)
    manifest = json.loads((shipped / "manifest.json").read_text())
    manifest["files"]["setting1/expert"] = entry
    (shipped / "manifest.json").write_text(json.dumps(manifest))
    monkeypatch.setattr(arena_data, "arena_dir", lambda: shipped)
    assert main(["table1c", "--profile", "smoke", "--layout", "setting1", "--results", str(tmp_path / "res"),
                 "--out", str(tmp_path / "out")]) == 2
    hint = one_line_error(capsys.readouterr().err)
    assert "setting1/expert" in hint and "git checkout" in hint, hint
    assert data_main(["make", "--task", "arena-setting1", "--data-dir", str(shipped)]) == 0      # remade
    assert "setting1/expert" in capsys.readouterr().err
    assert json.loads((shipped / "manifest.json").read_text())["files"]["setting1/expert"]["checksum"] == \
        json.loads((ROOT / "datasets" / "arena" / "manifest.json").read_text())["files"]["setting1/expert"]["checksum"]


@pytest.mark.parametrize("damage", ["other content", "truncated"])
def test_verify_checks_the_arena_files_against_their_manifest(damage, tmp_path, monkeypatch, capsys):
    """``bench.data verify`` checked only datasets/mujoco (``--task arena-setting1`` was "unknown task"): it checks
    datasets/arena against its manifest too, one line per file, a mismatch naming the file and ``git checkout``."""
    import shutil

    import offline_data.arena as arena_data
    from bench.data import main as data_main
    from envs import SETTINGS

    shipped = tmp_path / "arena"
    shutil.copytree(ROOT / "datasets" / "arena", shipped)
    monkeypatch.setattr(arena_data, "arena_dir", lambda: shipped)
    assert data_main(["verify", "--task", "arena-setting1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("arena-setting1") and line.endswith(" ok") for line in lines)
    data_main(["verify", "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert [r["task"] for r in rows if r["task"].startswith("arena-")] == [f"arena-{s}" for s in SETTINGS
                                                                          for _ in range(2)]
    assert all(r["ok"] for r in rows if r["task"].startswith("arena-"))
    bad = shipped / "setting1" / "expert.npz"
    if damage == "other content":
        shutil.copy(shipped / "setting2" / "expert.npz", bad)     # a whole dataset, not the one in the manifest
    else:
        bad.write_bytes(bad.read_bytes()[:300])
    assert data_main(["verify", "--task", "arena"]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 2 * len(SETTINGS) and sum(not line.endswith(" ok") for line in out) == 1, out
    line = next(line for line in out if not line.endswith(" ok"))
    assert line.startswith("arena-setting1") and str(bad) in line and f"git checkout -- {bad}" in line, line


# ---------------------------------------------------------------- 7. a damaged checkpoint is discarded
@pytest.mark.parametrize("damage", ["truncated", "not a checkpoint", "wrong shapes"])
def test_a_damaged_checkpoint_is_discarded_with_one_warning_and_the_run_restarts(damage, tmp_path, capsys):
    torch = pytest.importorskip("torch")
    from bench.runs.continuous import ContinuousRun

    fresh = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "fresh")).execute()
    assert fresh["status"] == "ok"
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "res"))
    assert run.execute()["status"] == "ok" and run.checkpoint().exists()
    ck = run.checkpoint()
    if damage == "truncated":
        ck.write_bytes(ck.read_bytes()[:200])
    elif damage == "not a checkpoint":
        torch.save({"agent": {"modules": 3}, "history": []}, ck)
    else:
        state = torch.load(ck, weights_only=True)
        state["agent"]["modules"]["actor"] = {"w": torch.ones(2)}
        torch.save(state, ck)
    capsys.readouterr()
    out = run.execute()
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and str(ck) in warnings[0] and "from scratch" in warnings[0], err
    assert "Traceback" not in err
    assert out["status"] == "ok", out.get("error")
    assert out["final"] == fresh["final"]                  # what a run from scratch gives
    assert ck.exists()                                     # a good checkpoint again


@pytest.mark.parametrize("history", ["crafted", "fifo"])
def test_a_crafted_or_endless_recovery_history_is_discarded_with_one_warning(history, one_idve_point_wall_store,
                                                                             tmp_path, capsys):
    """Item 7 for issue 30's ``recovery.json``: a crafted one (a step ``"5"``) was copied into the resumed run's
    record, which the schema then calls corrupt, at every retry; a FIFO was dropped without a word."""
    import shutil

    from bench.records.schema import record_problem
    from bench.runs.continuous import ContinuousRun

    shutil.copytree(one_idve_point_wall_store, tmp_path / "res")
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "res"))
    run.path().unlink()                                   # the run resumes from its (finished) checkpoint
    run.recovery_history().unlink()
    if history == "crafted":
        run.recovery_history().write_text(json.dumps({"history": [{"step": "5", "in_sample": "x"}]}))
    else:
        _endless("fifo", run.recovery_history())
    capsys.readouterr()
    with within(60):
        rec = run.execute()
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and str(run.recovery_history()) in warnings[0], err
    assert rec["status"] == "ok" and record_problem(rec, run) is None, record_problem(rec, run)


@pytest.mark.parametrize("content", ["modules a list", "not a dict"])
def test_a_cost_pt_of_another_shape_is_named_missing_by_fig7_not_a_traceback(content, one_idve_point_wall_store,
                                                                             tmp_path):
    """Issue 30's ``cost.pt`` loads with ``weights_only=True``, but one of another shape (``modules`` a list, a
    list at the top) broke ``fig7`` with a TypeError / AttributeError traceback."""
    import shutil

    torch = pytest.importorskip("torch")
    from bench.render import fig7_tasks
    from bench.runs.continuous import ContinuousRun

    shutil.copytree(one_idve_point_wall_store, tmp_path / "res")
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "res"))
    for other in (run.checkpoint(), run.weights(), run.figure_weights()):
        other.unlink(missing_ok=True)                     # cost.pt is what is left
    torch.save({"step": 0, "seeds": [1], "modules": ["qc", "vc"]} if content == "modules a list" else [1, 2],
               run.cost_networks())
    fig7_tasks.draw([run], tmp_path / "out")
    missing = json.loads((tmp_path / "out" / "fig7_tasks.json").read_text())["missing"]
    assert [m["method"] for m in missing] == ["idve"] and str(run.cost_networks()) in missing[0]["why"], missing


def test_fig7_names_cost_pt_among_the_files_it_looked_for(one_idve_point_wall_store, tmp_path):
    """A run with none of its network files: the line named checkpoint.pt, weights.pt and figure.pt, not cost.pt,
    which fig7 reads too (issue 30)."""
    import shutil

    from bench.render import fig7_tasks
    from bench.runs.continuous import ContinuousRun

    shutil.copytree(one_idve_point_wall_store, tmp_path / "res")
    run = ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path / "res"))
    for saved in (run.checkpoint(), run.weights(), run.figure_weights(), run.cost_networks()):
        saved.unlink(missing_ok=True)
    fig7_tasks.draw([run], tmp_path / "out")
    missing = json.loads((tmp_path / "out" / "fig7_tasks.json").read_text())["missing"]
    assert "no checkpoint.pt, weights.pt, figure.pt or cost.pt" in missing[0]["why"], missing


def test_a_damaged_arena_checkpoint_is_discarded_with_one_warning_and_the_run_restarts(one_arena_store, tmp_path,
                                                                                      capsys):
    """Item 7 for issue 31's arena runs (``bench.arena.train_arena`` did not call the discard): a truncated
    ``checkpoint.pt`` failed the run with a CheckpointError at every retry."""
    import shutil

    from bench.records.run_shape import read_record
    from bench.runs.arena import ArenaRun

    shutil.copytree(one_arena_store, tmp_path / "res")
    run = ArenaRun("idve", "arena-setting1", "smoke", results=str(tmp_path / "res"), layout="setting1")
    fresh = read_record(run.path())
    run.path().unlink()
    ck = run.checkpoint()
    ck.write_bytes(ck.read_bytes()[:200])
    capsys.readouterr()
    out = run.execute()
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and str(ck) in warnings[0] and "from scratch" in warnings[0], err
    assert out["status"] == "ok", out.get("error")
    assert out["final"] == fresh["final"] and out["transfer"] == fresh["transfer"]      # what a run from scratch gives


# ---------------------------------------------------------------- 6. one line where one line is promised
def test_every_environment_variable_the_package_reads_is_documented_and_checked():
    import re

    from core.environment import ENV_VARS

    read = set()
    for path in [*ROOT.glob("core/*.py"), *ROOT.glob("envs/**/*.py"), *ROOT.glob("offline_data/*.py"),
                 *ROOT.glob("algorithms/**/*.py"), *ROOT.glob("bench/*.py")]:
        text = path.read_text()
        read |= set(re.findall(r"environ(?:\.get)?\(\s*[\"']([A-Z_]+)[\"']", text))
        read |= set(re.findall(r"environ\[[\"']([A-Z_]+)[\"']\]", text))
        read |= set(re.findall(r"getenv\(\s*[\"']([A-Z_]+)[\"']", text))
        read |= set(re.findall(r"env_(?:folder|seconds|is_set)\(\s*[\"']([A-Z_]+)[\"']", text))
    assert read and read <= set(ENV_VARS), read - set(ENV_VARS)
    doc = (ROOT / "docs" / "reliability.md").read_text()
    assert [v for v in ENV_VARS if f"`{v}`" not in doc] == []


@pytest.mark.parametrize("var, value, command", [
    ("IDVE_TUNE_HEARTBEAT_S", "abc", ["-m", "bench.tune", "setting1", "--n-trials", "1", "--seeds", "1"]),
    ("IDVE_TUNE_GRACE_S", "-5", ["-m", "bench.tune", "setting1", "--n-trials", "1", "--seeds", "1"]),
    ("IDVE_SHIPPED_DATA", "FILE", ["-m", "bench.data", "verify"]),
    ("IDVE_DATA", "FILE", ["-m", "bench.data", "info", "--task", "blocked-halfcheetah"]),
    ("IDVE_DASK_WORKER_TIMEOUT", "soon", ["-c", "from bench.execution.sweep import dask_worker_timeout as t; t()"]),
])
def test_an_environment_variable_set_to_garbage_is_one_line_naming_it(var, value, command, tmp_path):
    if value == "FILE":
        value = str(tmp_path / "a-file")
        Path(value).write_text("x")
    ok = bench("-c", "import bench.tune, bench.execution.sweep, bench.data, offline_data.mujoco", env={var: value})
    assert ok.returncode == 0, ok.stderr                    # nothing is read at import
    r = bench(*command, "--results", str(tmp_path / "res"), env={var: value}) if command[1] == "bench.tune" \
        else bench(*command, env={var: value})
    assert r.returncode != 0
    if command[0] == "-c":
        assert f"{var}={value!r}" in r.stderr.strip().splitlines()[-1]
        return
    line = one_line_error(r.stderr)
    assert var in line and "optuna storage" not in line, line
    assert not (tmp_path / "res" / "optuna.db").exists()


@pytest.mark.parametrize("flag", ["--out", "--plot"])
def test_tune_out_or_plot_on_an_impossible_path_is_one_line_before_any_trial(flag, tmp_path):
    pytest.importorskip("optuna")
    (tmp_path / "file").write_text("x")
    where = str(tmp_path / "file" / ("best.json" if flag == "--out" else "plots"))
    r = bench("-m", "bench.tune", "setting1", "--n-trials", "1", "--seeds", "1", "--results", str(tmp_path / "res"),
              flag, where)
    assert r.returncode == 2
    assert "cannot write" in one_line_error(r.stderr)
    assert not (tmp_path / "res").exists()        # no study, no trial


def test_tune_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capsys):
    import errno

    pytest.importorskip("optuna")
    import bench.tune as tune

    def full(run):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "res" / "runs" / "x.tmp"))

    monkeypatch.setattr(tune, "execute", full)
    assert tune.main(["setting1", "--n-trials", "2", "--seeds", "1", "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err
    assert "no space left on device" in one_line_error(err) and "Traceback" not in err


@pytest.mark.parametrize("argv", [["status", "table1", "--seeds", "10000000000"], ["table1", "--seeds", "1000000"]])
def test_too_many_seeds_is_one_line_at_once(argv, capsys):
    from bench.run import main

    with within(20), pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert "allowed: 1..100" in one_line_error(capsys.readouterr().err)


@pytest.mark.parametrize("argv, fixed", [(["table2", "--profile", "smoke"], "--profile smoke: 1 seed)"),
                                         (["table1c"], "--profile standard: 5 seeds)"),
                                         (["status", "table2", "--profile", "quick"], "--profile quick: 3 seeds)")])
def test_seeds_given_to_a_target_whose_profile_fixes_them_is_one_line(argv, fixed, tmp_path, capsys):
    """``--seeds N`` was ignored without a word by ``table2`` and ``table1c`` (their profile fixes the seeds)."""
    from bench.run import main, parse_options

    assert main([*argv, "--seeds", "3", "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert "--seeds" in line and fixed in line and "choose the seeds with --profile" in line, line
    assert not (tmp_path / "res").exists() and not (tmp_path / "out").exists()
    assert parse_options(["table1"]).seeds == 5 and parse_options(["table1", "--seeds", "3"]).seeds == 3


@pytest.mark.parametrize("argv", [["table1c", "--profile", "smoke", "--jobs", "100000000"],
                                  ["status", "table2", "--jobs", "100000"]])
def test_too_many_workers_is_one_line_at_once(argv, tmp_path, capsys):
    """``--jobs`` had no upper bound: ``--jobs 40`` on 8 smoke runs started 40 loky workers on a 2-core machine, and
    ``--jobs 100000000`` would try as many processes."""
    from bench.run import main

    with within(20), pytest.raises(SystemExit) as exit_:
        main([*argv, "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out")])
    assert exit_.value.code == 2
    assert "allowed: 1..256" in one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "res").exists()


# ---------------------------------------------------------------- 8. newcomer friction
def test_ctrl_c_is_one_line_and_exit_code_130(tmp_path):
    import subprocess
    import sys
    import time

    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "bench.run", "gridworld", "--layout", "setting1", "--methods", "idve",
                          "--seeds", "1", "--set", "rounds=1000", "--set", "cost_threshold=-1.0", "--results",
                          str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
                         # a suite started in the background by a shell inherits SIGINT ignored; a terminal's is not
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    t0 = time.monotonic()
    while not any("runs 0/1" in ln for ln in lines) and time.monotonic() - t0 < 120:
        lines.append(p.stderr.readline())
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, rest = p.communicate(timeout=120)
    err = "".join(lines) + rest
    assert p.returncode == 130, err
    assert "Traceback" not in err and [ln for ln in err.splitlines() if ln.startswith("interrupted:")], err


def test_a_sweep_says_something_before_its_first_run_ends():
    import io

    from bench.execution.sweep import run_all

    stream = io.StringIO()
    import sys

    seen = []

    def fn(spec):
        seen.append(stream.getvalue())
        return {"status": "ok"}

    old, sys.stderr = sys.stderr, stream
    try:
        run_all(fn, [1], lambda s: True, lambda s, r: None, jobs=1, label="t")
    finally:
        sys.stderr = old
    assert "[t] runs 0/1" in seen[0]


def test_table1c_on_a_layout_file_says_it_makes_the_arena_data_before_it_starts(tmp_path, capsys):
    """Item 8 on issue 31's ``table1c --layout FILE``: a layout's arena data is made in the run (a 100x100 layout
    with 20,000 walks, inside the layout bounds: 227 s) and nothing was said between ``runs 0/1`` and the first
    training step."""
    from bench.runs.arena import ArenaRun, task_name
    from envs.arena import as_layout

    path = tmp_path / "mine.json"
    path.write_text(json.dumps({**as_layout("setting1").to_json(), "name": "mine"}))
    run = ArenaRun("fdvl", task_name(str(path)), "smoke", results=str(tmp_path / "res"), layout=str(path))
    capsys.readouterr()
    assert run.execute()["status"] == "ok"
    first = capsys.readouterr().err.splitlines()[0]
    assert "making the arena data" in first and "130 random walks" in first and str(path) in first, first


def test_tune_on_a_layout_suggests_the_gridworld_target_and_no_experimental_warning(tmp_path, capsys):
    import warnings

    pytest.importorskip("optuna")
    from bench.tune import main
    from envs.gridworld import get_layout

    layout = tmp_path / "mine.json"
    layout.write_text(json.dumps({**get_layout("setting1").to_json(), "name": "mine"}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main([str(layout), "--n-trials", "1", "--seeds", "1", "--results", str(tmp_path / "res")]) == 0
    err = capsys.readouterr().err
    assert f"python -m bench.run gridworld --layout {layout} --config" in err, err
    assert "bench.run table1" not in err
    assert not [w for w in caught if "experimental" in str(w.message).lower()], [str(w.message) for w in caught]
    assert "ExperimentalWarning" not in err


def test_the_gridworld_summary_says_where_the_figures_went_and_counts_seeds_in_english():
    from bench.targets.gridworld import summary_line

    block = {"success_rate": 1.0, "violation_rate": 0.0}
    out = {"layout": "mine", "seeds": [1], "methods": {"idve": {"transfer": block}},
           "figures": ["/x/out/mine_layout.png", "/x/out/mine_layout.pdf"]}
    line = summary_line(out, "g.json")
    assert "1 seed)" in line and "1 seeds" not in line and "figures in /x/out/" in line
    assert "5 seeds" in summary_line({**out, "seeds": [1, 2, 3, 4, 5]}, "g.json")


@pytest.mark.parametrize("busy, says", [(1, "1 run is being trained by another process"),
                                        (2, "2 runs are being trained by another process")])
def test_runs_trained_elsewhere_are_counted_in_english(busy, says, monkeypatch, capsys):
    """"1 runs are being trained by another process"."""
    from bench.options.run_options import RunOptions
    from bench.targets import execute

    monkeypatch.setattr(execute, "run_all", lambda *a, **k: {"ran": 0, "skipped": 0, "failed": 0, "busy": busy})
    assert execute._execute([], RunOptions(target="table2"), "table2") == []
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert says in line and "python -m bench.run status table2" in line, line
    assert ("1 runs" not in line) and (line.endswith("shows it)") == (busy == 1)), line


def test_a_table2_of_two_methods_shows_the_rows_asked_for_only(tmp_path):
    from algorithms.deep.registry import METHODS
    from bench.records.run_shape import read_record
    from bench.render.table2 import write_table2

    recs = [r for r in (read_record(p) for p in sorted((ROOT / "results" / "continuous").glob(
        "*/blocked-halfcheetah/seeds1-5/*/record.json")) if p.parts[-5] in ("idve", "fdvl"))
        if r["profile"] == "standard" and r["key"]["version"] == METHODS[r["method"]].version]
    assert len(recs) == 2
    md = Path(write_table2(recs, tmp_path, "standard")["md"]).read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("|") and "---" not in ln][1:]
    assert len(rows) == 2, md


def test_a_handled_ctrl_c_exits_130_even_after_an_exec_it_passed_through(tmp_path):
    """CPython 3.11 marks a KeyboardInterrupt leaving exec(text, g, l) (dataclasses, in an import) as unhandled and
    `python -m` then dies by SIGINT (-2) whatever exit code was asked; bench.options.checks.interrupted clears the
    mark."""
    import subprocess
    import sys

    (tmp_path / "ctrl_c_in_exec.py").write_text(
        "import sys\nfrom bench.options import checks as cli\ntry:\n    exec('raise KeyboardInterrupt', {}, {})\n"
        "except KeyboardInterrupt:\n    sys.exit(cli.interrupted())\n")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{tmp_path}"}
    p = subprocess.run([sys.executable, "-m", "ctrl_c_in_exec"], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.startswith("interrupted:")
