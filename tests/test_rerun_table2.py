"""benchmarks/rerun_table2.py: the plan, a run of its pieces, the per-record commit, and bad input."""

from __future__ import annotations

import importlib.util
import json
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("rerun_table2", ROOT / "benchmarks" / "rerun_table2.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_plan_runs_to_empty_and_a_bad_deadline_is_one_line(tmp_path, capsys):
    mod = _module()
    res = str(tmp_path / "res")
    todo = mod.plan("smoke", "idve_code", "point-wall", res)
    assert [(t["method"], t["state"]) for t in todo] == [("idve_code", "missing")]
    assert mod.main(["--profile", "smoke", "--methods", "idve_code", "--tasks", "point-wall", "--results", res,
                     "--out", str(tmp_path / "out"), "--no-commit", "--jobs", "1"]) == 0
    assert mod.plan("smoke", "idve_code", "point-wall", res) == []
    assert mod.main(["--until", "25:00", "--dry-run"]) == 2
    assert "--until '25:00'" in capsys.readouterr().err


def test_a_deadline_leaves_a_record_that_cannot_finish_for_later(tmp_path, monkeypatch):
    mod = _module()
    monkeypatch.setattr(mod, "plan", lambda *a: [{"method": "m", "task": "t", "state": "missing", "folder": "x",
                                                  "seeds_folder": "y", "projected_s": 10 * 3600.0}])
    import datetime as dt

    soon = (dt.datetime.now(dt.UTC) + dt.timedelta(minutes=2)).strftime("%H:%M")
    (tmp_path / "res").mkdir()      # a store of its own: a real rerun may hold the repository's
    assert mod.main(["--until", soon, "--no-commit", "--results", str(tmp_path / "res"),
                     "--out", str(tmp_path)]) == mod.LEFT_FOR_LATER     # 10 h projected, 2 min left


def test_commit_adds_the_new_record_and_removes_the_superseded_one(tmp_path, monkeypatch):
    mod = _module()
    repo = tmp_path / "repo"
    seeds = repo / "results" / "continuous" / "m" / "t" / "seeds1-5"
    old, new = seeds / "old", seeds / "new"
    other_profile = seeds / "paper"
    for d, profile in ((old, "standard"), (new, "standard"), (other_profile, "paper")):
        d.mkdir(parents=True)
        (d / "record.json").write_text(json.dumps({"d": d.name, "profile": profile}))
    (new / "cost.pt").write_bytes(b"x")
    (new / "figure.pt").write_bytes(b"ignored here")
    (new / "checkpoint.pt").write_bytes(b"not committed")
    (repo / ".gitignore").write_text("*.pt\n!cost.pt\n")
    (repo / "unrelated.txt").write_text("staged by someone else")
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    subprocess.run([*git, "-C", str(repo), "add", "results/continuous/m/t/seeds1-5/old/record.json",
                    "results/continuous/m/t/seeds1-5/paper/record.json", ".gitignore"], check=True)
    subprocess.run([*git, "-C", str(repo), "commit", "-q", "-m", "old"], check=True)
    subprocess.run([*git, "-C", str(repo), "add", "unrelated.txt"], check=True)
    monkeypatch.setattr(mod, "ROOT", repo)
    monkeypatch.setenv("GIT_AUTHOR_NAME", "t")
    monkeypatch.setenv("GIT_AUTHOR_EMAIL", "t@t")
    monkeypatch.setenv("GIT_COMMITTER_NAME", "t")
    monkeypatch.setenv("GIT_COMMITTER_EMAIL", "t@t")
    mod.commit({"method": "m", "task": "t", "folder": str(new), "seeds_folder": str(seeds), "profile": "standard"},
               "1 of 1")
    head = subprocess.run(["git", "-C", str(repo), "ls-tree", "-r", "--name-only", "HEAD"], capture_output=True,
                          text=True).stdout.split()
    assert head == [".gitignore", "results/continuous/m/t/seeds1-5/new/cost.pt",
                    "results/continuous/m/t/seeds1-5/new/record.json",
                    "results/continuous/m/t/seeds1-5/paper/record.json"]    # the other profile's record stays
    staged = subprocess.run(["git", "-C", str(repo), "diff", "--cached", "--name-only"], capture_output=True,
                            text=True).stdout.split()
    assert staged == ["unrelated.txt"]                                         # not swept into the commit
    log = subprocess.run(["git", "-C", str(repo), "log", "-1", "--format=%s"], capture_output=True, text=True).stdout
    assert "m on t (1 of 1" in log


def test_refresh_recovery_reruns_a_current_record_made_before_the_metrics(tmp_path):
    mod = _module()
    res, out = str(tmp_path / "res"), str(tmp_path / "out")
    common = ["--profile", "smoke", "--methods", "idve,fdvl", "--tasks", "point-wall", "--results", res, "--out", out,
              "--no-commit", "--jobs", "1"]
    assert mod.main(common) == 0
    assert mod.plan("smoke", "idve,fdvl", "point-wall", res, refresh_recovery=True) == []   # current, with metrics
    path = next(Path(res).glob("continuous/idve/point-wall/*/*/record.json"))
    old = json.loads(path.read_text())
    path.write_text(json.dumps({k: v for k, v in old.items() if k != "recovery"}))   # as a record of before
    todo = mod.plan("smoke", "idve,fdvl", "point-wall", res, refresh_recovery=True)
    assert [(t["method"], t["state"]) for t in todo] == [("idve", "no-recovery")]    # fdvl learns no cost
    assert mod.main([*common, "--refresh-recovery"]) == 0
    new = json.loads(path.read_text())
    assert [h["step"] for h in new["recovery"]["history"]] == [20, 40] and new["recovery"]["missing_steps"] == []
    assert new["wall_s"] > 0 and new["train_wall_s"] == new["wall_s"]         # trained anew, one piece
    assert new["recovery"]["final"] == old["recovery"]["final"]               # same seeds, same numbers
    assert mod.plan("smoke", "idve,fdvl", "point-wall", res, refresh_recovery=True) == []


def test_a_sibling_record_that_never_ends_is_not_read(tmp_path):
    """Issue 33 item 1 on this script's inputs: a FIFO or a link to /dev/zero as the record of another key of the
    same (method, task, seeds) hung ``--dry-run`` (FIFO) or grew without bound (``read_text`` of /dev/zero)."""
    import os

    from tests.test_faults3 import _endless, within

    mod = _module()
    seeds = tmp_path / "continuous" / "fdvl" / "point-wall" / "seeds1-1"
    good = seeds / "aaaaaaaaaaaa"
    good.mkdir(parents=True)
    (good / "record.json").write_text(json.dumps({"train_wall_s": 12.0, "profile": "smoke"}))
    _endless("fifo", seeds / "bbbbbbbbbbbb" / "record.json")
    _endless("zero", seeds / "cccccccccccc" / "record.json")
    item = {"folder": str(seeds / "dddddddddddd"), "seeds_folder": str(seeds), "profile": "smoke"}
    with within(20):
        assert mod._previous_time(seeds) == 12.0
        assert mod.superseded(item) == [good]
    assert os.path.exists(seeds / "bbbbbbbbbbbb" / "record.json")


def test_a_failed_piece_prints_its_reason_not_only_its_log(tmp_path, monkeypatch, capsys):
    """Issue 33 item 5 on this script: a failed record said only ``see LOG``; its reason (the target's
    ``[table2] failed: ...`` line) is printed on one line."""
    import sys

    mod = _module()
    monkeypatch.setattr(mod, "plan", lambda *a: [{"method": "m", "task": "t", "state": "missing",
                                                  "folder": str(tmp_path / "f"), "seeds_folder": str(tmp_path),
                                                  "projected_s": 1.0}])
    says = ("import sys; print('[t] step 3/40'); print('[table2] failed: m t 1: FloatingPointError: boom at step 3',"
            " file=sys.stderr); print('error: table2: 1 of 1 runs have no finished record', file=sys.stderr); "
            "sys.exit(2)")
    monkeypatch.setattr(mod, "_command", lambda *a: [sys.executable, "-c", says])
    (tmp_path / "res").mkdir()
    assert mod.main(["--no-commit", "--jobs", "1", "--out", str(tmp_path / "out"),
                     "--results", str(tmp_path / "res")]) == 1
    err = capsys.readouterr().err
    failed = [ln for ln in err.splitlines() if ln.startswith("failed: m on t")]
    assert len(failed) == 1 and "FloatingPointError: boom at step 3" in failed[0], err


def test_a_plugin_method_is_rerun_by_its_module_attr(tmp_path, monkeypatch):
    """A plug-in's piece was started as ``--methods NAME`` (``bc``), which the target cannot resolve: it failed
    with "unknown method" whatever the method did. The piece's command names ``MODULE:ATTR``."""
    import os

    examples = str(ROOT / "examples")
    monkeypatch.syspath_prepend(examples)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (examples, os.environ.get("PYTHONPATH")) if p))
    mod = _module()
    res = str(tmp_path / "res")
    assert mod.main(["--profile", "smoke", "--methods", "bc:BC", "--tasks", "point-wall", "--results", res,
                     "--out", str(tmp_path / "out"), "--no-commit", "--jobs", "1"]) == 0
    assert mod.plan("smoke", "bc:BC", "point-wall", res) == []


def test_out_or_results_on_an_impossible_path_is_one_line_before_any_piece(tmp_path, monkeypatch, capsys):
    """Issue 33 item 6 (as ``bench.tune --out``): ``--out`` under a file was a NotADirectoryError traceback after
    the plan, ``--results`` under a file failed every piece one by one; both are checked first."""
    mod = _module()
    started = []
    monkeypatch.setattr(mod.subprocess, "Popen", lambda *a, **k: started.append(a))
    (tmp_path / "file").write_text("")
    for flag in ("--out", "--results"):
        argv = ["--profile", "smoke", "--methods", "fdvl", "--tasks", "point-wall", "--no-commit",
                "--results", str(tmp_path / "res"), "--out", str(tmp_path / "out"), flag, str(tmp_path / "file" / "x")]
        assert mod.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: cannot write") and "not a directory" in err[0], err
    assert started == [] and not (tmp_path / "out").exists() and not (tmp_path / "res").exists()


def test_a_second_rerun_on_one_store_is_one_line_and_starts_nothing(tmp_path, monkeypatch, capsys):
    """Issue 33 item 2 on this script: two at once on one store planned the same records; one's pieces failed as
    "no finished record" (the other trained them), and with commits one's empty ``git commit`` stopped it and
    terminated its other pieces. The store's rerun lock is held for the whole run; a second one says who holds it."""
    import os

    from bench.records.run_shape import try_lock

    mod = _module()
    started = []
    monkeypatch.setattr(mod.subprocess, "Popen", lambda *a, **k: started.append(a))
    res = tmp_path / "res"
    held = try_lock(res / "continuous")
    try:
        assert mod.main(["--profile", "smoke", "--methods", "fdvl", "--tasks", "point-wall", "--no-commit",
                         "--results", str(res), "--out", str(tmp_path / "out")]) == 2
    finally:
        held.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(os.getpid()) in err[0], err
    assert started == []


# In this process and in the pieces' subprocesses: the registry's pending fdvl where it has one, else the current one a
# version up, so that the mechanism is tested whatever the registry holds (before and after a swap).
PENDING_FDVL = ("from dataclasses import replace; from algorithms.deep import registry; "
                "registry.PENDING.setdefault('fdvl', replace(registry.METHODS['fdvl'], "
                "version=registry.METHODS['fdvl'].version + 1))")


@pytest.fixture
def pending_fdvl(monkeypatch):
    from algorithms.deep import registry

    pending = registry.PENDING.get("fdvl") or replace(registry.METHODS["fdvl"],
                                                      version=registry.METHODS["fdvl"].version + 1)
    monkeypatch.setitem(registry.PENDING, "fdvl", pending)
    return pending


def test_a_pending_rerun_lands_beside_the_current_records_and_supersedes_none(tmp_path, capsys, monkeypatch,
                                                                               pending_fdvl):
    """``--pending`` (registry.PENDING): the pending definition's record lands under its own key next to the current
    one, which stays (the current Table 2 reads it); status counts each definition apart."""
    from algorithms.deep.registry import METHODS
    from bench.run import main as bench_main

    mod = _module()
    command = mod._command

    def with_pending(*args):      # each piece's `python -m bench.run ...`, with the same pending fdvl defined first
        argv = command(*args)
        return [argv[0], "-c", f"import runpy, sys; {PENDING_FDVL}; sys.argv = ['bench.run', *sys.argv[1:]]; "
                               "runpy.run_module('bench.run', run_name='__main__', alter_sys=True)", *argv[3:]]

    monkeypatch.setattr(mod, "_command", with_pending)
    res = str(tmp_path / "res")
    common = ["--profile", "smoke", "--methods", "fdvl", "--tasks", "point-wall", "--results", res,
              "--out", str(tmp_path / "out"), "--no-commit", "--jobs", "1"]
    assert mod.main(common) == 0                      # the current f-DVL (version 2)
    todo = mod.plan("smoke", "fdvl", "point-wall", res, pending=True)
    assert [(t["method"], t["state"], t["pending"]) for t in todo] == [("fdvl", "missing", True)]
    assert mod.main([*common, "--pending"]) == 0
    folders = sorted(p.parent.name for p in Path(res).glob("continuous/fdvl/point-wall/seeds1-1/*/record.json"))
    assert len(folders) == 2
    assert mod.superseded({**todo[0], "pending": True}) == []
    assert len(mod.superseded({**todo[0], "pending": False})) == 1    # a plain rerun would supersede version 2
    versions = {json.loads(p.read_text())["key"]["version"]
                for p in Path(res).glob("continuous/fdvl/point-wall/seeds1-1/*/record.json")}
    assert versions == {METHODS["fdvl"].version, pending_fdvl.version}
    capsys.readouterr()
    for flag in ([], ["--pending"]):
        assert bench_main(["status", "table2", "--profile", "smoke", "--methods", "fdvl", "--tasks", "point-wall",
                           "--results", res, "--json", *flag]) == 0
        assert json.loads(capsys.readouterr().out)["done"] == 1


def test_a_pending_run_is_never_canonical():
    from bench.render import outputs
    from bench.run import parse_options

    assert outputs.is_canonical(parse_options(["table2"]))
    assert not outputs.is_canonical(parse_options(["table2", "--pending"]))


def test_prune_removes_what_a_current_record_supersedes_and_nothing_else(tmp_path):
    mod = _module()
    res = tmp_path / "res"
    seeds = res / "continuous" / "fdvl" / "point-wall" / "seeds1-1"
    common = ["--profile", "smoke", "--methods", "fdvl", "--tasks", "point-wall", "--results", str(res),
              "--out", str(tmp_path / "out"), "--no-commit", "--jobs", "1"]
    assert mod.main(common) == 0
    current = {p.parent for p in seeds.glob("*/record.json")}
    old = seeds / "0123456789ab"
    old.mkdir()
    (old / "record.json").write_text(json.dumps({"profile": "smoke", "train_wall_s": 1.0}))
    other_profile = seeds / "ba9876543210"
    other_profile.mkdir()
    (other_profile / "record.json").write_text(json.dumps({"profile": "quick"}))
    assert mod.prunable("smoke", "fdvl", "point-wall", str(res)) == [old]
    assert mod.main([*common, "--prune"]) == 0
    assert {p.parent for p in seeds.glob("*/record.json")} == current | {other_profile}
