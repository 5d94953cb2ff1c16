"""Give a committed record today's normalised ``code_hash`` only where the code it was made with is today's maths.

Records made before issue 27 carry a hash of the bytes of every file in ``algorithms/deep/`` (and a few more,
``LEGACY_FILES``). A record is re-stamped with the normalised hash (``core.code_hash``, ``bench.records.run_shape``)
of its
method only when, at its recorded ``git_commit`` (``git show COMMIT:PATH``):

1. the legacy byte hash of ``LEGACY_FILES`` equals the record's ``code_hash``: the files hashed then are the ones
   that ran, even where the commit is marked ``-dirty`` (the uncommitted change lay elsewhere), and
2. the normalised hash of the method's code read at that commit equals the one of the code now.

Any other record keeps its hash (and shows as stale), with the reason printed. Only the ``code_hash`` value of
a record's file changes (a textual replacement; every other byte stays). ``--check`` changes nothing and exits 1
when a record would be re-stamped.

    python benchmarks/restamp_code_hash.py --check        # what would change, and why not for the others
    python benchmarks/restamp_code_hash.py                # re-stamp the records that pass
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# what the byte hash covered before the normalised one (bench/continuous.py, bench/gridworld.py at 7d15880)
LEGACY_FILES = {"continuous": ("algorithms/deep/*.py", "envs/point.py", "envs/mujoco_tasks.py", "core/seeding.py",
                               "offline_data/point.py"),
                "gridworld": ("envs/gridworld.py", "offline_data/gridworld.py", "core/seeding.py",
                              "algorithms/common.py", "algorithms/tabular/*.py")}


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, timeout=60)


def legacy_hash(commit: str, patterns: tuple[str, ...]) -> str:
    """The byte hash of ``core.provenance.code_version`` (as it was) over the files at ``commit``."""
    files = _git("ls-tree", "-r", "--name-only", commit).stdout.decode().split("\n")
    digest = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(f for f in files if fnmatch.fnmatchcase(f, pattern)
                           and f.count("/") == pattern.count("/")):
            digest.update(path.encode())
            digest.update(_git("show", f"{commit}:{path}").stdout)
    return digest.hexdigest()[:12]


def run_for(record: dict):
    """A run of the record's method and kind (only its ``code_hash`` is asked for)."""
    if "task" in record:
        from bench.runs.continuous import ContinuousRun

        return "continuous", ContinuousRun(record["method"], record["task"], record.get("profile", "smoke"))
    from bench.runs.gridworld import GridRun

    return "gridworld", GridRun(record["method"], "setting1", 1.0, 1)


def verdict(path: Path) -> tuple[str | None, str]:
    """``(new hash or None, why)`` for one record file."""
    from core.code_hash import at_commit

    try:
        record = json.loads(record_text(path))
    except (ValueError, RecursionError) as exc:      # InputFileError and UnicodeDecodeError included
        return None, f"it does not read: {exc}"
    if not isinstance(record, dict):
        return None, "it is not a JSON object"
    old = record.get("code_hash")
    commit = str(record.get("git_commit") or "").removesuffix("-dirty")
    if not old or not commit:
        return None, "no code_hash or git_commit"
    if _git("cat-file", "-e", f"{commit}^{{commit}}").returncode != 0:
        return None, f"commit {commit[:10]} is not in this repository"
    kind, run = run_for(record)
    now = run.code_hash()
    if old == now:
        return None, "already current"
    then_bytes = legacy_hash(commit, LEGACY_FILES[kind])
    if then_bytes != old:
        return None, f"its code_hash {old} is not the byte hash of its commit {commit[:10]} ({then_bytes})"
    then = run.code_hash(read=at_commit(commit, ROOT))
    if then != now:
        return None, f"its code at {commit[:10]} normalises to {then}, the code now to {now}"
    return now, f"code at {commit[:10]} normalises to today's {now}"


def record_text(path: Path) -> str:
    """A record's text, read only when it is a regular file of at most the records' cap (a FIFO or a link to an
    endless device is a one-line error, never read)."""
    from bench.records.run_shape import MAX_RECORD_BYTES
    from core.io import read_capped

    return read_capped(path, "record", MAX_RECORD_BYTES).decode("utf-8")


def committed_records() -> list[Path]:
    out = _git("ls-files", "results/*record.json").stdout.decode().split("\n")
    return [ROOT / p for p in out if p]


def main(argv=None) -> int:
    from core.io import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 when a record would be re-stamped")
    args = ap.parse_args(argv)
    changed, kept = 0, 0
    for path in committed_records():
        new, why = verdict(path)
        rel = path.relative_to(ROOT)
        if new is None:
            kept += why != "already current"
            print(f"kept  {rel}: {why}")
            continue
        try:
            text = record_text(path)       # read by verdict a moment ago; checked again
        except ValueError as exc:
            print(f"kept  {rel}: it does not read: {exc}")
            kept += 1
            continue
        old = json.loads(text)["code_hash"]
        needle = f'"code_hash": "{old}"'
        if text.count(needle) != 1:
            print(f"kept  {rel}: its code_hash is not written once as {needle}")
            kept += 1
            continue
        changed += 1
        print(f"{'would ' if args.check else ''}stamp {rel}: {why}")
        if not args.check:
            atomic_write_text(path, text.replace(needle, f'"code_hash": "{new}"'))
    print(f"{changed} record(s) {'to re-stamp' if args.check else 're-stamped'}, {kept} kept with their old hash")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
