"""Rerun Table 2's records in pieces that fit sessions, committing each record as it finishes.

The standard Table 2 is ~14.6 h of both cores, longer than a session: this runs the (method, task) records that are
missing or stale, ``--jobs`` at a time (one process and one torch thread each), and after each one finishes it
commits that record's folder (``record.json`` and the networks it keeps: ``cost.pt``) and removes, in the same
commit, the folders of that (method, task, seeds) that the new record supersedes (another run key: an older
config). A record left half-way resumes from its checkpoint when the same command runs again on the same machine
(checkpoints are not committed: on a fresh machine a half-done record starts over). ``--until HH:MM`` (UTC)
starts no record whose projected time (its previous record's measured training time, else the median of the
others) would end after it, so a session's last minutes are not spent on a record that cannot finish.

    python benchmarks/rerun_table2.py --dry-run                      # the plan and its projected hours
    python benchmarks/rerun_table2.py --until 06:20                  # run, commit each record
    python benchmarks/rerun_table2.py --methods idve_code --tasks blocked-walker --no-commit
    python benchmarks/rerun_table2.py --refresh-recovery --until 06:20  # also records made before recovery metrics
    python benchmarks/rerun_table2.py --pending --methods fdvl       # PENDING's definitions, beside the current
    python benchmarks/rerun_table2.py --prune --methods fdvl         # after the swap: the superseded folders go

Progress (done / total, ETA) goes to stderr. Exit code 0 when every record of the plan is done, 3 when records
were left for later (``--until``), 1 when one failed (its record says why; the others still run).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LEFT_FOR_LATER = 3


def table2_runs(profile: str, methods: str | None, tasks: str | None, results: str, pending: bool = False) -> list:
    """Table 2's runs of these methods and tasks (``bench.run table2``'s, its pending definitions' with ``pending``)."""
    from bench.run import parse_options
    from bench.targets.mujoco import _cont_runs

    argv = ["table2", "--profile", profile, "--speed", "off", "--results", results]
    argv += ["--methods", methods] if methods else []
    argv += ["--tasks", tasks] if tasks else []
    argv += ["--pending"] if pending else []
    return _cont_runs(parse_options(argv))


def plan(profile: str, methods: str | None, tasks: str | None, results: str, refresh_recovery: bool = False,
         pending: bool = False) -> list[dict]:
    """The records of the plan that need a run (missing, failed, corrupt or stale; with ``refresh_recovery`` also
    a current record of a method that learns a cost or recovers a reward but has no ``recovery`` entry: made
    before those metrics existed), each with its projected seconds of one worker."""
    from bench.records.run_shape import is_stale, read_record, run_state
    from bench.runs.recovery_record import scorable_class

    todo = []
    for run in table2_runs(profile, methods, tasks, results, pending):
        state = run_state(run)
        if state == "done" and not is_stale(run, read_record(run.path())):
            if not (refresh_recovery and "recovery" not in read_record(run.path())
                    and scorable_class(run.passport().entry_point())):
                continue
            state = "no-recovery"
        elif state == "done":
            state = "stale"
        todo.append({"method": run.method, "spec": run.source or run.method, "task": run.task, "state": state,
                     "profile": profile, "pending": pending, "folder": str(run.folder()),
                     "seeds_folder": str(run.folder().parent),
                     "projected_s": _previous_time(run.folder().parent)})
    known = [t["projected_s"] for t in todo if t["projected_s"]]
    fallback = statistics.median(known) if known else None
    for t in todo:
        t["projected_s"] = t["projected_s"] or fallback
    return todo


def prunable(profile: str, methods: str | None, tasks: str | None, results: str) -> list[Path]:
    """The folders that the plan's done, current records supersede (``superseded``): what ``--prune`` removes once
    the pending definitions have replaced the current ones (their old records are then of another key)."""
    from bench.records.run_shape import is_stale, read_record, run_state

    out = []
    for run in table2_runs(profile, methods, tasks, results):
        if run_state(run) == "done" and not is_stale(run, read_record(run.path())):
            out += superseded({"folder": str(run.folder()), "seeds_folder": str(run.folder().parent),
                               "profile": profile})
    return out


def prune(folders: list[Path], commit_it: bool) -> None:
    """Remove ``folders``: ``git rm`` of their tracked files and one commit (``commit_it``), the rest deleted."""
    import shutil

    removed = git_remove(folders) if commit_it else []
    for old in folders:
        shutil.rmtree(old, ignore_errors=True)
    if removed:
        _git("commit", "-q", "-m", f"Table 2: {len(folders)} superseded record folder(s) removed "
             "(benchmarks/rerun_table2.py --prune)", "--", *removed)


def _previous_time(seeds_folder: Path) -> float | None:
    """The measured training time of a record of the same (method, task, seeds) under another key, if any."""
    from bench.records.run_shape import read_record  # a regular file of bounded size, else None (a FIFO never hangs us)

    times = []
    for rec_path in sorted(Path(seeds_folder).glob("*/record.json")):
        rec = read_record(rec_path)
        if isinstance(rec, dict) and isinstance(rec.get("train_wall_s"), (int, float)):
            times.append(float(rec["train_wall_s"]))
    return max(times) if times else None


ASIDE = "record.json.before-rerun"


def set_aside(folder: Path) -> None:
    """Before rerunning a done record: it goes aside (back if the run fails), and the finished run's checkpoint,
    timing, recovery history and cost networks go, so the run trains anew (a finished checkpoint would otherwise
    be resumed at its last step and train nothing). After an interruption the run resumes as missing."""
    (folder / "record.json").replace(folder / ASIDE)
    for name in ("checkpoint.pt", "timing.json", "recovery.json", "cost.pt"):
        (folder / name).unlink(missing_ok=True)


def restore(folder: Path) -> None:
    if (folder / ASIDE).exists() and not (folder / "record.json").exists():
        (folder / ASIDE).replace(folder / "record.json")


def finished_well(item: dict, profile: str, results: str) -> bool:
    """Done, current, and (for a method that learns a cost or recovers a reward) with recovery metrics."""
    return not plan(profile, item.get("spec", item["method"]), item["task"], results, refresh_recovery=True,
                    pending=item.get("pending", False))


def _command(item: dict, profile: str, results: str, out: Path) -> list[str]:
    return [sys.executable, "-m", "bench.run", "table2", "--profile", profile, "--methods",
            item.get("spec", item["method"]),        # a plug-in by its MODULE:ATTR
            "--tasks", item["task"], "--rerun-stale", "--jobs", "1", "--speed", "off", "--results", results,
            "--out", str(out / f"{item['method']}-{item['task']}"), *(["--pending"] if item.get("pending") else [])]


def _git(*args: str, capture: bool = False) -> str:
    done = subprocess.run(["git", *args], cwd=ROOT, check=True, text=True, capture_output=capture)
    return done.stdout or ""


def git_remove(folders: list[Path]) -> list[str]:
    """``git rm`` the tracked files of ``folders`` (staged, not committed); returns their paths."""
    removed = []
    for old in folders:
        tracked = _git("ls-files", "--", str(old), capture=True).split()
        if tracked:
            _git("rm", "-q", "-r", "--", str(old))
            removed += tracked
    return removed


def superseded(item: dict) -> list[Path]:
    """The other folders of the same (method, task, seeds) whose record is of the same profile: older keys of
    this run (another config or version). A record of another profile, or one without a readable record, stays;
    so do all of them beside a pending record (the current Table 2 reads them until the pending definitions replace
    the current ones)."""
    from bench.records.run_shape import read_record

    new = Path(item["folder"])
    profile = item.get("profile")
    out = []
    if item.get("pending"):
        return out
    for folder in sorted(p for p in Path(item["seeds_folder"]).iterdir() if p.is_dir() and p != new):
        rec = read_record(folder / "record.json")
        if isinstance(rec, dict) and rec.get("profile") == profile:
            out.append(folder)
    return out


def commit(item: dict, done_of: str) -> None:
    """One commit of exactly this record's paths: ``git add`` the new record's files that git does not ignore
    (record.json, cost.pt; figure.pt where it is committed), ``git rm`` the tracked files of the folders it
    supersedes. Anything else already staged stays out of it."""
    new = Path(item["folder"])
    files = [str(p) for p in (new / "record.json", new / "cost.pt", new / "figure.pt") if p.exists()]
    ignored = set(subprocess.run(["git", "check-ignore", "--", *files], cwd=ROOT, capture_output=True,
                                 text=True).stdout.split())
    files = [f for f in files if f not in ignored and str(Path(f).relative_to(ROOT)) not in ignored]
    _git("add", "--", *files)
    removed = git_remove(superseded(item))
    _git("commit", "-q", "-m", f"Table 2 rerun: {item['method']} on {item['task']} ({done_of}; "
         "benchmarks/rerun_table2.py)", "--", *files, *removed)


def _reason(log: Path) -> str:
    """Why a piece failed: its target's ``failed: ...`` line (the run's error), else its last ``error:`` line,
    from the last 64 KiB of its log."""
    try:
        with open(log, "rb") as fh:
            fh.seek(max(0, fh.seek(0, os.SEEK_END) - 65536))
            lines = fh.read().decode("utf-8", "replace").splitlines()
    except OSError as exc:
        return f"its log cannot be read ({exc.strerror or exc})"
    said = ([ln for ln in lines if "] failed: " in ln or "being trained by another process" in ln]
            or [ln for ln in lines if ln.startswith("error:")])
    return said[0].strip()[:300] if said else "no reason in its log"


def _deadline(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        hh, mm = (int(x) for x in text.split(":"))
        now = dt.datetime.now(dt.UTC)
        at = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
    except ValueError:
        raise ValueError(f"--until {text!r}: use HH:MM (UTC, 24 h)") from None
    if at <= now:
        at += dt.timedelta(days=1)
    return time.time() + (at - now).total_seconds()


def main(argv=None) -> int:
    held: list = []        # the store's rerun lock, released however the run ends
    try:
        return _main(argv, held)
    finally:
        for lock in held:
            lock.close()


def _hold_store(results: str):
    """The store's rerun lock (``results/continuous/run.lock``, ``flock``): two reruns of one store would plan,
    train and commit the same records; a second one is a one-line ``ValueError`` naming the holder."""
    from bench.records.run_shape import lock_holder, try_lock

    folder = Path(results) / "continuous"
    lock = try_lock(folder)
    if lock is None:
        raise ValueError(f"another rerun of {results} is running (pid {lock_holder(folder) or '?'}, holding "
                         f"{folder / 'run.lock'}); wait for it to end, or stop it")
    return lock


def _main(argv, held: list) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/rerun_table2.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="standard")
    p.add_argument("--methods", help="comma-separated (default: Table 2's)")
    p.add_argument("--tasks", help="comma-separated (default: the four MuJoCo tasks)")
    p.add_argument("--results", default="results")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--until", help="HH:MM UTC: start no record projected to end after it")
    p.add_argument("--dry-run", action="store_true", help="print the plan and its projected time; run nothing")
    p.add_argument("--no-commit", action="store_true", help="run, but commit nothing (a test or a trial)")
    p.add_argument("--refresh-recovery", action="store_true",
                   help="also rerun current records of cost learners that lack recovery metrics (issue 30)")
    p.add_argument("--pending", action="store_true",
                   help="the methods' pending definitions (registry.PENDING); keeps the current records")
    p.add_argument("--prune", action="store_true",
                   help="run nothing: remove the folders the plan's done, current records supersede (after a pending "
                        "definition replaced the current one), one commit")
    p.add_argument("--out", default="/tmp/idve-rerun-table2", help="where each piece's non-canonical tables go")
    args = p.parse_args(argv)
    args.results = str(Path(args.results).resolve())     # the children and git run from the repository root
    if args.jobs < 1:
        print(f"error: --jobs {args.jobs}: use 1 or more", file=sys.stderr)
        return 2
    from bench.options.checks import check_output_dir

    try:
        deadline = _deadline(args.until)
        if not args.dry_run:      # before the plan and any piece (a child would fail on each one)
            check_output_dir(args.out, create=False)
            check_output_dir(args.results, create=False)
            held.append(_hold_store(args.results))
        if args.prune:
            folders = prunable(args.profile, args.methods, args.tasks, args.results)
        else:
            todo = plan(args.profile, args.methods, args.tasks, args.results, args.refresh_recovery, args.pending)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.prune:
        for folder in folders:
            print(f"  superseded: {folder}")
        print(f"{len(folders)} superseded folder(s)" + ("" if args.dry_run else " removed"), file=sys.stderr)
        if not args.dry_run:
            prune(folders, not args.no_commit)
        return 0
    total_s = sum(t["projected_s"] or 0 for t in todo)
    print(f"{len(todo)} record(s) to run, projected {total_s / 3600:.1f} h of one worker "
          f"(~{total_s / 3600 / args.jobs:.1f} h with {args.jobs} workers)", file=sys.stderr)
    if args.dry_run:
        for t in todo:
            proj = f"{t['projected_s'] / 60:.0f} min" if t["projected_s"] else "unknown"
            print(f"  {t['method']:<12} {t['task']:<24} {t['state']:<8} {proj}")
        return 0
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    queue, running, done, failed, left = list(todo), [], 0, 0, 0
    t0 = time.time()
    while queue or running:
        while queue and len(running) < args.jobs:
            item = queue.pop(0)
            if deadline is not None and item["projected_s"] and time.time() + item["projected_s"] > deadline:
                left += 1
                print(f"left for later (projected {item['projected_s'] / 60:.0f} min, past --until): "
                      f"{item['method']} on {item['task']}", file=sys.stderr)
                continue
            if item["state"] in ("stale", "no-recovery"):
                set_aside(Path(item["folder"]))
            log = Path(args.out) / f"{item['method']}-{item['task']}.log"
            log.parent.mkdir(parents=True, exist_ok=True)
            with open(log, "w") as fh:
                proc = subprocess.Popen(_command(item, args.profile, args.results, Path(args.out)), cwd=ROOT,
                                        env=env, stdout=fh, stderr=subprocess.STDOUT)
            running.append((proc, item, log))
            print(f"started {item['method']} on {item['task']} (log {log})", file=sys.stderr)
        time.sleep(2.0)
        for proc, item, log in list(running):
            if proc.poll() is None:
                continue
            running.remove((proc, item, log))
            ok = proc.returncode == 0 and finished_well(item, args.profile, args.results)
            if ok:
                done += 1
                (Path(item["folder"]) / ASIDE).unlink(missing_ok=True)
                if not args.no_commit:
                    try:
                        commit(item, f"{done} of {len(todo)}")
                    except subprocess.CalledProcessError as exc:
                        for other, _, _ in running:
                            other.terminate()
                        print(f"error: committing {item['method']} on {item['task']} failed ({exc}); its record "
                              "is on disk, commit it by hand", file=sys.stderr)
                        return 1
            else:
                failed += 1
                restore(Path(item["folder"]))
                print(f"failed: {item['method']} on {item['task']} (exit {proc.returncode}): {_reason(log)} "
                      f"(log {log})", file=sys.stderr)
            finished = done + failed
            rate = (time.time() - t0) / max(finished, 1)
            eta = rate * (len(todo) - finished - left) / max(args.jobs, 1)
            print(f"[rerun] {finished}/{len(todo)} done ({failed} failed, {left} left for later)  "
                  f"elapsed {(time.time() - t0) / 60:.0f} min  ETA {eta / 60:.0f} min", file=sys.stderr)
    if failed:
        return 1
    return LEFT_FOR_LATER if left else 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    try:
        exit_with(main)      # a reader of stdout that went away: quiet, exit 141
    except KeyboardInterrupt:
        print("interrupted: the records committed so far are kept; the same command resumes", file=sys.stderr)
        sys.exit(130)
